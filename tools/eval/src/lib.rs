//! The `essg-eval` command: run the reference policies (uniform random and the oracle
//! planner) on held-out scenes of a cache and print the paper's final-table columns.
//! Without `--cache` it builds the embedded default first: procedural kitchens, the last
//! three held out. `essg-eval plot ...` draws the paper's figures as SVG files (`plot`).

pub mod ceiling;
pub mod plot;
pub mod runs;
/// Mean and 95 % t-intervals over seeds (in essg-sim, shared with the learner's sweep).
pub use essg_sim::stats;
pub mod traj;

use anyhow::{bail, Context, Result};
use clap::Parser;
use essg_learner::config::RunConfig;
use essg_sim::cache::Cache;
use essg_sim::env::{EpisodeStats, World};
use essg_sim::eval::{first_episodes, format_table, scene_seed, FirstEpisode, TableRow};
use essg_sim::plan::policy::{PlannerOpts, ReferenceBatch};
use essg_sim::plan::stopping::{self, StopBound};
use essg_sim::plan::EgoWorld;
use essg_sim::sources;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser, Debug)]
#[command(
    name = "essg-eval",
    version,
    about = "Evaluate reference policies on held-out cached scenes (the paper's final-table columns)",
    args_conflicts_with_subcommands = true
)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub command: Option<EvalCommand>,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Policies to evaluate: `random`, `oracle`, `explorer` (comma separated).
    #[arg(long, default_value = "random,oracle")]
    pub policy: String,
    /// Episodes per held-out scene (at least 1).
    #[arg(long, default_value_t = 30, value_parser = episodes)]
    pub episodes: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Beside each policy's row, the most Node Recall its own walks would give if each
    /// episode were ended by Stop where it pays, within this mean length (steps), and with
    /// every episode ended as this step (`essg_sim::plan::stopping`).
    #[arg(long)]
    pub stop_bound: Option<f64>,
    /// Write each episode's Node Recall after every step to this file, one JSON line per
    /// episode (policy, scene, start, length, stopped, recall): the data of a stopping
    /// analysis (`essg_sim::plan::stopping`) for rules this command does not know.
    #[arg(long)]
    pub curves: Option<PathBuf>,
    /// With --curves: each line also holds, per state of the episode (before each of its
    /// steps), what the explorer's Stop rules read there (`policy::StopSignals`: its best
    /// two-step score, its walk's gain per move, the worth its edges hold), the objects the
    /// graph has seen and their summed deficit to tau, counted by an explorer (the
    /// explorer of --config) that replays the episode.
    #[arg(long, requires = "curves")]
    pub stop_signals: bool,
}

/// Which cache, action space, stage, held-out scenes and seed: the arguments shared by
/// `essg-eval` and its `plot` subcommands.
#[derive(clap::Args, Debug, Clone)]
pub struct WorldArgs {
    /// Cache file; without it the embedded default (procedural kitchens) is built.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Where to build the embedded default cache when --cache is absent.
    #[arg(long, default_value = "runs/default-cache.lmdb")]
    pub default_cache: PathBuf,
    /// Number of procedural kitchens of the embedded default.
    #[arg(long, default_value_t = 12)]
    pub procgen: usize,
    /// Run config (configs/*.toml) whose environment the policies step: its `[env]` (action
    /// space, step budget, kinematics, and `[env.ego]`, the explorer's frontier) and the
    /// explorer's planner: `[stop]` when its rule is "explorer" (frontier weight, look-ahead,
    /// Stop rule), else `[teacher]` (frontier, lookahead, stop_below, stop_at). Its other
    /// tables are not read. Without it: the defaults (the paper's MH environment).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Curriculum stage whose masks apply (1-4; 4 = full action space).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u8).range(1..=4))]
    pub stage: u8,
    /// Held-out scenes (default: FloorPlan28-30 when the cache has them, else its last three).
    #[arg(long)]
    pub heldout: Option<String>,
    /// Seed of the start poses and of the random policy.
    #[arg(long, default_value_t = 7271)]
    pub seed: u64,
    /// A diagnostic explorer told where the objects are: its frontier counts each unseen cell
    /// as the ground-truth nodes whose box centre lies in it (`frontier::SceneView::apply_labels`;
    /// it reads the labels of the scenes it is evaluated on: the most a prior of where
    /// objects are could give).
    #[arg(long)]
    pub frontier_labels: bool,
}

