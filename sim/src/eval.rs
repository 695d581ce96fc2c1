//! Held-out evaluation and the paper's final-table columns: Node Recall (mean and std),
//! Episodic Return, Episode Length, Move Success Rate and Path Length, over episodes.

use crate::error::SceneListError;
use crate::env::{EpisodeStats, World};
use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// Mean and population standard deviation of a sample (0, 0 when empty).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

/// One row of the final table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    pub label: String,
    pub episodes: usize,
    pub node_recall: f64,
    pub node_recall_std: f64,
    pub episodic_return: f64,
    pub episode_length: f64,
    /// Mean over episodes that made at least one translation.
    pub move_success_rate: f64,
    pub path_length: f64,
    pub edge_recall: f64,
    pub stop_rate: f64,
}

impl TableRow {
    pub fn from_episodes(label: &str, eps: &[EpisodeStats]) -> TableRow {
        let col = |f: &dyn Fn(&EpisodeStats) -> f64| eps.iter().map(f).collect::<Vec<f64>>();
        let (nr, nr_std) = mean_std(&col(&|e| e.node_recall as f64));
        let msr: Vec<f64> = eps.iter().filter_map(|e| e.move_success_rate().map(|v| v as f64)).collect();
        TableRow {
            label: label.to_string(),
            episodes: eps.len(),
            node_recall: nr,
            node_recall_std: nr_std,
            episodic_return: mean_std(&col(&|e| e.episode_return as f64)).0,
            episode_length: mean_std(&col(&|e| e.length as f64)).0,
            move_success_rate: mean_std(&msr).0,
            path_length: mean_std(&col(&|e| e.path_length as f64)).0,
            edge_recall: mean_std(&col(&|e| e.edge_recall as f64)).0,
            stop_rate: mean_std(&col(&|e| if e.stopped { 1.0 } else { 0.0 })).0,
        }
    }
}

/// Renders rows as the paper's final table (plain text, fixed columns).
pub fn format_table(rows: &[TableRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<24} {:>8} {:>15} {:>9} {:>8} {:>9} {:>8} {:>8} {:>8}",
        "scenario", "episodes", "node recall", "return", "ep len", "move succ", "path m", "edge rec", "stopped"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<24} {:>8} {:>7.3} ± {:<5.3} {:>9.3} {:>8.1} {:>9.3} {:>8.2} {:>8.3} {:>8.3}",
            r.label, r.episodes, r.node_recall, r.node_recall_std, r.episodic_return, r.episode_length, r.move_success_rate, r.path_length, r.edge_recall, r.stop_rate
        );
    }
    s
}

/// The held-out scenes of the paper (FloorPlan28-30) that the world holds, else `None`.
pub fn heldout_scenes(world: &World, names: &[String]) -> Result<Vec<usize>, SceneListError> {
    names
        .iter()
        .map(|n| world.scene_index(n).ok_or_else(|| SceneListError(format!("scene {n} is not in the cache (it holds {})", world.scenes.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")))))
        .collect()
}
