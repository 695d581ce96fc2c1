//! The run configuration (one TOML file per experiment, `configs/*.toml`): every
//! hyperparameter of the paper's tables with its default, validated with the key and the
//! reason of any refusal. The resolved config is written into the run folder.

use crate::curriculum::CurriculumConfig;
use essg_net::NetConfig;
use essg_sim::env::{EnvConfig, MAX_ENVS};
use essg_sim::error::ConfigError;
use essg_sim::plan::expert::ExpertConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    Ppo,
    Reinforce,
}

/// Where the cache comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataConfig {
    /// Cache file; built first when it does not exist (from `kitchens`, or procedurally).
    pub cache: PathBuf,
    /// Folder of layout files to build the cache from (empty: procedural kitchens).
    pub kitchens: PathBuf,
    /// Scenes of the cache to build from `kitchens`.
    pub scenes: String,
    /// Number of procedural kitchens when `kitchens` is empty.
    pub procgen: usize,
    /// Cache parameter preset (`paper` or `small`) for a cache built here.
    pub cache_preset: String,
    /// Training and held-out scenes (names in the cache).
    pub train_scenes: String,
    pub eval_scenes: String,
    /// Procedural kitchens (`Proc0000`...) built into the cache after the layouts and added
    /// to the training scenes: more kitchens to learn from than the paper's 27 (beyond the
    /// paper; 0: none).
    pub train_procgen: usize,
    /// Side of the cache's images in pixels; unset: the preset's (paper 224, small 32). An
    /// existing cache of another size (or lattice) is refused.
    pub image_size: Option<u32>,
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            cache: PathBuf::from("runs/ithor-small.lmdb"),
            kitchens: PathBuf::from("../shared/data/ithor-kitchens/kitchens"),
            scenes: "1-30".into(),
            procgen: 0,
            cache_preset: "small".into(),
            train_scenes: essg_sim::sources::TRAIN_SCENES.into(),
            eval_scenes: essg_sim::sources::HELDOUT_SCENES.into(),
            train_procgen: 0,
            image_size: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    pub lr: f64,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip: f64,
    /// Clip range of the value function (reference code: 0.2 SH16, 0.15 SH504 and MH+D, 0.05 MH).
    pub value_clip: f64,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub collision_coef: f64,
    pub epochs: u32,
    pub max_grad_norm: f64,
    pub target_kl: f64,
    /// Early stop when the approximate KL exceeds `kl_stop_factor * target_kl`.
    pub kl_stop_factor: f64,
    /// Minibatches of whole env sequences per epoch (1 = the paper's full batch).
    pub minibatches: usize,
    /// The weight of the MH Stop head's entropy in the entropy bonus (1: the paper's sum
    /// over the heads that acted). The Stop head acts at every step, and with
    /// `entropy_coef` its bonus holds the Stop hazard away from 0 before a reward's
    /// deadline as strongly as the few hundredths a later step finds pull it there; 0
    /// leaves Stop to the reward alone.
    pub stop_entropy: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            lr: 1e-4,
            gamma: 0.99,
            gae_lambda: 0.97,
            clip: 0.15,
            value_clip: 0.15,
            value_coef: 0.5,
            entropy_coef: 0.05,
            collision_coef: 0.3,
            epochs: 4,
            max_grad_norm: 0.5,
            target_kl: 0.01,
            kl_stop_factor: 1.5,
            minibatches: 1,
            stop_entropy: 1.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReinforceConfig {
    pub lr: f64,
    pub gamma: f64,
    pub entropy_coef: f64,
    pub collision_coef: f64,
    pub max_grad_norm: f64,
}

impl Default for ReinforceConfig {
    fn default() -> Self {
        ReinforceConfig { lr: 5e-4, gamma: 0.97, entropy_coef: 0.05, collision_coef: 0.3, max_grad_norm: 0.5 }
    }
}

