//! essg-learner: one training run. It prepares the cache, builds the policy network, steps
//! local actors for one block (32 envs x 60 steps by default), runs the PPO or REINFORCE
//! update, advances the curriculum, logs metrics (CSV and TensorBoard), evaluates on the
//! held-out scenes and writes checkpoints, until the configured budget is spent. `--resume`
//! continues a run from its last checkpoint exactly. With `distributed.actors = "remote"`
//! the experience comes from `essg-actor` processes over Zenoh instead (`remote`), and the
//! weights are broadcast after every update.

pub mod adam;
pub mod block_metrics;
pub mod checkpoint;
pub mod child;
pub mod config;
pub mod curriculum;
pub mod error;
pub mod eval;
pub mod imitation;
pub mod metrics;
pub mod overlay;
pub mod park;
pub mod remote;
pub mod runlock;
pub use essg_net::rollout;
pub mod sweep;
pub mod tune;
pub mod updates;

use anyhow::{bail, Context, Result};
use clap::Parser;
use config::{ActorsMode, Algorithm, RunConfig};
use curriculum::{BlockStats, Curriculum};
use essg_net::{visual_needs, PolicyNet};
use essg_sim::actions::StageMask;
use essg_sim::cache::{Cache, CacheParams};
use essg_sim::durable::{self, kill_point};
use essg_sim::env::{EpisodeStats, World};
use essg_sim::eval::{format_table, TableRow};
use essg_sim::plan::EgoWorld;
use essg_sim::sources::{self, SceneSource};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use tch::{nn, Device};

#[derive(Parser, Debug)]
#[command(
    name = "essg-learner",
    version,
    about = "Train an ESSG navigation policy (PPO or REINFORCE) from a config",
    args_conflicts_with_subcommands = true
)]
pub struct LearnerArgs {
    #[command(subcommand)]
    pub command: Option<LearnerCommand>,
    /// Run config (configs/*.toml). With --resume the run folder's own config is used.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder: resolved config, metrics, checkpoints, evaluations.
    #[arg(long, default_value = "runs/run")]
    pub run_dir: PathBuf,
    /// Continue the run in --run-dir from its latest intact checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Continue the run in --run-dir when it has a checkpoint, else start it from --config
    /// (for schedulers and `docker-compose up` run again on the same folder).
    #[arg(long, conflicts_with = "resume")]
    pub resume_or_start: bool,
    /// With --resume or --eval-only: this checkpoint (a folder of RUN/checkpoints/, e.g.
    /// ckpt-000010) instead of the latest intact one.
    #[arg(long)]
    pub resume_from: Option<String>,
    /// Only evaluate the latest checkpoint of --run-dir on the held-out scenes.
    #[arg(long)]
    pub eval_only: bool,
    /// Episodes per held-out scene with --eval-only (the paper's final table uses 30).
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// With --eval-only: argmax actions (`train.eval_deterministic`) instead of sampling.
    #[arg(long)]
    pub greedy: bool,
    /// With --eval-only: the most Node Recall the policy's own walks would give if each
    /// episode were ended by Stop where it pays, within this mean length (steps), and with
    /// every episode ended as this step (`essg_sim::plan::stopping`).
    #[arg(long)]
    pub stop_bound: Option<f64>,
    /// With --eval-only: write each episode's Node Recall after every step to this file, one
    /// JSON line per episode (`essg_sim::plan::stopping::write_curves`).
    #[arg(long)]
    pub curves: Option<PathBuf>,
    /// With --curves: each line also holds, per state, what an explorer replaying the
    /// episode reads there (`essg_sim::plan::stopping::replay_signals`; the teacher's frontier
    /// weight and look-ahead, the config's frontier).
    #[arg(long, requires = "curves")]
    pub stop_signals: bool,
    /// With --eval-only: evaluate on these scenes instead of `data.eval_scenes`; each must be
    /// a training scene (`data.train_scenes`): the policy's training walks, to choose or fit
    /// a Stop on (`--curves`) without reading the held-out ones.
    #[arg(long)]
    pub scenes: Option<String>,
    /// Override the config's block budget.
    #[arg(long)]
    pub blocks: Option<u64>,
    /// Train for this many seconds of block time (collection and updates) instead of the
    /// config's budget (with --blocks too: whichever comes first).
    #[arg(long)]
    pub seconds: Option<u64>,
    /// `cpu` or `cuda` (falls back to the CPU with a warning when CUDA cannot be loaded).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Override `distributed.actors`: `local` (in-process) or `remote` (essg-actor over Zenoh).
    #[arg(long)]
    pub actors: Option<String>,
    /// Override `distributed.spawn_actors`: essg-actor processes to start on this host.
    #[arg(long)]
    pub spawn_actors: Option<usize>,
    /// Connection flags (override `distributed.transport`); with --status, --connect names
    /// the learner or router to ask.
    #[command(flatten)]
    pub transport: essg_proto::transport::ConnectArgs,
    /// Override `distributed.run_id`.
    #[arg(long)]
    pub run_id: Option<essg_proto::keys::RunId>,
    /// Override `distributed.synchronous`: `sync` or `async`.
    #[arg(long)]
    pub sync_mode: Option<String>,
    /// Override `train.threads` (libtorch intra-op threads of the learner; with remote actors
    /// on the same host leave them their cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the status of the running learner of --run-id (reached through --connect) as JSON and exit.
    #[arg(long)]
    pub status: bool,
}

