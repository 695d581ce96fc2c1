//! `essg-learner tune`: the paper's hyperparameter search (its appendix "Optuna Objective",
//! the per-trial budget table and the search-space table). A study samples categorical
//! hyperparameters with TPE (the `tpe` crate: one optimizer per parameter, histogram
//! estimator over the candidate indices, after `sampler_startup` uniform random trials, as
//! the paper's 5 startup trials), trains each trial as an ordinary run folder
//! (`OUT/trials/trial-NNN`, a child `essg-learner` process; `--jobs` of them at once), scores
//! it with the paper's objective
//!
//!   J = s - 0.20 c - 0.10 tau - 0.01 max(0, n - 25), clipped below at -100,
//!
//! over the training episodes of the most recent `window` blocks (s: Node Recall, c:
//! collisions per step, tau: the fraction of episodes the step limit ended, n: the episode
//! length), reported at every block, and prunes a trial whose J at a block past `warmup`
//! falls below the median (or the given percentile) of the earlier trials' J at that block,
//! once `pruner_startup` trials are complete (Optuna's MedianPruner / PercentilePruner).
//!
//! The study lives in `OUT/study.json`, rewritten atomically after every change: the base
//! config's hash, the space, the seed and every trial (parameters, state, J per block).
//! Killed or stopped, the same command continues it: running trials resume from their
//! checkpoints (a killed study's children get SIGTERM and checkpoint), new trials are
//! sampled from the same history with a generator seeded by (seed, trial number), so the
//! history is the one an uninterrupted study gives when the trials run one at a time. At the
//! end: `OUT/trials.csv`, `OUT/trials.md`, `OUT/best.toml` (the base config with the best
//! trial's values and its own budget) and `OUT/trials.svg` (`essg-eval plot trials`).

use crate::config::RunConfig;
use crate::metrics::read_csv;
use anyhow::{bail, Context, Result};
use rand::Rng as _;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug, Clone)]
pub struct TuneArgs {
    /// The base run config; every trial is this config with the sampled values.
    #[arg(long)]
    pub config: PathBuf,
    /// The search space and the trial budget (configs/tune/*.toml).
    #[arg(long)]
    pub space: PathBuf,
    /// Trials of the study (a resumed study may be given more).
    #[arg(long)]
    pub trials: usize,
    /// The study folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Trials trained at once, each its own essg-learner process.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Seed of the sampler.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Override the space's blocks per trial (with --warmup and --window: a short study).
    #[arg(long)]
    pub blocks: Option<u64>,
    /// Override the space's pruning warmup (blocks).
    #[arg(long)]
    pub warmup: Option<u64>,
    /// Override the space's objective window (blocks).
    #[arg(long)]
    pub window: Option<u64>,
    /// Held-out episodes per scene of each trial's final evaluation (reported beside J).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// libtorch threads of each trial (`train.threads`).
    #[arg(long)]
    pub threads: Option<usize>,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

/// Which trials a pruner cuts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PrunerKind {
    /// Below the median of the earlier trials at the same block.
    Median,
    /// Below the `percentile`-th percentile of the earlier trials at the same block.
    Percentile,
}

/// A search space file: the trial budget and pruner (the paper's per-trial budget table)
/// and the categorical candidates of each parameter, by its dotted config key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Space {
    /// Blocks each trial trains.
    pub blocks: u64,
    /// Blocks before pruning is checked.
    pub warmup: u64,
    pub pruner: PrunerKind,
    /// With `pruner = "percentile"`: the percentile under which a trial is cut.
    #[serde(default = "default_percentile")]
    pub percentile: f64,
    /// Complete trials before the pruner acts.
    pub pruner_startup: usize,
    /// Uniformly random trials before TPE samples.
    #[serde(default = "default_sampler_startup")]
    pub sampler_startup: usize,
    /// Blocks of training episodes the objective averages over.
    #[serde(default = "default_window")]
    pub window: u64,
    /// Dotted config key (`ppo.lr`) -> candidates.
    pub params: BTreeMap<String, Vec<toml::Value>>,
}

fn default_percentile() -> f64 {
    25.0
}
fn default_sampler_startup() -> usize {
    5
}
fn default_window() -> u64 {
    50
}

