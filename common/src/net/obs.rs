//! Observations for the network: what one env step contributes (compact: the cached pose
//! stands for the images, which are read back from the cache), and the batching of steps
//! into tensors.

use super::graph::{GraphBatch, GraphRef, GraphTensors};
use crate::actions::Action;
use crate::cache::format::{depth_from_mm, features_from_le};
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

/// Where the images and features of a pose come from: the cache on this host, or the
/// pixels a full-encoding rollout chunk carried (see `wire`).
pub trait VisualSource {
    fn image_size(&self) -> usize;
    fn read_features(&self, scene: usize, pose: u32, out: &mut [f32]) -> Result<(), CacheError>;
    fn read_images(&self, scene: usize, pose: u32, depth_m: Option<&mut [f32]>, rgb: Option<&mut [u8]>) -> Result<(), CacheError>;
}

impl VisualSource for Cache {
    fn image_size(&self) -> usize {
        self.meta.params.image_size as usize
    }
    fn read_features(&self, scene: usize, pose: u32, out: &mut [f32]) -> Result<(), CacheError> {
        Cache::read_features(self, scene, pose, out)
    }
    fn read_images(&self, scene: usize, pose: u32, depth_m: Option<&mut [f32]>, rgb: Option<&mut [u8]>) -> Result<(), CacheError> {
        Cache::read_images(self, scene, pose, depth_m, rgb)
    }
}

/// The stored form of one pose's visual inputs, as the cache holds them: depth as u16
/// millimetres (LE), RGB bytes, features as f32 (LE); empty where the cache stores none.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseImages {
    pub scene: u16,
    pub pose: u32,
    #[serde(with = "serde_bytes")]
    pub depth_mm: Vec<u8>,
    #[serde(with = "serde_bytes")]
    pub rgb: Vec<u8>,
    #[serde(with = "serde_bytes")]
    pub features: Vec<u8>,
}

impl PoseImages {
    /// Copies a pose's stored inputs out of `cache`, as stored.
    pub fn read(cache: &Cache, scene: usize, pose: u32, needs: VisualNeeds) -> Result<PoseImages, CacheError> {
        let (depth_mm, rgb, features) = cache.read_stored(scene, pose, needs.depth, needs.rgb_images, needs.rgb_features > 0)?;
        Ok(PoseImages { scene: scene as u16, pose, depth_mm, rgb, features })
    }
}

/// Pose inputs carried by a rollout chunk (full encoding), looked up by (scene, pose).
#[derive(Clone, Debug, Default)]
pub struct CarriedImages {
    pub image_size: usize,
    pub poses: std::collections::HashMap<(u16, u32), PoseImages>,
}

impl CarriedImages {
    fn get(&self, scene: usize, pose: u32) -> Result<&PoseImages, CacheError> {
        self.poses.get(&(scene as u16, pose)).ok_or_else(|| CacheError::Corrupt { file: "<rollout chunk>".into(), problem: format!("the chunk carries no images of pose {scene}/{pose}") })
    }
}

fn carried_err(problem: String) -> CacheError {
    CacheError::Corrupt { file: "<rollout chunk>".into(), problem }
}

impl VisualSource for CarriedImages {
    fn image_size(&self) -> usize {
        self.image_size
    }
    fn read_features(&self, scene: usize, pose: u32, out: &mut [f32]) -> Result<(), CacheError> {
        features_from_le(&self.get(scene, pose)?.features, out).map_err(|e| carried_err(format!("pose {scene}/{pose}: {e}")))
    }
    fn read_images(&self, scene: usize, pose: u32, depth_m: Option<&mut [f32]>, rgb: Option<&mut [u8]>) -> Result<(), CacheError> {
        let p = self.get(scene, pose)?;
        if let Some(out) = depth_m {
            depth_from_mm(&p.depth_mm, out).map_err(|e| carried_err(format!("pose {scene}/{pose}: {e}")))?;
        }
        if let Some(out) = rgb {
            if p.rgb.len() != out.len() {
                return Err(carried_err(format!("pose {scene}/{pose}: {} RGB bytes for {} expected", p.rgb.len(), out.len())));
            }
            out.copy_from_slice(&p.rgb);
        }
        Ok(())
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