#[derive(clap::Subcommand, Debug)]
pub enum LearnerCommand {
    /// The paper's scenario table: every scenario x seed as a run folder (resumable), each
    /// run's final held-out evaluation, results.md / results.json with 95 % intervals over
    /// seeds beside the paper's figures, and the curves and path-length figures.
    Sweep(sweep::SweepArgs),
    /// The paper's hyperparameter search: TPE over a categorical space (configs/tune/), the
    /// paper's objective J per block, median or percentile pruning, a study folder that
    /// resumes after a kill, the trials table and figure, and the best config.
    Tune(tune::TuneArgs),
    /// Print a run config merged over its bases (`base = "other.toml"`) and validated: the
    /// config.toml a run folder would get from it (before command-line overrides).
    Config {
        /// The run config to resolve.
        file: PathBuf,
    },
}

/// Loads libtorch's CUDA library (dropped by `--as-needed` linking) and picks the device.
pub fn select_device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" => {
            let lib = std::ffi::CString::new("libtorch_cuda.so").unwrap();
            // SAFETY: dlopen with a valid C string; the handle is kept for the process lifetime.
            let h = unsafe { libc::dlopen(lib.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
            if h.is_null() || !tch::Cuda::is_available() {
                eprintln!("essg-learner: warning: CUDA requested but libtorch_cuda.so or a GPU is not available; using the CPU");
                Ok(Device::Cpu)
            } else {
                Ok(Device::Cuda(0))
            }
        }
        other => bail!("unknown device {other:?} (cpu or cuda)"),
    }
}

pub use block_metrics::{BlockMetrics, METRICS};

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

fn block_stats(eps: &[EpisodeStats]) -> Option<BlockStats> {
    (!eps.is_empty()).then(|| BlockStats {
        score: mean(eps.iter().map(|e| e.node_recall as f64)),
        episode_return: mean(eps.iter().map(|e| e.episode_return as f64)),
        episode_length: mean(eps.iter().map(|e| e.length as f64)),
    })
}

/// Opens the run's cache, building it first when it does not exist.
pub fn prepare_cache(cfg: &RunConfig) -> Result<Cache> {
    let d = &cfg.data;
    let mut params =
        CacheParams::preset(&d.cache_preset).with_context(|| format!("data.cache_preset {:?}: use paper or small", d.cache_preset))?;
    if let Some(s) = d.image_size {
        params.image_size = s;
    }
    let source = if d.procgen > 0 {
        SceneSource::Procedural { count: d.procgen }
    } else {
        SceneSource::Layouts { dir: d.kitchens.clone(), scenes: d.scenes.clone(), procedural: d.train_procgen }
    };
    if !d.cache.exists() && d.procgen == 0 && d.kitchens.as_os_str().is_empty() {
        bail!("cache {} does not exist and data.kitchens is empty: name the layout folder to build it from (or data.procgen for procedural kitchens)", d.cache.display());
    }
    let progress = |p: essg_sim::cache::Progress| {
        if let essg_sim::cache::Progress::Scene { index, name, poses } = p {
            eprintln!("building cache {}: scene {} ({name}, {poses} poses)", d.cache.display(), index + 1);
        }
    };
    // SIGTERM during the build stops it and removes its partial files.
    let stop = essg_proto::signal::stop_flag();
    let cache = sources::open_or_build(&d.cache, &params, &source, &progress, Some(&stop))
        .with_context(|| format!("cache {}", d.cache.display()))?;
    check_cache_params(&cache.meta.params, &params, cfg).with_context(|| format!("cache {}", d.cache.display()))?;
    Ok(cache)
}

/// An existing cache must have the images and lattice the config expects.
fn check_cache_params(have: &CacheParams, want: &CacheParams, cfg: &RunConfig) -> Result<()> {
    let d = &cfg.data;
    let l =
        |p: &CacheParams| format!("{} px images, a {} m lattice with {} headings", p.image_size, p.lattice.resolution, p.lattice.headings);
    if have.image_size != want.image_size
        || have.lattice.resolution != want.lattice.resolution
        || have.lattice.headings != want.lattice.headings
    {
        bail!(
            "it holds {} but the config expects {} (data.cache_preset = {:?}{}): point data.cache at a cache built for this config, delete this one to rebuild it{}",
            l(have),
            l(want),
            d.cache_preset,
            d.image_size.map_or(String::new(), |s| format!(", data.image_size = {s}")),
            if have.lattice.resolution == want.lattice.resolution && have.lattice.headings == want.lattice.headings { format!(", or set data.image_size = {}", have.image_size) } else { String::new() }
        );
    }
    Ok(())
}

fn scene_pool(world: &World, spec: &str, key: &str) -> Result<Vec<usize>> {
    let names = sources::parse_scene_list(spec).map_err(anyhow::Error::msg)?;
    names
        .iter()
        .map(|n| {
            world.scene_index(n).with_context(|| {
                format!(
                    "{key}: scene {n} is not in the cache (it holds {})",
                    world.scenes.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
                )
            })
        })
        .collect()
}

