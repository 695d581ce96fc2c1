//! `essg-eval plot`: the paper's figures as SVG files (plotters, SVG backend only).
//!
//! - `curves`: learning curves of held-out Node Recall and Episodic Return (at the blocks
//!   they were evaluated at) and training-scene Move Success Rate (every block); per label
//!   the mean over its seed runs with a shaded 95 % Student-t interval (see `stats`).
//! - `paths`: final-evaluation scatter of path length against Node Recall and against
//!   episode length, one labelled point per run (its last `eval.jsonl` row) and per
//!   reference policy row.
//! - `trajectories`: top-down map of a scene (free space, object boxes coloured by what the
//!   episodes saw, start poses, paths with headings) for episodes of a reference policy, or
//!   of a learned checkpoint (`--run RUN_DIR`: the run's latest checkpoint, read as a stored policy).
//! - `trials`: a hyperparameter study's objective J per trial (`essg-learner tune`'s
//!   `trials.csv`), complete and pruned trials apart, with the best complete J so far.

use crate::runs::Run;
use crate::stats::MeanCi;
use crate::traj::{Seen, Trajectory};
use crate::WorldArgs;
use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, Subcommand};
use essg_sim::cache::Cache;
use essg_sim::eval::TableRow;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The figure kinds of `essg-eval plot`.
#[derive(Subcommand, Debug)]
pub enum PlotCommand {
    /// Learning curves (mean and 95 % CI over seeds) of Eval/node_recall, Eval/return and
    /// Rollout/move_success.
    Curves(CurvesArgs),
    /// Path length against Node Recall and episode length at the final evaluation.
    Paths(PathsArgs),
    /// Top-down trajectory map of episodes of a reference policy, or of a run's latest
    /// checkpoint (--run), on one scene.
    Trajectories(TrajArgs),
    /// The objective J per trial of an `essg-learner tune` study (its trials.csv).
    Trials(TrialsArgs),
}

#[derive(Args, Debug)]
pub struct TrialsArgs {
    /// The study's trials.csv.
    #[arg(long)]
    pub csv: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct CurvesArgs {
    #[command(flatten)]
    pub runs: RunGroups,
    /// Metrics to plot, one panel each (comma separated).
    #[arg(long, default_value = "Eval/node_recall,Eval/return,Rollout/move_success")]
    pub metrics: String,
    /// The x axis: `block`, or `seconds` of block time (collection and updates, the sum of
    /// Block/seconds before the point; the first run of a label gives a label's clock).
    #[arg(long, default_value = "block")]
    pub x: String,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct PathsArgs {
    /// Each run contributes the last row of its `eval.jsonl`.
    #[command(flatten)]
    pub runs: RunGroups,
    /// Rows of `essg-eval --json` output files (`{"rows": [...]}`), one point each.
    #[arg(long)]
    pub rows: Vec<PathBuf>,
    /// Also evaluate these reference policies (comma separated: random, oracle) on the
    /// held-out scenes and plot their rows.
    #[arg(long)]
    pub reference: Option<String>,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Episodes per held-out scene of the reference policies.
    #[arg(long, default_value_t = 30, value_parser = crate::episodes)]
    pub episodes: usize,
    #[arg(long)]
    pub out: PathBuf,
}

/// `--runs DIR... --label NAME`, repeated: the run folders of each label (its seeds). The
/// k-th `--label` names the k-th `--runs` group; without labels a group is named after its
/// first folder. (Written by hand: clap's derive flattens repeated multi-value options.)
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunGroups {
    pub groups: Vec<Vec<PathBuf>>,
    pub labels: Vec<String>,
}

impl clap::FromArgMatches for RunGroups {
    fn from_arg_matches(m: &clap::ArgMatches) -> Result<Self, clap::Error> {
        let groups = m.get_occurrences::<PathBuf>("runs").map(|o| o.map(|g| g.cloned().collect()).collect()).unwrap_or_default();
        let labels = m.get_many::<String>("label").map(|v| v.cloned().collect()).unwrap_or_default();
        Ok(RunGroups { groups, labels })
    }
    fn update_from_arg_matches(&mut self, m: &clap::ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(m)?;
        Ok(())
    }
}

impl clap::Args for RunGroups {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        cmd.arg(
            clap::Arg::new("runs")
                .long("runs")
                .value_name("DIR")
                .num_args(1..)
                .action(clap::ArgAction::Append)
                .value_parser(clap::value_parser!(PathBuf))
                .help("Run folders of one label (its seeds); repeat `--runs DIR... --label NAME` per label"),
        )
        .arg(
            clap::Arg::new("label")
                .long("label")
                .value_name("NAME")
                .action(clap::ArgAction::Append)
                .help("Label of the preceding --runs group (default: its first folder's name)"),
        )
    }
    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        Self::augment_args(cmd)
    }
}

