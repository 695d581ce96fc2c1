//! The ESSG environment over a cache: one episode per env, a batch of envs stepped
//! together with seeded resets, and the per-episode statistics the paper reports.
//!
//! An episode starts at a random free pose (any of the headings) of a random scene of the
//! env's scene pool, integrates the start view, and runs until Stop or the step budget (40).
//! Each step applies the move-first kinematics, integrates the new view into the GSSG and
//! pays the reward of `reward`. A finished env in a batch resets at once.
//!
//! This is the env core: it holds the ground truth and runs no planner, no frontier and no
//! egocentric memory. What the policy's inputs and the planners read of it sits on top
//! (`plan::EgoWorld`, `plan::EgoEnv`, which follows an env's steps through `EnvStack`).

use crate::actions::{Action, ActionSpace, Command, StageMask};
use crate::cache::{Cache, CachedScene, DepthReader};
use crate::error::{ConfigError, EnvError};
use crate::freespace::FreeSpace;
use crate::graph::{GlobalGraph, GraphParams};
use crate::kinematics::{self, KinematicsMode};
use crate::reward::{Events, RewardKind, RewardParams};
use crate::stagnation::StagnationParams;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Environment configuration (the `[env]` table of a run config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    pub action_space: ActionSpace,
    /// Step budget of an episode.
    pub max_steps: u32,
    pub kinematics: KinematicsMode,
    /// Sub-step of the continuous translation, metres.
    pub substep: f32,
    pub graph: GraphParams,
    pub reward: RewardParams,
    pub stagnation: StagnationParams,
    /// Egocentric observations (`[env.ego]`, built on top of the env by `plan::ego` and
    /// `obs`): beyond the paper, off in its configs.
    pub ego: crate::ego_config::EgoConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            action_space: ActionSpace::Mh,
            max_steps: 40,
            kinematics: KinematicsMode::Continuous,
            substep: 0.02,
            graph: GraphParams::default(),
            reward: RewardParams::default(),
            stagnation: StagnationParams::default(),
            ego: crate::ego_config::EgoConfig::default(),
        }
    }
}

impl EnvConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let wrap = |e: ConfigError| e.under("env");
        if self.max_steps == 0 || self.max_steps > 10_000 {
            return Err(ConfigError::invalid("env.max_steps", "must be between 1 and 10000"));
        }
        if !(self.substep >= 0.001 && self.substep <= 0.1) {
            return Err(ConfigError::invalid("env.substep", "must be between 0.001 and 0.1 metres"));
        }
        self.graph.validate().map_err(wrap)?;
        self.ego.validate().map_err(wrap)?;
        if self.reward.deadline >= self.max_steps {
            return Err(ConfigError::invalid(
                "env.reward.deadline",
                format!(
                    "{} is not below the step budget (max_steps {}), so it would never charge a step",
                    self.reward.deadline, self.max_steps
                ),
            ));
        }
        if self.ego.enabled && self.ego.motions && self.action_space != ActionSpace::Mh {
            return Err(ConfigError::invalid(
                "env.ego.motions",
                format!("the per-motion inputs are the MH motions; the action space is {}", self.action_space.name()),
            ));
        }
        self.reward.validate().map_err(wrap)
    }

    /// Checks that a cache can serve this configuration (headings for the rotations).
    pub fn check_cache(&self, cache: &Cache) -> Result<(), ConfigError> {
        let h = cache.meta.params.lattice.headings;
        let step = self.action_space.rotation_step();
        if (360 / h) > step || !step.is_multiple_of(360 / h) {
            return Err(ConfigError::invalid(
                "env.action_space",
                format!("{} turns in {step} degree steps but the cache has {h} headings ({} degrees)", self.action_space.name(), 360 / h),
            ));
        }
        Ok(())
    }
}

/// A cached scene prepared for stepping: local soft visibility precomputed per sighting.
pub struct EnvScene {
    pub name: String,
    pub space: FreeSpace,
    pub n_objects: usize,
    /// Per object: type id and box centre (the graph encoder's node features).
    pub objects: Vec<(u16, [f32; 3])>,
    /// Per object: its box (min, max corners) and a track id from its layout id (what the
    /// agent's detector reports of it, `sensors`).
    pub boxes: Vec<([f32; 3], [f32; 3])>,
    pub tracks: Vec<u64>,
    /// The camera's height above the floor, and the floor's world height.
    pub eye_height: f32,
    pub floor_y: f32,
    pub gt_nodes: Vec<u32>,
    pub gt_edges: Vec<crate::relations::Edge>,
    pub n_gt_edges: usize,
    vis_off: Vec<u32>,
    local: Vec<(u16, f32)>,
    edge_off: Vec<u32>,
    edges: Vec<u32>,
}

