//! `essg-learner sweep`: the paper's scenario table from one command. Each scenario x seed
//! is an ordinary run folder, `RUNS/<scenario>-seed<k>` (RUNS: `--runs`, default
//! `OUT/runs`), trained by a child learner (`--parallel N` of them side by side) with the
//! given budget and `--resume-or-start`, then evaluated on the held-out scenes
//! (`--episodes` per scene, the final checkpoint, as the paper's final table). The run's
//! record then goes to `OUT/records/<scenario>-seed<k>/` (its final row `final.json`,
//! `eval.jsonl`, `metrics.csv`, `config.toml`), written whole or not at all. A run whose
//! record exists is done and skipped; one with a checkpoint but no record is resumed; so
//! rerunning the same command after a kill, or on a fresh machine with only the committed
//! OUT, continues where it stopped. With `--park-every`, an unfinished run is also parked
//! in `OUT/parked/<run>/` (its newest checkpoint, [`crate::park`]), and a sweep that finds
//! a parked run without a checkpoint in its run folder resumes it from there: a run cut
//! off by the end of a machine's lease goes on from its last parking. At the end
//! `OUT/results.json` and `OUT/results.md` hold, per scenario, the mean and 95 %
//! t-interval over seeds of the paper's final-table columns beside the paper's own figures,
//! and `essg-eval plot` draws the curves and the path-length figure from the records when
//! it is installed beside this binary.
//!
//! `--scale small` (the default) runs the paper's configs with the `small` network and the
//! `small` cache of the real kitchens (32 px images, 0.25 m lattice), their algorithm,
//! action space, depth switch, curriculum, imitation and hyperparameters unchanged; `paper`
//! runs them as written (a cluster's budget).

use crate::config::RunConfig;
use crate::park::{self, WALL_FILE};
use crate::Trainer;
use anyhow::{bail, Context, Result};
use essg_net::NetConfig;
use essg_sim::eval::TableRow;
use essg_sim::stats::{mean_ci95, MeanCi};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

#[derive(clap::Args, Debug, Clone)]
pub struct SweepArgs {
    /// Scenarios, comma separated: names of configs in --configs (baseline, s0-s9) or paths
    /// of config files (configs/recipe.toml).
    #[arg(long, default_value = "baseline,s0,s1,s2,s3,s4,s5,s6,s7,s8,s9")]
    pub scenarios: String,
    /// Seeds per scenario (seed, seed + 1, ...).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Budget of every run: `blocks:N`, `steps:N` (env steps) or `seconds:N` (block time).
    #[arg(long)]
    pub budget: String,
    /// The sweep's results, the folder meant to be committed: the resolved configs, one
    /// record per finished run (`records/<run>/`: its final held-out row, `eval.jsonl`,
    /// `metrics.csv`, `config.toml`, wall-clock), the table and the figures. A run whose
    /// record is there is done and skipped, so a sweep continues from what was committed,
    /// on any machine.
    #[arg(long)]
    pub out: PathBuf,
    /// The run folders (checkpoints, logs), which are not committed (default: OUT/runs,
    /// which OUT/.gitignore leaves out).
    #[arg(long)]
    pub runs: Option<PathBuf>,
    /// Runs trained side by side, each a child process; the cores are split between them
    /// unless --threads says how many each gets.
    #[arg(long, default_value_t = 1)]
    pub parallel: usize,
    /// `small` (this machine: the small network and cache) or `paper` (the configs as written).
    #[arg(long, default_value = "small")]
    pub scale: String,
    /// Held-out episodes per scene of each run's final evaluation.
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// Where scenario names are looked up.
    #[arg(long, default_value = "configs/paper")]
    pub configs: PathBuf,
    /// `cpu` or `cuda`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch threads of every run (`train.threads`; leave cores to other work).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Park each unfinished run in OUT/parked/<run>/ at most every SECONDS while it trains
    /// (when it has a newer checkpoint), and when its segment ends without a record (a
    /// signal, a failure): its newest intact checkpoint, config, metrics, evaluations and
    /// wall-clock, about 5.5 MB per run at `small`, to commit with the records. A sweep on
    /// another machine resumes the run from it; the run's record replaces it.
    #[arg(long, value_name = "SECONDS")]
    pub park_every: Option<u64>,
}

/// A run's budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Budget {
    Blocks(u64),
    Steps(u64),
    Seconds(u64),
}