#[derive(Args, Debug)]
pub struct TrajArgs {
    #[command(flatten)]
    pub world: WorldArgs,
    /// Scene to draw (default: the first held-out scene; with --run the run's first
    /// `data.eval_scenes` scene).
    #[arg(long)]
    pub scene: Option<String>,
    /// Reference policy: random or oracle (default oracle; not with --run).
    #[arg(long)]
    pub policy: Option<String>,
    /// Draw episodes of this run folder's latest checkpoint instead of a reference policy:
    /// its `config.toml` gives the cache, environment and network (the --cache, --config,
    /// --stage ... options are not used), the checkpoint the weights and curriculum stage.
    #[arg(long, value_name = "RUN_DIR")]
    pub run: Option<PathBuf>,
    /// With --run: take the most probable action instead of sampling.
    #[arg(long, requires = "run")]
    pub greedy: bool,
    /// Episodes drawn.
    #[arg(long, default_value_t = 3, value_parser = crate::episodes)]
    pub episodes: usize,
    #[arg(long)]
    pub out: PathBuf,
}

/// The cache and environment options shared by the figures that step episodes.
pub fn run(c: PlotCommand) -> Result<()> {
    match c {
        PlotCommand::Curves(a) => {
            if a.runs.groups.is_empty() {
                bail!("give at least one --runs group");
            }
            let groups = load_groups(&a.runs.groups, &a.runs.labels)?;
            let metrics: Vec<String> = a.metrics.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect();
            let seconds = match a.x.as_str() {
                "block" => false,
                "seconds" => true,
                other => bail!("--x {other:?}: use block or seconds"),
            };
            curves_svg_x(&groups, &metrics, seconds, &a.out)?;
        }
        PlotCommand::Paths(a) => {
            let groups = load_groups(&a.runs.groups, &a.runs.labels)?;
            let mut points = Vec::new();
            for (label, runs) in &groups {
                for r in runs {
                    let (_, row) = r.final_row().with_context(|| format!("{}: eval.jsonl holds no evaluation", r.dir.display()))?;
                    let name = r.dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                    points.push(ScatterPoint { group: label.clone(), text: name, row: row.clone() });
                }
            }
            for p in &a.rows {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
                let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
                let rows: Vec<TableRow> =
                    serde_json::from_value(v.get("rows").cloned().unwrap_or(v)).with_context(|| format!("{}: rows", p.display()))?;
                points.extend(rows.into_iter().map(|r| ScatterPoint { group: r.label.clone(), text: r.label.clone(), row: r }));
            }
            if let Some(pols) = &a.reference {
                let (world, _cache, scenes) = a.world.open()?;
                let opts = a.world.planner_opts()?;
                for p in pols.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                    let eps = crate::evaluate(&world, &scenes, p, a.world.stage, a.episodes, a.world.seed, opts)?;
                    let row = TableRow::from_episodes(&format!("{p} ({})", world.cfg.action_space.name()), &eps);
                    points.push(ScatterPoint { group: row.label.clone(), text: row.label.clone(), row });
                }
            }
            if points.is_empty() {
                bail!("nothing to plot: give --runs, --rows or --reference");
            }
            paths_svg(&points, &a.out)?;
        }
        PlotCommand::Trials(a) => trials_svg(&read_trials(&a.csv)?, &a.out)?,
        PlotCommand::Trajectories(a) if a.run.is_some() => learned_trajectories(&a)?,
        PlotCommand::Trajectories(a) => {
            let policy = a.policy.as_deref().unwrap_or("oracle");
            let (world, cache, scenes) = a.world.open()?;
            let scene = match &a.scene {
                Some(n) => world.scene_index(n).with_context(|| format!("scene {n} is not in the cache"))?,
                None => scenes[0],
            };
            let trajs = crate::traj::reference(&world, scene, policy, a.world.stage, a.episodes, a.world.seed, a.world.planner_opts()?)?;
            let title = format!("{} — {} ({})", world.scenes[scene].name, policy, world.cfg.action_space.name());
            trajectories_svg(&cache, &world, scene, &trajs, &title, &a.out)?;
        }
    }
    Ok(())
}

