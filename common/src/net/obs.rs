//! Observations for the network: what one env step contributes (compact: the cached pose
//! stands for the images, which are read back from the cache), and the batching of steps
//! into tensors.

use super::graph::{GraphBatch, GraphRef, GraphTensors};
use crate::actions::Action;
use crate::cache::Cache;
use crate::env::Env;
use crate::error::CacheError;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// One graph with nodes `(type, [x, y, z, visibility])` and local edges.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GraphObs {
    pub nodes: Vec<(u16, [f32; 4])>,
    pub edges: Vec<(u16, u16, u8)>,
}

/// The observation of one env at one step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepObs {
    pub scene: u16,
    pub pose: u32,
    /// Previous action as embedding indices (0 = none): SH `[a + 1, 0]`, MH `[rot + 1, len + 1]`.
    pub prev_action: [i64; 2],
    /// `[Delta, EMA(Delta), tanh(n / k)]` of the stagnation signal.
    pub stagnation: [f32; 3],
    pub lssg: GraphObs,
    pub gssg: GraphObs,
}

/// Embedding indices of a previous action.
pub fn encode_prev_action(a: Option<Action>) -> [i64; 2] {
    match a {
        None => [0, 0],
        Some(Action::Single(i)) => [i as i64 + 1, 0],
        Some(Action::Multi { rotation, length, .. }) => [rotation as i64 + 1, length as i64 + 1],
    }
}

/// The LSSG and GSSG of an env's current state (stagnation filled in by the caller).
pub fn observe(env: &Env) -> StepObs {
    let world = env.world();
    let s = &world.scenes[env.scene()];
    let node = |o: u32, v: f32| {
        let (t, c) = s.objects[o as usize];
        (t, [c[0], c[1], c[2], v])
    };
    // LSSG: the view's objects and edges.
    let (local, edge_ids) = env.lssg();
    let mut lssg = GraphObs { nodes: local.iter().map(|&(o, l)| node(o as u32, l)).collect(), edges: Vec::new() };
    let pos_of = |list: &[(u16, f32)], o: u32| list.iter().position(|x| x.0 as u32 == o).map(|i| i as u16);
    for &e in edge_ids {
        let (a, b, r) = s.gt_edges[e as usize];
        if let (Some(i), Some(j)) = (pos_of(local, a), pos_of(local, b)) {
            lssg.edges.push((i, j, r as u8));
        }
    }
    // GSSG: every node seen so far with its global visibility, every edge seen so far.
    let g = env.graph();
    let mut index = vec![u16::MAX; s.n_objects];
    let mut gssg = GraphObs::default();
    for (o, v) in g.nodes() {
        index[o as usize] = gssg.nodes.len() as u16;
        gssg.nodes.push(node(o, v));
    }
    for (e, &(a, b, r)) in s.gt_edges.iter().enumerate() {
        if g.has_edge(e as u32) && index[a as usize] != u16::MAX && index[b as usize] != u16::MAX {
            gssg.edges.push((index[a as usize], index[b as usize], r as u8));
        }
    }
    StepObs {
        scene: env.scene() as u16,
        pose: env.pose(),
        prev_action: encode_prev_action(env.last_action()),
        stagnation: [0.0; 3],
        lssg,
        gssg,
    }
}

/// Which visual inputs a network reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisualNeeds {
    pub rgb_features: usize,
    pub rgb_images: bool,
    pub depth: bool,
}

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
}

impl ObsTensors {
    /// Batches `steps`, reading images or features of their poses from `cache`.
    pub fn build(steps: &[&StepObs], cache: &Cache, needs: VisualNeeds, device: Device) -> Result<ObsTensors, CacheError> {
        let n = steps.len();
        let s = cache.meta.params.image_size as usize;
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
        let lg: Vec<GraphRef> = steps.iter().map(|st| GraphRef { nodes: &st.lssg.nodes, edges: &st.lssg.edges }).collect();
        let gg: Vec<GraphRef> = steps.iter().map(|st| GraphRef { nodes: &st.gssg.nodes, edges: &st.gssg.edges }).collect();
        let prev: Vec<i64> = steps.iter().flat_map(|st| st.prev_action).collect();
        let stag: Vec<f32> = steps.iter().flat_map(|st| st.stagnation).collect();
        Ok(ObsTensors {
            n: ni,
            rgb_features: (needs.rgb_features > 0).then(|| Tensor::from_slice(&feats).view([ni, needs.rgb_features as i64]).to_device(device)),
            rgb_images: needs.rgb_images.then(|| {
                Tensor::from_slice(&rgb).view([ni, si, si, 3]).permute([0, 3, 1, 2]).to_kind(Kind::Float).to_device(device) / 255.0
            }),
            depth: needs.depth.then(|| Tensor::from_slice(&depth).view([ni, 1, si, si]).to_device(device)),
            prev_action: Tensor::from_slice(&prev).view([ni, 2]).to_device(device),
            stagnation: Tensor::from_slice(&stag).view([ni, 3]).to_device(device),
            lssg: GraphTensors::new(&GraphBatch::build(&lg), device),
            gssg: GraphTensors::new(&GraphBatch::build(&gg), device),
        })
    }
}

/// Which visual inputs a network of this config needs from a cache.
pub fn visual_needs(cfg: &super::NetConfig, cache: &Cache) -> VisualNeeds {
    VisualNeeds { rgb_features: cache.meta.feature_dim as usize, rgb_images: cache.meta.feature_dim == 0, depth: cfg.use_depth }
}