impl Budget {
    pub fn parse(s: &str) -> Result<Budget> {
        let (kind, n) = s.split_once(':').with_context(|| format!("--budget {s:?}: use blocks:N, steps:N or seconds:N"))?;
        let n: u64 = n.trim().parse().ok().filter(|&n| n > 0).with_context(|| format!("--budget {s:?}: N must be a positive integer"))?;
        Ok(match kind.trim() {
            "blocks" => Budget::Blocks(n),
            "steps" => Budget::Steps(n),
            "seconds" => Budget::Seconds(n),
            other => bail!("--budget {s:?}: unknown kind {other:?} (blocks, steps or seconds)"),
        })
    }

    fn apply(self, cfg: &mut RunConfig) {
        let t = &mut cfg.train;
        (t.blocks, t.env_steps, t.seconds) = match self {
            Budget::Blocks(n) => (n, 0, 0),
            Budget::Steps(n) => (0, n, 0),
            Budget::Seconds(n) => (0, 0, n),
        };
    }
}

/// The `small` variant of a paper config: the `small` network (the config's depth switch
/// and Stop prior kept) and the `small` cache beside the config's own. Configs already at
/// `small` are returned as they are.
pub fn small_scale(mut cfg: RunConfig) -> RunConfig {
    if cfg.data.cache_preset != "paper" && cfg.preset != "paper" {
        return cfg;
    }
    let old = cfg.net();
    cfg.net = Some(NetConfig { use_depth: old.use_depth, stop_prior: old.stop_prior, ..NetConfig::small() });
    cfg.preset = "small".into();
    if cfg.data.cache_preset == "paper" {
        cfg.data.cache_preset = "small".into();
        cfg.data.cache = cfg.data.cache.with_file_name("ithor-small.lmdb");
    }
    cfg
}

/// The paper's final held-out table (its "Final held-out performance on FloorPlans 28-30"
/// table, means across seeds): scenario, Node Recall mean and std, return, episode length,
/// Move Success Rate, path length.
pub const PAPER: [(&str, f64, f64, f64, f64, f64, f64); 11] = [
    ("baseline", 0.48, 0.22, 0.69, 14.0, 0.14, 0.1),
    ("s0", 0.50, 0.24, 0.69, 15.4, 0.14, 0.2),
    ("s1", 0.50, 0.23, 0.69, 16.2, 0.15, 0.2),
    ("s2", 0.58, 0.29, 0.84, 21.0, 0.71, 1.6),
    ("s3", 0.58, 0.29, 0.86, 20.8, 0.77, 2.2),
    ("s4", 0.92, 0.14, 0.89, 32.7, 0.42, 7.9),
    ("s5", 0.86, 0.19, 0.79, 28.3, 0.30, 4.2),
    ("s6", 0.93, 0.14, 1.07, 27.7, 0.56, 10.8),
    ("s7", 0.91, 0.15, 1.04, 26.0, 0.56, 10.1),
    ("s8", 0.93, 0.14, 1.09, 27.8, 0.57, 12.2),
    ("s9", 0.93, 0.15, 1.11, 29.3, 0.58, 12.9),
];

/// What a finished run leaves in `final.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunResult {
    pub scenario: String,
    pub seed: u64,
    pub row: TableRow,
    pub blocks: u64,
    pub env_steps: u64,
    /// Block time (collection and updates), summed over resumes.
    pub block_seconds: f64,
    /// Wall-clock of the sweep's segments of this run (training, evaluations, final table).
    pub wall_seconds: f64,
}

/// One scenario's columns over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct ScenarioResult {
    pub scenario: String,
    pub seeds: usize,
    pub node_recall: Ci,
    pub episodic_return: Ci,
    pub episode_length: Ci,
    pub move_success_rate: Ci,
    pub path_length: Ci,
    pub stop_rate: Ci,
    pub wall_seconds: Ci,
    /// The paper's (Node Recall, its std, return, length, MSR, path), when it has the row.
    pub paper: Option<[f64; 6]>,
}

/// Mean, 95 % t-interval and sample standard deviation over seeds.
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct Ci {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub std: f64,
}

impl From<Option<MeanCi>> for Ci {
    fn from(m: Option<MeanCi>) -> Ci {
        m.map_or(Ci { mean: f64::NAN, lo: f64::NAN, hi: f64::NAN, std: f64::NAN }, |m| Ci { mean: m.mean, lo: m.lo, hi: m.hi, std: m.std })
    }
}