/// `plot trajectories --run RUN_DIR`: the run's latest intact checkpoint as a stored policy
/// (its card, weights and curriculum stage; `essg_net::stored`, no learner involved),
/// episodes of it on the scene, the map labelled with the run's name and the checkpoint's
/// block. Drawing never builds a cache: the run's must be there.
fn learned_trajectories(a: &TrajArgs) -> Result<()> {
    let dir = a.run.as_deref().expect("--run given");
    if let Some(p) = &a.policy {
        bail!("--policy {p} and --run are exclusive: --run draws the run's own policy");
    }
    if !dir.join("checkpoints").is_dir() {
        bail!("{}: not a run folder (no checkpoints/)", dir.display());
    }
    let p = essg_net::stored::StoredPolicy::load_latest(dir, tch::Device::Cpu, &mut |w| eprintln!("essg-eval: warning: {w}"))
        .with_context(|| format!("loading the latest checkpoint of {}", dir.display()))?;
    let scene = match &a.scene {
        Some(n) => p.world.scene_index(n).with_context(|| format!("scene {n} is not in the run's cache {}", p.cache.path.display()))?,
        None => *p.eval_scenes()?.first().context("the run has no held-out scene (data.eval_scenes)")?,
    };
    let needs = essg_sim::obs::visual_needs(&p.net.cfg, &p.cache);
    let stage = p.card.stage;
    // The run's `[stop]` rule ends the episodes as in its evaluation (none without a config).
    let cfg = dir.join("config.toml");
    let stop = match std::fs::read_to_string(&cfg) {
        Ok(text) => essg_sim::plan::rulestop::of_run_config(&text).with_context(|| format!("{}", cfg.display()))?.rule_stop(),
        Err(_) => None,
    };
    let trajs = crate::traj::learned(&p.world, &p.cache, &p.net, needs, scene, stage, a.episodes, a.world.seed, a.greedy, stop)?;
    let name = dir
        .canonicalize()
        .unwrap_or_else(|_| dir.to_path_buf())
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    let title = format!(
        "{} — {name} block {} ({}, stage {stage}, {})",
        p.world.scenes[scene].name,
        p.card.block,
        p.world.cfg.action_space.name(),
        if a.greedy { "greedy" } else { "sampled" }
    );
    trajectories_svg(&p.cache, &p.world, scene, &trajs, &title, &a.out)
}

/// Pairs `--runs` groups with `--label`s and loads the run folders.
pub fn load_groups(runs: &[Vec<PathBuf>], labels: &[String]) -> Result<Vec<(String, Vec<Run>)>> {
    if !labels.is_empty() && labels.len() != runs.len() {
        bail!("{} --label for {} --runs groups: give one label per group (or none)", labels.len(), runs.len());
    }
    runs.iter()
        .enumerate()
        .map(|(i, dirs)| {
            let label = labels
                .get(i)
                .cloned()
                .unwrap_or_else(|| dirs[0].file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| format!("group {i}")));
            let rs = dirs.iter().map(|d| Run::load(d)).collect::<Result<Vec<Run>>>()?;
            Ok((label, rs))
        })
        .collect()
}