impl EnvScene {
    pub fn new(c: &CachedScene, graph: &GraphParams) -> EnvScene {
        let objs = &c.record.scene.objects;
        let local = c
            .sightings
            .iter()
            .map(|s| (s.object as u16, graph.soft_visibility(s.distance, objs[s.object as usize].max_extent())))
            .collect();
        EnvScene {
            name: c.name().to_string(),
            space: c.record.space.clone(),
            n_objects: objs.len(),
            objects: objs
                .iter()
                .map(|o| {
                    let c = o.bbox.center();
                    (o.kind.0, [c.x, c.y, c.z])
                })
                .collect(),
            boxes: objs.iter().map(|o| ([o.bbox.min.x, o.bbox.min.y, o.bbox.min.z], [o.bbox.max.x, o.bbox.max.y, o.bbox.max.z])).collect(),
            tracks: objs.iter().map(|o| crate::scene::track_id(&o.id)).collect(),
            eye_height: c.record.scene.camera_y() - c.record.scene.floor_y,
            floor_y: c.record.scene.floor_y,
            gt_nodes: c.record.gt_nodes.clone(),
            gt_edges: c.record.gt_edges.clone(),
            n_gt_edges: c.record.gt_edges.len(),
            vis_off: c.vis_off.clone(),
            local,
            edge_off: c.edge_off.clone(),
            edges: c.edges.clone(),
        }
    }

    /// The LSSG of a pose: (object, local soft visibility) pairs.
    #[inline]
    pub fn local(&self, pose: u32) -> &[(u16, f32)] {
        &self.local[self.vis_off[pose as usize] as usize..self.vis_off[pose as usize + 1] as usize]
    }

    /// Edge ids of the LSSG of a pose.
    #[inline]
    pub fn edges(&self, pose: u32) -> &[u32] {
        &self.edges[self.edge_off[pose as usize] as usize..self.edge_off[pose as usize + 1] as usize]
    }

    #[inline]
    pub fn pose(&self, pos: u32, heading: u16) -> u32 {
        pos * self.space.headings as u32 + heading as u32
    }
}

/// The depth sensor over a cache, and the camera it was rendered with.
#[derive(Clone, Debug)]
pub struct Sensors {
    /// The depth frames of the cache's poses (the agent reads those of the poses it visits).
    pub depth: DepthReader,
    pub hfov: f32,
    pub horizon: f32,
    pub visibility_distance: f32,
}

impl Sensors {
    /// The sensors of `cache`, which must store depth frames.
    pub fn new(cache: &Cache) -> Result<Sensors, ConfigError> {
        let depth = cache.depth_reader().ok_or_else(|| {
            ConfigError::invalid(
                "env.ego.sensing",
                format!("\"percepts\" needs depth frames, and the cache {} stores none (build it with depth images)", cache.path.display()),
            )
        })?;
        let v = &cache.meta.params.view;
        Ok(Sensors { depth, hfov: v.hfov, horizon: v.horizon, visibility_distance: v.visibility_distance })
    }
}

/// The scenes of a cache prepared for one environment configuration, shared by all envs.
pub struct World {
    pub cfg: EnvConfig,
    pub scenes: Vec<EnvScene>,
    /// The agent's sensors over the cache (`sensors`), with `[env.ego] sensing = "percepts"`.
    pub sensors: Option<Sensors>,
}

impl World {
    pub fn new(cache: &Cache, cfg: EnvConfig) -> Result<Arc<World>, ConfigError> {
        cfg.validate()?;
        cfg.check_cache(cache)?;
        let scenes: Vec<EnvScene> = cache.scenes.iter().map(|c| EnvScene::new(c, &cfg.graph)).collect();
        let sensors = if cfg.ego.observation_only() { Some(Sensors::new(cache)?) } else { None };
        Ok(Arc::new(World { cfg, scenes, sensors }))
    }

