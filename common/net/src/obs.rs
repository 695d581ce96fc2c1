//! Batching of observations into tensors on the network's device: images or features of each
//! step's pose read from a `VisualSource`, previous actions, stagnation, and the LSSG / GSSG
//! as disjoint graph batches.
//!
//! Images and graphs are batched once per distinct pose and graph: a block revisits poses
//! (a fifth of its steps: a bump, a turn back) and carries the same graph over consecutive
//! steps, and the network encodes each once and reads it for every row that carries it.

use crate::graph::{GraphBatch, GraphRef, GraphTensors};
use essg_sim::error::CacheError;
use essg_sim::obs::{StepObs, VisualNeeds, VisualSource};
use std::collections::HashMap;
use tch::{Device, Kind, Tensor};

/// `x`'s rows read for every batch row (`rows`: each row's index into `x`, from
/// `ObsTensors::image_rows` or `GraphTensors::rows`); `x` itself when every row has its own.
pub fn per_row(x: Tensor, rows: Option<&Tensor>) -> Tensor {
    match rows {
        Some(rows) => x.index_select(0, rows),
        None => x,
    }
}

/// Tensors of a batch of steps, on the network's device.
pub struct ObsTensors {
    pub n: i64,
    /// The visual inputs below are per distinct pose (`u` of them, in the order of their
    /// first row); `image_rows` (`[n]`) maps each row to its pose, `None` when every row's
    /// pose is its own (`u = n`).
    pub image_rows: Option<Tensor>,
    /// `[u, features]`.
    pub rgb_features: Option<Tensor>,
    /// `[u, 3, s, s]` floats in [0, 1].
    pub rgb_images: Option<Tensor>,
    /// `[u, 1, s, s]` metres.
    pub depth: Option<Tensor>,
    pub prev_action: Tensor,
    pub stagnation: Tensor,
    pub lssg: GraphTensors,
    pub gssg: GraphTensors,
    /// `[n, ego_inputs]` egocentric inputs, when the steps carry them.
    pub ego: Option<Tensor>,
}

impl ObsTensors {
    /// Batches `steps`, reading images or features of their poses from `cache`.
    pub fn build(steps: &[&StepObs], cache: &dyn VisualSource, needs: VisualNeeds, device: Device) -> Result<ObsTensors, CacheError> {
        let n = steps.len();
        let s = cache.image_size();
        let px = s * s;
        // The distinct poses, in the order of their first row.
        let mut first: HashMap<(u16, u32), i64> = HashMap::new();
        let mut poses: Vec<(u16, u32)> = Vec::new();
        let image_rows: Vec<i64> = steps
            .iter()
            .map(|st| {
                *first.entry((st.scene, st.pose)).or_insert_with(|| {
                    poses.push((st.scene, st.pose));
                    poses.len() as i64 - 1
                })
            })
            .collect();
        let u = poses.len();
        let mut feats = vec![0f32; if needs.rgb_features > 0 { u * needs.rgb_features } else { 0 }];
        let mut rgb = vec![0u8; if needs.rgb_images { u * px * 3 } else { 0 }];
        let mut depth = vec![0f32; if needs.depth { u * px } else { 0 }];
        for (i, &(sc, p)) in poses.iter().enumerate() {
            let sc = sc as usize;
            if needs.rgb_features > 0 {
                cache.read_features(sc, p, &mut feats[i * needs.rgb_features..(i + 1) * needs.rgb_features])?;
            }
            let d = needs.depth.then(|| &mut depth[i * px..(i + 1) * px]);
            let c = needs.rgb_images.then(|| &mut rgb[i * px * 3..(i + 1) * px * 3]);
            if d.is_some() || c.is_some() {
                cache.read_images(sc, p, d, c)?;
            }
        }
        let (ni, ui, si) = (n as i64, u as i64, s as i64);
        // Without `net.use_graphs` the graphs are not batched at all (empty batches).
        let graphs: &[&StepObs] = if needs.graphs { steps } else { &[] };
        let lg: Vec<GraphRef> = graphs.iter().map(|st| GraphRef { nodes: &st.lssg.nodes, edges: &st.lssg.edges }).collect();
        let gg: Vec<GraphRef> = graphs.iter().map(|st| GraphRef { nodes: &st.gssg.nodes, edges: &st.gssg.edges }).collect();
        let prev: Vec<i64> = steps.iter().flat_map(|st| st.prev_action).collect();
        let stag: Vec<f32> = steps.iter().flat_map(|st| st.stagnation).collect();
        let ego_len = steps.first().map_or(0, |st| st.ego.len());
        if steps.iter().any(|st| st.ego.len() != ego_len) {
            return Err(CacheError::Corrupt {
                file: "<observations>".into(),
                problem: "steps with egocentric inputs of different lengths".into(),
            });
        }
        let ego: Vec<f32> = steps.iter().flat_map(|st| st.ego.iter().copied()).collect();
        Ok(ObsTensors {
            n: ni,
            image_rows: (u < n).then(|| Tensor::from_slice(&image_rows).to_device(device)),
            rgb_features: (needs.rgb_features > 0)
                .then(|| Tensor::from_slice(&feats).view([ui, needs.rgb_features as i64]).to_device(device)),
            rgb_images: needs.rgb_images.then(|| {
                Tensor::from_slice(&rgb).view([ui, si, si, 3]).permute([0, 3, 1, 2]).to_kind(Kind::Float).to_device(device) / 255.0
            }),
            depth: needs.depth.then(|| Tensor::from_slice(&depth).view([ui, 1, si, si]).to_device(device)),
            prev_action: Tensor::from_slice(&prev).view([ni, 2]).to_device(device),
            stagnation: Tensor::from_slice(&stag).view([ni, 3]).to_device(device),
            lssg: GraphTensors::new(&GraphBatch::build_unique(&lg), device),
            gssg: GraphTensors::new(&GraphBatch::build_unique(&gg), device),
            ego: (ego_len > 0).then(|| Tensor::from_slice(&ego).view([ni, ego_len as i64]).to_device(device)),
        })
    }
}