/// `[teacher]`: learning from the oracle while training (beyond the paper; off in its
/// configs). With `kind = "oracle"` the in-process actor asks the oracle planner
/// (`essg_sim::plan::policy::Oracle`, which reads the cache) for its action in every state the
/// policy visits, and the PPO loss adds `coef` times the negative log-probability of that
/// action (over the heads it uses): DAgger with the learner's own states, mixed into PPO.
/// The coefficient falls linearly from `coef` to `final_coef` over `decay_blocks` blocks.
/// `kind = "explorer"` labels with the explorer instead (`Oracle::explorer`: the same
/// planner on what the agent has observed itself, with a frontier term of `frontier` per
/// unseen floor or edge cell in view, `essg_sim::plan::frontier`), a teacher whose choices follow from the student's inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeacherConfig {
    /// `none`, `oracle` or `explorer`.
    pub kind: String,
    pub coef: f64,
    pub final_coef: f64,
    pub decay_blocks: u64,
    /// Soft targets: the oracle's motion scores through a softmax of this temperature (in
    /// units of visibility gain); 0: the one-hot of its action.
    pub temperature: f64,
    /// `kind = "explorer"`: the weight of one unseen floor or edge cell in view.
    pub frontier: f64,
    /// Whether the teacher scores each motion with the best second step after it (the
    /// planners' default); `false`: by the motion's own gain, a choice that the per-motion
    /// inputs (`[env.ego] motions`) hold all the terms of.
    pub lookahead: bool,
    /// Whether the imitation teaches the MH Stop head too (the default); `false`: its
    /// targets are left out and Stop is learnt from the reward alone (the explorer does not
    /// know when the graph is complete, so it nearly never stops).
    pub stop: bool,
    /// `kind = "explorer"` with `stop`: the explorer labels Stop where its best motion's
    /// two-step score (gains toward tau plus the weighed frontier worth) is below this
    /// (`policy::StopRule::below`), so the Stop head learns a rule the student's inputs hold
    /// the terms of; absent (the default): the explorer walks on and Stop is learnt from the
    /// reward (an option beyond the paper).
    pub stop_below: Option<f64>,
    /// `kind = "explorer"` with `stop`: the explorer labels Stop as step `stop_at` of each
    /// episode (and after it), the clock's rule (`policy::StopRule::at`), which the student's
    /// clock (`[env.ego] clock`) holds; absent (the default): no such label.
    pub stop_at: Option<u32>,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        TeacherConfig {
            kind: "none".into(),
            coef: 1.0,
            final_coef: 0.0,
            decay_blocks: 100,
            temperature: 0.0,
            frontier: essg_sim::plan::policy::EXPLORER_FRONTIER as f64,
            lookahead: true,
            stop: true,
            stop_below: None,
            stop_at: None,
        }
    }
}

impl TeacherConfig {
    pub fn enabled(&self) -> bool {
        self.kind == "oracle" || self.kind == "explorer"
    }

    /// The explorer's frontier weight, `None` for the oracle.
    pub fn frontier(&self) -> Option<f32> {
        (self.kind == "explorer").then_some(self.frontier as f32)
    }

    /// The explorer teacher's own Stop (`stop_below`, `stop_at`).
    pub fn stop_rule(&self) -> essg_sim::plan::policy::StopRule {
        essg_sim::plan::policy::StopRule { below: self.stop_below.map(|t| t as f32), at: self.stop_at, ..Default::default() }
    }

    /// The imitation coefficient of block `block` (0 when off): `coef`, falling linearly
    /// to `final_coef` over `decay_blocks`.
    pub fn coef_at(&self, block: u64) -> f64 {
        if !self.enabled() {
            return 0.0;
        }
        let f = if self.decay_blocks == 0 { 1.0 } else { (block as f64 / self.decay_blocks as f64).min(1.0) };
        self.coef + (self.final_coef - self.coef) * f
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !matches!(self.kind.as_str(), "none" | "oracle" | "explorer") {
            return Err(ConfigError::invalid("teacher.kind", format!("{:?}: use none, oracle or explorer", self.kind)));
        }
        if !(self.frontier >= 0.0 && self.frontier <= 1.0) {
            return Err(ConfigError::invalid("teacher.frontier", "must be between 0 and 1"));
        }
        if !(self.coef >= 0.0 && self.coef <= 100.0 && self.final_coef >= 0.0 && self.final_coef <= 100.0) {
            return Err(ConfigError::invalid("teacher.coef", "coef and final_coef must be between 0 and 100"));
        }
        if !(self.temperature >= 0.0 && self.temperature <= 10.0) {
            return Err(ConfigError::invalid("teacher.temperature", "must be between 0 and 10"));
        }
        // Both are the explorer's own Stop, labelled only where the Stop head is taught.
        let set = if self.stop_below.is_some() {
            Some("teacher.stop_below")
        } else if self.stop_at.is_some() {
            Some("teacher.stop_at")
        } else {
            None
        };
        if let Some(key) = set.filter(|_| self.kind != "explorer" || !self.stop) {
            return Err(ConfigError::invalid(key, "is the explorer's Stop: needs kind = \"explorer\" and stop = true"));
        }
        if let Some(t) = self.stop_below {
            if !(t > 0.0 && t <= 10.0) {
                return Err(ConfigError::invalid("teacher.stop_below", format!("{t}: use (0, 10]")));
            }
        }
        if let Some(at) = self.stop_at.filter(|at| !(1..=1000).contains(at)) {
            return Err(ConfigError::invalid("teacher.stop_at", format!("{at}: use a step from 1 to 1000")));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub algorithm: Algorithm,
    pub envs: usize,
    pub rollout: usize,
    /// Stop after this many blocks (0: no limit).
    pub blocks: u64,
    /// Stop after this many env steps (0: no limit).
    pub env_steps: u64,
    /// Stop after this many seconds (0: no limit).
    pub seconds: u64,
    pub seed: u64,
    /// Held-out evaluation every this many blocks (0: only at the end).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Greedy actions in evaluation instead of sampling.
    pub eval_deterministic: bool,
    pub checkpoint_every: u64,
    /// Intra-op threads of libtorch (0: one per CPU this process may run on).
    pub threads: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            algorithm: Algorithm::Ppo,
            envs: 32,
            rollout: 60,
            blocks: 1000,
            env_steps: 0,
            seconds: 0,
            seed: 7271,
            eval_every: 50,
            eval_episodes: 10,
            eval_deterministic: false,
            checkpoint_every: 10,
            threads: 0,
        }
    }
}

