//! `essg-eval ceiling`: what any policy could reach on the held-out scenes, with no step
//! limit, beside what the oracle reaches in 20 and 40 steps.
//!
//! The episode starts are the evaluation's own (`essg_sim::eval::start_poses`). Per start,
//! `essg_sim::plan::coverage` gives the coverable ground-truth nodes: those whose global
//! visibility can reach tau from the positions the kinematics reach from the start, one
//! sighting per (object, position) under redundancy control. The ceiling is their fraction of
//! the ground truth (the paper's Node Recall of a perfect explorer); the nodes that can never
//! be completed are listed with the reason (every pose that sees them is out of reach, or
//! the sightings from reachable positions add up to less than tau). The oracle's Node Recall
//! against the coverable set is the extra column (discovered / coverable).

use crate::WorldArgs;
use anyhow::{bail, Result};
use essg_sim::env::{EnvConfig, World};
use essg_sim::plan::coverage::{Coverage, Reach, Uncoverable};
use essg_sim::vocab::ObjectType;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

#[derive(clap::Args, Debug)]
pub struct CeilingArgs {
    #[command(flatten)]
    pub world: WorldArgs,
    /// Episode starts per held-out scene (the evaluation's: the paper's final table uses 30).
    #[arg(long, default_value_t = 30, value_parser = crate::episodes)]
    pub episodes: usize,
    /// Oracle step budgets to compare with (comma separated).
    #[arg(long, default_value = "20,40")]
    pub budgets: String,
    /// Print JSON instead of the tables.
    #[arg(long)]
    pub json: bool,
}

/// One never-completable ground-truth node of a scene.
#[derive(Clone, Debug, Serialize)]
pub struct MissingNode {
    pub object: u32,
    pub kind: String,
    /// Starts (of this scene's) from which it cannot be completed.
    pub starts: usize,
    #[serde(flatten)]
    pub why: Uncoverable,
}