/// Ten distinguishable colours (matplotlib's tab10).
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The legend of a panel, in the figures' one style.
fn legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, CT>,
    at: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(at)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(e)
}

fn e<E: std::fmt::Display>(err: E) -> anyhow::Error {
    anyhow!("drawing: {err}")
}

/// Axis title of a metric column.
pub fn metric_title(name: &str) -> String {
    match name {
        "Eval/node_recall" => "Node Recall (held-out)".into(),
        "Eval/return" => "Episodic Return (held-out)".into(),
        "Eval/episode_length" => "Episode Length (held-out)".into(),
        "Eval/move_success" => "Move Success Rate (held-out)".into(),
        "Eval/path_length" => "Path Length m (held-out)".into(),
        "Rollout/move_success" => "Move Success Rate (training scenes)".into(),
        "Rollout/score" => "Node Recall (training scenes)".into(),
        "Rollout/return" => "Episodic Return (training scenes)".into(),
        other => other.to_string(),
    }
}

fn range(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// The mean and CI points of each label for one metric.
pub fn curve(runs: &[Run], metric: &str) -> Vec<(u64, MeanCi)> {
    let series: Vec<Vec<(u64, f64)>> = runs.iter().map(|r| r.series(metric)).collect();
    crate::runs::aggregate(&series)
}

/// Draws the learning-curve figure: one panel per metric, per label a mean line with
/// points at its blocks and a 95 % CI band (a polygon, drawn where at least one block has
/// two or more seeds).
pub fn curves_svg(groups: &[(String, Vec<Run>)], metrics: &[String], out: &Path) -> Result<()> {
    curves_svg_x(groups, metrics, false, out)
}

/// [`curves_svg`] with the x axis in seconds of block time when `seconds`.
pub fn curves_svg_x(groups: &[(String, Vec<Run>)], metrics: &[String], seconds: bool, out: &Path) -> Result<()> {
    if metrics.is_empty() {
        bail!("no metrics to plot");
    }
    for m in metrics {
        if !groups.iter().flat_map(|(_, rs)| rs).any(|r| r.metrics.names.iter().any(|n| n == m)) {
            bail!("metric {m:?} is in none of the runs' metrics.csv");
        }
    }
    mkparent(out)?;
    let root = SVGBackend::new(out, (480 * metrics.len() as u32, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let panels = root.split_evenly((1, metrics.len()));
    for (pi, (panel, m)) in panels.iter().zip(metrics).enumerate() {
        let curves: Vec<(usize, &String, Vec<(u64, MeanCi)>)> = groups
            .iter()
            .enumerate()
            .map(|(i, (l, rs))| {
                let c = curve(rs, m);
                let c = if seconds { c.into_iter().map(|(b, v)| (rs[0].seconds_before(b).round() as u64, v)).collect() } else { c };
                (i, l, c)
            })
            .collect();
        let pts = curves.iter().flat_map(|(_, _, c)| c);
        let (mut x0, mut x1, mut y0, mut y1) = (u64::MAX, 0u64, f64::INFINITY, f64::NEG_INFINITY);
        for (b, c) in pts {
            x0 = x0.min(*b);
            x1 = x1.max(*b);
            y0 = y0.min(c.lo);
            y1 = y1.max(c.hi);
        }
        if x0 > x1 {
            (x0, x1) = (0, 1);
        }
        let (y0, y1) = range(y0, y1);
        let xr = (x0 as f64 - 0.5)..(x1.max(x0 + 1) as f64 + 0.5);
        let mut chart = ChartBuilder::on(panel)
            .caption(metric_title(m), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(xr, y0..y1)
            .map_err(e)?;
        let xd = if seconds { "block time (s)" } else { "block" };
        chart.configure_mesh().x_desc(xd).y_desc(m.as_str()).light_line_style(WHITE.mix(0.0)).draw().map_err(e)?;
        for (i, label, c) in &curves {
            if c.is_empty() {
                continue;
            }
            let col = colour(*i);
            if c.iter().any(|(_, ci)| ci.n >= 2) {
                let mut band: Vec<(f64, f64)> = c.iter().map(|(b, ci)| (*b as f64, ci.hi)).collect();
                band.extend(c.iter().rev().map(|(b, ci)| (*b as f64, ci.lo)));
                chart.draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled()))).map_err(e)?;
            }
            let line: Vec<(f64, f64)> = c.iter().map(|(b, ci)| (*b as f64, ci.mean)).collect();
            let n_max = c.iter().map(|(_, ci)| ci.n).max().unwrap_or(0);
            let s = chart.draw_series(LineSeries::new(line.clone(), col.stroke_width(2))).map_err(e)?;
            if pi == 0 {
                s.label(format!("{label} (n={n_max})"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(2)));
            }
            chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, col.filled()))).map_err(e)?;
        }
        if pi == 0 {
            legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
    }
    root.present().map_err(e)
}

