//! The env core with the layers on top of it: `EgoWorld`, a `World` with what the planners
//! and the egocentric observations read of it (each scene's frontier grid, the kinds' near
//! weights, the kinematic tables), and `EgoEnv`, an `Env` with its episode's egocentric
//! memory (`ego::EgoMemory`), which it updates after every reset and step of the env.
//!
//! The env core steps without any of this: it holds no frontier, no memory and no tables,
//! and runs no planner. Everything that builds observations or plans holds an `EgoWorld`
//! and steps `EgoEnv`s (the rollout actor, the evaluation batches, the replays); a snapshot
//! of an `EgoEnv` (`EgoEnvSnapshot`) holds the env's and the memory's, so that a run resumes
//! exactly.

use crate::actions::{Action, ActionSpace};
use crate::env::{env_seed, BatchEnv, Env, EnvSnapshot, EnvStack, StepInfo, World};
use crate::error::{ConfigError, EnvError};
use crate::plan::coverage::ReachTables;
use crate::plan::ego::EgoMemory;
use crate::plan::frontier::SceneView;
use crate::plan::prior::NearPrior;
use crate::sensors;
use essg_agent::Agent;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// A world with the planners' and the egocentric observations' view of its scenes.
pub struct EgoWorld {
    pub world: Arc<World>,
    /// Per scene: its frontier grid (the explorer's and the per-motion inputs' cells), for
    /// the egocentric map's cell and view distance (`[env.ego]`).
    pub views: Vec<SceneView>,
    /// The kinds' weights of what seen objects add around them (`[env.ego] near_scenes`).
    pub near: Option<NearPrior>,
    /// The kinematic tables per (action space, curriculum stage), each built per scene on
    /// first use: one copy for the per-motion inputs, the teachers and the reference
    /// policies (`EgoWorld::reach_tables`).
    reach: Mutex<HashMap<(ActionSpace, u8), Arc<ReachTables>>>,
}

/// The world's scenes, config and look-ups, read through.
impl std::ops::Deref for EgoWorld {
    type Target = World;
    fn deref(&self) -> &World {
        &self.world
    }
}

impl EgoWorld {
    /// The frontier grids of `world`'s scenes for its `[env.ego]`, with the kinds' near
    /// weights learnt from `near_scenes` (each of which must be a scene of the world).
    pub fn new(world: Arc<World>) -> Result<Arc<EgoWorld>, ConfigError> {
        let ego = &world.cfg.ego;
        let mut views: Vec<SceneView> = world.scenes.iter().map(|s| SceneView::new(s, ego)).collect();
        let names = ego.near_scene_names();
        let on = names
            .iter()
            .map(|n| world.scene_index(n).ok_or_else(|| ConfigError::invalid("ego.near_scenes", format!("scene {n} is not in the cache"))))
            .collect::<Result<Vec<usize>, _>>()?;
        let near = (!on.is_empty()).then(|| {
            let near = NearPrior::fit(on.iter().map(|&i| (&world.scenes[i], &views[i])), ego.near_cells as i32);
            views.iter_mut().for_each(|v| v.apply_near(near.weights()));
            near
        });
        Ok(Arc::new(EgoWorld { world, views, near, reach: Default::default() }))
    }

    /// The kinematic tables of `space` at curriculum `stage`, shared by everyone who asks.
    pub fn reach_tables(&self, space: ActionSpace, stage: u8) -> Arc<ReachTables> {
        let mut map = self.reach.lock().expect("reach tables lock");
        Arc::clone(map.entry((space, stage)).or_insert_with(|| Arc::new(ReachTables::new(space, stage))))
    }

    /// The MH move tables of the full action set (the per-motion inputs').
    pub fn motion_reach(&self) -> Arc<ReachTables> {
        self.reach_tables(ActionSpace::Mh, crate::actions::NUM_STAGES)
    }
}

/// An env and its episode's egocentric memory, updated after each of its resets and steps;
/// with `[env.ego] sensing = "percepts"` also the observation-only agent
/// (`essg_agent::Agent`), fed the env's percepts (`sensors::percept`) and nothing else.
pub struct EgoEnv {
    env: Env,
    memory: EgoMemory,
    agent: Option<Box<Agent>>,
    /// A percept that could not be read (a damaged cache record): returned by the next step.
    fault: Option<EnvError>,
    ego: Arc<EgoWorld>,
}

/// A new observation-only agent for `env`'s world and current scene.
fn new_agent(env: &Env) -> Agent {
    let world = env.world();
    let ego = &world.cfg.ego;
    // The action model: moves end on the lattice's grid.
    let cfg = essg_agent::AgentConfig { grid_step: world.scenes[env.scene()].space.resolution, ..ego.agent.clone() };
    Agent::new(cfg, sensors::camera_model(world, env.scene()), sensors::sight_model(world), ego.agent_layout())
}

/// The env's state, read through (its steps go through `EgoEnv::step`).
impl std::ops::Deref for EgoEnv {
    type Target = Env;
    fn deref(&self) -> &Env {
        &self.env
    }
}

impl EgoEnv {
    /// An env drawing its episodes from `pool` (scene indices of the world), seeded.
    pub fn new(ego: &Arc<EgoWorld>, pool: Vec<usize>, seed: u64) -> EgoEnv {
        EgoEnv::wrap(ego, Env::new(Arc::clone(&ego.world), pool, seed))
    }

    /// `n` envs drawing their episodes from `pool`, seeded as `BatchEnv::new` seeds its envs.
    pub fn batch(ego: &Arc<EgoWorld>, pool: Vec<usize>, n: usize, seed: u64) -> BatchEnv<EgoEnv> {
        BatchEnv::of((0..n).map(|i| EgoEnv::new(ego, pool.clone(), env_seed(seed, i))).collect())
    }