/// Where the experience comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorsMode {
    /// In-process actor stepping `train.envs` envs (one host, no transport).
    Local,
    /// `essg-actor` processes over Zenoh, on this host or any other.
    Remote,
}

/// `[distributed]`: actors over Zenoh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistConfig {
    pub actors: ActorsMode,
    /// Run id: the key prefix `essg/<run_id>/` and a field of every message.
    pub run_id: essg_proto::keys::RunId,
    /// `true`: the paper's synchronous blocks (one policy version per block, every live
    /// actor's chunk); `false`: asynchronous (actors keep stepping during updates).
    pub synchronous: bool,
    /// Asynchronous mode: chunks more than this many versions behind are dropped.
    pub max_policy_lag: u64,
    /// `compact` (cached poses; the actor's cache must hash the same as the learner's) or
    /// `full` (chunks carry the images).
    pub encoding: essg_proto::wire::Encoding,
    /// Wait for this many actors before the first block; after it, see `below_min_actors`.
    pub min_actors: usize,
    /// What a block does when fewer than `min_actors` actors are alive after the first:
    /// `continue` (the default: the block goes on with the actors there, fewer env steps,
    /// and a warning says how many) or `wait` (the block waits until `min_actors` actors
    /// have delivered, at most `min_actors_timeout_s`, then the run fails naming them).
    pub below_min_actors: BelowMinActors,
    /// `below_min_actors = "wait"`: how long a block waits for `min_actors` actors.
    pub min_actors_timeout_s: f64,
    /// Synchronous mode: complete a block with the chunks received after this many seconds
    /// (stragglers are cut off).
    pub block_timeout_s: f64,
    /// `essg-actor` processes the learner starts itself on this host (0: none).
    pub spawn_actors: usize,
    /// Envs of each spawned actor.
    pub spawn_envs: usize,
    /// Chunks waiting for the learner beyond this many MiB are dropped (and counted).
    pub max_pending_mib: u64,
    pub transport: essg_proto::transport::TransportConfig,
}

/// `distributed.below_min_actors`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BelowMinActors {
    #[default]
    Continue,
    Wait,
}

impl Default for DistConfig {
    fn default() -> Self {
        DistConfig {
            actors: ActorsMode::Local,
            run_id: essg_proto::keys::RunId::new("essg").expect("a valid id"),
            synchronous: true,
            max_policy_lag: 2,
            encoding: essg_proto::wire::Encoding::Compact,
            min_actors: 1,
            below_min_actors: BelowMinActors::Continue,
            min_actors_timeout_s: 600.0,
            block_timeout_s: 600.0,
            spawn_actors: 0,
            spawn_envs: 16,
            max_pending_mib: 2048,
            transport: essg_proto::transport::TransportConfig { listen: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() },
        }
    }
}