impl Ci {
    fn half(&self) -> f64 {
        (self.hi - self.lo) / 2.0
    }
}

/// Groups the runs by scenario (in first-seen order) and takes each column's mean and 95 %
/// t-interval over seeds.
pub fn aggregate(runs: &[RunResult]) -> Vec<ScenarioResult> {
    let mut names: Vec<&str> = Vec::new();
    for r in runs {
        if !names.contains(&r.scenario.as_str()) {
            names.push(&r.scenario);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let rs: Vec<&RunResult> = runs.iter().filter(|r| r.scenario == name).collect();
            let col = |f: &dyn Fn(&RunResult) -> f64| Ci::from(mean_ci95(&rs.iter().map(|r| f(r)).collect::<Vec<_>>()));
            ScenarioResult {
                scenario: name.to_string(),
                seeds: rs.len(),
                node_recall: col(&|r| r.row.node_recall),
                episodic_return: col(&|r| r.row.episodic_return),
                episode_length: col(&|r| r.row.episode_length),
                move_success_rate: col(&|r| r.row.move_success_rate),
                path_length: col(&|r| r.row.path_length),
                stop_rate: col(&|r| r.row.stop_rate),
                wall_seconds: col(&|r| r.wall_seconds),
                paper: PAPER.iter().find(|p| p.0 == name).map(|p| [p.1, p.2, p.3, p.4, p.5, p.6]),
            }
        })
        .collect()
}

/// The results table in Markdown, with the sweep's settings above it.
pub fn results_markdown(results: &[ScenarioResult], header: &str) -> String {
    let mut s = format!("{header}\n\n");
    s += "| scenario | seeds | Node Recall | Return | Ep. length | Move success | Path m | stopped | wall-clock per run | paper: NR | return | length | MSR | path |\n";
    s += "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let f = |c: &Ci, d: usize| if c.mean.is_finite() { format!("{:.*} ± {:.*}", d, c.mean, d, c.half()) } else { "n/a".into() };
    for r in results {
        let paper = match r.paper {
            Some(p) => format!("{:.2} ± {:.2} | {:.2} | {:.1} | {:.2} | {:.1}", p[0], p[1], p[2], p[3], p[4], p[5]),
            None => "| | | | ".into(),
        };
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.0} s | {} |\n",
            r.scenario,
            r.seeds,
            f(&r.node_recall, 3),
            f(&r.episodic_return, 3),
            f(&r.episode_length, 1),
            f(&r.move_success_rate, 3),
            f(&r.path_length, 2),
            f(&r.stop_rate, 2),
            r.wall_seconds.mean,
            paper
        );
    }
    s += "\nMeans over seeds ± the half-width of the 95 % Student-t interval (mean ± t(0.975, n - 1) s / √n; one seed: no interval). The paper's columns are its final held-out table (means across seeds, Node Recall ± std over episodes).\n";
    s
}

fn scenario_config(a: &SweepArgs, name: &str) -> Result<(String, PathBuf)> {
    let p = if name.ends_with(".toml") || name.contains('/') { PathBuf::from(name) } else { a.configs.join(format!("{name}.toml")) };
    let label =
        p.file_stem().and_then(|s| s.to_str()).map(str::to_string).with_context(|| format!("scenario {name:?}: not a config file name"))?;
    if !p.is_file() {
        bail!("scenario {name:?}: no config file {}", p.display());
    }
    Ok((label, p))
}