/// Everything of a run that lives in memory.
pub struct Trainer {
    pub cfg: RunConfig,
    pub cache: Cache,
    /// The run's environment over the cache, with the planners' and the observations' view
    /// of it.
    pub world: Arc<EgoWorld>,
    pub vs: nn::VarStore,
    pub net: PolicyNet,
    pub adam: adam::Adam,
    pub curriculum: Curriculum,
    /// The in-process actor (`distributed.actors = "local"`).
    pub actor: Option<rollout::Actor>,
    /// Remote actors over Zenoh (`distributed.actors = "remote"`).
    pub remote: Option<remote::Remote>,
    pub stop: Arc<AtomicBool>,
    /// A block was collected by this process (remote actors: `min_actors` gates the first).
    pub collected: bool,
    pub eval_pool: Vec<usize>,
    pub block: u64,
    pub env_steps: u64,
    pub seconds: f64,
    /// Env steps of the first block (see `budget_counts_steps`).
    pub full_block_steps: Option<u64>,
    /// Summary of the imitation pretraining once done (kept in checkpoints).
    pub imitation: Option<serde_json::Value>,
}

impl Trainer {
    /// A trainer; `run_dir` is where spawned actors log, `None` for evaluation only (no
    /// actors at all).
    pub fn new(cfg: RunConfig, device: Device, run_dir: Option<&Path>) -> Result<Trainer> {
        // Set either way: the setting is the process's, and an earlier trainer of this
        // process (a benchmark's, a test's) may have left another.
        let threads = match cfg.train.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        tch::set_num_threads(threads as i32);
        let cache = prepare_cache(&cfg)?;
        let world = EgoWorld::new(World::new(&cache, cfg.env.clone())?)?;
        let mut train_pool = scene_pool(&world, &cfg.data.train_scenes, "data.train_scenes")?;
        for i in 0..cfg.data.train_procgen as u64 {
            let n = essg_sim::procgen::proc_name(i);
            train_pool.push(world.scene_index(&n).with_context(|| {
                format!(
                    "data.train_procgen: {n} is not in the cache {} (delete it to rebuild it with the procedural kitchens)",
                    cfg.data.cache.display()
                )
            })?);
        }
        let eval_pool = scene_pool(&world, &cfg.data.eval_scenes, "data.eval_scenes")?;
        let netcfg = cfg.net();
        let rgb_cnn = netcfg.use_rgb && cache.meta.feature_dim == 0;
        if rgb_cnn && !cache.meta.params.stores_rgb() {
            bail!("{}: the cache stores neither RGB images nor backbone features", cache.path.display());
        }
        if netcfg.use_depth && !cache.meta.params.stores_depth() {
            bail!("net.use_depth: the cache {} stores no depth images", cache.path.display());
        }
        // Only the conv stacks the network runs must fit the cache's images.
        let stacks = [(rgb_cnn, "net.rgb_convs", &netcfg.rgb_convs), (netcfg.use_depth, "net.depth_convs", &netcfg.depth_convs)];
        for (_, k, convs) in stacks.into_iter().filter(|s| s.0) {
            if essg_net::NetConfig::conv_output(convs, cache.meta.params.image_size as i64) == 0 {
                bail!("{k}: the conv stack does not fit the cache's {} px images", cache.meta.params.image_size);
            }
        }
        tch::manual_seed(cfg.train.seed as i64);
        let vs = nn::VarStore::new(device);
        let net = PolicyNet::new(&vs.root(), &netcfg, cfg.env.action_space, cache.meta.feature_dim as i64);
        let lr = match cfg.train.algorithm {
            Algorithm::Ppo => cfg.ppo.lr,
            Algorithm::Reinforce => cfg.reinforce.lr,
        };
        let adam = adam::Adam::new(&vs, lr);
        let curriculum = Curriculum::new(cfg.curriculum.clone());
        let needs = visual_needs(&netcfg, &cache);
        let stop = essg_proto::signal::stop_flag();
        let (mut actor, mut remote) = (None, None);
        match (run_dir, cfg.distributed.actors) {
            (None, _) => {}
            (Some(_), ActorsMode::Local) => {
                let mut a = rollout::Actor::new(&world, train_pool, cfg.train.envs, cfg.train.seed, &net, needs);
                if cfg.teacher.enabled() {
                    a.teacher = Some(
                        rollout::Teacher::new(
                            cfg.env.action_space,
                            cfg.teacher.temperature as f32,
                            cfg.teacher.frontier(),
                            cfg.teacher.lookahead,
                            net.cfg.length_head,
                        )
                        .teaching_stop(cfg.teacher.stop)
                        .stopping(cfg.teacher.stop_rule()),
                    );
                }
                actor = Some(a);
            }
            (Some(dir), ActorsMode::Remote) => {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
                remote = Some(remote::Remote::start(&cfg, &cache, netcfg.core_layers, netcfg.core_hidden, dir, device, &stop)?);
            }
        }
        Ok(Trainer {
            cfg,
            cache,
            world,
            vs,
            net,
            adam,
            curriculum,
            actor,
            remote,
            stop,
            collected: false,
            eval_pool,
            block: 0,
            env_steps: 0,
            seconds: 0.0,
            full_block_steps: None,
            imitation: None,
        })
    }