/// `[stop]`: how evaluation episodes end (`essg_sim::plan::rulestop`).
pub use essg_sim::plan::rulestop::StopConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Network size preset (`paper` or `small`); `[net]` keys override it.
    pub preset: String,
    pub data: DataConfig,
    pub train: TrainConfig,
    pub env: EnvConfig,
    pub net: Option<NetConfig>,
    pub ppo: PpoConfig,
    pub reinforce: ReinforceConfig,
    pub curriculum: CurriculumConfig,
    pub distributed: DistConfig,
    /// Imitation-learning pretraining of the encoders (Baseline, S0).
    pub imitation: ImitationConfig,
    pub teacher: TeacherConfig,
    /// How evaluation episodes end: the Stop head, or the explorer's rule beside it.
    pub stop: StopConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            preset: "small".into(),
            data: DataConfig::default(),
            train: TrainConfig::default(),
            env: EnvConfig::default(),
            net: None,
            ppo: PpoConfig::default(),
            reinforce: ReinforceConfig::default(),
            curriculum: CurriculumConfig::default(),
            distributed: DistConfig::default(),
            imitation: ImitationConfig::default(),
            teacher: TeacherConfig::default(),
            stop: StopConfig::default(),
        }
    }
}

impl RunConfig {
    /// Reads and validates a config file, merged over its bases (`base = "other.toml"`,
    /// `overlay`).
    pub fn load(path: &Path) -> Result<RunConfig, ConfigError> {
        let table = crate::overlay::resolve(path)?;
        let c: RunConfig = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse { file: path.to_path_buf(), message: e.to_string() })?;
        c.validate()?;
        Ok(c)
    }

    /// The network config: `[net]` when given, else the preset's.
    /// The network of the run: `[net]`, or the preset; its egocentric input length follows
    /// `[env.ego]`.
    pub fn net(&self) -> NetConfig {
        let mut n = self.net.clone().unwrap_or_else(|| NetConfig::preset(&self.preset).unwrap_or_else(NetConfig::small));
        n.ego_inputs = self.env.ego.len() as i64;
        n.motion_inputs = self.env.ego.motion_len() as i64;
        n
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let inv = |k: &str, r: &str| ConfigError::invalid(k, r);
        if self.net.is_none() && NetConfig::preset(&self.preset).is_none() {
            return Err(inv("preset", &format!("unknown network preset {:?} (paper or small)", self.preset)));
        }
        self.net().validate()?;
        self.env.validate()?;
        self.curriculum.validate()?;
        let t = &self.train;
        if t.envs == 0 || t.envs > MAX_ENVS {
            return Err(inv("train.envs", &format!("must be between 1 and {MAX_ENVS}")));
        }
        if t.rollout == 0 || t.rollout > 10_000 {
            return Err(inv("train.rollout", "must be between 1 and 10000"));
        }
        if t.blocks == 0 && t.env_steps == 0 && t.seconds == 0 {
            return Err(inv("train.blocks", "give a budget: blocks, env_steps or seconds"));
        }
        if t.eval_episodes == 0 {
            return Err(inv("train.eval_episodes", "must be at least 1"));
        }
        let p = &self.ppo;
        for (k, v, lo, hi) in [
            ("ppo.lr", p.lr, 0.0, 1.0),
            ("ppo.gamma", p.gamma, 0.0, 1.0),
            ("ppo.gae_lambda", p.gae_lambda, 0.0, 1.0),
            ("ppo.clip", p.clip, 0.0, 1.0),
            ("ppo.value_clip", p.value_clip, 0.0, 10.0),
            ("ppo.max_grad_norm", p.max_grad_norm, 0.0, 1e6),
            ("ppo.target_kl", p.target_kl, 0.0, 10.0),
            ("reinforce.lr", self.reinforce.lr, 0.0, 1.0),
            ("reinforce.gamma", self.reinforce.gamma, 0.0, 1.0),
        ] {
            if !(v > lo && v <= hi) {
                return Err(inv(k, &format!("must be in ({lo}, {hi}]")));
            }
        }
        for (k, v) in [
            ("ppo.value_coef", p.value_coef),
            ("ppo.entropy_coef", p.entropy_coef),
            ("ppo.collision_coef", p.collision_coef),
            ("reinforce.entropy_coef", self.reinforce.entropy_coef),
            ("reinforce.collision_coef", self.reinforce.collision_coef),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(inv(k, "must be a non-negative number"));
            }
        }
        if p.epochs == 0 || p.epochs > 100 {
            return Err(inv("ppo.epochs", "must be between 1 and 100"));
        }
        if !(p.stop_entropy >= 0.0 && p.stop_entropy <= 10.0) {
            return Err(inv("ppo.stop_entropy", "must be between 0 and 10"));
        }
        if p.stop_entropy != 1.0 && self.env.action_space != essg_sim::actions::ActionSpace::Mh {
            return Err(inv("ppo.stop_entropy", "weighs the MH Stop head's entropy: use env.action_space = \"mh\""));
        }
        if p.minibatches == 0 || p.minibatches > t.envs {
            return Err(inv("ppo.minibatches", &format!("must be between 1 and train.envs ({})", t.envs)));
        }
        if self.curriculum.enabled && self.env.action_space == essg_sim::actions::ActionSpace::Sh16 {
            return Err(inv("curriculum.enabled", "the curriculum stages apply to sh504 and mh, not sh16"));
        }
        let d = &self.distributed;
        d.transport.validate("distributed.transport")?;
        if d.min_actors == 0 || d.min_actors > 1024 {
            return Err(inv("distributed.min_actors", "must be between 1 and 1024"));
        }
        if !(d.min_actors_timeout_s > 0.0 && d.min_actors_timeout_s.is_finite()) {
            return Err(inv("distributed.min_actors_timeout_s", "must be a positive number of seconds"));
        }
        if !(d.block_timeout_s > 0.0 && d.block_timeout_s.is_finite()) {
            return Err(inv("distributed.block_timeout_s", "must be a positive number of seconds"));
        }
        if d.spawn_envs == 0 || d.spawn_envs > MAX_ENVS {
            return Err(inv("distributed.spawn_envs", &format!("must be between 1 and {MAX_ENVS}")));
        }
        if d.max_pending_mib == 0 {
            return Err(inv("distributed.max_pending_mib", "must be at least 1"));
        }
        if d.actors == ActorsMode::Remote && d.transport.listen.is_empty() && d.transport.connect.is_empty() {
            return Err(inv("distributed.transport", "remote actors need an endpoint to listen on or a router to connect to"));
        }
        if d.actors == ActorsMode::Remote && self.train.algorithm == Algorithm::Reinforce && !d.synchronous {
            return Err(inv("distributed.synchronous", "REINFORCE is on-policy: use synchronous blocks"));
        }
        self.imitation.validate()?;
        self.teacher.validate()?;
        self.stop.validate()?;
        if self.data.train_procgen > 0 && self.data.procgen > 0 {
            return Err(inv(
                "data.train_procgen",
                "adds procedural kitchens to a cache of layouts; this cache is procedural already (data.procgen)",
            ));
        }
        if self.data.train_procgen > 10_000 {
            return Err(inv("data.train_procgen", "must be at most 10000"));
        }
        if self.data.train_procgen > 0 && self.distributed.actors != ActorsMode::Local {
            return Err(inv(
                "data.train_procgen",
                "the extra training kitchens are drawn by the in-process actor: use distributed.actors = \"local\"",
            ));
        }
        if self.teacher.enabled() && self.distributed.actors != ActorsMode::Local {
            return Err(inv("teacher.kind", "the oracle teacher labels the in-process actor's states: use distributed.actors = \"local\""));
        }
        if self.teacher.enabled() && self.train.algorithm != Algorithm::Ppo {
            return Err(inv("teacher.kind", "the oracle teacher is mixed into PPO: use train.algorithm = \"ppo\""));
        }
        if !self.teacher.stop && self.env.action_space != essg_sim::actions::ActionSpace::Mh {
            return Err(inv("teacher.stop", "leaves the targets of the MH Stop head out: use env.action_space = \"mh\""));
        }
        if self.imitation.enabled && self.env.action_space != essg_sim::actions::ActionSpace::Sh16 {
            return Err(inv("imitation.enabled", "the expert demonstrates SH16 actions: use env.action_space = \"sh16\""));
        }
        if self.data.image_size.is_some_and(|s| s > 1024) {
            return Err(inv("data.image_size", "must be at most 1024 pixels"));
        }
        let train_scenes = essg_sim::sources::parse_scene_list(&self.data.train_scenes).map_err(|r| inv("data.train_scenes", &r.0))?;
        let eval_scenes = essg_sim::sources::parse_scene_list(&self.data.eval_scenes).map_err(|r| inv("data.eval_scenes", &r.0))?;
        // Held out means not trained on: a scene in both lists would make the held-out
        // figures training figures.
        if let Some(both) = eval_scenes.iter().find(|s| train_scenes.contains(s)) {
            return Err(inv(
                "data.eval_scenes",
                &format!(
                    "{both} is also a training scene (data.train_scenes = {:?}): held-out scenes must not be trained on",
                    self.data.train_scenes
                ),
            ));
        }
        if let Some((key, n)) = self.env.ego.label_leak(&eval_scenes) {
            return Err(inv(
                &format!("env.ego.{key}"),
                &format!(
                    "{n} is an evaluation scene (data.eval_scenes): the frontier would read the labels of the scenes it is evaluated on"
                ),
            ));
        }
        Ok(())
    }
}

