//! The imitation dataset: expert SH16 tours on the training scenes replayed into the
//! observations the policy sees, and its stored file (header with magic, version and BLAKE3
//! of the body; MessagePack body; actions only, observations rebuilt by replay), refused
//! with the reason when foreign, truncated, corrupted, or made on another cache or with
//! other parameters. See the module header of `imitation` for the rules.

use crate::config::{ImitationConfig, RunConfig};
use crate::error::TrainError;
use essg_net::StepObs;
use essg_sim::actions::{Action, ActionSpace};
use essg_sim::cache::Cache;
use essg_sim::env::{Env, World};
use essg_sim::graph::GraphParams;
use essg_sim::kinematics::KinematicsMode;
use essg_sim::obs;
use essg_sim::plan::expert::{sample_start, Ending, Expert, ExpertConfig};
use essg_sim::plan::{EgoEnv, EgoWorld};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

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
fn generation_world(cache: &Cache, cfg: &RunConfig) -> Result<Arc<World>, TrainError> {
    let env_cfg = essg_sim::env::EnvConfig { max_steps: cfg.imitation.max_steps.max(cfg.env.max_steps), ..cfg.env.clone() };
    Ok(World::new(cache, env_cfg)?)
}

/// The observations the policy sees before each of the SH16 `actions`, taken from `start`
/// in `scene` (the recording of `generate` and the replay of a stored dataset).
fn replay(env: &mut EgoEnv, scene: usize, start: (u32, u16), actions: &[i64]) -> Result<Vec<StepObs>, TrainError> {
    env.reset_to(scene, start.0, start.1);
    let mut o = Vec::with_capacity(actions.len());
    for (i, &a) in actions.iter().enumerate() {
        o.push(obs::observe(env));
        env.step(Action::Single(a as u16)).map_err(|e| format!("step {i}: {e}"))?;
    }
    Ok(o)
}

