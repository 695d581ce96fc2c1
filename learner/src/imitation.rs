//! Imitation-learning pretraining of the REINFORCE baseline (paper, IL pretraining and the
//! appendix on the IL dataset): expert SH16 tours on the training scenes (`essg_common::
//! expert`), behaviour cloning through the real network, then only the encoder weights go
//! on to RL.
//!
//! - Dataset: `trajectories_per_scene` accepted expert trajectories per training scene from
//!   seeded movable start poses (any heading, like the environment's resets), each replayed
//!   in an environment with an `max_steps` (80) budget to record the observations the
//!   policy sees (`obs::observe`: LSSG, GSSG, previous action, the cached pose standing for
//!   the images); every trajectory ends with Stop. Rejected starts (no Stop, no
//!   near-complete coverage) are replaced by new ones, up to `attempts` per trajectory.
//! - Stored dataset: `pretrain` writes the dataset to `imitation.dataset` (default
//!   `<run-dir>/il-dataset.bin`) atomically (temporary file, sync, rename) and loads that
//!   file instead of generating when it exists. One file: a 52-byte header (magic
//!   `ESSG-ILD`, format version `DATASET_VERSION` as u32, body length as u64, BLAKE3 of the
//!   body; little endian), then a MessagePack body: the env cache's `content_hash`, the
//!   generation parameters (`GenerationParams`: seed, training scenes, trajectories per
//!   scene, attempts, the expert config, the environment settings the expert and the
//!   observations depend on), the `GenerationStats`, and per trajectory its scene name,
//!   start pose (position id, heading), ending, coverage and samples (step index, SH16
//!   action). Observations are not stored: the loader replays the actions from the start
//!   pose in an `Env` of the same world (`reset_to`, `obs::observe` before each `step`),
//!   which gives the same `Demo`s as `generate`. A file of another format or version, a
//!   truncated or corrupted one (length or checksum), one made on another cache or with
//!   other parameters is refused with an error naming the file and the reason (the
//!   differing keys for parameters); delete it, or point `imitation.dataset` elsewhere, to
//!   regenerate.
//! - Stagnation inputs depend on the network's own GSSG embedding: they are recomputed with
//!   the current weights before every epoch (no gradient through them, as in RL, where the
//!   actor stores them with the observation).
//! - Behaviour cloning: non-overlapping `window`-step (8) windows of each trajectory, run
//!   through encoder, LSTM core and SH head from a zero recurrent state at each window's
//!   start; cross entropy on the SH16 logits, class-weighted by inverse action frequency
//!   (normalised to mean 1 over the actions present, capped at 10) when `class_weighting`;
//!   Adam (`lr` 1e-4) with gradient clipping, `batch` windows per step.
//! - What is kept: the BC network is a copy of the trainer's freshly initialised network;
//!   after training, only its encoder tensors (`rgb`, `depth`, `action`, `stagnation`,
//!   `lssg`, `gssg`: everything that builds the state vector) are copied back into the
//!   trainer's network. The core, post layer, heads, value and collision heads therefore
//!   stay exactly at the trainer's own initialisation (the same as a run without IL with
//!   the same seed), and the trainer's Adam moments stay zero, so RL starts with
//!   pretrained features and an untrained policy, as the paper's "only the encoder weights
//!   are kept".

use crate::adam::Adam;
use crate::config::RunConfig;
use essg_common::actions::{Action, ActionSpace};
use essg_common::cache::Cache;
use essg_common::env::{Env, World};
use essg_common::error::ConfigError;
use essg_common::expert::{sample_start, Ending, Expert, ExpertConfig};
use essg_common::graph::GraphParams;
use essg_common::kinematics::KinematicsMode;
use essg_common::net::{obs, ObsTensors, PolicyNet, StepObs, VisualNeeds};
use essg_common::stagnation::{embedding_change, Stagnation, StagnationParams};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind, Reduction, Tensor};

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
        }
    }
}

impl ImitationConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let inv = |k: &str, r: &str| Err(ConfigError::invalid(&format!("imitation.{k}"), r));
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
        if self.batch == 0 || self.batch > 4096 {
            return inv("batch", "must be between 1 and 4096");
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

    pub fn expert(&self) -> ExpertConfig {
        ExpertConfig { max_steps: self.max_steps, beam_width: self.beam_width, horizon: self.horizon, ..ExpertConfig::default() }
    }
}