    /// Restores the latest intact checkpoint of `run`.
    pub fn resume(&mut self, run: &Path) -> Result<()> {
        self.resume_from(run, None)
    }

    /// Restores checkpoint `name` of `run`, or the latest intact one.
    pub fn resume_from(&mut self, run: &Path, name: Option<&str>) -> Result<()> {
        let ck = match name {
            Some(n) => checkpoint::load_named(run, n),
            None => checkpoint::load_latest(run, &mut |w| eprintln!("essg-learner: warning: {w}")),
        }
        .map_err(anyhow::Error::msg)?;
        self.vs.load(&ck.weights).with_context(|| format!("loading {}", ck.weights.display()))?;
        let s = &ck.state;
        self.adam.restore(&ck.optim, s.adam_step).map_err(anyhow::Error::msg)?;
        self.curriculum = Curriculum::from_json(&s.curriculum).map_err(anyhow::Error::msg)?;
        if let Some(actor) = &mut self.actor {
            if ck.actor_state.is_empty() {
                bail!("the checkpoint holds no local actor state (it comes from a run with remote actors)");
            }
            actor.restore(&self.world, &ck.actor_state, &ck.actor).map_err(anyhow::Error::msg)?;
        }
        self.block = s.block + 1;
        self.env_steps = s.env_steps;
        self.seconds = s.seconds;
        // A checkpoint of an earlier version has no first-block size: the mean block so far.
        self.full_block_steps = s.full_block_steps.or((self.block > 0).then(|| s.env_steps / self.block));
        self.imitation = s.imitation.clone().filter(|v| !v.is_null());
        if let Some(r) = &self.remote {
            r.restore_dropped(&s.dropped_chunks)?;
        }
        Ok(())
    }

    pub fn save_checkpoint(&self, run: &Path, block: u64) -> Result<PathBuf> {
        let (actor_bytes, actor_t) = self.actor.as_ref().map(|a| a.snapshot()).unwrap_or_default();
        let (optim, step) = self.adam.state();
        let state = checkpoint::TrainerState {
            block,
            env_steps: self.env_steps,
            seconds: self.seconds,
            adam_step: step,
            curriculum: self.curriculum.to_json(),
            imitation: self.imitation.clone(),
            dropped_chunks: self.remote.as_ref().map(|r| r.dropped()).unwrap_or_default(),
            full_block_steps: self.full_block_steps,
        };
        let card = essg_net::stored::PolicyCard {
            env: self.cfg.env.clone(),
            net: self.net.cfg.clone(),
            stage: self.curriculum.stage(),
            block,
            cache: self.cfg.data.cache.clone(),
            eval_scenes: self.cfg.data.eval_scenes.clone(),
        };
        checkpoint::save(run, block, &state, &card, &|p| Ok(self.vs.save(p)?), &optim, &actor_t, &actor_bytes).map_err(anyhow::Error::from)
    }

    /// Indices of the training scenes (`data.train_scenes`) in the cache.
    pub fn train_pool(&self) -> Result<Vec<usize>> {
        scene_pool(&self.world, &self.cfg.data.train_scenes, "data.train_scenes")
    }