/// Expert demonstrations on the scenes of `pool` (indices of the cache's scenes).
pub fn generate(cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Dataset, TrainError> {
    let il = &cfg.imitation;
    if cfg.env.action_space != ActionSpace::Sh16 {
        return Err("imitation: the expert produces SH16 trajectories; set env.action_space = \"sh16\"".into());
    }
    let t0 = Instant::now();
    let world = generation_world(cache, cfg)?;
    let mut expert = Expert::new(Arc::clone(&world), il.expert())?;
    let mut env = Env::new(Arc::clone(&world), pool.to_vec(), seed);
    // The expert plans on the env alone; the observations are recorded with the layers on top.
    let mut recorder = EgoEnv::new(&EgoWorld::new(Arc::clone(&world))?, pool.to_vec(), seed);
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
            let o = replay(&mut recorder, scene, (p, h), &acts)?;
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
        return Err(TrainError::mismatch(format!("imitation: the expert produced no accepted trajectory in {} attempts", st.attempts)));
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
pub fn generation_params(cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<GenerationParams, TrainError> {
    let il = &cfg.imitation;
    let scenes = pool
        .iter()
        .map(|&i| {
            cache.scenes.get(i).map(|s| s.name().to_string()).ok_or_else(|| format!("imitation: scene index {i} is not in the cache"))
        })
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
pub fn encode_dataset(data: &Dataset, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Vec<u8>, TrainError> {
    let params = generation_params(cache, cfg, pool, seed)?;
    let trajectories = data
        .demos
        .iter()
        .map(|d| {
            let scene = cache
                .scenes
                .get(d.scene)
                .ok_or_else(|| format!("imitation: demo scene index {} is not in the cache", d.scene))?
                .name()
                .to_string();
            let samples = d
                .actions
                .iter()
                .enumerate()
                .map(|(t, &a)| {
                    u8::try_from(a)
                        .ok()
                        .filter(|&a| a < 16)
                        .map(|a| (t as u32, a))
                        .ok_or_else(|| format!("imitation: action {a} is not an SH16 action"))
                })
                .collect::<Result<_, _>>()?;
            Ok(StoredTrajectory { scene, start_pos: d.start.0, start_heading: d.start.1, ending: d.ending, coverage: d.coverage, samples })
        })
        .collect::<Result<_, TrainError>>()?;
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
pub fn write_dataset(path: &Path, data: &Dataset, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<u64, TrainError> {
    let bytes = encode_dataset(data, cache, cfg, pool, seed)?;
    let io = |what: &str, e: std::io::Error| TrainError::file(path, format!("{what}: {e}"));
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
pub fn load_dataset(path: &Path, cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Dataset, TrainError> {
    let f = path.display();
    let bytes = std::fs::read(path).map_err(|e| format!("{f}: cannot read the IL dataset: {e}"))?;
    let stored = decode_dataset(&bytes).map_err(|e| format!("{f}: {e}"))?;
    if stored.cache_hash != cache.meta.content_hash {
        return Err(TrainError::mismatch(format!(
            "{f}: the IL dataset was generated on another env cache (content hash {}), the run's cache {} has content hash {}: delete the file or set imitation.dataset to regenerate",
            stored.cache_hash,
            cache.path.display(),
            cache.meta.content_hash
        )));
    }
    let want = generation_params(cache, cfg, pool, seed)?;
    if stored.params != want {
        let json = |v: &GenerationParams| serde_json::to_value(v).map_err(|e| e.to_string());
        let (a, b) = (json(&stored.params)?, json(&want)?);
        let mut diff = Vec::new();
        json_diff("", &a, &b, &mut diff);
        if diff.is_empty() {
            diff.push("the parameters differ".into());
        }
        return Err(TrainError::mismatch(format!(
            "{f}: the IL dataset was generated with other parameters ({}): delete the file or set imitation.dataset to regenerate",
            diff.join("; ")
        )));
    }
    let world = generation_world(cache, cfg)?;
    let mut env = EgoEnv::new(&EgoWorld::new(Arc::clone(&world))?, pool.to_vec(), seed);
    let mut demos = Vec::with_capacity(stored.trajectories.len());
    for (k, t) in stored.trajectories.iter().enumerate() {
        let bad = |why: String| {
            TrainError::mismatch(format!(
                "{f}: trajectory {k} ({} from position {} heading {}): {why}",
                t.scene, t.start_pos, t.start_heading
            ))
        };
        let scene = world
            .scene_index(&t.scene)
            .filter(|i| pool.contains(i))
            .ok_or_else(|| bad("the scene is not one of the training scenes".into()))?;
        let s = &world.scenes[scene];
        if t.start_pos as usize >= s.space.num_positions() || t.start_heading >= s.space.headings {
            return Err(bad(format!(
                "the start pose is outside the scene ({} positions, {} headings)",
                s.space.num_positions(),
                s.space.headings
            )));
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
        let o = replay(&mut env, scene, (t.start_pos, t.start_heading), &acts).map_err(|e| bad(e.to_string()))?;
        demos.push(Demo { scene, start: (t.start_pos, t.start_heading), obs: o, actions: acts, coverage: t.coverage, ending: t.ending });
    }
    let samples: usize = demos.iter().map(|d| d.actions.len()).sum();
    if demos.is_empty() || stored.stats.trajectories != demos.len() || stored.stats.samples != samples {
        return Err(TrainError::mismatch(format!(
            "{f}: the IL dataset's statistics ({} trajectories, {} samples) do not match its {} trajectories of {samples} samples",
            stored.stats.trajectories,
            stored.stats.samples,
            demos.len()
        )));
    }
    Ok(Dataset { demos, stats: stored.stats })
}

/// Header checks and decoding of a stored dataset's bytes.
fn decode_dataset(bytes: &[u8]) -> Result<StoredDataset, TrainError> {
    if bytes.len() < DATASET_MAGIC.len() || bytes[..DATASET_MAGIC.len()] != DATASET_MAGIC {
        return Err(TrainError::mismatch(format!(
            "not an essg IL dataset (the file does not start with {:?})",
            String::from_utf8_lossy(&DATASET_MAGIC)
        )));
    }
    if bytes.len() < HEADER_LEN {
        return Err(TrainError::mismatch(format!(
            "truncated IL dataset: {} bytes, shorter than the {HEADER_LEN}-byte header",
            bytes.len()
        )));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != DATASET_VERSION {
        return Err(TrainError::mismatch(format!(
            "IL dataset format version {version}, this build reads version {DATASET_VERSION}: delete the file to regenerate it"
        )));
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let body = &bytes[HEADER_LEN..];
    if (body.len() as u64) < len {
        return Err(TrainError::mismatch(format!(
            "truncated IL dataset: the header announces {len} body bytes, the file holds {}",
            body.len()
        )));
    }
    if body.len() as u64 != len {
        return Err(TrainError::mismatch(format!(
            "corrupted IL dataset: the header announces {len} body bytes, the file holds {}",
            body.len()
        )));
    }
    if blake3::hash(body).as_bytes() != &bytes[20..HEADER_LEN] {
        return Err("corrupted IL dataset: the BLAKE3 checksum of the body does not match the header".into());
    }
    Ok(rmp_serde::from_slice(body).map_err(|e| format!("corrupted IL dataset: the body does not decode: {e}"))?)
}