/// One demonstration: the observations the policy sees and the expert's SH16 actions.
#[derive(Clone, Debug, PartialEq)]
pub struct Demo {
    pub scene: usize,
    pub start: (u32, u16),
    pub obs: Vec<StepObs>,
    pub actions: Vec<i64>,
    pub coverage: f32,
    pub ending: Ending,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GenerationStats {
    pub scenes: usize,
    pub trajectories: usize,
    pub attempts: usize,
    pub rejected: usize,
    pub samples: usize,
    pub mean_length: f64,
    pub mean_coverage: f64,
    pub min_coverage: f64,
    pub mean_coverable: f64,
    /// Trajectories per ending (tour_done, coverage, budget).
    pub endings: std::collections::BTreeMap<String, usize>,
    pub class_counts: Vec<usize>,
    pub seconds: f64,
}

pub struct Dataset {
    pub demos: Vec<Demo>,
    pub stats: GenerationStats,
}

/// The world the expert runs in and the observations are recorded (and replayed) in: the
/// run's environment with a step budget of at least `imitation.max_steps`.
fn generation_world(cache: &Cache, cfg: &RunConfig) -> Result<Arc<World>, String> {
    let env_cfg = essg_common::env::EnvConfig { max_steps: cfg.imitation.max_steps.max(cfg.env.max_steps), ..cfg.env.clone() };
    World::new(cache, env_cfg).map_err(|e| e.to_string())
}

/// The observations the policy sees before each of the SH16 `actions`, taken from `start`
/// in `scene` (the recording of `generate` and the replay of a stored dataset).
fn replay(env: &mut Env, scene: usize, start: (u32, u16), actions: &[i64]) -> Result<Vec<StepObs>, String> {
    env.reset_to(scene, start.0, start.1);
    let mut o = Vec::with_capacity(actions.len());
    for (i, &a) in actions.iter().enumerate() {
        o.push(obs::observe(env));
        env.step(Action::Single(a as u16)).map_err(|e| format!("step {i}: {e}"))?;
    }
    Ok(o)
}

/// Expert demonstrations on the scenes of `pool` (indices of the cache's scenes).
pub fn generate(cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Dataset, String> {
    let il = &cfg.imitation;
    if cfg.env.action_space != ActionSpace::Sh16 {
        return Err("imitation: the expert produces SH16 trajectories; set env.action_space = \"sh16\"".into());
    }
    let t0 = Instant::now();
    let world = generation_world(cache, cfg)?;
    let mut expert = Expert::new(Arc::clone(&world), il.expert())?;
    let mut env = Env::new(Arc::clone(&world), pool.to_vec(), seed);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut st = GenerationStats { scenes: pool.len(), class_counts: vec![0; 16], min_coverage: f64::NAN, ..Default::default() };
    let mut demos = Vec::new();
    let mut cov_sum = 0.0;
    let mut coverable = 0.0;
    for &scene in pool {
        let mut kept = 0;
        let mut tries = 0;
        while kept < il.trajectories_per_scene && tries < il.trajectories_per_scene * il.attempts {
            tries += 1;
            st.attempts += 1;
            let Some((p, h)) = sample_start(&world, scene, &mut rng) else { break };
            let t = expert.run(&mut env, scene, p, h);
            if !t.accepted() {
                st.rejected += 1;
                continue;
            }
            let mut acts = Vec::with_capacity(t.actions.len());
            for &a in &t.actions {
                let Action::Single(i) = a else { return Err("the expert produced a non-SH16 action".into()) };
                acts.push(i as i64);
                st.class_counts[i as usize] += 1;
            }
            let o = replay(&mut env, scene, (p, h), &acts)?;
            *st.endings.entry(format!("{:?}", t.ending).to_lowercase()).or_default() += 1;
            cov_sum += t.coverage as f64;
            coverable += t.coverable as f64;
            st.min_coverage = if st.min_coverage.is_nan() { t.coverage as f64 } else { st.min_coverage.min(t.coverage as f64) };
            st.samples += acts.len();
            demos.push(Demo { scene, start: (p, h), obs: o, actions: acts, coverage: t.coverage, ending: t.ending });
            kept += 1;
        }
    }
    st.trajectories = demos.len();
    if demos.is_empty() {
        return Err(format!("imitation: the expert produced no accepted trajectory in {} attempts", st.attempts));
    }
    let n = demos.len() as f64;
    st.mean_length = st.samples as f64 / n;
    st.mean_coverage = cov_sum / n;
    st.mean_coverable = coverable / n;
    st.seconds = t0.elapsed().as_secs_f64();
    Ok(Dataset { demos, stats: st })
}

// ---------------------------------------------------------------------------------------
// The stored dataset (`il-dataset.bin`).

/// File name of the stored dataset in the run folder (when `imitation.dataset` is unset).
pub const DATASET_FILE: &str = "il-dataset.bin";
/// First bytes of a stored dataset.
pub const DATASET_MAGIC: [u8; 8] = *b"ESSG-ILD";
/// Layout version of the stored dataset; a file of another version is refused.
pub const DATASET_VERSION: u32 = 1;
/// Magic (8), version (u32), body length (u64), BLAKE3 of the body (32), little endian.
const HEADER_LEN: usize = 8 + 4 + 8 + 32;

/// Everything that decides which trajectories `generate` produces and which observations
/// their replay yields; a stored dataset is only used when these match the run's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerationParams {
    /// Seed of the start poses (derived from `train.seed`).
    pub seed: u64,
    /// The scenes of the pool (`data.train_scenes`), in order.
    pub scenes: Vec<String>,
    pub trajectories_per_scene: usize,
    pub attempts: usize,
    /// The expert (`imitation.max_steps`, `beam_width`, `horizon`; the rest its defaults).
    pub expert: ExpertConfig,
    /// The environment of the expert and of the replay.
    pub env: GenerationEnv,
}

/// The environment settings that the expert's choices and the observations depend on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerationEnv {
    /// Step budget of the generation world (`max(imitation.max_steps, env.max_steps)`).
    pub max_steps: u32,
    pub kinematics: KinematicsMode,
    pub substep: f32,
    pub graph: GraphParams,
    pub collision_tolerance: f32,
}