/// Runs (or resumes, or skips) every scenario x seed, then writes the results.
pub fn run(a: SweepArgs) -> Result<()> {
    let budget = Budget::parse(&a.budget)?;
    if !matches!(a.scale.as_str(), "small" | "paper") {
        bail!("--scale {:?}: use small or paper", a.scale);
    }
    if a.seeds == 0 || a.episodes == 0 {
        bail!("--seeds and --episodes must be at least 1");
    }
    let scenarios: Vec<(String, PathBuf)> =
        a.scenarios.split(',').map(str::trim).filter(|s| !s.is_empty()).map(|s| scenario_config(&a, s)).collect::<Result<_>>()?;
    if scenarios.is_empty() {
        bail!("--scenarios names no scenario");
    }
    let stop = essg_proto::signal::stop_flag();
    if a.parallel == 0 {
        bail!("--parallel must be at least 1");
    }
    let (cfg_dir, records_dir, parked_dir) = (a.out.join("configs"), a.out.join("records"), a.out.join("parked"));
    let runs_dir = a.runs.clone().unwrap_or_else(|| a.out.join("runs"));
    for d in [&cfg_dir, &records_dir, &runs_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    if a.runs.is_none() {
        // The run folders hold checkpoints: out of what is committed.
        let ignore = a.out.join(".gitignore");
        if !ignore.exists() {
            std::fs::write(&ignore, "runs/\n").with_context(|| format!("writing {}", ignore.display()))?;
        }
    }
    // Every config is resolved and validated before the first run starts.
    let mut plan = Vec::new();
    for (label, path) in &scenarios {
        for seed in a.seed..a.seed + a.seeds {
            let mut cfg = RunConfig::load(path)?;
            if a.scale == "small" {
                cfg = small_scale(cfg);
            }
            cfg.train.seed = seed;
            budget.apply(&mut cfg);
            cfg.validate().with_context(|| format!("scenario {label} ({}) at scale {}", path.display(), a.scale))?;
            plan.push((label.clone(), seed, cfg));
        }
    }
    // So are the parked copies of the runs to resume (a damaged one stops the sweep here,
    // before any run starts, not beside runs already training).
    for (label, seed, _) in &plan {
        let name = format!("{label}-seed{seed}");
        let parked = parked_dir.join(&name);
        if parked.is_dir()
            && !records_dir.join(&name).join("final.json").exists()
            && !essg_net::stored::has_checkpoint(&runs_dir.join(&name))
        {
            park::parked_checkpoint(&parked)?;
        }
    }
    let total = plan.len();
    let threads =
        a.threads.or_else(|| (a.parallel > 1).then(|| (std::thread::available_parallelism().map_or(1, |n| n.get()) / a.parallel).max(1)));
    let mut results: Vec<Option<RunResult>> = vec![None; total];
    let mut queue: std::collections::VecDeque<(usize, String, u64, RunConfig)> =
        plan.into_iter().enumerate().map(|(i, (l, s, c))| (i, l, s, c)).collect();
    let mut running: Vec<Running> = Vec::new();
    loop {
        while running.len() < a.parallel {
            let Some((i, label, seed, cfg)) = queue.pop_front() else { break };
            let k = i + 1;
            let name = format!("{label}-seed{seed}");
            if let Some(r) = read_record(&records_dir.join(&name))? {
                println!("sweep [{k}/{total}] {name}: done (node recall {:.3}), skipped", r.row.node_recall);
                results[i] = Some(r);
                continue;
            }
            let cfg_path = cfg_dir.join(format!("{name}.toml"));
            std::fs::write(&cfg_path, toml::to_string(&cfg)?).with_context(|| format!("writing {}", cfg_path.display()))?;
            let run_dir = runs_dir.join(&name);
            let mut resume = essg_net::stored::has_checkpoint(&run_dir);
            let parked = parked_dir.join(&name);
            let mut from = String::new();
            if !resume && parked.is_dir() {
                let ckpt = park::restore(&parked, &run_dir)?;
                (resume, from) = (true, format!(" from {} ({ckpt})", parked.display()));
            }
            let log = runs_dir.join(format!("{name}.log"));
            println!(
                "sweep [{k}/{total}] {name}: {}{from} ({}, log {})",
                if resume { "resuming" } else { "training" },
                run_dir.display(),
                log.display()
            );
            let mut c = crate::child::learner_command(&log)?;
            // The restart logic of every restart (Slurm, Compose): resume from the newest
            // intact checkpoint, or start over a run killed before its first one.
            c.arg("--run-dir").arg(&run_dir).args(["--device", &a.device, "--resume-or-start", "--config"]).arg(&cfg_path);
            if let Some(t) = threads {
                c.args(["--threads", &t.to_string()]);
            }
            let child = c.spawn().with_context(|| format!("starting the learner of {name}"))?;
            let parked_ckpt = essg_net::stored::latest_verified(&parked);
            let now = Instant::now();
            running.push(Running { index: i, k, label, seed, name, run_dir, log, child, started: now, parked_at: now, parked_ckpt });
        }
        if running.is_empty() {
            break;
        }
        if let Some(every) = a.park_every {
            for r in running.iter_mut().filter(|r| r.parked_at.elapsed().as_secs() >= every) {
                r.parked_at = Instant::now();
                let wall = wall_so_far(&r.run_dir) + r.started.elapsed().as_secs_f64();
                if r.parked_ckpt != essg_net::stored::latest_verified(&r.run_dir) {
                    match park::park(&r.run_dir, &parked_dir.join(&r.name), wall) {
                        Ok(Some(c)) => r.parked_ckpt = Some(c),
                        Ok(None) => {}
                        Err(e) => eprintln!("sweep: {}: not parked this time: {e:#}", r.name),
                    }
                }
            }
        }
        // A run's segment that ends without its record: parked as it stands.
        let park_now = |r: &Running, wall: f64| {
            if a.park_every.is_some() {
                match park::park(&r.run_dir, &parked_dir.join(&r.name), wall) {
                    Ok(Some(c)) => println!("sweep: {} parked in {} ({c})", r.name, parked_dir.join(&r.name).display()),
                    Ok(None) => println!("sweep: {} has no checkpoint to park", r.name),
                    Err(e) => eprintln!("sweep: {}: not parked: {e:#}", r.name),
                }
            }
        };
        if stop.load(Ordering::SeqCst) {
            for r in &running {
                crate::child::terminate(&r.child);
            }
            let names: Vec<String> = running.iter().map(|r| r.name.clone()).collect();
            for mut r in running.drain(..) {
                let _ = r.child.wait();
                let wall = add_wall(&r.run_dir, r.started.elapsed().as_secs_f64())?;
                park_now(&r, wall);
            }
            bail!("stopped by a signal during {}; rerun the same command to continue the sweep", names.join(", "));
        }
        let mut i = 0;
        while i < running.len() {
            let Some(status) = running[i].child.try_wait()? else {
                i += 1;
                continue;
            };
            let r = running.swap_remove(i);
            let wall = add_wall(&r.run_dir, r.started.elapsed().as_secs_f64())?;
            if !status.success() {
                park_now(&r, wall);
                if stop.load(Ordering::SeqCst) {
                    continue;
                }
                let text = std::fs::read_to_string(&r.log).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(12).collect();
                bail!(
                    "{}: the learner failed ({status}); the end of {}:\n{}",
                    r.name,
                    r.log.display(),
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                );
            }
            let res = final_evaluation(&r.run_dir, &r.label, r.seed, a.episodes, &a.device, wall)?;
            write_record(&records_dir, &r.name, &r.run_dir, &res)?;
            std::fs::remove_file(r.run_dir.join(WALL_FILE)).ok();
            let parked = parked_dir.join(&r.name);
            if parked.exists() {
                std::fs::remove_dir_all(&parked).with_context(|| format!("removing {}, which its record replaces", parked.display()))?;
            }
            println!(
                "sweep [{}/{total}] {}: node recall {:.3} ± {:.3} over {} episodes, {} blocks, {} env steps, {:.0} s",
                r.k, r.name, res.row.node_recall, res.row.node_recall_std, res.row.episodes, res.blocks, res.env_steps, res.wall_seconds
            );
            results[r.index] = Some(res);
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let results: Vec<RunResult> = results.into_iter().flatten().collect();
    let table = aggregate(&results);
    std::fs::write(
        a.out.join("results.json"),
        serde_json::to_vec_pretty(
            &serde_json::json!({ "budget": a.budget, "scale": a.scale, "episodes": a.episodes, "scenarios": table, "runs": results }),
        )?,
    )?;
    let header = format!(
        "Held-out FloorPlan28-30, {} episodes per scene, final checkpoint of each run; budget {} per run, scale {}, seeds {}-{}.\n`essg-learner sweep --scenarios {} --seeds {} --seed {} --budget {} --scale {} --out {}`",
        a.episodes,
        a.budget,
        a.scale,
        a.seed,
        a.seed + a.seeds - 1,
        a.scenarios,
        a.seeds,
        a.seed,
        a.budget,
        a.scale,
        a.out.display()
    );
    let md = results_markdown(&table, &header);
    std::fs::write(a.out.join("results.md"), &md)?;
    print!("{md}");
    plot(&a.out, &scenarios.iter().map(|s| s.0.clone()).collect::<Vec<_>>(), a.seed, a.seeds);
    Ok(())
}

/// A run the sweep trains now, in a child learner.
struct Running {
    index: usize,
    k: usize,
    label: String,
    seed: u64,
    name: String,
    run_dir: PathBuf,
    log: PathBuf,
    child: std::process::Child,
    started: Instant,
    /// When the run was last parked (or started), and the checkpoint its parked copy holds.
    parked_at: Instant,
    parked_ckpt: Option<String>,
}

/// Wall-clock of a run's earlier segments (interrupted sweeps), seconds.
fn wall_so_far(run_dir: &Path) -> f64 {
    std::fs::read_to_string(run_dir.join(WALL_FILE)).ok().and_then(|s| s.trim().parse().ok()).unwrap_or(0.0)
}

/// Adds `seconds` to the run's wall-clock so far and returns the sum.
fn add_wall(run_dir: &Path, seconds: f64) -> Result<f64> {
    let p = run_dir.join(WALL_FILE);
    let total = wall_so_far(run_dir) + seconds;
    if run_dir.is_dir() {
        std::fs::write(&p, format!("{total}")).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(total)
}

/// The files of a record beside its `final.json`.
const RECORD_FILES: [&str; 3] = ["eval.jsonl", "metrics.csv", "config.toml"];

/// The result of a finished run's record, `None` when there is none.
fn read_record(dir: &Path) -> Result<Option<RunResult>> {
    let p = dir.join("final.json");
    if !p.exists() {
        return Ok(None);
    }
    let r = serde_json::from_slice(&std::fs::read(&p)?)
        .with_context(|| format!("{}: not a sweep result (delete its record folder to redo the run)", p.display()))?;
    Ok(Some(r))
}

/// Writes a run's record into `records/<name>/`: assembled in a temporary folder, then
/// renamed into place, so a record is whole or absent.
fn write_record(records: &Path, name: &str, run_dir: &Path, r: &RunResult) -> Result<()> {
    let tmp = records.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    for f in RECORD_FILES {
        let from = run_dir.join(f);
        std::fs::copy(&from, tmp.join(f)).with_context(|| format!("copying {} into the record", from.display()))?;
        essg_sim::durable::sync_file(&tmp.join(f)).with_context(|| format!("syncing the record's {f}"))?;
    }
    essg_sim::durable::write_synced(&tmp.join("final.json"), &serde_json::to_vec_pretty(r)?).context("writing final.json")?;
    let fin = records.join(name);
    let _ = std::fs::remove_dir_all(&fin);
    std::fs::rename(&tmp, &fin).with_context(|| format!("moving the record into {}", fin.display()))?;
    essg_sim::durable::sync_dir(records).with_context(|| format!("syncing {}", records.display()))?;
    Ok(())
}

/// The final held-out table of a finished run, as `--eval-only` gives it.
fn final_evaluation(run_dir: &Path, scenario: &str, seed: u64, episodes: usize, device: &str, wall: f64) -> Result<RunResult> {
    let cfg = RunConfig::load(&run_dir.join("config.toml"))?;
    let mut t = Trainer::new(cfg.clone(), crate::select_device(device)?, None)?;
    t.resume_from(run_dir, None)?;
    let eps = t.evaluate(episodes, cfg.train.seed ^ 0xe7a1)?;
    let row = TableRow::from_episodes(&format!("{scenario} seed {seed}"), &eps);
    Ok(RunResult {
        scenario: scenario.into(),
        seed,
        row,
        blocks: t.block,
        env_steps: t.env_steps,
        block_seconds: t.seconds,
        wall_seconds: wall,
    })
}

/// Draws the curves and path-length figures with `essg-eval plot` when it sits beside this
/// binary; else says how.
fn plot(out: &Path, labels: &[String], seed: u64, seeds: u64) {
    let groups: Vec<String> = labels
        .iter()
        .flat_map(|l| {
            let mut g = vec!["--runs".to_string()];
            g.extend(
                (seed..seed + seeds)
                    .map(|s| out.join("records").join(format!("{l}-seed{s}")))
                    .filter(|d| d.is_dir())
                    .map(|d| d.display().to_string()),
            );
            g.extend(["--label".to_string(), l.clone()]);
            g
        })
        .collect();
    for (kind, file) in [("curves", "curves.svg"), ("paths", "paths.svg")] {
        let mut args = vec!["plot".to_string(), kind.to_string()];
        args.extend(groups.iter().cloned());
        args.extend(["--out".to_string(), out.join(file).display().to_string()]);
        eval_plot(&args, &out.join(file));
    }
}

/// Runs `essg-eval ARGS` (a figure) when it sits beside this binary; else says how.
pub fn eval_plot(args: &[String], file: &Path) {
    let eval = std::env::current_exe().ok().and_then(|p| p.parent().map(|d| d.join("essg-eval"))).filter(|p| p.is_file());
    match &eval {
        Some(bin) => match std::process::Command::new(bin).args(args).status() {
            Ok(s) if s.success() => println!("figure: {}", file.display()),
            Ok(s) => eprintln!("essg-eval {} failed ({s})", args.join(" ")),
            Err(e) => eprintln!("essg-eval {}: {e}", args.join(" ")),
        },
        None => eprintln!("essg-eval is not beside this binary; draw the figure with: essg-eval {}", args.join(" ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(scenario: &str, seed: u64, nr: f64) -> RunResult {
        let row = TableRow { label: scenario.into(), episodes: 90, node_recall: nr, episode_length: 40.0, ..TableRow::default() };
        RunResult { scenario: scenario.into(), seed, row, blocks: 1, env_steps: 10, block_seconds: 1.0, wall_seconds: 2.0 }
    }

    #[test]
    fn budgets_parse_and_refuse_nonsense() {
        assert_eq!(Budget::parse("blocks:40").unwrap(), Budget::Blocks(40));
        assert_eq!(Budget::parse("steps: 1000").unwrap(), Budget::Steps(1000));
        assert_eq!(Budget::parse("seconds:600").unwrap(), Budget::Seconds(600));
        for bad in ["40", "blocks:0", "blocks:-1", "minutes:5", "seconds:x"] {
            assert!(Budget::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn aggregation_takes_the_t_interval_over_seeds() {
        let runs = [result("s7", 1, 0.5), result("s7", 2, 0.7), result("recipe", 1, 0.8), result("s7", 3, 0.9)];
        let t = aggregate(&runs);
        assert_eq!(t.len(), 2);
        assert_eq!((t[0].scenario.as_str(), t[0].seeds, t[1].seeds), ("s7", 3, 1));
        let nr = t[0].node_recall;
        // Mean 0.7, sample std 0.2, half-width t(0.975, 2) * 0.2 / sqrt(3) = 0.4968.
        assert!((nr.mean - 0.7).abs() < 1e-12 && (nr.std - 0.2).abs() < 1e-12);
        assert!((nr.half() - 4.302653 * 0.2 / 3f64.sqrt()).abs() < 1e-6, "{nr:?}");
        // One seed: no interval.
        assert_eq!((t[1].node_recall.lo, t[1].node_recall.hi), (0.8, 0.8));
        assert_eq!(t[0].paper.unwrap()[0], 0.91, "the paper's S7 row");
        assert!(t[1].paper.is_none());
        let md = results_markdown(&t, "header");
        assert!(md.contains("| s7 | 3 | 0.700 ± 0.497 |") && md.contains("| 0.91 ± 0.15 |"), "{md}");
    }

    #[test]
    fn the_small_scale_keeps_the_scenario_and_swaps_the_network_and_cache() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper");
        let s7 = RunConfig::load(&dir.join("s7.toml")).unwrap();
        let small = small_scale(s7.clone());
        small.validate().unwrap();
        assert_eq!(small.net(), NetConfig { use_depth: true, stop_prior: s7.net().stop_prior, ..NetConfig::small() });
        assert_eq!(
            (small.data.cache_preset.as_str(), small.data.cache.file_name().unwrap().to_str().unwrap()),
            ("small", "ithor-small.lmdb")
        );
        assert_eq!((small.ppo.lr, small.env.action_space, small.train.algorithm), (s7.ppo.lr, s7.env.action_space, s7.train.algorithm));
        let base = small_scale(RunConfig::load(&dir.join("baseline.toml")).unwrap());
        base.validate().unwrap();
        assert!(base.imitation.enabled && !base.net().use_depth);
        let recipe = RunConfig::load(&dir.join("../recipe.toml")).unwrap();
        assert_eq!(small_scale(recipe.clone()).net(), recipe.net(), "configs at small stay as they are");
    }
}