fn mkparent(out: &Path) -> Result<()> {
    if let Some(p) = out.parent() {
        if !p.as_os_str().is_empty() {
            std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
        }
    }
    Ok(())
}

/// One point of the path-length scatter: its colour group, its text and its row.
#[derive(Clone, Debug)]
pub struct ScatterPoint {
    pub group: String,
    pub text: String,
    pub row: TableRow,
}

/// Draws the path-length scatter: path length (x) against Node Recall and against episode
/// length, one labelled circle per point in each panel, coloured by group.
pub fn paths_svg(points: &[ScatterPoint], out: &Path) -> Result<()> {
    mkparent(out)?;
    let mut groups: Vec<&str> = Vec::new();
    for p in points {
        if !groups.contains(&p.group.as_str()) {
            groups.push(&p.group);
        }
    }
    let root = SVGBackend::new(out, (1000, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let panels = root.split_evenly((1, 2));
    let (x0, x1) = range(0.0, points.iter().map(|p| p.row.path_length).fold(0.0, f64::max));
    type Getter = fn(&TableRow) -> f64;
    let ys: [(&str, Getter); 2] = [("Node Recall", |r| r.node_recall), ("Episode Length", |r| r.episode_length)];
    for (pi, (panel, (name, get))) in panels.iter().zip(ys).enumerate() {
        let vals: Vec<f64> = points.iter().map(|p| get(&p.row)).collect();
        let (y0, y1) =
            range(vals.iter().copied().fold(f64::INFINITY, f64::min).min(0.0), vals.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("Path Length vs {name}"), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        chart.configure_mesh().x_desc("path length (m)").y_desc(name).light_line_style(WHITE.mix(0.0)).draw().map_err(e)?;
        for (gi, g) in groups.iter().enumerate() {
            let col = colour(gi);
            let mine: Vec<&ScatterPoint> = points.iter().filter(|p| p.group == *g).collect();
            let s = chart
                .draw_series(mine.iter().map(|p| {
                    EmptyElement::at((p.row.path_length, get(&p.row)))
                        + Circle::new((0, 0), 5, col.filled())
                        + Text::new(p.text.clone(), (7, -12), ("sans-serif", 11))
                }))
                .map_err(e)?;
            if pi == 0 {
                s.label(g.to_string()).legend(move |(x, y)| Circle::new((x + 8, y), 5, col.filled()));
            }
        }
        if pi == 0 {
            legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        }
    }
    root.present().map_err(e)
}

/// `(trial, state, J)` of a study's trials.csv (trials without J left out).
pub fn read_trials(csv: &Path) -> Result<Vec<(u64, String, f64)>> {
    let text = std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().with_context(|| format!("{}: empty", csv.display()))?.split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .with_context(|| format!("{}: no column {n} (not a trials.csv of essg-learner tune)", csv.display()))
    };
    let (t, st, j) = (col("trial")?, col("state")?, col("objective")?);
    let mut out = Vec::new();
    for (i, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        let bad = || anyhow!("{} line {}: malformed row {l:?}", csv.display(), i + 2);
        let (Some(tv), Some(sv), Some(jv)) = (f.get(t), f.get(st), f.get(j)) else { return Err(bad()) };
        if jv.is_empty() {
            continue;
        }
        out.push((tv.parse().map_err(|_| bad())?, sv.to_string(), jv.parse().map_err(|_| bad())?));
    }
    Ok(out)
}

/// Draws J per trial, a colour per state, and the best complete J so far as a step line.
pub fn trials_svg(trials: &[(u64, String, f64)], out: &Path) -> Result<()> {
    if trials.is_empty() {
        bail!("no trial with an objective to plot");
    }
    mkparent(out)?;
    let root = SVGBackend::new(out, (720, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let n = trials.iter().map(|t| t.0).max().unwrap_or(0) as f64;
    let (y0, y1) =
        range(trials.iter().map(|t| t.2).fold(f64::INFINITY, f64::min), trials.iter().map(|t| t.2).fold(f64::NEG_INFINITY, f64::max));
    let mut chart = ChartBuilder::on(&root)
        .caption("Objective J per trial", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..n + 0.5, y0..y1)
        .map_err(e)?;
    chart.configure_mesh().x_desc("trial").y_desc("J").light_line_style(WHITE.mix(0.0)).draw().map_err(e)?;
    let mut states: Vec<&str> = Vec::new();
    for t in trials {
        if !states.contains(&t.1.as_str()) {
            states.push(&t.1);
        }
    }
    for (si, st) in states.iter().enumerate() {
        let col = colour(si);
        chart
            .draw_series(trials.iter().filter(|t| t.1 == *st).map(|t| Circle::new((t.0 as f64, t.2), 5, col.filled())))
            .map_err(e)?
            .label(st.to_string())
            .legend(move |(x, y)| Circle::new((x + 8, y), 5, col.filled()));
    }
    let mut best = f64::NEG_INFINITY;
    let mut line = Vec::new();
    let mut complete: Vec<&(u64, String, f64)> = trials.iter().filter(|t| t.1 == "complete").collect();
    complete.sort_by_key(|t| t.0);
    for t in complete {
        if t.2 > best {
            if best.is_finite() {
                line.push((t.0 as f64, best));
            }
            best = t.2;
        }
        line.push((t.0 as f64, best));
    }
    if !line.is_empty() {
        line.push((n + 0.5, best));
        chart
            .draw_series(LineSeries::new(line, BLACK.stroke_width(1)))
            .map_err(e)?
            .label("best complete so far")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(e)
}

/// Horizontal runs of free space, sampled at `cell` metres: `(x0, x1, z0, z1)` rectangles.
pub fn free_runs(space: &essg_sim::freespace::FreeSpace, cell: f32) -> Vec<(f32, f32, f32, f32)> {
    let w = space.nx as f32 * space.fine_cell;
    let h = space.nz as f32 * space.fine_cell;
    let (nx, nz) = ((w / cell).ceil() as usize, (h / cell).ceil() as usize);
    let mut out = Vec::new();
    for j in 0..nz {
        let z = space.origin.1 + (j as f32 + 0.5) * cell;
        let mut start: Option<usize> = None;
        for i in 0..=nx {
            let free = i < nx && space.is_free(space.origin.0 + (i as f32 + 0.5) * cell, z);
            match (free, start) {
                (true, None) => start = Some(i),
                (false, Some(s)) => {
                    out.push((space.origin.0 + s as f32 * cell, space.origin.0 + i as f32 * cell, z - cell / 2.0, z + cell / 2.0));
                    start = None;
                }
                _ => {}
            }
        }
    }
    out
}

/// Draws the top-down map of a scene with trajectories: free space (light grey runs of
/// 5 cm cells), object boxes (x-z footprints; green discovered by some episode, orange only
/// glimpsed, red ground-truth nodes no episode saw, grey outline the rest), per episode its
/// path (a polyline), a heading triangle at each pose, a ring at the start and crosses at
/// collisions; the legend gives each episode's length, Node Recall and path length.
pub fn trajectories_svg(
    cache: &Cache,
    world: &essg_sim::env::World,
    scene: usize,
    trajs: &[Trajectory],
    title: &str,
    out: &Path,
) -> Result<()> {
    mkparent(out)?;
    let space = &world.scenes[scene].space;
    let record = &cache.scenes[scene].record;
    let objs = &record.scene.objects;
    // Extent: free space and the object footprints.
    let (mut x0, mut x1) = (space.origin.0, space.origin.0 + space.nx as f32 * space.fine_cell);
    let (mut z0, mut z1) = (space.origin.1, space.origin.1 + space.nz as f32 * space.fine_cell);
    let drawn: Vec<usize> = (0..objs.len()).filter(|&o| !objs[o].kind.is("Floor")).collect();
    for &o in &drawn {
        let b = &objs[o].bbox;
        x0 = x0.min(b.min.x);
        x1 = x1.max(b.max.x);
        z0 = z0.min(b.min.z);
        z1 = z1.max(b.max.z);
    }
    let pad = 0.2;
    let (x0, x1, z0, z1) = ((x0 - pad) as f64, (x1 + pad) as f64, (z0 - pad) as f64, (z1 + pad) as f64);
    // Equal scale on both axes: the plot area gets the scene's aspect ratio.
    let (legend_h, cap_h, lab_w, lab_h) = (22 * trajs.len() as u32 + 30, 40u32, 50u32, 40u32);
    let px_per_m = (640.0 / (x1 - x0)).min(640.0 / (z1 - z0)).max(20.0);
    let (pw, ph) = (((x1 - x0) * px_per_m) as u32, ((z1 - z0) * px_per_m) as u32);
    let (w, h) = (pw + lab_w + 30, ph + lab_h + cap_h + legend_h + 20);
    let root = SVGBackend::new(out, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(h - legend_h);
    let mut chart = ChartBuilder::on(&top)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(lab_h)
        .y_label_area_size(lab_w)
        .build_cartesian_2d(x0..x1, z0..z1)
        .map_err(e)?;
    chart.configure_mesh().x_desc("x (m)").y_desc("z (m)").disable_mesh().draw().map_err(e)?;
    let free = RGBColor(228, 228, 228);
    let cell = space.fine_cell.max(0.05);
    chart
        .draw_series(
            free_runs(space, cell)
                .into_iter()
                .map(|(a, b, c, d)| Rectangle::new([(a as f64, c as f64), (b as f64, d as f64)], free.filled())),
        )
        .map_err(e)?;
    // Object state over all shown episodes: the best any of them reached.
    let rank = |s: Seen| match s {
        Seen::Discovered => 3,
        Seen::Glimpsed => 2,
        Seen::Missed => 1,
        Seen::Other => 0,
    };
    let state: Vec<Seen> =
        (0..objs.len()).map(|o| trajs.iter().map(|t| t.objects[o]).max_by_key(|&s| rank(s)).unwrap_or(Seen::Other)).collect();
    let style = |s: Seen| -> (RGBColor, f64) {
        match s {
            Seen::Discovered => (RGBColor(44, 160, 44), 0.35),
            Seen::Glimpsed => (RGBColor(255, 140, 0), 0.3),
            Seen::Missed => (RGBColor(214, 39, 40), 0.25),
            Seen::Other => (RGBColor(150, 150, 150), 0.0),
        }
    };
    // Larger boxes first so that small ones stay visible on top.
    let mut order = drawn.clone();
    order.sort_by(|&a, &b| {
        let area = |o: usize| objs[o].bbox.size().x * objs[o].bbox.size().z;
        area(b).total_cmp(&area(a))
    });
    for &o in &order {
        let b = &objs[o].bbox;
        let (c, alpha) = style(state[o]);
        let r = [(b.min.x as f64, b.min.z as f64), (b.max.x as f64, b.max.z as f64)];
        if alpha > 0.0 {
            chart.draw_series(std::iter::once(Rectangle::new(r, c.mix(alpha).filled()))).map_err(e)?;
        }
        chart.draw_series(std::iter::once(Rectangle::new(r, c.stroke_width(1)))).map_err(e)?;
    }
    let arrow = 0.12f64;
    for (k, t) in trajs.iter().enumerate() {
        let col = colour(k);
        let pts: Vec<(f64, f64)> = t.poses.iter().map(|p| (p.x as f64, p.z as f64)).collect();
        chart.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2))).map_err(e)?;
        // Heading triangles: apex `arrow` metres ahead along the heading.
        chart
            .draw_series(t.poses.iter().map(|p| {
                let r = (p.heading_deg as f64).to_radians();
                let (dx, dz) = (r.sin(), r.cos());
                let (cx, cz) = (p.x as f64, p.z as f64);
                let (nx, nz) = (-dz, dx);
                let back = 0.35 * arrow;
                let wing = 0.4 * arrow;
                Polygon::new(
                    vec![
                        (cx + dx * arrow, cz + dz * arrow),
                        (cx - dx * back + nx * wing, cz - dz * back + nz * wing),
                        (cx - dx * back - nx * wing, cz - dz * back - nz * wing),
                    ],
                    col.filled(),
                )
            }))
            .map_err(e)?;
        chart.draw_series(std::iter::once(Circle::new(pts[0], 7, col.stroke_width(2)))).map_err(e)?;
        chart
            .draw_series(
                t.collided
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c)
                    .map(|(i, _)| Cross::new(pts[i + 1], 5, RGBColor(214, 39, 40).stroke_width(2))),
            )
            .map_err(e)?;
    }
    // Legend: one line per episode, and the object colours.
    let font = ("sans-serif", 13).into_font();
    for (k, t) in trajs.iter().enumerate() {
        let y = 8 + 22 * k as i32;
        let col = colour(k);
        bottom.draw(&Rectangle::new([(lab_w as i32, y + 4), (lab_w as i32 + 18, y + 8)], col.filled())).map_err(e)?;
        let s = &t.stats;
        let end = if s.stopped { "stop" } else { "truncated" };
        let text = format!(
            "episode {}: length {} ({end}), Node Recall {:.2}, path {:.2} m, {} collisions",
            k + 1,
            s.length,
            s.node_recall,
            s.path_length,
            s.collisions
        );
        bottom.draw(&Text::new(text, (lab_w as i32 + 26, y), font.clone())).map_err(e)?;
    }
    let y = 8 + 22 * trajs.len() as i32;
    let mut x = lab_w as i32;
    for (s, name) in [
        (Seen::Discovered, "discovered"),
        (Seen::Glimpsed, "seen below tau"),
        (Seen::Missed, "missed GT node"),
        (Seen::Other, "other object"),
    ] {
        let (c, a) = style(s);
        bottom.draw(&Rectangle::new([(x, y), (x + 14, y + 12)], c.mix(a.max(0.05)).filled())).map_err(e)?;
        bottom.draw(&Rectangle::new([(x, y), (x + 14, y + 12)], c.stroke_width(1))).map_err(e)?;
        bottom.draw(&Text::new(name, (x + 18, y), font.clone())).map_err(e)?;
        x += 130;
    }
    root.present().map_err(e)
}
