//! The run configuration (one TOML file per experiment, `configs/*.toml`): every
//! hyperparameter of the paper's tables with its default, validated with the key and the
//! reason of any refusal. The resolved config is written into the run folder.

use crate::curriculum::CurriculumConfig;
use essg_common::env::EnvConfig;
use essg_common::error::ConfigError;
use essg_common::net::NetConfig;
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
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            cache: PathBuf::from("runs/ithor-small.lmdb"),
            kitchens: PathBuf::from("../shared/data/ithor-kitchens/kitchens"),
            scenes: "1-30".into(),
            procgen: 0,
            cache_preset: "small".into(),
            train_scenes: essg_common::sources::TRAIN_SCENES.into(),
            eval_scenes: essg_common::sources::HELDOUT_SCENES.into(),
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
    /// Intra-op threads of libtorch (0: libtorch's default).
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
    pub run_id: String,
    /// `true`: the paper's synchronous blocks (one policy version per block, every live
    /// actor's chunk); `false`: asynchronous (actors keep stepping during updates).
    pub synchronous: bool,
    /// Asynchronous mode: chunks more than this many versions behind are dropped.
    pub max_policy_lag: u64,
    /// `compact` (cached poses; the actor's cache must hash the same as the learner's) or
    /// `full` (chunks carry the images).
    pub encoding: essg_common::wire::Encoding,
    /// Wait for this many actors before the first block.
    pub min_actors: usize,
    /// Synchronous mode: complete a block with the chunks received after this many seconds
    /// (stragglers are cut off).
    pub block_timeout_s: f64,
    /// `essg-actor` processes the learner starts itself on this host (0: none).
    pub spawn_actors: usize,
    /// Envs of each spawned actor.
    pub spawn_envs: usize,
    /// Chunks waiting for the learner beyond this many MiB are dropped (and counted).
    pub max_pending_mib: u64,
    pub transport: essg_common::transport::TransportConfig,
}

impl Default for DistConfig {
    fn default() -> Self {
        DistConfig {
            actors: ActorsMode::Local,
            run_id: "essg".into(),
            synchronous: true,
            max_policy_lag: 2,
            encoding: essg_common::wire::Encoding::Compact,
            min_actors: 1,
            block_timeout_s: 600.0,
            spawn_actors: 0,
            spawn_envs: 16,
            max_pending_mib: 2048,
            transport: essg_common::transport::TransportConfig { listen: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() },
        }
    }
}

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
    pub imitation: crate::imitation::ImitationConfig,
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
            imitation: crate::imitation::ImitationConfig::default(),
        }
    }
}

impl RunConfig {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<RunConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io { file: path.to_path_buf(), message: e.to_string() })?;
        let c: RunConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse { file: path.to_path_buf(), message: e.to_string() })?;
        c.validate()?;
        Ok(c)
    }

    /// The network config: `[net]` when given, else the preset's.
    pub fn net(&self) -> NetConfig {
        self.net.clone().unwrap_or_else(|| NetConfig::preset(&self.preset).unwrap_or_else(NetConfig::small))
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let inv = |k: &str, r: &str| ConfigError::invalid(k, r);
        if self.net.is_none() && NetConfig::preset(&self.preset).is_none() {
            return Err(inv("preset", &format!("unknown network preset {:?} (paper or small)", self.preset)));
        }
        self.net().validate().map_err(|(k, r)| ConfigError::Invalid { key: k, reason: r })?;
        self.env.validate()?;
        self.curriculum.validate().map_err(|(k, r)| ConfigError::Invalid { key: k, reason: r })?;
        let t = &self.train;
        if t.envs == 0 || t.envs > 4096 {
            return Err(inv("train.envs", "must be between 1 and 4096"));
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
        if p.minibatches == 0 || p.minibatches > t.envs {
            return Err(inv("ppo.minibatches", &format!("must be between 1 and train.envs ({})", t.envs)));
        }
        if self.curriculum.enabled && self.env.action_space == essg_common::actions::ActionSpace::Sh16 {
            return Err(inv("curriculum.enabled", "the curriculum stages apply to sh504 and mh, not sh16"));
        }
        let d = &self.distributed;
        essg_common::keys::check_id("run id", &d.run_id).map_err(|r| inv("distributed.run_id", &r))?;
        d.transport.validate("distributed.transport").map_err(|(k, r)| ConfigError::Invalid { key: k, reason: r })?;
        if d.min_actors == 0 || d.min_actors > 1024 {
            return Err(inv("distributed.min_actors", "must be between 1 and 1024"));
        }
        if !(d.block_timeout_s > 0.0 && d.block_timeout_s.is_finite()) {
            return Err(inv("distributed.block_timeout_s", "must be a positive number of seconds"));
        }
        if d.spawn_envs == 0 || d.spawn_envs > 4096 {
            return Err(inv("distributed.spawn_envs", "must be between 1 and 4096"));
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
        if self.imitation.enabled && self.env.action_space != essg_common::actions::ActionSpace::Sh16 {
            return Err(inv("imitation.enabled", "the expert demonstrates SH16 actions: use env.action_space = \"sh16\""));
        }
        essg_common::sources::parse_scene_list(&self.data.train_scenes).map_err(|r| inv("data.train_scenes", &r))?;
        essg_common::sources::parse_scene_list(&self.data.eval_scenes).map_err(|r| inv("data.eval_scenes", &r))?;
        Ok(())
    }
}
