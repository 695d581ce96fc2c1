//! Observations as plain data: what one env step contributes to the policy's input (compact:
//! the cached pose stands for the images, which are read back from the cache), where a
//! pose's images come from (the cache, or the pixels a rollout chunk carried), and which
//! visual inputs a network reads. The wire carries these types; `essg-net` batches them into
//! tensors. An observation is built from an env and the layers on top of it (`plan::EgoEnv`:
//! its egocentric memory, the per-motion inputs).

use crate::actions::Action;
use crate::cache::format::{depth_from_mm, features_from_le};
use crate::cache::Cache;
use crate::error::CacheError;
use crate::plan::world::EgoEnv;
use serde::{Deserialize, Serialize};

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
    /// The egocentric map and scalars (`ego`), empty unless `[env.ego]` is enabled.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ego: Vec<f32>,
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
pub fn observe(env: &EgoEnv) -> StepObs {
    observe_with_worth(env).0
}

/// [`observe`], and with the per-motion inputs (`[env.ego] motions`) the frontier's worth
/// of each motion's end view (`affordance::motion_terms`; empty without them), which an
/// explorer teacher of the same state reads instead of counting it again.
pub fn observe_with_worth(env: &EgoEnv) -> (StepObs, Vec<f32>) {
    if let Some(agent) = env.agent() {
        return (observe_agent(env, agent), Vec::new());
    }
    let world = env.world();
    let s = &world.scenes[env.scene()];
    let ego = &world.cfg.ego;
    let (ax, az) = s.space.position_xz(env.position());
    let heading = s.space.heading_deg(env.heading());
    // World coordinates (the paper), or the agent's frame (forward, height, right).
    let node = |o: u32, v: f32| {
        let (t, c) = s.objects[o as usize];
        if ego.enabled {
            let (f, r) = crate::geom::to_agent(heading, c[0] - ax, c[2] - az);
            (t, [f, c[1], r, v])
        } else {
            (t, [c[0], c[1], c[2], v])
        }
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
    let mut worth = Vec::new();
    let ego_vec = if ego.enabled {
        let tau = world.cfg.graph.tau;
        let below: Vec<(f32, f32, f32)> = g
            .nodes()
            .filter(|&(o, v)| v < tau && g.is_gt_node(o))
            .map(|(o, v)| (s.objects[o as usize].1[0], s.objects[o as usize].1[2], tau - v))
            .collect();
        let mut v = env.memory().features(ego, &s.space, ax, az, heading, &below, env.steps(), world.cfg.max_steps);
        if ego.motions {
            let reach = env.ego().motion_reach().get(world, env.scene());
            let (inputs, w) = crate::plan::affordance::motion_terms(env, &reach, ego.extras());
            v.extend(inputs);
            worth = w;
        }
        v
    } else {
        Vec::new()
    };
    (step_obs(env, lssg, gssg, ego_vec), worth)
}

/// The observation of `env`'s current pose with these graphs and egocentric inputs
/// (stagnation filled in by the caller).
fn step_obs(env: &EgoEnv, lssg: GraphObs, gssg: GraphObs, ego: Vec<f32>) -> StepObs {
    StepObs {
        scene: env.scene() as u16,
        pose: env.pose(),
        prev_action: encode_prev_action(env.last_action()),
        stagnation: [0.0; 3],
        lssg,
        gssg,
        ego,
    }
}

/// The observation of an observation-only agent (`[env.ego] sensing = "percepts"`): the
/// graphs and the egocentric inputs from its memory alone, nodes in its frame (forward,
/// height, right). `scene` and `pose` are the key of the visited pose's own images, which a
/// network with `use_depth` or `use_rgb` reads; they are not inputs themselves.
fn observe_agent(env: &EgoEnv, agent: &essg_agent::Agent) -> StepObs {
    let pose = agent.pose();
    let tracks = &agent.memory.tracks;
    let node = |i: u16, v: f32| {
        let t = &tracks[i as usize];
        let c = t.centre();
        let (f, r) = crate::geom::to_agent(pose.heading_deg, c[0] - pose.x, c[2] - pose.z);
        (t.class, [f, c[1], r, v])
    };
    let (view, rel) = agent.lssg();
    let lssg = GraphObs { nodes: view.iter().map(|&(i, v)| node(i, v)).collect(), edges: rel.to_vec() };
    let gssg = GraphObs {
        nodes: (0..tracks.len() as u16).map(|i| node(i, tracks[i as usize].g)).collect(),
        edges: agent.memory.relations.clone(),
    };
    step_obs(env, lssg, gssg, agent.features())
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
        self.poses.get(&(scene as u16, pose)).ok_or_else(|| CacheError::Corrupt {
            file: "<rollout chunk>".into(),
            problem: format!("the chunk carries no images of pose {scene}/{pose}"),
        })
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
    /// Whether the network reads the LSSG and GSSG (`net.use_graphs`).
    pub graphs: bool,
}

/// Which visual inputs a network of this config needs from a cache.
pub fn visual_needs(cfg: &crate::netconfig::NetConfig, cache: &Cache) -> VisualNeeds {
    let rgb = cfg.use_rgb;
    VisualNeeds {
        rgb_features: if rgb { cache.meta.feature_dim as usize } else { 0 },
        rgb_images: rgb && cache.meta.feature_dim == 0,
        depth: cfg.use_depth,
        graphs: cfg.use_graphs,
    }
}
