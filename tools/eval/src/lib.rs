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
use essg_sim::actions::ActionSpace;
use essg_sim::cache::Cache;
use essg_sim::env::{EnvConfig, EpisodeStats, World};
use essg_sim::eval::{first_episodes, format_table, scene_seed, FirstEpisode, ReferenceBatch, TableRow};
use essg_sim::kinematics::KinematicsMode;
use essg_sim::sources;
use essg_sim::stopping::{self, StopBound};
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
    /// The explorer's weight of the frontier: of one unseen floor or edge cell in view (`common/sim/src/frontier.rs`).
    #[arg(long, default_value_t = essg_sim::policy::EXPLORER_FRONTIER)]
    pub frontier: f32,
    /// The oracle and the explorer score each motion by its own gain only, without the best
    /// second step after it (the planners' default look-ahead).
    #[arg(long)]
    pub no_lookahead: bool,
    /// The explorer rolls out its best CANDIDATES motions for HORIZON imagined views each,
    /// later views weighed by DISCOUNT per step, and takes the best roll-out
    /// (`essg_sim::imagine`): `C,H,D`, for example `8,6,0.8`.
    #[arg(long, value_parser = |s: &str| essg_sim::imagine::Rollout::parse(s))]
    pub rollout: Option<essg_sim::imagine::Rollout>,
    /// The explorer stops when its best motion's two-step score (gains toward tau plus the
    /// weighed frontier worth) is below this (none: it walks on to the budget).
    #[arg(long)]
    pub explorer_stop: Option<f32>,
    /// With --explorer-stop: the explorer walks on while the best gain per move of its walk
    /// over every reachable pose is at least this, times (steps / 25)^RISE.
    #[arg(long)]
    pub explorer_stop_rate: Option<f32>,
    /// With --explorer-stop-rate: how the rate's threshold rises with the steps taken.
    #[arg(long, default_value_t = 0.0)]
    pub explorer_stop_rise: f32,
    /// With --explorer-stop: the explorer walks on while the edge cells still hold at least
    /// this worth that some pose can show.
    #[arg(long)]
    pub explorer_stop_left: Option<f32>,
    /// The explorer ends every episode with Stop as this step (the clock's rule).
    #[arg(long)]
    pub explorer_stop_at: Option<u32>,
    /// Episodes per held-out scene.
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Beside each policy's row, the most Node Recall its own walks would give if each
    /// episode were ended by Stop where it pays, within this mean length (steps), and with
    /// every episode ended as this step (`essg_sim::stopping`).
    #[arg(long)]
    pub stop_bound: Option<f64>,
    /// Write each episode's Node Recall after every step to this file, one JSON line per
    /// episode (policy, scene, start, length, stopped, recall): the data of a stopping
    /// analysis (`essg_sim::stopping`) for rules this command does not know.
    #[arg(long)]
    pub curves: Option<PathBuf>,
    /// With --curves: each line also holds, per state of the episode (before each of its
    /// steps), what the explorer's Stop rules read there (`policy::StopSignals`: its best
    /// two-step score, its walk's gain per move, the worth its edges hold), the objects the
    /// graph has seen and their summed deficit to tau, counted by an explorer (this
    /// command's frontier options) that replays the episode.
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
    /// Action space: sh16, sh504 or mh.
    #[arg(long, default_value = "mh")]
    pub action_space: String,
    /// Curriculum stage whose masks apply (1-4; 4 = full action space).
    #[arg(long, default_value_t = 4)]
    pub stage: u8,
    /// Held-out scenes (default: FloorPlan28-30 when the cache has them, else its last three).
    #[arg(long)]
    pub heldout: Option<String>,
    /// Seed of the start poses and of the random policy.
    #[arg(long, default_value_t = 7271)]
    pub seed: u64,
    /// Reproduce the reference code's lattice-rounding kinematics.
    #[arg(long)]
    pub reference_kinematics: bool,
    /// Step budget of an episode (default: the paper's 40).
    #[arg(long)]
    pub max_steps: Option<u32>,
    /// The explorer's frontier: the worth of an unseen floor cell against 1 for an edge cell
    /// (`[env.ego] floor_worth`).
    #[arg(long, default_value_t = essg_sim::frontier::FLOOR_VALUE)]
    pub frontier_floor: f32,
    /// The explorer's frontier: the worth of an unseen deep cell (`[env.ego] deep_worth`).
    #[arg(long, default_value_t = essg_sim::frontier::DEEP_VALUE)]
    pub frontier_deep: f32,
    /// The explorer's frontier: the share of a cell's objects a view shows per distance band
    /// over the view's 1.5 m, comma-separated (`[env.ego] sight`; none: all of it).
    #[arg(long, value_delimiter = ',')]
    pub frontier_sight: Vec<f32>,
    /// The explorer's frontier: learn each unseen cell's worth from the labels of these
    /// scenes (`[env.ego] prior_scenes`, a scene list; none of the held-out scenes).
    #[arg(long)]
    pub frontier_prior: Option<String>,
    /// A diagnostic explorer told where the objects are: its frontier counts each unseen cell
    /// as the ground-truth nodes whose box centre lies in it (`frontier::SceneView::apply_labels`;
    /// it reads the labels of the scenes it is evaluated on: the most a prior of where
    /// objects are could give).
    #[arg(long, conflicts_with = "frontier_prior")]
    pub frontier_labels: bool,
    /// The explorer's frontier: learn what a view shows of each cell from the labels of these
    /// scenes (`[env.ego] sight_scenes`, a scene list; none of the held-out scenes).
    #[arg(long)]
    pub frontier_sight_from: Option<String>,
    /// The explorer's frontier: what each object the episode has seen adds to the worth of
    /// the unseen cells around it, as a share of their own (`[env.ego] near_worth`; 0: off).
    #[arg(long, default_value_t = 0.0)]
    pub frontier_near: f32,
    /// The radius of `--frontier-near` around a seen object's cell, cells (`[env.ego] near_cells`).
    #[arg(long, default_value_t = 1)]
    pub frontier_near_cells: u32,
    /// The explorer's frontier: how far a view reaches, metres (`[env.ego] view_distance`;
    /// the `--frontier-sight` bands divide it equally).
    #[arg(long, default_value_t = 1.5)]
    pub frontier_view: f32,
    /// The explorer's frontier: nest the `--frontier-sight` bands (`[env.ego] sight_nested`):
    /// a cell keeps the largest share any view has shown of it, and a view adds only what its
    /// share exceeds that by.
    #[arg(long)]
    pub frontier_nested: bool,
    /// The explorer's frontier: weigh `--frontier-near` by the seen object's kind, learnt
    /// from the labels of these scenes (`[env.ego] near_scenes`, a scene list; none of the
    /// held-out scenes).
    #[arg(long)]
    pub frontier_near_from: Option<String>,
}