/// The oracle under one step budget.
#[derive(Clone, Debug, Serialize)]
pub struct OracleFigure {
    pub max_steps: u32,
    pub node_recall: f64,
    /// Discovered / coverable, per episode, averaged.
    pub node_recall_of_coverable: f64,
    pub episode_length: f64,
    pub stop_rate: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct SceneCeiling {
    pub scene: String,
    pub starts: usize,
    pub gt_nodes: usize,
    pub reachable_positions: f64,
    pub positions: usize,
    pub ceiling_node_recall: f64,
    pub oracle: Vec<OracleFigure>,
    pub missing: Vec<MissingNode>,
}

#[derive(Clone, Debug, Serialize)]
pub struct CeilingReport {
    pub scenes: Vec<SceneCeiling>,
    pub ceiling_node_recall: f64,
    pub oracle: Vec<OracleFigure>,
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Measures the ceiling and the oracle on the held-out scenes.
pub fn measure(a: &CeilingArgs) -> Result<CeilingReport> {
    let budgets: Vec<u32> = a
        .budgets
        .split(',')
        .map(str::trim)
        .filter(|b| !b.is_empty())
        .map(|b| b.parse::<u32>().map_err(|_| anyhow::anyhow!("--budgets: {b:?} is not a step count")))
        .collect::<Result<_>>()?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let (world, cache, scenes) = a.world.open()?;
    let (stage, seed) = (a.world.stage, a.world.seed);
    let mut per_budget: Vec<Vec<(f64, f64, f64, bool)>> = vec![Vec::new(); budgets.len()];
    let mut coverable_all: Vec<Vec<usize>> = Vec::new();
    let mut out = Vec::new();
    for (k, &si) in scenes.iter().enumerate() {
        let s = &world.scenes[si];
        let reach = Reach::build(&world, si, world.cfg.action_space, stage);
        let covs: Vec<Coverage> = essg_sim::eval::start_poses(&world.world, si, a.episodes, stage, essg_sim::eval::scene_seed(seed, k))
            .into_iter()
            .map(|(p, h)| Coverage::of_start(&world, &reach, p, h))
            .collect();
        let mut missing: BTreeMap<u32, MissingNode> = BTreeMap::new();
        for c in &covs {
            for (o, why) in c.uncoverable() {
                missing
                    .entry(o)
                    .or_insert_with(|| MissingNode {
                        object: o,
                        kind: ObjectType(s.objects[o as usize].0).name().to_string(),
                        starts: 0,
                        why,
                    })
                    .starts += 1;
            }
        }
        coverable_all.push(covs.iter().map(|c| c.n_coverable()).collect());
        out.push(SceneCeiling {
            scene: s.name.clone(),
            starts: covs.len(),
            gt_nodes: s.gt_nodes.len(),
            reachable_positions: mean(covs.iter().map(|c| c.reachable as f64)),
            positions: s.space.num_positions(),
            ceiling_node_recall: mean(covs.iter().map(|c| c.node_recall_ceiling() as f64)),
            oracle: Vec::new(),
            missing: missing.into_values().collect(),
        });
    }
    for (b, &steps) in budgets.iter().enumerate() {
        let cfg = EnvConfig { max_steps: steps, ..world.cfg.clone() };
        cfg.validate()?;
        let w = essg_sim::plan::EgoWorld::new(World::new(&cache, cfg)?)?;
        let eps = crate::evaluate(&w, &scenes, "oracle", stage, a.episodes, seed, Default::default())?;
        for (k, sc) in out.iter_mut().enumerate() {
            let mine = &eps[k * a.episodes..(k + 1) * a.episodes];
            let rows: Vec<(f64, f64, f64, bool)> = mine
                .iter()
                .zip(&coverable_all[k])
                .map(|(e, &c)| {
                    let found = (e.node_recall as f64 * sc.gt_nodes as f64).round();
                    let of_cov = if c == 0 { 1.0 } else { found / c as f64 };
                    (e.node_recall as f64, of_cov, e.length as f64, e.stopped)
                })
                .collect();
            if let Some(r) = rows.iter().find(|r| r.1 > 1.0 + 1e-9) {
                bail!(
                    "{}: the oracle discovered more nodes than the coverable set holds ({:.3} of it): the coverage model is wrong",
                    sc.scene,
                    r.1
                );
            }
            sc.oracle.push(figure(steps, &rows));
            per_budget[b].extend(rows);
        }
    }
    let oracle = budgets.iter().zip(&per_budget).map(|(&s, rows)| figure(s, rows)).collect();
    let ceiling =
        out.iter().map(|s| s.ceiling_node_recall * s.starts as f64).sum::<f64>() / out.iter().map(|s| s.starts).sum::<usize>() as f64;
    Ok(CeilingReport { scenes: out, ceiling_node_recall: ceiling, oracle })
}

fn figure(max_steps: u32, rows: &[(f64, f64, f64, bool)]) -> OracleFigure {
    OracleFigure {
        max_steps,
        node_recall: mean(rows.iter().map(|r| r.0)),
        node_recall_of_coverable: mean(rows.iter().map(|r| r.1)),
        episode_length: mean(rows.iter().map(|r| r.2)),
        stop_rate: mean(rows.iter().map(|r| if r.3 { 1.0 } else { 0.0 })),
    }
}

/// The report as text tables; the last line is `ceiling_node_recall: X`.
pub fn format(r: &CeilingReport) -> String {
    let mut s = String::new();
    let mut head = format!("{:<14} {:>6} {:>6} {:>11} {:>8}", "scene", "starts", "GT", "reachable", "ceiling");
    for o in &r.oracle {
        let _ = write!(head, " {:>10} {:>8} {:>6}", format!("oracle@{}", o.max_steps), "of cov", "len");
    }
    let _ = writeln!(s, "{head}");
    let row = |name: &str, starts: usize, gt: String, reach: String, ceil: f64, oracle: &[OracleFigure]| {
        let mut l = format!("{name:<14} {starts:>6} {gt:>6} {reach:>11} {ceil:>8.3}");
        for o in oracle {
            let _ = write!(l, " {:>10.3} {:>8.3} {:>6.1}", o.node_recall, o.node_recall_of_coverable, o.episode_length);
        }
        l
    };
    for sc in &r.scenes {
        let _ = writeln!(
            s,
            "{}",
            row(
                &sc.scene,
                sc.starts,
                sc.gt_nodes.to_string(),
                format!("{:.0}/{}", sc.reachable_positions, sc.positions),
                sc.ceiling_node_recall,
                &sc.oracle
            )
        );
    }
    let total: usize = r.scenes.iter().map(|x| x.starts).sum();
    let _ = writeln!(s, "{}", row("all", total, String::new(), String::new(), r.ceiling_node_recall, &r.oracle));
    let _ = writeln!(s, "\nground-truth nodes that can never be completed:");
    let mut none = true;
    for sc in &r.scenes {
        for m in &sc.missing {
            none = false;
            let why = match &m.why {
                Uncoverable::Unreachable { positions_seeing } => {
                    format!("every pose that sees it is out of reach ({positions_seeing} positions see it)")
                }
                Uncoverable::BelowTau { positions, best } => {
                    format!("seen from {positions} reachable positions, best global visibility {best:.3} < tau")
                }
            };
            let _ = writeln!(s, "  {} object {} ({}), {} of {} starts: {why}", sc.scene, m.object, m.kind, m.starts, sc.starts);
        }
    }
    if none {
        let _ = writeln!(s, "  none");
    }
    let _ = writeln!(s, "ceiling_node_recall: {:.4}", r.ceiling_node_recall);
    s
}

pub fn run(a: CeilingArgs) -> Result<()> {
    let r = measure(&a)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", format(&r));
    }
    Ok(())
}
