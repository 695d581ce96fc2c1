//! Batching of observations into tensors on the network's device: images or features of each
//! step's pose read from a `VisualSource`, previous actions, stagnation, and the LSSG / GSSG
//! as disjoint graph batches.

use crate::graph::{GraphBatch, GraphRef, GraphTensors};
use essg_sim::error::CacheError;
use essg_sim::obs::{StepObs, VisualNeeds, VisualSource};
use tch::{Device, Kind, Tensor};

/// Tensors of a batch of steps, on the network's device.
pub struct ObsTensors {
    pub n: i64,
    pub rgb_features: Option<Tensor>,
    /// `[n, 3, s, s]` floats in [0, 1].
    pub rgb_images: Option<Tensor>,
    /// `[n, 1, s, s]` metres.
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
        let mut feats = vec![0f32; if needs.rgb_features > 0 { n * needs.rgb_features } else { 0 }];
        let mut rgb = vec![0u8; if needs.rgb_images { n * px * 3 } else { 0 }];
        let mut depth = vec![0f32; if needs.depth { n * px } else { 0 }];
        for (i, st) in steps.iter().enumerate() {
            let (sc, p) = (st.scene as usize, st.pose);
            if needs.rgb_features > 0 {
                cache.read_features(sc, p, &mut feats[i * needs.rgb_features..(i + 1) * needs.rgb_features])?;
            }
            let d = needs.depth.then(|| &mut depth[i * px..(i + 1) * px]);
            let c = needs.rgb_images.then(|| &mut rgb[i * px * 3..(i + 1) * px * 3]);
            if d.is_some() || c.is_some() {
                cache.read_images(sc, p, d, c)?;
            }
        }
        let (ni, si) = (n as i64, s as i64);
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
            rgb_features: (needs.rgb_features > 0)
                .then(|| Tensor::from_slice(&feats).view([ni, needs.rgb_features as i64]).to_device(device)),
            rgb_images: needs.rgb_images.then(|| {
                Tensor::from_slice(&rgb).view([ni, si, si, 3]).permute([0, 3, 1, 2]).to_kind(Kind::Float).to_device(device) / 255.0
            }),
            depth: needs.depth.then(|| Tensor::from_slice(&depth).view([ni, 1, si, si]).to_device(device)),
            prev_action: Tensor::from_slice(&prev).view([ni, 2]).to_device(device),
            stagnation: Tensor::from_slice(&stag).view([ni, 3]).to_device(device),
            lssg: GraphTensors::new(&GraphBatch::build(&lg), device),
            gssg: GraphTensors::new(&GraphBatch::build(&gg), device),
            ego: (ego_len > 0).then(|| Tensor::from_slice(&ego).view([ni, ego_len as i64]).to_device(device)),
        })
    }
}