impl Space {
    pub fn load(path: &Path) -> Result<Space> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading the search space {}", path.display()))?;
        let s: Space = toml::from_str(&text).with_context(|| format!("{}: not a search space", path.display()))?;
        s.validate().with_context(|| format!("search space {}", path.display()))?;
        Ok(s)
    }

    pub fn validate(&self) -> Result<()> {
        if self.blocks == 0 {
            bail!("blocks must be at least 1");
        }
        if self.warmup >= self.blocks {
            bail!("warmup ({}) must be below blocks ({})", self.warmup, self.blocks);
        }
        if self.window == 0 {
            bail!("window must be at least 1 block");
        }
        if !(self.percentile > 0.0 && self.percentile < 100.0) {
            bail!("percentile {} must lie in (0, 100)", self.percentile);
        }
        if self.params.is_empty() {
            bail!("[params] names no parameter");
        }
        for (k, v) in &self.params {
            if v.is_empty() {
                bail!("params.{k:?} has no candidates");
            }
        }
        Ok(())
    }
}

/// The paper's objective from the window's means (see the module header).
pub fn objective(score: f64, collision_rate: f64, truncated: f64, length: f64) -> f64 {
    (score - 0.20 * collision_rate - 0.10 * truncated - 0.01 * (length - 25.0).max(0.0)).max(-100.0)
}

/// J after every block of a run's `metrics.csv`: `(block, J)` over the training episodes of
/// the last `window` blocks (each block's means weighted by its episodes); blocks before the
/// first finished episode have none. Also the last block the file holds.
pub fn objective_curve(metrics_csv: &Path, window: u64) -> Result<(Option<u64>, Vec<(u64, f64)>)> {
    let (header, rows) = read_csv(metrics_csv)?;
    let col = |name: &str| header.iter().position(|h| h == name).with_context(|| format!("{}: no column {name}", metrics_csv.display()));
    let (b, s, n, ep, tr, cr) = (
        col("block")?,
        col("Rollout/score")?,
        col("Rollout/episode_length")?,
        col("Rollout/episodes")?,
        col("Rollout/truncated")?,
        col("Rollout/collision_rate")?,
    );
    let mut out = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let block = r[b] as u64;
        let (mut w, mut acc) = (0.0, [0.0; 4]);
        for q in rows[..=i].iter().rev().take_while(|q| (q[b] as u64) + window > block) {
            let e = q[ep];
            if e.is_finite() && e > 0.0 && [q[s], q[n], q[tr], q[cr]].iter().all(|v| v.is_finite()) {
                w += e;
                for (a, v) in acc.iter_mut().zip([q[s], q[cr], q[tr], q[n]]) {
                    *a += e * v;
                }
            }
        }
        if w > 0.0 {
            out.push((block, objective(acc[0] / w, acc[1] / w, acc[2] / w, acc[3] / w)));
        }
    }
    Ok((rows.last().map(|r| r[b] as u64), out))
}

/// The `p`-th percentile of `v` with linear interpolation between order statistics.
pub fn percentile(v: &[f64], p: f64) -> Option<f64> {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let pos = (p / 100.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrialState {
    Running,
    Complete,
    Pruned,
    Failed,
}

/// One trial of the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub number: usize,
    /// Parameter -> index of its candidate.
    pub params: BTreeMap<String, usize>,
    pub state: TrialState,
    /// J at the last block (complete) or at the block it was pruned at.
    pub value: Option<f64>,
    /// `(block, J)` after every block so far.
    pub intermediate: Vec<(u64, f64)>,
    /// Held-out Node Recall of the final evaluation (complete trials).
    pub heldout_node_recall: Option<f64>,
    /// Wall-clock of the trial's process(es), summed over resumes.
    pub seconds: f64,
    /// Why it failed or was pruned.
    pub note: String,
}

impl Trial {
    fn at(&self, block: u64) -> Option<f64> {
        self.intermediate.iter().find(|(b, _)| *b == block).map(|p| p.1)
    }
}

/// The study file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Study {
    /// blake3 of the base config's resolved TOML.
    pub config_hash: String,
    pub space: Space,
    pub seed: u64,
    pub trials: Vec<Trial>,
}

impl Study {
    fn finished(&self) -> impl Iterator<Item = &Trial> {
        self.trials.iter().filter(|t| matches!(t.state, TrialState::Complete | TrialState::Pruned) && t.value.is_some())
    }