/// The generation parameters of a run on `pool` (indices of the cache's scenes).
pub fn generation_params(cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<GenerationParams, String> {
    let il = &cfg.imitation;
    let scenes = pool
        .iter()
        .map(|&i| cache.scenes.get(i).map(|s| s.name().to_string()).ok_or_else(|| format!("imitation: scene index {i} is not in the cache")))
        .collect::<Result<_, _>>()?;
    Ok(GenerationParams {
        seed,
        scenes,
        trajectories_per_scene: il.trajectories_per_scene,
        attempts: il.attempts,
        expert: il.expert(),
        env: GenerationEnv {
            max_steps: il.max_steps.max(cfg.env.max_steps),
            kinematics: cfg.env.kinematics,
            substep: cfg.env.substep,
            graph: cfg.env.graph.clone(),
            collision_tolerance: cfg.env.reward.collision_tolerance,
        },
    })
}

/// One stored trajectory: where it starts, how it ended, and its samples as
/// (step index, SH16 action).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct StoredTrajectory {
    scene: String,
    start_pos: u32,
    start_heading: u16,
    ending: Ending,
    coverage: f32,
    samples: Vec<(u32, u8)>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct StoredDataset {
    /// `content_hash` of the env cache the dataset was generated on.
    cache_hash: String,
    params: GenerationParams,
    stats: GenerationStats,
    trajectories: Vec<StoredTrajectory>,
}

/// The path of the stored dataset: `imitation.dataset`, else `il-dataset.bin` in `run_dir`;
/// `None` (kept in memory only) without either.
pub fn dataset_path(cfg: &ImitationConfig, run_dir: Option<&Path>) -> Option<PathBuf> {
    cfg.dataset.clone().or_else(|| run_dir.map(|d| d.join(DATASET_FILE)))
}

/// Encodes a dataset generated by `generate(cache, cfg, pool, seed)` into the file's bytes.
pub fn encode_dataset(data: &Dataset, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Vec<u8>, String> {
    let params = generation_params(cache, cfg, pool, seed)?;
    let trajectories = data
        .demos
        .iter()
        .map(|d| {
            let scene = cache.scenes.get(d.scene).ok_or_else(|| format!("imitation: demo scene index {} is not in the cache", d.scene))?.name().to_string();
            let samples = d
                .actions
                .iter()
                .enumerate()
                .map(|(t, &a)| u8::try_from(a).ok().filter(|&a| a < 16).map(|a| (t as u32, a)).ok_or_else(|| format!("imitation: action {a} is not an SH16 action")))
                .collect::<Result<_, _>>()?;
            Ok(StoredTrajectory { scene, start_pos: d.start.0, start_heading: d.start.1, ending: d.ending, coverage: d.coverage, samples })
        })
        .collect::<Result<_, String>>()?;
    let stored = StoredDataset { cache_hash: cache.meta.content_hash.clone(), params, stats: data.stats.clone(), trajectories };
    let body = rmp_serde::to_vec_named(&stored).map_err(|e| format!("imitation: encoding the dataset: {e}"))?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(&DATASET_MAGIC);
    out.extend_from_slice(&DATASET_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(blake3::hash(&body).as_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Writes the dataset to `path` atomically (a temporary file in the same folder, synced,
/// then renamed into place). Returns the file size.
pub fn write_dataset(path: &Path, data: &Dataset, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<u64, String> {
    let bytes = encode_dataset(data, cache, cfg, pool, seed)?;
    let io = |what: &str, e: std::io::Error| format!("{}: {what}: {e}", path.display());
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io("creating its folder", e))?;
    }
    let name = path.file_name().ok_or_else(|| format!("{}: not a file path", path.display()))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(format!(".partial-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let res = (|| {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        return Err(io("writing the IL dataset", e));
    }
    Ok(bytes.len() as u64)
}

/// Dotted path -> the config key a user changes.
fn param_key(path: &str) -> String {
    match path {
        "seed" => "seed (from train.seed)".into(),
        "scenes" => "scenes (data.train_scenes)".into(),
        "trajectories_per_scene" | "attempts" => format!("imitation.{path}"),
        "expert.max_steps" | "expert.beam_width" | "expert.horizon" => format!("imitation.{}", &path["expert.".len()..]),
        "env.max_steps" => "env.max_steps (generation budget max(imitation.max_steps, env.max_steps))".into(),
        "env.collision_tolerance" => "env.reward.collision_tolerance".into(),
        p if p.starts_with("expert.") => format!("{p} (expert default)"),
        p => p.into(),
    }
}

/// The leaves in which two JSON values differ, as `key: file X, run Y`.
fn json_diff(path: &str, file: &serde_json::Value, run: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (file, run) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                json_diff(&p, a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null), out);
            }
        }
        (a, b) if a != b => out.push(format!("{}: file {a}, run {b}", param_key(path))),
        _ => {}
    }
}

/// Reads the stored dataset at `path` and rebuilds its observations by replaying every
/// trajectory's actions from its start pose. Refuses a file of another format or version,
/// a truncated or corrupted one, one made on another env cache or with other generation
/// parameters than `generate(cache, cfg, pool, seed)` would use; every error names the file
/// and the reason.
pub fn load_dataset(path: &Path, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Dataset, String> {
    let f = path.display();
    let bytes = std::fs::read(path).map_err(|e| format!("{f}: cannot read the IL dataset: {e}"))?;
    let stored = decode_dataset(&bytes).map_err(|e| format!("{f}: {e}"))?;
    if stored.cache_hash != cache.meta.content_hash {
        return Err(format!(
            "{f}: the IL dataset was generated on another env cache (content hash {}), the run's cache {} has content hash {}: delete the file or set imitation.dataset to regenerate",
            stored.cache_hash,
            cache.path.display(),
            cache.meta.content_hash
        ));
    }
    let want = generation_params(cache, cfg, pool, seed)?;
    if stored.params != want {
        let (a, b) = (serde_json::to_value(&stored.params).map_err(|e| e.to_string())?, serde_json::to_value(&want).map_err(|e| e.to_string())?);
        let mut diff = Vec::new();
        json_diff("", &a, &b, &mut diff);
        if diff.is_empty() {
            diff.push("the parameters differ".into());
        }
        return Err(format!(
            "{f}: the IL dataset was generated with other parameters ({}): delete the file or set imitation.dataset to regenerate",
            diff.join("; ")
        ));
    }
    let world = generation_world(cache, cfg)?;
    let mut env = Env::new(Arc::clone(&world), pool.to_vec(), seed);
    let mut demos = Vec::with_capacity(stored.trajectories.len());
    for (k, t) in stored.trajectories.iter().enumerate() {
        let bad = |why: String| format!("{f}: trajectory {k} ({} from position {} heading {}): {why}", t.scene, t.start_pos, t.start_heading);
        let scene = world.scene_index(&t.scene).filter(|i| pool.contains(i)).ok_or_else(|| bad("the scene is not one of the training scenes".into()))?;
        let s = &world.scenes[scene];
        if t.start_pos as usize >= s.space.num_positions() || t.start_heading >= s.space.headings {
            return Err(bad(format!("the start pose is outside the scene ({} positions, {} headings)", s.space.num_positions(), s.space.headings)));
        }
        if t.samples.is_empty() || t.samples.last().map(|&(_, a)| a) != Some(0) {
            return Err(bad("the trajectory does not end with Stop".into()));
        }
        let mut acts = Vec::with_capacity(t.samples.len());
        for (i, &(step, a)) in t.samples.iter().enumerate() {
            if step as usize != i {
                return Err(bad(format!("sample {i} has step index {step}")));
            }
            if a >= 16 {
                return Err(bad(format!("step {i}: action {a} is not an SH16 action")));
            }
            if a == 0 && i + 1 != t.samples.len() {
                return Err(bad(format!("step {i}: Stop before the last step")));
            }
            acts.push(a as i64);
        }
        let o = replay(&mut env, scene, (t.start_pos, t.start_heading), &acts).map_err(bad)?;
        demos.push(Demo { scene, start: (t.start_pos, t.start_heading), obs: o, actions: acts, coverage: t.coverage, ending: t.ending });
    }
    let samples: usize = demos.iter().map(|d| d.actions.len()).sum();
    if demos.is_empty() || stored.stats.trajectories != demos.len() || stored.stats.samples != samples {
        return Err(format!(
            "{f}: the IL dataset's statistics ({} trajectories, {} samples) do not match its {} trajectories of {samples} samples",
            stored.stats.trajectories,
            stored.stats.samples,
            demos.len()
        ));
    }
    Ok(Dataset { demos, stats: stored.stats })
}

/// Header checks and decoding of a stored dataset's bytes.
fn decode_dataset(bytes: &[u8]) -> Result<StoredDataset, String> {
    if bytes.len() < DATASET_MAGIC.len() || bytes[..DATASET_MAGIC.len()] != DATASET_MAGIC {
        return Err(format!("not an essg IL dataset (the file does not start with {:?})", String::from_utf8_lossy(&DATASET_MAGIC)));
    }
    if bytes.len() < HEADER_LEN {
        return Err(format!("truncated IL dataset: {} bytes, shorter than the {HEADER_LEN}-byte header", bytes.len()));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != DATASET_VERSION {
        return Err(format!("IL dataset format version {version}, this build reads version {DATASET_VERSION}: delete the file to regenerate it"));
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let body = &bytes[HEADER_LEN..];
    if (body.len() as u64) < len {
        return Err(format!("truncated IL dataset: the header announces {len} body bytes, the file holds {}", body.len()));
    }
    if body.len() as u64 != len {
        return Err(format!("corrupted IL dataset: the header announces {len} body bytes, the file holds {}", body.len()));
    }
    if blake3::hash(body).as_bytes() != &bytes[20..HEADER_LEN] {
        return Err("corrupted IL dataset: the BLAKE3 checksum of the body does not match the header".into());
    }
    rmp_serde::from_slice(body).map_err(|e| format!("corrupted IL dataset: the body does not decode: {e}"))
}

/// Inverse-frequency class weights, mean 1 over the classes present, capped at 10.
pub fn class_weights(counts: &[usize]) -> Vec<f32> {
    let present = counts.iter().filter(|&&c| c > 0).count().max(1) as f32;
    let total: usize = counts.iter().sum();
    let raw: Vec<f32> = counts.iter().map(|&c| if c == 0 { 0.0 } else { total as f32 / (present * c as f32) }).collect();
    raw.iter().map(|w| w.min(10.0)).collect()
}

/// Recomputes every demonstration's stagnation inputs with the network's current GSSG
/// encoder (the rollout's rule: `Delta = 1` at the episode start).
pub fn refresh_stagnation(net: &PolicyNet, demos: &mut [Demo], cache: &Cache, needs: VisualNeeds, p: &StagnationParams) -> Result<(), String> {
    tch::no_grad(|| {
        let mut i = 0;
        while i < demos.len() {
            // A group of whole demonstrations, about 512 steps.
            let mut j = i;
            let mut rows = 0;
            while j < demos.len() && (rows == 0 || rows + demos[j].obs.len() <= 512) {
                rows += demos[j].obs.len();
                j += 1;
            }
            let refs: Vec<&StepObs> = demos[i..j].iter().flat_map(|d| d.obs.iter()).collect();
            let ot = ObsTensors::build(&refs, cache, needs, net.device).map_err(|e| e.to_string())?;
            let enc = net.encode(&ot)?;
            let dim = enc.gssg.size()[1] as usize;
            let g: Vec<f32> = Vec::try_from(enc.gssg.to_device(Device::Cpu).flatten(0, -1)).map_err(|e: tch::TchError| e.to_string())?;
            let mut r = 0;
            for d in &mut demos[i..j] {
                let mut tr = Stagnation::default();
                for k in 0..d.obs.len() {
                    let delta = (k > 0).then(|| embedding_change(&g[(r + k - 1) * dim..(r + k) * dim], &g[(r + k) * dim..(r + k + 1) * dim]));
                    d.obs[k].stagnation = tr.update(p, delta);
                }
                r += d.obs.len();
            }
            i = j;
        }
        Ok(())
    })
}

/// Loss and accuracies over a set of windows.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BcStats {
    pub loss: f64,
    pub accuracy: f64,
    /// Mean per-class recall over the actions present (chance: 1 / classes present).
    pub balanced_accuracy: f64,
    pub samples: usize,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct EpochStats {
    pub epoch: u32,
    pub loss: f64,
    pub accuracy: f64,
    pub steps: usize,
    pub seconds: f64,
}

struct Batch {
    obs: ObsTensors,
    starts: Tensor,
    targets: Tensor,
    t: i64,
    b: i64,
}

fn windows(demos: &[Demo], w: usize) -> Vec<(usize, usize)> {
    demos.iter().enumerate().flat_map(|(d, demo)| (0..demo.actions.len()).step_by(w).map(move |s| (d, s))).collect()
}

fn batch(demos: &[Demo], win: &[(usize, usize)], w: usize, cache: &Cache, needs: VisualNeeds, device: Device) -> Result<Batch, String> {
    let b = win.len();
    let mut refs = Vec::with_capacity(w * b);
    let mut targets = Vec::with_capacity(w * b);
    for k in 0..w {
        for &(d, s) in win {
            let demo = &demos[d];
            let i = s + k;
            if i < demo.actions.len() {
                refs.push(&demo.obs[i]);
                targets.push(demo.actions[i]);
            } else {
                refs.push(demo.obs.last().expect("demos are not empty"));
                targets.push(-100);
            }
        }
    }
    let obs = ObsTensors::build(&refs, cache, needs, device).map_err(|e| e.to_string())?;
    let starts: Vec<i64> = (0..w * b).map(|r| (r < b) as i64).collect();
    Ok(Batch { obs, starts: Tensor::from_slice(&starts).to_device(device), targets: Tensor::from_slice(&targets).to_device(device), t: w as i64, b: b as i64 })
}

fn forward(net: &PolicyNet, bt: &Batch) -> Result<Tensor, String> {
    let enc = net.encode(&bt.obs)?;
    let (out, _) = net.core(&enc, &bt.obs.stagnation, &bt.starts, bt.t, bt.b, &net.zero_state(bt.b));
    Ok(out.logits[0].shallow_clone())
}

fn ce(logits: &Tensor, targets: &Tensor, weights: Option<&Tensor>) -> Tensor {
    logits.cross_entropy_loss::<&Tensor>(targets, weights, Reduction::Mean, -100, 0.0)
}

/// Loss and accuracies of the network on all windows (no gradient).
pub fn evaluate(net: &PolicyNet, demos: &[Demo], cache: &Cache, needs: VisualNeeds, w: usize, bsz: usize, weights: Option<&Tensor>) -> Result<BcStats, String> {
    tch::no_grad(|| {
        let win = windows(demos, w);
        let mut hit = [0usize; 16];
        let mut count = [0usize; 16];
        let (mut loss, mut n) = (0.0, 0usize);
        for chunk in win.chunks(bsz.max(1)) {
            let bt = batch(demos, chunk, w, cache, needs, net.device)?;
            let logits = forward(net, &bt)?;
            let valid = bt.targets.ge(0).to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]) as usize;
            loss += ce(&logits, &bt.targets, weights).double_value(&[]) * valid as f64;
            n += valid;
            let pred: Vec<i64> = Vec::try_from(logits.argmax(-1, false).to_device(Device::Cpu)).map_err(|e: tch::TchError| e.to_string())?;
            let tg: Vec<i64> = Vec::try_from(bt.targets.to_device(Device::Cpu)).map_err(|e: tch::TchError| e.to_string())?;
            for (p, t) in pred.iter().zip(&tg) {
                if *t >= 0 {
                    count[*t as usize] += 1;
                    hit[*t as usize] += (p == t) as usize;
                }
            }
        }
        let present: Vec<usize> = (0..16).filter(|&c| count[c] > 0).collect();
        Ok(BcStats {
            loss: loss / n.max(1) as f64,
            accuracy: hit.iter().sum::<usize>() as f64 / n.max(1) as f64,
            balanced_accuracy: present.iter().map(|&c| hit[c] as f64 / count[c] as f64).sum::<f64>() / present.len().max(1) as f64,
            samples: n,
        })
    })
}

/// Behaviour cloning of `net` (variables `vs`) on the demonstrations; `log` gets a line per epoch.
#[allow(clippy::too_many_arguments)]
pub fn behaviour_cloning(
    net: &PolicyNet,
    vs: &VarStore,
    demos: &mut [Demo],
    cache: &Cache,
    needs: VisualNeeds,
    cfg: &ImitationConfig,
    stag: &StagnationParams,
    weights: Option<&Tensor>,
    seed: u64,
    log: &mut dyn FnMut(&EpochStats),
) -> Result<Vec<EpochStats>, String> {
    let mut adam = Adam::new(vs, cfg.lr);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out = Vec::new();
    for epoch in 0..cfg.epochs {
        let t0 = Instant::now();
        refresh_stagnation(net, demos, cache, needs, stag)?;
        let mut win = windows(demos, cfg.window);
        win.shuffle(&mut rng);
        let (mut loss_sum, mut hit, mut n, mut steps) = (0.0, 0i64, 0i64, 0usize);
        for chunk in win.chunks(cfg.batch) {
            let bt = batch(demos, chunk, cfg.window, cache, needs, net.device)?;
            let logits = forward(net, &bt)?;
            let loss = ce(&logits, &bt.targets, weights);
            Adam::zero_grad(vs);
            loss.backward();
            adam.step(vs, cfg.max_grad_norm);
            let valid = bt.targets.ge(0);
            let v = valid.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
            loss_sum += loss.double_value(&[]) * v as f64;
            hit += (logits.argmax(-1, false).eq_tensor(&bt.targets).logical_and(&valid)).to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
            n += v;
            steps += 1;
        }
        let e = EpochStats { epoch, loss: loss_sum / n.max(1) as f64, accuracy: hit as f64 / n.max(1) as f64, steps, seconds: t0.elapsed().as_secs_f64() };
        log(&e);
        out.push(e);
    }
    refresh_stagnation(net, demos, cache, needs, stag)?;
    Ok(out)
}

/// Whether a variable belongs to the encoders (everything that builds the state vector).
pub fn is_encoder_variable(name: &str) -> bool {
    const PREFIXES: [&str; 6] = ["rgb.", "depth.", "action.", "stagnation.", "lssg.", "gssg."];
    PREFIXES.iter().any(|p| name.starts_with(p))
}

/// Copies the encoder tensors of `src` into `dst` (same network config); returns the names
/// copied. The other variables of `dst` are left as they are.
pub fn keep_encoder(dst: &VarStore, src: &VarStore) -> Result<Vec<String>, String> {
    let from = src.variables();
    let mut names = Vec::new();
    tch::no_grad(|| -> Result<(), String> {
        for (name, mut t) in dst.variables() {
            if !is_encoder_variable(&name) {
                continue;
            }
            let s = from.get(&name).ok_or_else(|| format!("the pretrained network lacks {name}"))?;
            if s.size() != t.size() {
                return Err(format!("{name}: pretrained shape {:?}, the network's {:?}", s.size(), t.size()));
            }
            t.copy_(&s.to_device(t.device()));
            names.push(name);
        }
        Ok(())
    })?;
    names.sort();
    Ok(names)
}

/// What the pretraining did (written to `imitation.json`, summarised in checkpoints).
#[derive(Clone, Debug, Serialize)]
pub struct ImitationReport {
    pub generation: GenerationStats,
    /// The stored dataset file, if any.
    pub dataset: Option<String>,
    /// Whether the dataset was loaded from that file rather than generated.
    pub dataset_loaded: bool,
    pub class_weights: Vec<f32>,
    /// Before training, on the whole dataset.
    pub initial: BcStats,
    pub epochs: Vec<EpochStats>,
    /// After training, on the whole dataset.
    pub r#final: BcStats,
    /// Share of the most frequent expert action (plain accuracy of a constant guess).
    pub majority_share: f64,
    pub encoder_tensors_kept: usize,
    pub other_tensors_reset: usize,
    pub seconds: f64,
}

impl ImitationReport {
    /// The compact record a checkpoint keeps.
    pub fn summary(&self) -> serde_json::Value {
        serde_json::json!({
            "done": true,
            "trajectories": self.generation.trajectories,
            "samples": self.generation.samples,
            "mean_coverage": self.generation.mean_coverage,
            "final_loss": self.r#final.loss,
            "final_accuracy": self.r#final.accuracy,
            "final_balanced_accuracy": self.r#final.balanced_accuracy,
            "epochs": self.epochs.len(),
        })
    }
}

/// The seed of the dataset's start poses.
pub fn dataset_seed(cfg: &RunConfig) -> u64 {
    cfg.train.seed ^ 0x1a1a_5eed
}

/// The dataset of the pretraining: loaded from `path` when that file exists (it must match
/// the cache and the generation parameters), else generated and, with a `path`, written
/// there. Returns the dataset and whether it was loaded.
pub fn obtain_dataset(cfg: &RunConfig, cache: &Cache, pool: &[usize], path: Option<&Path>, log: &mut dyn FnMut(&str)) -> Result<(Dataset, bool), String> {
    let seed = dataset_seed(cfg);
    if let Some(p) = path.filter(|p| p.exists()) {
        let t0 = Instant::now();
        let data = load_dataset(p, cache, cfg, pool, seed)?;
        let bytes = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        log(&format!(
            "imitation: loaded the stored dataset {} ({} bytes): {} trajectories, {} samples, observations replayed in {:.3} s (not regenerated)",
            p.display(),
            bytes,
            data.stats.trajectories,
            data.stats.samples,
            t0.elapsed().as_secs_f64()
        ));
        return Ok((data, true));
    }
    let data = generate(cache, cfg, pool, seed)?;
    let g = &data.stats;
    log(&format!(
        "imitation: generated {} expert trajectories on {} scenes ({} attempts, {} rejected), {} samples, length {:.1}, node recall {:.3} (min {:.3}, coverable {:.3}), {:.1} s",
        g.trajectories, g.scenes, g.attempts, g.rejected, g.samples, g.mean_length, g.mean_coverage, g.min_coverage, g.mean_coverable, g.seconds
    ));
    if let Some(p) = path {
        let bytes = write_dataset(p, &data, cache, cfg, pool, seed)?;
        log(&format!("imitation: wrote the dataset to {} ({bytes} bytes)", p.display()));
    }
    Ok((data, false))
}

/// The whole pretraining: dataset on `pool` (`obtain_dataset` with the file `dataset`),
/// behaviour cloning of a copy of the network in `target` (a fresh copy of its current
/// weights), then the encoder tensors copied back into `target`. Returns the report and the
/// behaviour-cloned variables.
#[allow(clippy::too_many_arguments)]
pub fn pretrain(
    cfg: &RunConfig,
    cache: &Cache,
    pool: &[usize],
    dataset: Option<&Path>,
    target: &VarStore,
    feature_dim: i64,
    needs: VisualNeeds,
    device: Device,
    log: &mut dyn FnMut(&str),
) -> Result<(ImitationReport, VarStore), String> {
    let t0 = Instant::now();
    let il = &cfg.imitation;
    let seed = dataset_seed(cfg);
    let (mut data, loaded) = obtain_dataset(cfg, cache, pool, dataset, log)?;
    let mut bc_vs = VarStore::new(device);
    let net = PolicyNet::new(&bc_vs.root(), &cfg.net(), cfg.env.action_space, feature_dim);
    bc_vs.copy(target).map_err(|e| format!("imitation: copying the initial weights: {e}"))?;
    let cw = class_weights(&data.stats.class_counts);
    let wt = il.class_weighting.then(|| Tensor::from_slice(&cw).to_device(device));
    refresh_stagnation(&net, &mut data.demos, cache, needs, &cfg.env.stagnation)?;
    let initial = evaluate(&net, &data.demos, cache, needs, il.window, il.batch, wt.as_ref())?;
    log(&format!("imitation: before training loss {:.4}, accuracy {:.3}, balanced accuracy {:.3}", initial.loss, initial.accuracy, initial.balanced_accuracy));
    let epochs = behaviour_cloning(&net, &bc_vs, &mut data.demos, cache, needs, il, &cfg.env.stagnation, wt.as_ref(), seed ^ 0xbc, &mut |e| {
        log(&format!("imitation: epoch {:>3} | loss {:.4} | accuracy {:.3} | {} steps | {:.1} s", e.epoch, e.loss, e.accuracy, e.steps, e.seconds))
    })?;
    let fin = evaluate(&net, &data.demos, cache, needs, il.window, il.batch, wt.as_ref())?;
    let total: usize = data.stats.class_counts.iter().sum();
    let majority_share = *data.stats.class_counts.iter().max().unwrap_or(&0) as f64 / total.max(1) as f64;
    log(&format!(
        "imitation: after {} epochs loss {:.4}, accuracy {:.3} (majority action {:.3}), balanced accuracy {:.3} (chance {:.3})",
        epochs.len(),
        fin.loss,
        fin.accuracy,
        majority_share,
        fin.balanced_accuracy,
        1.0 / data.stats.class_counts.iter().filter(|&&c| c > 0).count().max(1) as f64
    ));
    let kept = keep_encoder(target, &bc_vs)?;
    let others = target.variables().len() - kept.len();
    log(&format!("imitation: kept {} encoder tensors; core, heads, value and collision ({} tensors) stay at their initialisation", kept.len(), others));
    let report = ImitationReport {
        generation: data.stats,
        dataset: dataset.map(|p| p.display().to_string()),
        dataset_loaded: loaded,
        class_weights: cw,
        initial,
        epochs,
        r#final: fin,
        majority_share,
        encoder_tensors_kept: kept.len(),
        other_tensors_reset: others,
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok((report, bc_vs))
}