    pub fn scene_index(&self, name: &str) -> Option<usize> {
        self.scenes.iter().position(|s| s.name == name)
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInfo {
    pub reward: f32,
    pub done: bool,
    pub stopped: bool,
    pub truncated: bool,
    pub translation: bool,
    pub collided: bool,
    pub target_dist: f32,
    pub actual_dist: f32,
    pub new_objects: u32,
}

/// Statistics of a finished episode (the paper's final-table columns and more).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    pub scene: String,
    pub length: u32,
    pub path_length: f32,
    pub translations: u32,
    pub successful_translations: u32,
    pub collisions: u32,
    pub episode_return: f32,
    pub node_recall: f32,
    pub edge_recall: f32,
    pub stopped: bool,
    pub truncated: bool,
}

impl EpisodeStats {
    /// Fraction of translations that did not collide; `None` without translations.
    pub fn move_success_rate(&self) -> Option<f32> {
        (self.translations > 0).then(|| self.successful_translations as f32 / self.translations as f32)
    }
}

/// One environment.
pub struct Env {
    world: Arc<World>,
    pool: Vec<usize>,
    rng: Pcg64Mcg,
    graphs: Vec<Option<GlobalGraph>>,
    scene: usize,
    pos: u32,
    heading: u16,
    t: u32,
    potential: f32,
    steps_since_new: u32,
    last_action: Option<Action>,
    stats: EpisodeStats,
    stage: u8,
    mask: StageMask,
}

impl Env {
    /// An env drawing its episodes from `pool` (scene indices of the world), seeded.
    pub fn new(world: Arc<World>, pool: Vec<usize>, seed: u64) -> Env {
        assert!(!pool.is_empty() && pool.iter().all(|&s| s < world.scenes.len()), "scene pool must name scenes of the world");
        let n = world.scenes.len();
        let world_space = world.cfg.action_space;
        let mut e = Env {
            world,
            pool,
            rng: Pcg64Mcg::seed_from_u64(seed),
            graphs: (0..n).map(|_| None).collect(),
            scene: 0,
            pos: 0,
            heading: 0,
            t: 0,
            potential: 0.0,
            steps_since_new: 0,
            last_action: None,
            stats: empty_stats(String::new()),
            stage: crate::actions::NUM_STAGES,
            mask: StageMask::new(world_space, crate::actions::NUM_STAGES),
        };
        e.reset();
        e
    }

    /// Starts a new episode at a random pose of a random scene of the pool.
    pub fn reset(&mut self) {
        let scene = self.pool[self.rng.gen_range(0..self.pool.len())];
        let poses = self.world.scenes[scene].space.num_poses() as u32;
        let pose = self.rng.gen_range(0..poses);
        let h = self.world.scenes[scene].space.headings as u32;
        self.reset_to(scene, pose / h, (pose % h) as u16);
    }

    /// Starts a new episode at a given scene, position and heading.
    pub fn reset_to(&mut self, scene: usize, pos: u32, heading: u16) {
        let world = Arc::clone(&self.world);
        let s = &world.scenes[scene];
        self.scene = scene;
        self.pos = pos;
        self.heading = heading;
        self.t = 0;
        self.steps_since_new = 0;
        self.last_action = None;
        let g = self.graphs[scene].get_or_insert_with(|| GlobalGraph::new(s.n_objects, s.space.num_positions(), &s.gt_nodes, s.n_gt_edges));
        g.clear();
        let pose = s.pose(pos, heading);
        g.observe(&world.cfg.graph, pos, s.local(pose), s.edges(pose));
        self.potential = self.current_potential();
        self.stats = empty_stats(s.name.clone());
    }

    fn graph_ref(&self) -> &GlobalGraph {
        self.graphs[self.scene].as_ref().expect("graph of the current scene exists after reset")
    }

    fn current_potential(&self) -> f32 {
        let g = self.graph_ref();
        let r = &self.world.cfg.reward;
        match r.kind {
            RewardKind::Paper => r.potential(g.node_recall(), g.mean_visibility(), g.edge_recall(), g.diversity, self.t),
            RewardKind::Recall => r.recall_potential(g.node_recall(), g.progress(self.world.cfg.graph.tau)),
        }
    }

    /// Sets the curriculum stage (1..=4) whose masks decide admissibility.
    pub fn set_stage(&mut self, stage: u8) {
        self.stage = stage.clamp(1, crate::actions::NUM_STAGES);
        self.mask = StageMask::new(self.world.cfg.action_space, self.stage);
    }

    pub fn stage(&self) -> u8 {
        self.stage
    }

    /// Applies an action. An action outside the space (or inadmissible at the stage) is a
    /// caller bug in a policy and is refused with an error rather than guessed at.
    pub fn step(&mut self, action: Action) -> Result<StepInfo, EnvError> {
        let world = Arc::clone(&self.world);
        let cfg = &world.cfg;
        let cmd = cfg
            .action_space
            .decode(action)
            .ok_or_else(|| EnvError::ForeignAction { action: format!("{action:?}"), space: cfg.action_space.name() })?;
        if !cmd.stop && !cfg.action_space.admissible(action, &self.mask) {
            return Err(EnvError::NotAdmissible { action: format!("{action:?}"), stage: self.stage });
        }
        Ok(self.apply(&world, cmd, action))
    }