/// `[imitation]`: IL pretraining (the Baseline and S0 scenarios).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImitationConfig {
    pub enabled: bool,
    /// Accepted expert trajectories per training scene.
    pub trajectories_per_scene: usize,
    /// Step budget of an expert trajectory, the final Stop included.
    pub max_steps: u32,
    /// Steps of a behaviour-cloning window (recurrent over the window).
    pub window: usize,
    pub epochs: u32,
    pub lr: f64,
    /// Windows per gradient step.
    pub batch: usize,
    /// Inverse-frequency class weights in the cross entropy.
    pub class_weighting: bool,
    pub max_grad_norm: f64,
    /// Start poses tried per trajectory before a scene gives up.
    pub attempts: usize,
    /// The expert's beam search.
    pub beam_width: usize,
    pub horizon: usize,
    /// The stored dataset (`None`: `il-dataset.bin` in the run folder). Loaded instead of
    /// generated when it exists and matches the cache and the generation parameters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset: Option<PathBuf>,
    /// What the cloned network gives RL: `encoders` (the paper: the encoders only; core,
    /// heads and value start at their initialisation) or `all` (the whole cloned policy,
    /// core and heads included).
    pub keep: String,
}

impl Default for ImitationConfig {
    fn default() -> Self {
        ImitationConfig {
            enabled: false,
            trajectories_per_scene: 20,
            max_steps: 80,
            window: 8,
            epochs: 10,
            lr: 1e-4,
            batch: 32,
            class_weighting: true,
            max_grad_norm: 0.5,
            attempts: 4,
            beam_width: 4,
            horizon: 2,
            dataset: None,
            keep: "encoders".into(),
        }
    }
}