    /// Imitation pretraining (`[imitation]`): expert dataset on the training scenes,
    /// behaviour cloning, then the encoder weights copied into this trainer's network (the
    /// rest stays at its initialisation). Logs to the console and writes `imitation.json`
    /// into `run_dir` when given. The dataset is stored in `imitation.dataset`, else in
    /// `il-dataset.bin` in `run_dir`, and loaded instead of regenerated when that file
    /// exists. Returns the report and the behaviour-cloned weights.
    pub fn pretrain(&mut self, run_dir: Option<&Path>) -> Result<(imitation::ImitationReport, nn::VarStore)> {
        let pool = self.train_pool()?;
        let needs = visual_needs(&self.net.cfg, &self.cache);
        let dataset = imitation::dataset_path(&self.cfg.imitation, run_dir);
        let (report, bc) = imitation::pretrain(
            &self.cfg,
            &self.cache,
            &pool,
            dataset.as_deref(),
            &self.vs,
            self.cache.meta.feature_dim as i64,
            needs,
            self.net.device,
            &mut |l| eprintln!("{l}"),
        )
        .map_err(anyhow::Error::msg)?;
        if let Some(dir) = run_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let p = dir.join("imitation.json");
            std::fs::write(&p, serde_json::to_vec_pretty(&report)?).with_context(|| format!("writing {}", p.display()))?;
        }
        self.imitation = Some(report.summary());
        Ok((report, bc))
    }

    /// Evaluates on the held-out scenes.
    pub fn evaluate(&self, episodes: usize, seed: u64) -> Result<Vec<EpisodeStats>> {
        Ok(self.evaluate_episodes(episodes, seed)?.into_iter().map(|e| e.stats).collect())
    }

    /// [`Trainer::evaluate`], keeping each episode's actions and Node Recall after every step.
    pub fn evaluate_episodes(&self, episodes: usize, seed: u64) -> Result<Vec<essg_sim::eval::FirstEpisode>> {
        let needs = visual_needs(&self.net.cfg, &self.cache);
        eval::evaluate_episodes(
            &self.net,
            &self.world,
            &self.cache,
            needs,
            &self.eval_pool,
            episodes,
            self.curriculum.stage(),
            seed,
            rollout::Acting { greedy: self.cfg.train.eval_deterministic, stop: self.cfg.stop.rule_stop() },
        )
        .map_err(anyhow::Error::msg)
    }

    /// Runs one block: collect, update, curriculum. Returns its metrics (the evaluation's NaN).
    pub fn train_block(&mut self) -> Result<(BlockMetrics, Vec<EpisodeStats>)> {
        let t0 = Instant::now();
        let stage = self.curriculum.stage();
        let (blk, info) = match (&mut self.actor, &self.remote) {
            (Some(a), _) => {
                let blk = a.collect(&self.net, &self.cache, self.cfg.train.rollout, stage).map_err(anyhow::Error::msg)?;
                (blk, remote::BlockInfo { actors: 1, ..Default::default() })
            }
            (None, Some(r)) => r.next_block(self.cfg.train.envs, !std::mem::replace(&mut self.collected, true))?,
            (None, None) => bail!("this trainer has no actors (evaluation only)"),
        };
        let collect_secs = t0.elapsed().as_secs_f64();
        let needs = visual_needs(&self.net.cfg, &self.cache);
        let (base, stats) = match self.cfg.train.algorithm {
            Algorithm::Ppo => {
                let ec = self.curriculum.entropy_coef(self.cfg.ppo.entropy_coef);
                let tc = self.cfg.teacher.coef_at(self.block);
                (
                    ec,
                    updates::ppo_update(&self.net, &self.vs, &mut self.adam, &blk, &self.cache, needs, &self.cfg.ppo, ec, tc)
                        .map_err(anyhow::Error::msg)?,
                )
            }
            Algorithm::Reinforce => {
                let ec = self.curriculum.entropy_coef(self.cfg.reinforce.entropy_coef);
                (
                    ec,
                    updates::reinforce_update(&self.net, &self.vs, &mut self.adam, &blk, &self.cache, needs, &self.cfg.reinforce, ec)
                        .map_err(anyhow::Error::msg)?,
                )
            }
        };
        let update_secs = t0.elapsed().as_secs_f64() - collect_secs;
        let eps: Vec<EpisodeStats> = blk.episodes.into_iter().map(|(_, e)| e).collect();
        let steps = (blk.t * blk.b) as u64;
        self.env_steps += steps;
        self.full_block_steps.get_or_insert(steps);
        if let Some(p) = self.curriculum.end_block(self.block, block_stats(&eps)) {
            eprintln!("curriculum: block {} promotes stage {} -> {} ({:?})", p.block, p.from, p.to, p.reason);
        }
        let secs = t0.elapsed().as_secs_f64();
        self.seconds += secs;
        let valid = StageMask::new(self.cfg.env.action_space, stage);
        let n_valid = match self.cfg.env.action_space {
            essg_sim::actions::ActionSpace::Sh16 => 16,
            _ => valid.num_motions(),
        };
        let row = BlockMetrics {
            score: mean(eps.iter().map(|e| e.node_recall as f64)),
            episode_return: mean(eps.iter().map(|e| e.episode_return as f64)),
            episode_length: mean(eps.iter().map(|e| e.length as f64)),
            move_success: mean(eps.iter().filter_map(|e| e.move_success_rate().map(|v| v as f64))),
            episodes: eps.len() as f64,
            truncated: mean(eps.iter().map(|e| e.truncated as u8 as f64)),
            collision_rate: mean(eps.iter().map(|e| e.collisions as f64 / e.length.max(1) as f64)),
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            collision_loss: stats.collision_loss,
            entropy: stats.entropy,
            approx_kl: stats.approx_kl,
            clip_fraction: stats.clip_fraction,
            collision_acc: stats.collision_acc,
            grad_norm: stats.grad_norm,
            explained_variance: stats.explained_variance,
            epochs: stats.epochs as f64,
            num_valid_actions: n_valid as f64,
            stage: stage as f64,
            entropy_coef: base,
            seconds: secs,
            steps_per_s: steps as f64 / secs,
            actors: info.actors as f64,
            policy_lag_min: info.lag_min as f64,
            policy_lag_mean: info.lag_mean,
            policy_lag_max: info.lag_max as f64,
            dropped_chunks: info.dropped as f64,
            imitation_loss: stats.imitation_loss,
            teacher_agreement: stats.teacher_agreement,
            teacher_entropy: stats.teacher_entropy,
            collect_seconds: collect_secs,
            update_seconds: update_secs,
            ..BlockMetrics::default()
        };
        Ok((row, eps))
    }
}

/// Whether a block budget counts env steps instead of blocks: with synchronous remote
/// actors and `below_min_actors = "continue"` a block is one chunk of every live actor, so
/// it shrinks when actors are lost; `train.blocks = N` then means N full blocks of env
/// steps (the first block's size, which holds `min_actors`), and the run goes on for as
/// many smaller blocks as that takes. Local actors and asynchronous blocks have a fixed size.
pub fn budget_counts_steps(cfg: &RunConfig) -> bool {
    let d = &cfg.distributed;
    d.actors == ActorsMode::Remote && d.synchronous && d.below_min_actors == config::BelowMinActors::Continue
}