    fn apply(&mut self, world: &World, cmd: Command, action: Action) -> StepInfo {
        let cfg = &world.cfg;
        let s = &world.scenes[self.scene];
        let mut info = StepInfo::default();
        let mut ev = Events::default();
        self.t += 1;
        self.last_action = Some(action);
        if cmd.stop {
            info.stopped = true;
            ev.stop_bonus = self.steps_since_new >= cfg.reward.stop_min_steps;
            self.steps_since_new += 1;
        } else {
            let turn = cmd.rotation_deg / (360 / s.space.headings);
            let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, self.pos, self.heading, cmd.length, turn);
            self.pos = m.pos;
            self.heading = m.heading;
            info.target_dist = cmd.length;
            info.actual_dist = m.actual_dist;
            if cmd.length > 0.0 {
                info.translation = true;
                info.collided = m.blocked || m.actual_dist < cmd.length - cfg.reward.collision_tolerance;
                ev.collision = info.collided;
            }
            ev.moved = m.actual_dist > cfg.reward.move_threshold;
            let pose = s.pose(self.pos, self.heading);
            let g = self.graphs[self.scene].as_mut().expect("graph exists");
            let out = g.observe(&cfg.graph, self.pos, s.local(pose), s.edges(pose));
            info.new_objects = out.new_objects;
            ev.explored = out.new_objects > 0;
            self.steps_since_new = if ev.explored { 0 } else { self.steps_since_new + 1 };
        }
        let potential = self.current_potential();
        let events = match cfg.reward.kind {
            RewardKind::Paper => ev.reward(&cfg.reward),
            RewardKind::Recall => cfg.reward.recall_events(
                self.t,
                info.collided,
                info.stopped,
                !info.stopped && self.t >= cfg.max_steps,
                self.graph_ref().node_recall(),
            ),
        };
        info.reward = potential - self.potential + events;
        self.potential = potential;
        info.truncated = !info.stopped && self.t >= cfg.max_steps;
        info.done = info.stopped || info.truncated;
        let st = &mut self.stats;
        st.length = self.t;
        st.path_length += info.actual_dist;
        st.episode_return += info.reward;
        if info.translation {
            st.translations += 1;
            if info.collided {
                st.collisions += 1;
            } else {
                st.successful_translations += 1;
            }
        }
        st.stopped = info.stopped;
        st.truncated = info.truncated;
        info
    }

    /// Statistics of the episode so far (final once `done`).
    pub fn episode_stats(&self) -> EpisodeStats {
        let g = self.graph_ref();
        EpisodeStats { node_recall: g.node_recall(), edge_recall: g.edge_recall(), ..self.stats.clone() }
    }

    pub fn world(&self) -> &Arc<World> {
        &self.world
    }
    pub fn scene(&self) -> usize {
        self.scene
    }
    pub fn position(&self) -> u32 {
        self.pos
    }
    pub fn heading(&self) -> u16 {
        self.heading
    }
    pub fn steps(&self) -> u32 {
        self.t
    }
    pub fn steps_since_new_object(&self) -> u32 {
        self.steps_since_new
    }
    pub fn last_action(&self) -> Option<Action> {
        self.last_action
    }
    /// The GSSG of the current episode.
    pub fn graph(&self) -> &GlobalGraph {
        self.graph_ref()
    }
    /// Cache pose index of the current view (for images).
    pub fn pose(&self) -> u32 {
        self.world.scenes[self.scene].pose(self.pos, self.heading)
    }
    /// The LSSG of the current view.
    pub fn lssg(&self) -> (&[(u16, f32)], &[u32]) {
        let s = &self.world.scenes[self.scene];
        let p = s.pose(self.pos, self.heading);
        (s.local(p), s.edges(p))
    }
}

/// Everything an env holds, for checkpoints (the world is not part of it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSnapshot {
    pub pool: Vec<usize>,
    pub rng: Pcg64Mcg,
    pub scene: usize,
    pub pos: u32,
    pub heading: u16,
    pub t: u32,
    pub potential: f32,
    pub steps_since_new: u32,
    pub last_action: Option<Action>,
    pub stats: EpisodeStats,
    pub stage: u8,
    pub graph: GlobalGraph,
}