impl Default for WorldArgs {
    fn default() -> Self {
        WorldArgs {
            cache: None,
            default_cache: PathBuf::from("runs/default-cache.lmdb"),
            procgen: 12,
            action_space: "mh".into(),
            stage: 4,
            heldout: None,
            seed: 7271,
            reference_kinematics: false,
            max_steps: None,
            frontier_floor: essg_sim::frontier::FLOOR_VALUE,
            frontier_deep: essg_sim::frontier::DEEP_VALUE,
            frontier_sight: Vec::new(),
            frontier_prior: None,
            frontier_labels: false,
            frontier_sight_from: None,
            frontier_near: 0.0,
            frontier_near_cells: 1,
            frontier_near_from: None,
            frontier_view: 1.5,
            frontier_nested: false,
        }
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
    /// Opens the cache (building the embedded default at `default_cache` when `cache` is
    /// `None` and it is missing) and prepares the world and its held-out scenes.
    pub fn open(&self) -> Result<(Arc<World>, Cache, Vec<usize>)> {
        let (cache, default_cache, procgen, action_space, reference_kinematics, heldout) = (
            self.cache.as_deref(),
            &self.default_cache,
            self.procgen,
            &self.action_space,
            self.reference_kinematics,
            self.heldout.as_deref(),
        );
        let space = ActionSpace::parse(action_space).with_context(|| format!("unknown action space {action_space:?} (sh16, sh504, mh)"))?;
        let path = match cache {
            Some(p) => p.to_path_buf(),
            None => default_cache.to_path_buf(),
        };
        let cache = if cache.is_none() {
            sources::open_or_build(
                &path,
                &essg_sim::cache::CacheParams::small(),
                &sources::SceneSource::Procedural { count: procgen },
                &|_| {},
                None,
            )?
        } else {
            Cache::open(&path)?
        };
        let cfg = EnvConfig {
            action_space: space,
            kinematics: if reference_kinematics { KinematicsMode::Reference } else { KinematicsMode::Continuous },
            max_steps: self.max_steps.unwrap_or(EnvConfig::default().max_steps),
            ego: essg_sim::ego::EgoConfig {
                floor_worth: self.frontier_floor,
                deep_worth: self.frontier_deep,
                sight: self.frontier_sight.clone(),
                prior_scenes: self.frontier_prior.clone().unwrap_or_default(),
                sight_scenes: self.frontier_sight_from.clone().unwrap_or_default(),
                near_worth: self.frontier_near,
                near_cells: self.frontier_near_cells,
                near_scenes: self.frontier_near_from.clone().unwrap_or_default(),
                view_distance: self.frontier_view,
                sight_nested: self.frontier_nested,
                ..Default::default()
            },
            ..EnvConfig::default()
        };
        cfg.validate()?;
        let mut world = World::new(&cache, cfg)?;
        if self.frontier_labels {
            let w = Arc::get_mut(&mut world).context("the world is shared before its views are labelled")?;
            for (s, v) in w.scenes.iter().zip(w.views.iter_mut()) {
                v.apply_labels(s);
            }
        }
        let names: Vec<String> = match heldout {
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
            let flag = match key {
                "prior_scenes" => "--frontier-prior",
                "sight_scenes" => "--frontier-sight-from",
                "near_scenes" => "--frontier-near-from",
                other => other,
            };
            bail!("{flag}: {n} is a held-out scene: the frontier would read the labels it is evaluated on");
        }
        Ok((world, cache, scenes))
    }
}

/// Runs `episodes` episodes per scene of `scenes` with a reference policy, returning their
/// stats: the first episode of each of `episodes` envs per scene, in the one evaluation
/// loop and from the same start poses as a learned policy evaluated with the same seed.
/// `opts` say how the oracle and the explorer plan (the random policy ignores them).
pub fn evaluate(
    world: &Arc<World>,
    scenes: &[usize],
    policy: &str,
    stage: u8,
    episodes: usize,
    seed: u64,
    opts: essg_sim::policy::PlannerOpts,
) -> Result<Vec<EpisodeStats>> {
    Ok(evaluate_episodes(world, scenes, policy, stage, episodes, seed, opts)?.into_iter().map(|f| f.stats).collect())
}

/// [`evaluate`], keeping each episode's start, actions and Node Recall after every step.
pub fn evaluate_episodes(
    world: &Arc<World>,
    scenes: &[usize],
    policy: &str,
    stage: u8,
    episodes: usize,
    seed: u64,
    opts: essg_sim::policy::PlannerOpts,
) -> Result<Vec<FirstEpisode>> {
    let mut out = Vec::new();
    for (k, &si) in scenes.iter().enumerate() {
        let mut batch = ReferenceBatch::new(world, si, episodes, stage, scene_seed(seed, k), policy, opts)?;
        out.extend(first_episodes(&mut batch)?);
    }
    Ok(out)
}

/// What the explorer's object prior learned: the mean worth of each class of cells in its
/// scenes, and the range over the edge bins.
pub fn prior_line(p: &essg_sim::prior::ObjectPrior, scenes: &str) -> String {
    let edges: Vec<f32> = (0..essg_sim::prior::BINS as u8)
        .filter(|&b| essg_sim::prior::class(b) == 1 && p.cells[b as usize] > 0)
        .map(|b| p.worth(b))
        .collect();
    let (lo, hi) = edges.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &w| (l.min(w), h.max(w)));
    format!(
        "object prior from {scenes} ({} cells, {} nodes): worth of a floor cell {:.3}, an edge cell {:.3} ({:.3} to {:.3} by shape), a deep cell {:.3}",
        p.cells.iter().sum::<u64>(),
        p.objects.iter().sum::<u64>(),
        p.class_worth(0),
        p.class_worth(1),
        lo,
        hi,
        p.class_worth(2)
    )
}