    /// Whether `trial`'s J at `block` is cut by the pruner, and the threshold it fell below.
    pub fn prunes(&self, trial: usize, block: u64, value: f64) -> Option<f64> {
        let s = &self.space;
        if block < s.warmup || self.trials.iter().filter(|t| t.state == TrialState::Complete).count() < s.pruner_startup {
            return None;
        }
        let others: Vec<f64> = self
            .trials
            .iter()
            .filter(|t| t.number != trial && matches!(t.state, TrialState::Complete | TrialState::Pruned))
            .filter_map(|t| t.at(block))
            .collect();
        let p = match s.pruner {
            PrunerKind::Median => 50.0,
            PrunerKind::Percentile => s.percentile,
        };
        percentile(&others, p).filter(|&th| value < th)
    }

    /// The candidate indices of trial `number`: uniform over the candidates for the first
    /// `sampler_startup` finished trials, then TPE over the finished trials' values.
    pub fn sample(&self, number: usize) -> Result<BTreeMap<String, usize>> {
        let mut rng = TrialRng(Pcg64Mcg::seed_from_u64(self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ number as u64));
        let finished: Vec<&Trial> = self.finished().collect();
        let mut out = BTreeMap::new();
        for (name, cands) in &self.space.params {
            let k = if finished.len() < self.space.sampler_startup {
                rng.0.gen_range(0..cands.len())
            } else {
                let range = tpe::categorical_range(cands.len()).map_err(|e| anyhow::anyhow!("params.{name}: {e}"))?;
                let mut opt = tpe::TpeOptimizer::new(tpe::histogram_estimator(), range);
                for t in &finished {
                    if let (Some(&i), Some(v)) = (t.params.get(name), t.value) {
                        // tpe minimises; J is maximised.
                        opt.tell(i as f64, -v).map_err(|e| anyhow::anyhow!("params.{name}: {e}"))?;
                    }
                }
                let x = opt.ask(&mut rng).map_err(|e| anyhow::anyhow!("params.{name}: {e}"))?;
                (x as usize).min(cands.len() - 1)
            };
            out.insert(name.clone(), k);
        }
        Ok(out)
    }

    fn save(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(self)?).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
    }
}

/// The `tpe` crate draws from rand 0.10's generator traits; the project's generators are
/// rand 0.8's. This adapter feeds it from the trial's seeded PCG.
struct TrialRng(Pcg64Mcg);

impl tpe_rand::TryRng for TrialRng {
    type Error = std::convert::Infallible;
    fn try_next_u32(&mut self) -> Result<u32, Self::Error> {
        Ok(rand::RngCore::next_u32(&mut self.0))
    }
    fn try_next_u64(&mut self) -> Result<u64, Self::Error> {
        Ok(rand::RngCore::next_u64(&mut self.0))
    }
    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Self::Error> {
        rand::RngCore::fill_bytes(&mut self.0, dst);
        Ok(())
    }
}

/// `cfg` as a TOML tree with every table resolved (the preset's network included).
fn config_tree(cfg: &RunConfig) -> Result<toml::Value> {
    let mut c = cfg.clone();
    c.net = Some(c.net());
    toml::Value::try_from(&c).context("serialising the base config")
}