fn budget_left(cfg: &RunConfig, t: &Trainer) -> bool {
    let c = &cfg.train;
    let blocks_done = match (budget_counts_steps(cfg), t.full_block_steps) {
        (true, Some(full)) => t.env_steps >= c.blocks.saturating_mul(full),
        (true, None) => false,
        (false, _) => t.block >= c.blocks,
    };
    !((c.blocks > 0 && blocks_done) || (c.env_steps > 0 && t.env_steps >= c.env_steps) || (c.seconds > 0 && t.seconds >= c.seconds as f64))
}

fn write_eval(run: &Path, block: u64, row: &TableRow) -> Result<()> {
    use std::io::Write;
    let p = run.join("eval.jsonl");
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&p).with_context(|| format!("opening {}", p.display()))?;
    writeln!(f, "{}", serde_json::json!({"block": block, "row": row}))?;
    // On the disk before a checkpoint of this block can name it.
    f.sync_data().with_context(|| format!("syncing {}", p.display()))?;
    kill_point("eval/row_written");
    Ok(())
}

/// On resume at `block`: the rows of `eval.jsonl` from that block on are dropped (they are
/// evaluated again), as `metrics.csv`'s are, so that the file stays one row per evaluation
/// (a last line cut short by a kill is dropped too). Rewritten atomically (tmp + rename).
fn cut_evals(run: &Path, block: u64) -> Result<()> {
    let p = run.join("eval.jsonl");
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", p.display())),
    };
    let mut kept = String::new();
    for (i, line) in text.split_inclusive('\n').enumerate() {
        if !line.ends_with('\n') || line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("{}: line {} is not JSON", p.display(), i + 1))?;
        let b = v["block"].as_u64().with_context(|| format!("{}: line {} has no block", p.display(), i + 1))?;
        if b < block {
            kept.push_str(line);
        }
    }
    if kept.len() != text.len() {
        let tmp = run.join("eval.jsonl.tmp");
        durable::write_synced(&tmp, kept.as_bytes()).with_context(|| format!("writing {}", tmp.display()))?;
        kill_point("eval/cut_written");
        std::fs::rename(&tmp, &p).with_context(|| format!("replacing {}", p.display()))?;
        durable::sync_dir(run).with_context(|| format!("syncing {}", run.display()))?;
        kill_point("eval/cut_renamed");
    }
    Ok(())
}