/// What the kinds' near weights learnt from `scenes` say: the mean number of nodes around an
/// object there, and the kinds that weigh least and most.
pub fn near_line(n: &essg_sim::prior::NearPrior, scenes: &str) -> String {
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

/// What the explorer's sight model learned: the share of the nodes in range that one view
/// discovers, per facing of the cell and per distance band.
pub fn sight_line(m: &essg_sim::prior::SightModel, scenes: &str) -> String {
    use essg_sim::prior::{FACINGS, SIGHT_BANDS, SIGHT_RANGE};
    let facings = ["no normal", "behind", "side", "oblique", "in front"];
    let by_facing: Vec<String> = (0..FACINGS).map(|f| format!("{} {:.2}", facings[f], m.rate(|_, g| g == f))).collect();
    let band = SIGHT_RANGE / SIGHT_BANDS as f32;
    let by_distance: Vec<String> = (0..SIGHT_BANDS).map(|d| format!("{:.2} {:.2}", (d + 1) as f32 * band, m.rate(|e, _| e == d))).collect();
    format!(
        "sight model from {scenes} ({} node sightings in range): share a view discovers by facing: {}; by distance (up to m): {}",
        m.seen.iter().sum::<u64>(),
        by_facing.join(", "),
        by_distance.join(", ")
    )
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
    let stop = essg_sim::policy::StopRule {
        below: a.explorer_stop,
        rate: a.explorer_stop_rate,
        rise: a.explorer_stop_rise,
        left: a.explorer_stop_left,
        at: a.explorer_stop_at,
    };
    stop.validate(|f| if f == "below" { "--explorer-stop".into() } else { format!("--explorer-stop-{f}") }).map_err(anyhow::Error::msg)?;
    for p in a.policy.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let eps = evaluate_episodes(
            &world,
            &scenes,
            p,
            a.world.stage,
            a.episodes,
            a.world.seed,
            essg_sim::policy::PlannerOpts { frontier: a.frontier, lookahead: !a.no_lookahead, rollout: a.rollout, stop },
        )?;
        let label = format!("{p} ({})", space.name());
        if let Some(w) = curves.as_mut() {
            let signals = if a.stop_signals {
                Some(stopping::replay_signals(&world, a.world.stage, &eps, a.frontier, !a.no_lookahead).map_err(anyhow::Error::msg)?)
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
        if let Some(p) = &world.prior {
            println!("{}", prior_line(p, &a.world.frontier_prior.clone().unwrap_or_default()));
        }
        if let Some(m) = &world.sight {
            println!("{}", sight_line(m, &a.world.frontier_sight_from.clone().unwrap_or_default()));
        }
        if let Some(n) = &world.near {
            println!("{}", near_line(n, &a.world.frontier_near_from.clone().unwrap_or_default()));
        }
        print!("{}", format_table(&rows));
        for (line, _) in &bounds {
            println!("{line}");
        }
    }
    Ok(())
}