impl ImitationConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let inv = |k: &str, r: &str| Err(ConfigError::invalid(format!("imitation.{k}"), r));
        if self.trajectories_per_scene == 0 || self.trajectories_per_scene > 10_000 {
            return inv("trajectories_per_scene", "must be between 1 and 10000");
        }
        if self.max_steps < 2 || self.max_steps > 1000 {
            return inv("max_steps", "must be between 2 and 1000");
        }
        if self.window == 0 || self.window > 256 {
            return inv("window", "must be between 1 and 256");
        }
        if self.epochs == 0 || self.epochs > 10_000 {
            return inv("epochs", "must be between 1 and 10000");
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            return inv("lr", "must be in (0, 1]");
        }
        if self.batch == 0 || self.batch > essg_sim::env::MAX_ENVS {
            return inv("batch", &format!("must be between 1 and {}", essg_sim::env::MAX_ENVS));
        }
        if !(self.max_grad_norm > 0.0 && self.max_grad_norm.is_finite()) {
            return inv("max_grad_norm", "must be a positive number");
        }
        if self.attempts == 0 || self.attempts > 100 {
            return inv("attempts", "must be between 1 and 100");
        }
        if self.beam_width == 0 || self.beam_width > 64 {
            return inv("beam_width", "must be between 1 and 64");
        }
        if self.horizon == 0 || self.horizon > 3 {
            return inv("horizon", "must be between 1 and 3");
        }
        if !matches!(self.keep.as_str(), "encoders" | "all") {
            return inv("keep", &format!("{:?}: use encoders (the paper) or all", self.keep));
        }
        if let Some(p) = &self.dataset {
            if p.as_os_str().is_empty() {
                return inv("dataset", "must be a file path (leave it out for <run-dir>/il-dataset.bin)");
            }
            if p.as_os_str().to_string_lossy().ends_with('/') || p.is_dir() {
                return inv("dataset", &format!("{} is a folder, expected a file path", p.display()));
            }
        }
        Ok(())
    }

    /// Whether the whole cloned policy goes on to RL (`keep = "all"`).
    pub fn keeps_all(&self) -> bool {
        self.keep == "all"
    }

    pub fn expert(&self) -> ExpertConfig {
        ExpertConfig { max_steps: self.max_steps, beam_width: self.beam_width, horizon: self.horizon, ..ExpertConfig::default() }
    }
}