/// Sets the dotted `key` of the config tree to `v`; the key must exist.
fn set_key(tree: &mut toml::Value, key: &str, v: &toml::Value) -> Result<()> {
    let mut cur = tree;
    let parts: Vec<&str> = key.split('.').collect();
    let (last, path) = parts.split_last().with_context(|| format!("params.{key:?}: empty key"))?;
    for p in path {
        cur = cur.get_mut(*p).with_context(|| format!("params.{key:?}: the config has no table {p:?}"))?;
    }
    let table = cur.as_table_mut().with_context(|| format!("params.{key:?}: not a table"))?;
    let old = table.get(*last).with_context(|| format!("params.{key:?}: the config has no key {last:?}"))?;
    let new = match (old, v) {
        (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
        (o, n) if std::mem::discriminant(o) == std::mem::discriminant(n) => n.clone(),
        (o, n) => bail!("params.{key:?}: candidate {n} is a {} but the config's value {o} is a {}", n.type_str(), o.type_str()),
    };
    table.insert(last.to_string(), new);
    Ok(())
}

/// The base config with the trial's values (and, with `budget`, the trial's budget).
pub fn trial_config(base: &RunConfig, space: &Space, params: &BTreeMap<String, usize>, budget: Option<(u64, usize)>) -> Result<RunConfig> {
    let mut tree = config_tree(base)?;
    for (k, &i) in params {
        let cands = space.params.get(k).with_context(|| format!("trial parameter {k:?} is not in the space"))?;
        set_key(&mut tree, k, cands.get(i).with_context(|| format!("params.{k:?}: no candidate {i}"))?)?;
    }
    let mut cfg: RunConfig = tree.try_into().context("the trial's config")?;
    if let Some((blocks, eval_episodes)) = budget {
        let t = &mut cfg.train;
        (t.blocks, t.env_steps, t.seconds, t.eval_every, t.eval_episodes) = (blocks, 0, 0, 0, eval_episodes);
    }
    cfg.validate()?;
    Ok(cfg)
}

fn describe(space: &Space, params: &BTreeMap<String, usize>) -> String {
    params.iter().map(|(k, &i)| format!("{k}={}", space.params[k][i])).collect::<Vec<_>>().join(" ")
}

struct Running {
    number: usize,
    child: Child,
    dir: PathBuf,
    started: Instant,
    /// Set once the pruner has cut it: (block, J, threshold).
    pruned: Option<(u64, f64, f64)>,
}

fn spawn_trial(a: &TuneArgs, dir: &Path, cfg_path: &Path, log: &Path) -> Result<Child> {
    let mut c = crate::child::learner_command(log)?;
    c.arg("--run-dir").arg(dir).args(["--device", &a.device]);
    if essg_net::stored::has_checkpoint(dir) {
        c.arg("--resume");
    } else {
        if dir.exists() {
            // Started but never checkpointed: nothing to keep.
            std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
        }
        c.arg("--config").arg(cfg_path);
    }
    if let Some(t) = a.threads {
        c.args(["--threads", &t.to_string()]);
    }
    c.spawn().context("starting a trial's essg-learner")
}

/// Waits (up to a minute) until no learner holds `dir`: a killed study's trial may still be
/// writing its checkpoint.
fn wait_for_free(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    let t0 = Instant::now();
    loop {
        match crate::runlock::RunLock::acquire(dir) {
            Ok(_) => return Ok(()),
            Err(e) if t0.elapsed() > Duration::from_secs(60) => return Err(e.context("the trial's previous learner did not exit")),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// Reads a running trial's metrics: its J per block into the study, and the pruner's
/// verdict on every block in order (so it does not depend on when they were read), with
/// SIGTERM to a cut trial. Returns the last block the run has written.
fn observe(study: &mut Study, r: &mut Running) -> Option<u64> {
    let csv = r.dir.join("metrics.csv");
    let (last, curve) = if csv.exists() { objective_curve(&csv, study.space.window).unwrap_or_default() } else { (None, Vec::new()) };
    if r.pruned.is_none() {
        if let Some((block, j, th)) = curve.iter().find_map(|&(b, j)| study.prunes(r.number, b, j).map(|th| (b, j, th))) {
            r.pruned = Some((block, j, th));
            // The learner checkpoints and exits.
            crate::child::terminate(&r.child);
        }
    }
    study.trials[r.number].intermediate = match r.pruned {
        Some((b, _, _)) => curve.into_iter().filter(|p| p.0 <= b).collect(),
        None => curve,
    };
    last
}

fn heldout_node_recall(dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(dir.join("eval.jsonl")).ok()?;
    let v: serde_json::Value = serde_json::from_str(text.lines().last()?).ok()?;
    v["row"]["node_recall"].as_f64()
}

/// Runs (or continues) the study.
pub fn run(a: TuneArgs) -> Result<()> {
    if a.jobs == 0 || a.trials == 0 {
        bail!("--jobs and --trials must be at least 1");
    }
    let base = RunConfig::load(&a.config)?;
    let mut space = Space::load(&a.space)?;
    space.blocks = a.blocks.unwrap_or(space.blocks);
    space.warmup = a.warmup.unwrap_or(space.warmup);
    space.window = a.window.unwrap_or(space.window);
    space.validate().context("the search space with the command line's overrides")?;
    let config_hash = blake3::hash(toml::to_string(&base)?.as_bytes()).to_hex()[..16].to_string();
    // Every parameter must name a key of the config with a value of the same kind.
    for (k, cands) in &space.params {
        for i in 0..cands.len() {
            trial_config(&base, &space, &BTreeMap::from([(k.clone(), i)]), None)
                .with_context(|| format!("search space {}", a.space.display()))?;
        }
    }
    let trials_dir = a.out.join("trials");
    std::fs::create_dir_all(&trials_dir).with_context(|| format!("creating {}", trials_dir.display()))?;
    let study_path = a.out.join("study.json");
    let mut study = if study_path.exists() {
        let s: Study =
            serde_json::from_slice(&std::fs::read(&study_path)?).with_context(|| format!("{}: not a study file", study_path.display()))?;
        if s.config_hash != config_hash || s.space != space || s.seed != a.seed {
            bail!("{} holds a study of another config, space or seed: continue it with the same --config, --space, --seed and overrides, or choose another --out", a.out.display());
        }
        let done = s.trials.iter().filter(|t| t.state != TrialState::Running).count();
        println!("tune: continuing {} ({done} trials ended, {} to resume)", a.out.display(), s.trials.len() - done);
        s
    } else {
        Study { config_hash, space: space.clone(), seed: a.seed, trials: Vec::new() }
    };
    // The shared cache is built once, before the trials start.
    crate::prepare_cache(&base)?;
    let stop = essg_proto::signal::stop_flag();
    let mut running: Vec<Running> = Vec::new();
    let mut forwarded = false;
    let trial_paths = |n: usize| {
        (
            trials_dir.join(format!("trial-{n:03}")),
            trials_dir.join(format!("trial-{n:03}.toml")),
            trials_dir.join(format!("trial-{n:03}.log")),
        )
    };
    loop {
        // Fill the free slots: unfinished trials first (a resumed study), then new ones.
        while running.len() < a.jobs && !stop.load(Ordering::SeqCst) {
            let resumable = study
                .trials
                .iter()
                .find(|t| t.state == TrialState::Running && !running.iter().any(|r| r.number == t.number))
                .map(|t| t.number);
            let number = match resumable {
                Some(n) => n,
                None if study.trials.len() < a.trials => {
                    let n = study.trials.len();
                    let params = study.sample(n)?;
                    study.trials.push(Trial {
                        number: n,
                        params,
                        state: TrialState::Running,
                        value: None,
                        intermediate: Vec::new(),
                        heldout_node_recall: None,
                        seconds: 0.0,
                        note: String::new(),
                    });
                    study.save(&study_path)?;
                    n
                }
                None => break,
            };
            let (dir, cfg_path, log) = trial_paths(number);
            let params = study.trials[number].params.clone();
            std::fs::write(
                &cfg_path,
                toml::to_string(&trial_config(&base, &study.space, &params, Some((study.space.blocks, a.eval_episodes)))?)?,
            )?;
            wait_for_free(&dir)?;
            let resumed = essg_net::stored::has_checkpoint(&dir);
            let child = spawn_trial(&a, &dir, &cfg_path, &log)?;
            println!(
                "tune trial {number}: {} [{}] ({})",
                if resumed { "resumed" } else { "started" },
                describe(&study.space, &params),
                log.display()
            );
            running.push(Running { number, child, dir, started: Instant::now(), pruned: None });
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
        let mut k = 0;
        while k < running.len() {
            observe(&mut study, &mut running[k]);
            let Some(status) = running[k].child.try_wait()? else {
                k += 1;
                continue;
            };
            // Read again: the last blocks may have landed after the first look.
            let last = observe(&mut study, &mut running[k]);
            let r = running.swap_remove(k);
            let t = &mut study.trials[r.number];
            t.seconds += r.started.elapsed().as_secs_f64();
            match r.pruned {
                Some((b, j, th)) => {
                    (t.state, t.value) = (TrialState::Pruned, Some(j));
                    t.note = format!("pruned at block {b}: J {j:.5} below {th:.5}");
                    println!("tune trial {}: {} ({:.0} s)", t.number, t.note, t.seconds);
                }
                None if stop.load(Ordering::SeqCst) => {}
                None if status.success() && last.is_some_and(|b| b + 1 >= study.space.blocks) => {
                    (t.state, t.value) = (TrialState::Complete, t.intermediate.last().map(|p| p.1));
                    t.heldout_node_recall = heldout_node_recall(&r.dir);
                    println!(
                        "tune trial {}: J {:.4} after {} blocks, held-out Node Recall {} ({:.0} s)",
                        t.number,
                        t.value.unwrap_or(f64::NAN),
                        study.space.blocks,
                        t.heldout_node_recall.map_or("n/a".into(), |v| format!("{v:.3}")),
                        t.seconds
                    );
                }
                None => {
                    t.state = TrialState::Failed;
                    t.note = format!("{status}; see {}", trial_paths(t.number).2.display());
                    println!("tune trial {}: failed ({})", t.number, t.note);
                }
            }
            study.save(&study_path)?;
        }
        if stop.load(Ordering::SeqCst) && !forwarded {
            // Once: the children checkpoint and exit; the loop waits for them.
            forwarded = true;
            for r in &running {
                crate::child::terminate(&r.child);
            }
        }
    }
    study.save(&study_path)?;
    if stop.load(Ordering::SeqCst) {
        bail!("stopped by a signal; rerun the same command to continue the study in {}", a.out.display());
    }
    write_results(&a, &base, &study)
}

fn write_results(a: &TuneArgs, base: &RunConfig, study: &Study) -> Result<()> {
    let names: Vec<&String> = study.space.params.keys().collect();
    let mut csv = format!(
        "trial,state,objective,blocks,heldout_node_recall,seconds,{}\n",
        names.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(",")
    );
    let mut md = format!(
        "Study {}: {} trials of `{}` over `{}` ({} blocks per trial, warmup {}, {} pruner, objective window {} blocks, seed {}).\n\n| trial | state | J | blocks | held-out NR | seconds | {} |\n|---|---|---|---|---|---|{}\n",
        a.out.display(),
        study.trials.len(),
        a.config.display(),
        a.space.display(),
        study.space.blocks,
        study.space.warmup,
        match study.space.pruner {
            PrunerKind::Median => "median".to_string(),
            PrunerKind::Percentile => format!("{}th-percentile", study.space.percentile),
        },
        study.space.window,
        study.seed,
        names.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(" | "),
        "---|".repeat(names.len())
    );
    let opt = |v: Option<f64>, d: usize| v.map_or(String::new(), |v| format!("{v:.d$}"));
    for t in &study.trials {
        let vals: Vec<String> =
            names.iter().map(|k| t.params.get(*k).map_or(String::new(), |&i| study.space.params[*k][i].to_string())).collect();
        let blocks = t.intermediate.last().map_or(0, |p| p.0 + 1);
        let state = format!("{:?}", t.state).to_lowercase();
        csv += &format!(
            "{},{state},{},{blocks},{},{:.1},{}\n",
            t.number,
            opt(t.value, 6),
            opt(t.heldout_node_recall, 4),
            t.seconds,
            vals.join(",")
        );
        md += &format!(
            "| {} | {state} | {} | {blocks} | {} | {:.0} | {} |\n",
            t.number,
            opt(t.value, 4),
            opt(t.heldout_node_recall, 3),
            t.seconds,
            vals.join(" | ")
        );
    }
    std::fs::write(a.out.join("trials.csv"), &csv)?;
    // The best complete trial; on a tie the earliest.
    let best =
        study.trials.iter().filter(|t| t.state == TrialState::Complete && t.value.is_some()).fold(None, |b: Option<&Trial>, t| match b {
            Some(b) if b.value >= t.value => Some(b),
            _ => Some(t),
        });
    if let Some(b) = best {
        let cfg = trial_config(base, &study.space, &b.params, None)?;
        let text = format!(
            "# The best trial ({}, J {:.4}) of the study in {}: {} with {}.\n{}",
            b.number,
            b.value.unwrap_or(f64::NAN),
            a.out.display(),
            a.config.display(),
            describe(&study.space, &b.params),
            toml::to_string(&cfg)?
        );
        std::fs::write(a.out.join("best.toml"), text)?;
        md += &format!(
            "\nBest: trial {} (J {:.4}): {}; its config is `{}`.\n",
            b.number,
            b.value.unwrap_or(f64::NAN),
            describe(&study.space, &b.params),
            a.out.join("best.toml").display()
        );
    } else {
        md += "\nNo trial completed.\n";
    }
    std::fs::write(a.out.join("trials.md"), &md)?;
    print!("{md}");
    let svg = a.out.join("trials.svg");
    crate::sweep::eval_plot(
        &[
            "plot".into(),
            "trials".into(),
            "--csv".into(),
            a.out.join("trials.csv").display().to_string(),
            "--out".into(),
            svg.display().to_string(),
        ],
        &svg,
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space(pruner: PrunerKind) -> Space {
        Space {
            blocks: 10,
            warmup: 2,
            pruner,
            percentile: 25.0,
            pruner_startup: 2,
            sampler_startup: 2,
            window: 3,
            params: BTreeMap::from([
                ("ppo.lr".to_string(), vec![toml::Value::Float(1e-4), toml::Value::Float(5e-4)]),
                ("ppo.clip".to_string(), vec![toml::Value::Float(0.1), toml::Value::Float(0.2), toml::Value::Float(0.3)]),
            ]),
        }
    }

    fn trial(n: usize, state: TrialState, curve: &[f64]) -> Trial {
        Trial {
            number: n,
            params: BTreeMap::from([("ppo.lr".into(), n % 2), ("ppo.clip".into(), n % 3)]),
            state,
            value: curve.last().copied(),
            intermediate: curve.iter().enumerate().map(|(b, &j)| (b as u64, j)).collect(),
            heldout_node_recall: None,
            seconds: 0.0,
            note: String::new(),
        }
    }

    #[test]
    fn the_objective_is_the_papers() {
        assert_eq!(objective(0.9, 0.0, 0.0, 20.0), 0.9);
        // 0.8 - 0.2 * 0.5 - 0.1 * 1 - 0.01 * 15
        assert!((objective(0.8, 0.5, 1.0, 40.0) - 0.45).abs() < 1e-12);
        assert_eq!(objective(0.0, 1000.0, 1.0, 40.0), -100.0);
    }

    #[test]
    fn percentiles_interpolate() {
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 50.0), Some(2.0));
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0], 50.0), Some(2.5));
        assert_eq!(percentile(&[0.0, 10.0], 25.0), Some(2.5));
        assert_eq!(percentile(&[], 50.0), None);
    }

    #[test]
    fn the_pruner_waits_for_its_warmup_and_startup_then_cuts_below_the_median() {
        let mut s = Study {
            config_hash: String::new(),
            space: space(PrunerKind::Median),
            seed: 1,
            trials: vec![trial(0, TrialState::Complete, &[0.1, 0.2, 0.3, 0.4])],
        };
        // One complete trial: below the startup of two, nothing is cut.
        assert_eq!(s.prunes(9, 3, -1.0), None);
        s.trials.push(trial(1, TrialState::Pruned, &[0.1, 0.2, 0.5, 0.6]));
        assert_eq!(s.prunes(9, 3, -1.0), None, "a pruned trial does not count toward the startup");
        s.trials.push(trial(2, TrialState::Complete, &[0.1, 0.2, 0.7, 0.8]));
        assert_eq!(s.prunes(9, 1, -1.0), None, "inside the warmup");
        // Block 3: 0.4, 0.6, 0.8 -> median 0.6.
        assert_eq!(s.prunes(9, 3, 0.59), Some(0.6));
        assert_eq!(s.prunes(9, 3, 0.6), None);
        s.space.pruner = PrunerKind::Percentile;
        // 25th percentile of 0.4, 0.6, 0.8 = 0.5.
        assert_eq!(s.prunes(9, 3, 0.45), Some(0.5));
        assert_eq!(s.prunes(9, 3, 0.55), None);
    }

    #[test]
    fn sampling_is_a_function_of_the_seed_the_number_and_the_history() {
        let mut s = Study { config_hash: String::new(), space: space(PrunerKind::Median), seed: 7, trials: Vec::new() };
        let first = s.sample(0).unwrap();
        assert_eq!(first, s.sample(0).unwrap());
        assert!(first["ppo.lr"] < 2 && first["ppo.clip"] < 3);
        // Past the startup, TPE over the history: trials with clip index 2 scored best.
        for n in 0..12 {
            let mut t = trial(n, TrialState::Complete, &[if n % 3 == 2 { 0.9 } else { 0.1 }]);
            t.params.insert("ppo.clip".into(), n % 3);
            s.trials.push(t);
        }
        let picks: Vec<usize> = (12..40).map(|n| s.sample(n).unwrap()["ppo.clip"]).collect();
        assert!(picks.iter().filter(|&&k| k == 2).count() > picks.len() / 2, "TPE should favour the best candidate: {picks:?}");
        assert_eq!(picks, (12..40).map(|n| s.sample(n).unwrap()["ppo.clip"]).collect::<Vec<_>>());
    }

    #[test]
    fn trial_configs_set_dotted_keys_and_refuse_unknown_ones() {
        let base = RunConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recipe.toml")).unwrap();
        let sp = space(PrunerKind::Median);
        let cfg = trial_config(&base, &sp, &BTreeMap::from([("ppo.lr".into(), 1), ("ppo.clip".into(), 2)]), Some((7, 3))).unwrap();
        assert_eq!((cfg.ppo.lr, cfg.ppo.clip, cfg.train.blocks, cfg.train.eval_episodes, cfg.train.eval_every), (5e-4, 0.3, 7, 3, 0));
        assert_eq!(cfg.net(), base.net(), "the rest stays");
        let mut bad = sp.clone();
        bad.params.insert("ppo.no_such_key".into(), vec![toml::Value::Float(1.0)]);
        let err = trial_config(&base, &bad, &BTreeMap::from([("ppo.no_such_key".into(), 0)]), None).unwrap_err().to_string();
        assert!(err.contains("no_such_key"), "{err}");
        let err = trial_config(&base, &bad, &BTreeMap::from([("train.envs".into(), 0)]), None).unwrap_err().to_string();
        assert!(err.contains("not in the space"), "{err}");
        bad.params.insert("env.action_space".into(), vec![toml::Value::Float(1.0)]);
        let err = format!("{:#}", trial_config(&base, &bad, &BTreeMap::from([("env.action_space".into(), 0)]), None).unwrap_err());
        assert!(err.contains("is a float"), "{err}");
    }

    #[test]
    fn the_shipped_spaces_are_the_papers_and_fit_their_configs() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        for (space, config, blocks, warmup, pruner) in [
            ("reinforce", "baseline", 400, 200, PrunerKind::Median),
            ("ppo-sh16", "sh16", 400, 200, PrunerKind::Median),
            ("ppo-sh504", "sh504", 800, 600, PrunerKind::Percentile),
            ("ppo-mh", "s7", 500, 300, PrunerKind::Median),
        ] {
            let s = Space::load(&dir.join(format!("tune/{space}.toml"))).unwrap();
            assert_eq!((s.blocks, s.warmup, s.pruner, s.sampler_startup, s.window), (blocks, warmup, pruner, 5, 50), "{space}");
            assert_eq!(s.params.len(), if space == "reinforce" { 4 } else { 5 }, "{space}");
            let base = RunConfig::load(&dir.join(format!("paper/{config}.toml"))).unwrap();
            for (k, c) in &s.params {
                for i in 0..c.len() {
                    trial_config(&base, &s, &BTreeMap::from([(k.clone(), i)]), Some((s.blocks, 10)))
                        .unwrap_or_else(|e| panic!("{space} {k}[{i}]: {e:#}"));
                }
            }
        }
    }

    #[test]
    fn the_objective_curve_averages_the_window_weighted_by_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        std::fs::write(&p, "block,env_steps,Rollout/score,Rollout/episode_length,Rollout/episodes,Rollout/truncated,Rollout/collision_rate\n0,10,,,0,,\n1,20,0.5,40,1,1,0\n2,30,0.8,20,3,0,0\n3,40,1.0,20,1,0,0\n").unwrap();
        let (last, c) = objective_curve(&p, 2).unwrap();
        assert_eq!(last, Some(3));
        assert_eq!(c.len(), 3, "block 0 ended no episode: {c:?}");
        assert!((c[0].1 - objective(0.5, 0.0, 1.0, 40.0)).abs() < 1e-12);
        // Block 2 with window 2: blocks 1-2, 4 episodes.
        assert!((c[1].1 - objective((0.5 + 2.4) / 4.0, 0.0, 0.25, (40.0 + 60.0) / 4.0)).abs() < 1e-12);
        // Block 3: blocks 2-3.
        assert!((c[2].1 - objective((2.4 + 1.0) / 4.0, 0.0, 0.0, 20.0)).abs() < 1e-12);
    }
}