pub fn run(mut a: LearnerArgs) -> Result<()> {
    if a.resume_or_start {
        // Any checkpoint, not LATEST alone: a run killed before its first LATEST resumes too.
        a.resume = essg_net::stored::has_checkpoint(&a.run_dir);
    }
    match a.command {
        Some(LearnerCommand::Sweep(s)) => return sweep::run(s),
        Some(LearnerCommand::Tune(t)) => return tune::run(t),
        Some(LearnerCommand::Config { file }) => {
            let cfg = RunConfig::load(&file)?;
            print!("{}", toml::to_string(&cfg).context("writing the resolved config")?);
            return Ok(());
        }
        None => {}
    }
    if a.status {
        let mut tc = essg_proto::transport::TransportConfig::default();
        a.transport.apply(&mut tc);
        if tc.connect.is_empty() {
            tc.connect = vec!["tcp/127.0.0.1:7447".into()];
        }
        tc.validate("--connect")?;
        let run = a.run_id.clone().unwrap_or_else(|| config::DistConfig::default().run_id);
        println!("{}", remote::query_status(&tc, &run, std::time::Duration::from_secs(10))?);
        return Ok(());
    }
    let device = select_device(&a.device)?;
    let run = a.run_dir.clone();
    let saved = run.join("config.toml");
    let mut cfg = if (a.resume || a.eval_only) && saved.exists() {
        RunConfig::load(&saved)?
    } else {
        let path = a.config.as_ref().context("give --config (or --resume / --eval-only with a run folder that has one)")?;
        RunConfig::load(path)?
    };
    if let Some(b) = a.blocks {
        cfg.train.blocks = b;
    }
    if let Some(sec) = a.seconds {
        // A wall-clock budget replaces the others (blocks and env steps of the config).
        cfg.train.seconds = sec;
        if a.blocks.is_none() {
            cfg.train.blocks = 0;
        }
        cfg.train.env_steps = 0;
    }
    apply_overrides(&mut cfg, &a)?;
    if a.resume_from.is_some() && !(a.resume || a.eval_only) {
        bail!("--resume-from goes with --resume or --eval-only");
    }
    if a.stop_bound.is_some() && !a.eval_only {
        bail!("--stop-bound goes with --eval-only");
    }
    if a.curves.is_some() && !a.eval_only {
        bail!("--curves goes with --eval-only");
    }
    if a.scenes.is_some() && !a.eval_only {
        bail!("--scenes goes with --eval-only");
    }
    if a.greedy {
        if !a.eval_only {
            bail!("--greedy goes with --eval-only (for training runs set train.eval_deterministic)");
        }
        cfg.train.eval_deterministic = true;
    }
    // One training learner per run folder, taken before anything in it is touched.
    let _lock = if a.eval_only {
        None
    } else {
        std::fs::create_dir_all(&run).with_context(|| format!("creating {}", run.display()))?;
        Some(runlock::RunLock::acquire(&run)?)
    };
    let mut t = Trainer::new(cfg.clone(), device, (!a.eval_only).then_some(run.as_path()))?;
    if a.eval_only {
        t.resume_from(&run, a.resume_from.as_deref())?;
        let mut on = String::new();
        if let Some(list) = &a.scenes {
            let pool = scene_pool(&t.world, list, "--scenes")?;
            let train = t.train_pool()?;
            if let Some(&s) = pool.iter().find(|s| !train.contains(s)) {
                bail!("--scenes: {} is not a training scene (data.train_scenes = {:?})", t.world.scenes[s].name, cfg.data.train_scenes);
            }
            t.eval_pool = pool;
            on = format!(" on training scenes {list}");
        }
        let firsts = t.evaluate_episodes(a.episodes, cfg.train.seed ^ 0xe7a1)?;
        let mode = if cfg.train.eval_deterministic { " greedy" } else { "" };
        let label = format!("block {}{mode}{on}", t.block - 1);
        let bound = a.stop_bound.map(|b| essg_sim::plan::stopping::report(&label, &firsts, b)).transpose().map_err(anyhow::Error::msg)?;
        if let Some(path) = &a.curves {
            let signals = if a.stop_signals {
                Some(
                    essg_sim::plan::stopping::replay_signals(
                        &t.world,
                        t.curriculum.stage(),
                        &firsts,
                        cfg.teacher.frontier as f32,
                        cfg.teacher.lookahead,
                    )
                    .map_err(anyhow::Error::msg)?,
                )
            } else {
                None
            };
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(path).with_context(|| format!("--curves: cannot create {}", path.display()))?,
            );
            essg_sim::plan::stopping::write_curves(&mut w, &label, &firsts, signals.as_deref())
                .with_context(|| format!("--curves: writing {}", path.display()))?;
        }
        let eps: Vec<EpisodeStats> = firsts.into_iter().map(|e| e.stats).collect();
        let row = TableRow::from_episodes(&label, &eps);
        print!("{}", format_table(std::slice::from_ref(&row)));
        println!("{}", serde_json::to_string(&row)?);
        if let Some((line, b)) = bound {
            println!("{line}");
            println!("{}", serde_json::to_string(&b)?);
        }
        return Ok(());
    }
    if a.resume {
        t.resume_from(&run, a.resume_from.as_deref())?;
        cut_evals(&run, t.block)?;
        eprintln!("resuming {} at block {}", run.display(), t.block);
    } else if a.resume_or_start && run.join("metrics.csv").exists() {
        // --resume-or-start on a folder without a checkpoint (killed before its first one):
        // nothing complete to continue, so the run starts over, its partial files replaced.
        eprintln!("essg-learner: {} holds no checkpoint; starting the run over", run.display());
        for f in ["metrics.csv", "eval.jsonl"] {
            let _ = std::fs::remove_file(run.join(f));
        }
        let _ = std::fs::remove_dir_all(run.join("checkpoints"));
    } else if run.join("checkpoints").exists() {
        bail!("{} already holds a run: pass --resume to continue it or choose another --run-dir", run.display());
    }
    // Replaced whole (a resume reads it): a kill while it is written leaves the old one.
    let saved_tmp = run.join(".config.toml.tmp");
    durable::write_synced(&saved_tmp, toml::to_string(&cfg).context("writing the resolved config")?.as_bytes())
        .with_context(|| format!("writing {}", saved_tmp.display()))?;
    kill_point("run/config_written");
    std::fs::rename(&saved_tmp, &saved).with_context(|| format!("writing {}", saved.display()))?;
    durable::sync_dir(&run).with_context(|| format!("syncing {}", run.display()))?;
    kill_point("run/config_renamed");
    if cfg.imitation.enabled && t.block == 0 && t.imitation.is_none() {
        t.pretrain(Some(&run))?;
    }
    let mut metrics = metrics::MetricsWriter::open(&run, METRICS, a.resume.then_some(t.block))?;
    let eval_every = cfg.train.eval_every;
    if let Some(r) = &t.remote {
        let n = r.publish_weights(&t.vs, t.block, t.curriculum.stage(), t.block, t.env_steps)?;
        eprintln!(
            "essg-learner: run {} ({}), weights of {:.1} MiB published as version {}",
            cfg.distributed.run_id,
            essg_proto::transport::describe(&cfg.distributed.transport),
            n as f64 / 1048576.0,
            t.block
        );
    }
    if budget_counts_steps(&cfg) && cfg.train.blocks > 0 {
        eprintln!(
            "essg-learner: the budget of {} blocks counts env steps (synchronous blocks, below_min_actors = \"continue\"): {} x the first block's env steps{}",
            cfg.train.blocks,
            cfg.train.blocks,
            t.full_block_steps.map(|f| format!(" ({f}) = {}", cfg.train.blocks.saturating_mul(f))).unwrap_or_default()
        );
    }
    let stopped = |t: &Trainer| t.stop.load(std::sync::atomic::Ordering::SeqCst);
    while budget_left(&cfg, &t) && !stopped(&t) {
        let block = t.block;
        let due = block == 0 || (eval_every > 0 && block % eval_every == 0);
        let evaluated = if due {
            let eps = t.evaluate(cfg.train.eval_episodes, cfg.train.seed ^ block)?;
            let row = TableRow::from_episodes(&format!("block {block}"), &eps);
            eprintln!(
                "eval block {block}: node recall {:.3} ± {:.3}, return {:.3}, length {:.1}",
                row.node_recall, row.node_recall_std, row.episodic_return, row.episode_length
            );
            write_eval(&run, block, &row)?;
            Some(row)
        } else {
            None
        };
        let (mut row, _) = match t.train_block() {
            Ok(r) => r,
            Err(e) if stopped(&t) => {
                eprintln!("essg-learner: {e}");
                break;
            }
            Err(e) => return Err(e),
        };
        if let Some(e) = evaluated {
            row.eval_node_recall = e.node_recall;
            row.eval_return = e.episodic_return;
            row.eval_episode_length = e.episode_length;
            row.eval_move_success = e.move_success_rate;
            row.eval_path_length = e.path_length;
        }
        metrics.write_block(block, t.env_steps, &row.row())?;
        let m = &row;
        println!(
            "block {block:>5} | steps {:>9} | {:>6.0} steps/s | score {:.3} | ret {:.3} | len {:.1} | msr {:.3} | pi {:+.4} v {:.4} H {:.3} kl {:.4} | stage {}",
            t.env_steps, m.steps_per_s, m.score, m.episode_return, m.episode_length, m.move_success, m.policy_loss, m.value_loss, m.entropy, m.approx_kl, m.stage
        );
        if m.teacher_agreement.is_finite() {
            println!(
                "            | imitation {:.3} (floor {:.3}) | teacher agreement {:.3} | collect {:.2} s update {:.2} s",
                m.imitation_loss, m.teacher_entropy, m.teacher_agreement, m.collect_seconds, m.update_seconds
            );
        }
        if t.remote.is_some() {
            println!(
                "            | actors {} | policy lag {}/{:.2}/{} | dropped chunks {}",
                m.actors, m.policy_lag_min, m.policy_lag_mean, m.policy_lag_max, m.dropped_chunks
            );
        }
        t.block += 1;
        if let Some(r) = &t.remote {
            r.publish_weights(&t.vs, t.block, t.curriculum.stage(), t.block, t.env_steps)?;
        }
        if cfg.train.checkpoint_every > 0 && t.block % cfg.train.checkpoint_every == 0 {
            t.save_checkpoint(&run, block)?;
        }
    }
    let last = t.block.saturating_sub(1);
    if stopped(&t) {
        if t.block > 0 {
            t.save_checkpoint(&run, last)?;
        }
        eprintln!("essg-learner: stopped by a signal after {} blocks; continue with --resume --run-dir {}", t.block, run.display());
        if let Some(r) = t.remote.take() {
            r.shutdown()?;
        }
        return Ok(());
    }
    t.save_checkpoint(&run, last)?;
    let eps = t.evaluate(cfg.train.eval_episodes, cfg.train.seed ^ 0xf1a1)?;
    let row = TableRow::from_episodes(&format!("{} block {last}", cfg.env.action_space.name()), &eps);
    write_eval(&run, t.block, &row)?;
    println!("held-out evaluation after {} blocks ({} env steps):", t.block, t.env_steps);
    print!("{}", format_table(std::slice::from_ref(&row)));
    if let Some(r) = t.remote.take() {
        let s = r.status()?;
        std::fs::write(run.join("distributed.json"), serde_json::to_vec_pretty(&s)?).context("writing distributed.json")?;
        eprintln!("essg-learner: {} chunks accepted, dropped {:?}", s.chunks_accepted, s.dropped);
        r.shutdown()?;
    }
    Ok(())
}

/// Command-line overrides of the `[distributed]` table, validated again afterwards.
fn apply_overrides(cfg: &mut RunConfig, a: &LearnerArgs) -> Result<()> {
    let d = &mut cfg.distributed;
    if let Some(m) = &a.actors {
        d.actors = match m.as_str() {
            "local" => ActorsMode::Local,
            "remote" => ActorsMode::Remote,
            other => bail!("--actors {other:?}: use local or remote"),
        };
    }
    if let Some(n) = a.spawn_actors {
        d.spawn_actors = n;
        if n > 0 {
            d.actors = ActorsMode::Remote;
        }
    }
    a.transport.apply(&mut d.transport);
    if let Some(r) = &a.run_id {
        d.run_id = r.clone();
    }
    if let Some(m) = &a.sync_mode {
        d.synchronous = match m.as_str() {
            "sync" => true,
            "async" => false,
            other => bail!("--sync-mode {other:?}: use sync or async"),
        };
    }
    if let Some(t) = a.threads {
        cfg.train.threads = t;
    }
    cfg.validate()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn cli_is_consistent() {
        use clap::CommandFactory;
        super::LearnerArgs::command().debug_assert();
    }
}