impl Env {
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            pool: self.pool.clone(),
            rng: self.rng.clone(),
            scene: self.scene,
            pos: self.pos,
            heading: self.heading,
            t: self.t,
            potential: self.potential,
            steps_since_new: self.steps_since_new,
            last_action: self.last_action,
            stats: self.stats.clone(),
            stage: self.stage,
            graph: self.graph_ref().clone(),
        }
    }

    /// Rebuilds an env from a snapshot taken over the same world.
    pub fn restore(world: Arc<World>, s: EnvSnapshot) -> Result<Env, EnvError> {
        let n = world.scenes.len();
        if s.pool.is_empty() || s.pool.iter().any(|&p| p >= n) || s.scene >= n {
            return Err(EnvError::Snapshot(format!("names scenes outside the {n} of the cache")));
        }
        let sc = &world.scenes[s.scene];
        if s.pos as usize >= sc.space.num_positions() || s.heading >= sc.space.headings || s.graph.g.len() != sc.n_objects {
            return Err(EnvError::Snapshot(format!("does not fit scene {}", sc.name)));
        }
        let mut graphs: Vec<Option<GlobalGraph>> = (0..n).map(|_| None).collect();
        graphs[s.scene] = Some(s.graph);
        let stage = s.stage.clamp(1, crate::actions::NUM_STAGES);
        let mask = StageMask::new(world.cfg.action_space, stage);
        Ok(Env {
            world,
            pool: s.pool,
            rng: s.rng,
            graphs,
            scene: s.scene,
            pos: s.pos,
            heading: s.heading,
            t: s.t,
            potential: s.potential,
            steps_since_new: s.steps_since_new,
            last_action: s.last_action,
            stats: s.stats,
            stage,
            mask,
        })
    }
}

fn empty_stats(scene: String) -> EpisodeStats {
    EpisodeStats {
        scene,
        length: 0,
        path_length: 0.0,
        translations: 0,
        successful_translations: 0,
        collisions: 0,
        episode_return: 0.0,
        node_recall: 0.0,
        edge_recall: 0.0,
        stopped: false,
        truncated: false,
    }
}

/// Seed of env `i` of a batch seeded with `seed` (SplitMix64 of the pair).
pub fn env_seed(seed: u64, i: usize) -> u64 {
    let mut z = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// An env, or an env with the layers on top of it that follow its steps (`plan::EgoEnv`,
/// which records what each step showed): what the batches and the evaluation loop step.
pub trait EnvStack {
    /// The env itself, at its current state.
    fn env(&self) -> &Env;
    /// `Env::step`, and whatever the layers on top record of it.
    fn step(&mut self, action: Action) -> Result<StepInfo, EnvError>;
    /// `Env::reset`, and the layers' new episode.
    fn reset(&mut self);
}

impl EnvStack for Env {
    fn env(&self) -> &Env {
        self
    }
    fn step(&mut self, action: Action) -> Result<StepInfo, EnvError> {
        Env::step(self, action)
    }
    fn reset(&mut self) {
        Env::reset(self)
    }
}

/// The most envs one batch (an actor's, a block's, a join request's) may hold.
pub const MAX_ENVS: usize = 4096;

/// N environments (or env stacks) stepped together; a finished env resets at once and its
/// episode's statistics are returned from that step.
pub struct BatchEnv<E: EnvStack = Env> {
    pub envs: Vec<E>,
    infos: Vec<StepInfo>,
    finished: Vec<EpisodeStats>,
}

impl BatchEnv<Env> {
    /// `n` envs drawing their episodes from `pool`, env `i` seeded `env_seed(seed, i)`.
    pub fn new(world: Arc<World>, pool: Vec<usize>, n: usize, seed: u64) -> BatchEnv {
        BatchEnv::of((0..n).map(|i| Env::new(Arc::clone(&world), pool.clone(), env_seed(seed, i))).collect())
    }
}

impl<E: EnvStack> BatchEnv<E> {
    /// A batch of the envs given.
    pub fn of(envs: Vec<E>) -> BatchEnv<E> {
        let n = envs.len();
        BatchEnv { envs, infos: vec![StepInfo::default(); n], finished: Vec::new() }
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Steps every env with its action; returns the step infos. Episodes finished in this
    /// step are appended to the list drained by [`BatchEnv::take_finished`].
    pub fn step(&mut self, actions: &[Action]) -> Result<&[StepInfo], EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::BatchSize { actions: actions.len(), envs: self.envs.len() });
        }
        for (i, (e, &a)) in self.envs.iter_mut().zip(actions).enumerate() {
            let info = e.step(a).map_err(|m| EnvError::InBatch { index: i, source: Box::new(m) })?;
            if info.done {
                self.finished.push(e.env().episode_stats());
                e.reset();
            }
            self.infos[i] = info;
        }
        Ok(&self.infos)
    }

    /// Episodes finished since the last call.
    pub fn take_finished(&mut self) -> Vec<EpisodeStats> {
        std::mem::take(&mut self.finished)
    }
}