impl Default for WorldArgs {
    fn default() -> Self {
        WorldArgs {
            cache: None,
            default_cache: PathBuf::from("runs/default-cache.lmdb"),
            procgen: 12,
            config: None,
            stage: 4,
            heldout: None,
            seed: 7271,
            frontier_labels: false,
        }
    }
}

/// `--episodes`: a whole number of at least 1 (a table of no episodes would print zeros).
pub fn episodes(s: &str) -> std::result::Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("0 episodes: use at least 1 per scene".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

/// Subcommands; without one, `essg-eval` evaluates the reference policies.
#[derive(clap::Subcommand, Debug)]
pub enum EvalCommand {
    /// Draw the paper's figures as SVG files: learning curves, path-length scatter,
    /// top-down trajectory maps.
    Plot {
        #[command(subcommand)]
        figure: plot::PlotCommand,
    },
    /// The Node Recall ceiling of the held-out scenes (what the kinematics and redundancy
    /// control let any policy complete, with no step limit) beside the oracle at 20 and 40
    /// steps, and the nodes that can never be completed, with the reason.
    Ceiling(ceiling::CeilingArgs),
}

impl WorldArgs {
    /// The run config of `--config` (checked), the defaults without it.
    pub fn run_config(&self) -> Result<RunConfig> {
        match &self.config {
            Some(p) => Ok(RunConfig::load(p)?),
            None => Ok(RunConfig::default()),
        }
    }

    /// Opens the cache (building the embedded default at `default_cache` when `cache` is
    /// `None` and it is missing) and prepares the world of the run config's `[env]` and its
    /// held-out scenes.
    pub fn open(&self) -> Result<(Arc<EgoWorld>, Cache, Vec<usize>)> {
        let cfg = self.run_config()?.env;
        let path = self.cache.clone().unwrap_or_else(|| self.default_cache.clone());
        let cache = if self.cache.is_none() {
            sources::open_or_build(
                &path,
                &essg_sim::cache::CacheParams::small(),
                &sources::SceneSource::Procedural { count: self.procgen },
                &|_| {},
                None,
            )?
        } else {
            Cache::open(&path)?
        };
        let mut world = EgoWorld::new(World::new(&cache, cfg)?)?;
        if self.frontier_labels {
            let w = Arc::get_mut(&mut world).context("the world is shared before its views are labelled")?;
            let scenes = Arc::clone(&w.world);
            for (s, v) in scenes.scenes.iter().zip(w.views.iter_mut()) {
                v.apply_labels(s);
            }
        }
        let names: Vec<String> = match self.heldout.as_deref() {
            Some(s) => sources::parse_scene_list(s).map_err(anyhow::Error::msg)?,
            None => {
                let paper = sources::parse_scene_list(sources::HELDOUT_SCENES).unwrap();
                if paper.iter().all(|n| world.scene_index(n).is_some()) {
                    paper
                } else {
                    world.scenes.iter().rev().take(3).rev().map(|s| s.name.clone()).collect()
                }
            }
        };
        let scenes = essg_sim::eval::heldout_scenes(&world, &names).map_err(anyhow::Error::msg)?;
        if let Some((key, n)) = world.cfg.ego.label_leak(&names) {
            bail!("env.ego.{key}: {n} is a held-out scene: the frontier would read the labels it is evaluated on");
        }
        Ok((world, cache, scenes))
    }

    /// How the oracle and the explorer plan, from the run config: the explorer of `[stop]`
    /// when its rule is "explorer" (the Stop rule a learned policy's evaluation applies),
    /// else the teacher's (`[teacher]` frontier, lookahead and Stop).
    pub fn planner_opts(&self) -> Result<PlannerOpts> {
        let cfg = self.run_config()?;
        Ok(match cfg.stop.rule_stop() {
            Some(r) => PlannerOpts { frontier: r.frontier, lookahead: r.lookahead, stop: r.rule },
            None => PlannerOpts { frontier: cfg.teacher.frontier as f32, lookahead: cfg.teacher.lookahead, stop: cfg.teacher.stop_rule() },
        })
    }
}

/// Runs `episodes` episodes per scene of `scenes` with a reference policy, returning their
/// stats: the first episode of each of `episodes` envs per scene, in the one evaluation
/// loop and from the same start poses as a learned policy evaluated with the same seed.
/// `opts` say how the oracle and the explorer plan (the random policy ignores them).
pub fn evaluate(
    world: &Arc<EgoWorld>,
    scenes: &[usize],
    policy: &str,
    stage: u8,
    episodes: usize,
    seed: u64,
    opts: PlannerOpts,
) -> Result<Vec<EpisodeStats>> {
    Ok(evaluate_episodes(world, scenes, policy, stage, episodes, seed, opts)?.into_iter().map(|f| f.stats).collect())
}

/// [`evaluate`], keeping each episode's start, actions and Node Recall after every step.
pub fn evaluate_episodes(
    world: &Arc<EgoWorld>,
    scenes: &[usize],
    policy: &str,
    stage: u8,
    episodes: usize,
    seed: u64,
    opts: PlannerOpts,
) -> Result<Vec<FirstEpisode>> {
    let mut out = Vec::new();
    for (k, &si) in scenes.iter().enumerate() {
        let mut batch = ReferenceBatch::new(world, si, episodes, stage, scene_seed(seed, k), policy, opts)?;
        out.extend(first_episodes(&mut batch)?);
    }
    Ok(out)
}

/// What the kinds' near weights learnt from `scenes` say: the mean number of nodes around an
/// object there, and the kinds that weigh least and most.
pub fn near_line(n: &essg_sim::plan::prior::NearPrior, scenes: &str) -> String {
    let mut kinds: Vec<(f32, &str)> = n
        .weights()
        .iter()
        .enumerate()
        .filter_map(|(k, &w)| essg_sim::vocab::OBJECT_TYPES.get(k).map(|name| (w, *name)))
        .filter(|x| x.0 != 1.0)
        .collect();
    kinds.sort_by(|a, b| a.0.total_cmp(&b.0));
    let show = |v: &[(f32, &str)]| v.iter().map(|(w, k)| format!("{k} {w:.2}")).collect::<Vec<_>>().join(", ");
    let lo = &kinds[..kinds.len().min(4)];
    let hi = &kinds[kinds.len().saturating_sub(4)..];
    format!("near weights from {scenes} ({} objects, {:.2} nodes around one): least {}; most {}", n.objects(), n.mean(), show(lo), show(hi))
}

pub fn run(a: EvalArgs) -> Result<()> {
    match a.command {
        Some(EvalCommand::Plot { figure }) => return plot::run(figure),
        Some(EvalCommand::Ceiling(c)) => return ceiling::run(c),
        None => {}
    }
    let (world, cache, scenes) = a.world.open()?;
    let space = world.cfg.action_space;
    let path = cache.path.clone();
    let names: Vec<String> = scenes.iter().map(|&s| world.scenes[s].name.clone()).collect();
    let mut rows = Vec::new();
    let mut bounds = Vec::new();
    let mut curves = match &a.curves {
        Some(p) => {
            Some(std::io::BufWriter::new(std::fs::File::create(p).with_context(|| format!("--curves: cannot create {}", p.display()))?))
        }
        None => None,
    };
    let opts = a.world.planner_opts()?;
    for p in a.policy.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let eps = evaluate_episodes(&world, &scenes, p, a.world.stage, a.episodes, a.world.seed, opts)?;
        let label = format!("{p} ({})", space.name());
        if let Some(w) = curves.as_mut() {
            let signals = if a.stop_signals {
                Some(stopping::replay_signals(&world, a.world.stage, &eps, opts.frontier, opts.lookahead).map_err(anyhow::Error::msg)?)
            } else {
                None
            };
            stopping::write_curves(w, &label, &eps, signals.as_deref())
                .with_context(|| format!("--curves: writing {}", a.curves.as_ref().map(|p| p.display().to_string()).unwrap_or_default()))?;
        }
        if let Some(budget) = a.stop_bound {
            bounds.push(stopping::report(&label, &eps, budget).map_err(anyhow::Error::msg)?);
        }
        rows.push(TableRow::from_episodes(&label, &eps.into_iter().map(|f| f.stats).collect::<Vec<_>>()));
    }
    if a.json {
        let bounds: Vec<&StopBound> = bounds.iter().map(|b| &b.1).collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"cache": path, "scenes": names, "rows": rows, "stop_bounds": bounds}))?
        );
    } else {
        println!("held-out scenes: {} ({} episodes each), cache {}", names.join(", "), a.episodes, path.display());
        if let Some(n) = &world.near {
            println!("{}", near_line(n, &world.cfg.ego.near_scenes));
        }
        print!("{}", format_table(&rows));
        for (line, _) in &bounds {
            println!("{line}");
        }
    }
    Ok(())
}
