//! Held-out evaluation and the paper's final-table columns: Node Recall (mean and std),
//! Episodic Return, Episode Length, Move Success Rate and Path Length, over episodes.
//!
//! The one episode loop of every evaluated policy, reference or learned
//! (`first_episodes` over a `BatchPolicy`): `n` envs on one scene, env `i` seeded
//! `env_seed(scene_seed(seed, k), i)` for the `k`-th evaluated scene, each run to the end
//! of its first episode. Every policy evaluated with the same seed starts from the same
//! poses, so the rows of a table are paired.

use crate::actions::Action;
use crate::env::{env_seed, Env, EnvStack, EpisodeStats, World};
use crate::error::{EnvError, SceneListError};
use serde::{Deserialize, Serialize};
use std::fmt::Write;
use std::sync::Arc;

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
            r.label,
            r.episodes,
            r.node_recall,
            r.node_recall_std,
            r.episodic_return,
            r.episode_length,
            r.move_success_rate,
            r.path_length,
            r.edge_recall,
            r.stop_rate
        );
    }
    s
}

/// The held-out scenes of the paper (FloorPlan28-30) that the world holds, else `None`.
pub fn heldout_scenes(world: &World, names: &[String]) -> Result<Vec<usize>, SceneListError> {
    names
        .iter()
        .map(|n| {
            world.scene_index(n).ok_or_else(|| {
                SceneListError(format!(
                    "scene {n} is not in the cache (it holds {})",
                    world.scenes.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
                ))
            })
        })
        .collect()
}

/// The seed of the `k`-th scene of an evaluation seeded with `seed`.
pub fn scene_seed(seed: u64, k: usize) -> u64 {
    seed.wrapping_add(k as u64 * 7919)
}

/// The envs of an evaluation batch: env `i` on `scene` seeded `env_seed(seed, i)`, at
/// curriculum `stage` (`plan::policy::ReferenceBatch` and the learned
/// `rollout::LearnedBatch` both step these, with their memories: `plan::world::batch_envs`).
pub fn batch_envs(world: &Arc<World>, scene: usize, n: usize, stage: u8, seed: u64) -> Vec<Env> {
    (0..n)
        .map(|i| {
            let mut env = Env::new(Arc::clone(world), vec![scene], env_seed(seed, i));
            env.set_stage(stage);
            env
        })
        .collect()
}

/// The start poses (position, heading) of an evaluation batch (`batch_envs`).
pub fn start_poses(world: &Arc<World>, scene: usize, n: usize, stage: u8, seed: u64) -> Vec<(u32, u16)> {
    batch_envs(world, scene, n, stage, seed).iter().map(|e| (e.position(), e.heading())).collect()
}

/// A policy that acts for a batch of envs it holds, one call per step of the batch.
pub trait BatchPolicy {
    /// What the policy's envs are: an env, or one with layers on top (`plan::EgoEnv`).
    type Env: EnvStack;
    type Error: From<EnvError>;
    /// The envs, each at its current state.
    fn envs(&mut self) -> &mut [Self::Env];
    /// The next action of every env. `live[e]` is false once env `e`'s first episode has
    /// ended: its action is not taken (a policy may skip it; a batched network acts for
    /// every row, so its sampling does not depend on which envs are done).
    fn act(&mut self, live: &[bool]) -> Result<Vec<Action>, Self::Error>;
}

/// One env's first episode: its start (position, heading), its actions up to its end, and
/// its statistics.
#[derive(Clone, Debug)]
pub struct FirstEpisode {
    pub start: (u32, u16),
    pub actions: Vec<Action>,
    pub stats: EpisodeStats,
    /// Node Recall at the start (the first view's) and after each step: `recall[t]` after
    /// `t` steps, `recall.len() == actions.len() + 1` (`stopping`: the most a stopping rule
    /// could make of the episode).
    pub recall: Vec<f32>,
}

/// Steps every env of `p` until its first episode ends (Stop or truncation at the world's
/// `max_steps`); an env that would step past `max_steps` is an error.
pub fn first_episodes<P: BatchPolicy + ?Sized>(p: &mut P) -> Result<Vec<FirstEpisode>, P::Error> {
    let envs = p.envs();
    let n = envs.len();
    let Some(max_steps) = envs.first().map(|e| e.env().world().cfg.max_steps) else {
        return Ok(Vec::new());
    };
    let starts: Vec<(u32, u16)> = envs.iter().map(|e| (e.env().position(), e.env().heading())).collect();
    let mut actions: Vec<Vec<Action>> = vec![Vec::new(); n];
    let mut stats: Vec<Option<EpisodeStats>> = vec![None; n];
    let mut live = vec![true; n];
    let mut recall: Vec<Vec<f32>> = envs.iter().map(|e| vec![e.env().graph().node_recall()]).collect();
    for _ in 0..max_steps {
        if !live.contains(&true) {
            break;
        }
        let acts = p.act(&live)?;
        if acts.len() != n {
            return Err(EnvError::BatchSize { actions: acts.len(), envs: n }.into());
        }
        let envs = p.envs();
        let stepping: Vec<usize> = (0..n).filter(|&e| live[e]).collect();
        for e in stepping {
            let info = envs[e].step(acts[e]).map_err(|source| EnvError::InBatch { index: e, source: Box::new(source) })?;
            actions[e].push(acts[e]);
            recall[e].push(envs[e].env().graph().node_recall());
            if info.done {
                stats[e] = Some(envs[e].env().episode_stats());
                live[e] = false;
            }
        }
    }
    starts
        .into_iter()
        .zip(actions)
        .zip(stats)
        .zip(recall)
        .enumerate()
        .map(|(index, (((start, actions), stats), recall))| match stats {
            Some(stats) => Ok(FirstEpisode { start, actions, stats, recall }),
            None => Err(EnvError::Unended { index, max_steps }.into()),
        })
        .collect()
}