    /// `env` (of `ego`'s world) with the memory of its current episode's start: what its
    /// first view shows. The env must not have stepped since its reset.
    pub fn wrap(ego: &Arc<EgoWorld>, env: Env) -> EgoEnv {
        assert!(Arc::ptr_eq(env.world(), &ego.world), "an EgoEnv's env steps in its EgoWorld's world");
        let mut e = EgoEnv { env, memory: EgoMemory::default(), agent: None, fault: None, ego: Arc::clone(ego) };
        e.begin();
        e
    }

    /// The memory of a new episode: its start view.
    fn begin(&mut self) {
        let cfg = &self.ego.cfg.ego;
        if !cfg.enabled {
            return;
        }
        let sensing = cfg.observation_only();
        self.memory.clear();
        self.look();
        if sensing {
            // The camera model is the scene's (its floor and the agent's height).
            self.agent = Some(Box::new(new_agent(&self.env)));
            self.sense(false, 0.0);
        }
    }

    /// Hands the agent what it senses now.
    fn sense(&mut self, bump: bool, travelled: f32) {
        let Some(agent) = self.agent.as_mut() else { return };
        match sensors::percept(&self.env, bump, travelled) {
            Ok(p) => agent.observe(&p),
            Err(e) => self.fault = Some(EnvError::Sensor(e.to_string())),
        }
    }

    /// Records the view of the env's current pose.
    fn look(&mut self) {
        let (ego, env) = (&self.ego, &self.env);
        let cfg = &ego.cfg.ego;
        let s = &ego.scenes[env.scene()];
        let (x, z) = s.space.position_xz(env.position());
        self.memory.look(cfg, x, z, s.space.heading_deg(env.heading()));
        if cfg.motions {
            let view = &ego.views[env.scene()];
            self.memory.shown.show(view, s, env.position(), env.heading());
            self.memory.shown.note(view, s, env.graph());
        }
    }

    /// Starts a new episode at a random pose of a random scene of the pool.
    pub fn reset(&mut self) {
        self.env.reset();
        self.begin();
    }

    /// Starts a new episode at a given scene, position and heading.
    pub fn reset_to(&mut self, scene: usize, pos: u32, heading: u16) {
        self.env.reset_to(scene, pos, heading);
        self.begin();
    }

    /// Sets the curriculum stage (`Env::set_stage`).
    pub fn set_stage(&mut self, stage: u8) {
        self.env.set_stage(stage);
    }

    /// Applies an action (`Env::step`), then records what the step showed.
    pub fn step(&mut self, action: Action) -> Result<StepInfo, EnvError> {
        if let Some(e) = self.fault.take() {
            return Err(e);
        }
        let info = self.env.step(action)?;
        if self.ego.cfg.ego.enabled {
            if !info.stopped {
                self.look();
                self.sense(info.collided, info.actual_dist);
            }
            self.memory.collided = info.collided;
            self.memory.travelled = info.actual_dist;
        }
        Ok(info)
    }

    /// The observation-only agent (`[env.ego] sensing = "percepts"`).
    pub fn agent(&self) -> Option<&Agent> {
        self.agent.as_deref()
    }

    /// The env itself.
    pub fn env(&self) -> &Env {
        &self.env
    }

    /// What the episode has seen and visited (egocentric observations).
    pub fn memory(&self) -> &EgoMemory {
        &self.memory
    }

    /// The world with its frontier grids and tables.
    pub fn ego(&self) -> &Arc<EgoWorld> {
        &self.ego
    }

    /// The frontier grid of the current scene.
    pub fn view(&self) -> &SceneView {
        &self.ego.views[self.env.scene()]
    }

    pub fn snapshot(&self) -> EgoEnvSnapshot {
        EgoEnvSnapshot { env: self.env.snapshot(), memory: self.memory.clone(), agent: self.agent.clone() }
    }

    /// Rebuilds an env and its memory from a snapshot taken over the same world.
    pub fn restore(ego: &Arc<EgoWorld>, s: EgoEnvSnapshot) -> Result<EgoEnv, EnvError> {
        let env = Env::restore(Arc::clone(&ego.world), s.env)?;
        let mut memory = s.memory;
        if ego.cfg.ego.enabled && ego.cfg.ego.motions {
            // What seen objects add to the frontier is not stored: note it from the graph.
            let sc = &ego.scenes[env.scene()];
            memory.shown.note(&ego.views[env.scene()], sc, env.graph());
        }
        if ego.cfg.ego.observation_only() != s.agent.is_some() {
            return Err(EnvError::Snapshot("the snapshot's agent does not match [env.ego] sensing".into()));
        }
        Ok(EgoEnv { env, memory, agent: s.agent, fault: None, ego: Arc::clone(ego) })
    }
}

impl EnvStack for EgoEnv {
    fn env(&self) -> &Env {
        &self.env
    }
    fn step(&mut self, action: Action) -> Result<StepInfo, EnvError> {
        EgoEnv::step(self, action)
    }
    fn reset(&mut self) {
        EgoEnv::reset(self)
    }
}

/// Everything an `EgoEnv` holds, for checkpoints: the env's snapshot and the memory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EgoEnvSnapshot {
    pub env: EnvSnapshot,
    pub memory: EgoMemory,
    /// The observation-only agent's memory (`sensing = "percepts"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<Box<Agent>>,
}

/// The envs of an evaluation batch (`eval::batch_envs`) with their memories.
pub fn batch_envs(ego: &Arc<EgoWorld>, scene: usize, n: usize, stage: u8, seed: u64) -> Vec<EgoEnv> {
    crate::eval::batch_envs(&ego.world, scene, n, stage, seed).into_iter().map(|e| EgoEnv::wrap(ego, e)).collect()
}
