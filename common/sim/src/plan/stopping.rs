//! What a stopping rule could make of a policy's own episodes: the Node Recall of the same
//! walks, each ended by Stop where a rule that knew its future would end it, under a mean
//! episode length (the goal counts the mean, not every episode).
//!
//! An episode of `L` steps with Node Recall `r[t]` after `t` of them (`eval::FirstEpisode`)
//! can end with Stop as its step `j` for any `j <= L`: length `j`, Node Recall `r[j - 1]`
//! (the walk up to then is the episode's own; Stop observes nothing). An episode the budget
//! truncated can also end as it did, length `L` and `r[L]`. Among these endings the most
//! mean Node Recall for a mean length within `budget` is a multiple-choice knapsack, solved
//! exactly by dynamic programming over the total length. Beside it the price: the least
//! `lambda` per step at which every episode's best trade `r - lambda * length` (the
//! shorter on ties) fits the budget, what a step cost in Node Recall units would be for a
//! rule that stops where a step finds less than it (the knapsack's Lagrangian).
//!
//! Beside it, `at_step`: every episode ended by Stop as step `b` (or at its own end, if
//! sooner): what a rule that reads only the clock gets from the same walks.
//!
//! For rules this module does not know, `write_curves` writes each episode's Node Recall
//! after every step as a JSON line (`essg-eval --curves`, `essg-learner --eval-only
//! --curves`), and `replay_signals` adds, per state, what an explorer replaying the episode
//! reads there (`policy::StopSignals`, the objects seen and their deficit): the data to fit
//! and score a Stop of observed quantities offline, on any policy's walks
//! (`scripts/stop-fit.sh`, `scripts/stop_fit.py`).

use crate::eval::FirstEpisode;
use crate::plan::policy::{Oracle, StopSignals};
use crate::plan::world::{EgoEnv, EgoWorld};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// One way an episode can end: its length (steps, Stop included) and its Node Recall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ending {
    pub length: u32,
    pub node_recall: f32,
}

/// The endings of an episode whose Node Recall after `t` steps is `recall[t]`
/// (`recall.len()` = steps + 1), ended by the policy's Stop (`stopped`) or else by the
/// budget: Stop as each step `j` of it, and for a truncated episode its own end.
pub fn endings(recall: &[f32], stopped: bool) -> Vec<Ending> {
    let steps = recall.len().saturating_sub(1);
    let mut out: Vec<Ending> = (1..=steps).map(|j| Ending { length: j as u32, node_recall: recall[j - 1] }).collect();
    if !stopped && steps > 0 {
        out.push(Ending { length: steps as u32, node_recall: recall[steps] });
    }
    out
}

/// The best a stopping rule could do with a set of episodes within a mean length.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StopBound {
    /// The mean length allowed (steps).
    pub budget: f64,
    /// Mean Node Recall of the chosen endings.
    pub node_recall: f64,
    /// Their mean length (at most `budget`).
    pub length: f64,
    /// Share of episodes ended by Stop (the rest end as the budget truncated them).
    pub stopped: f64,
    /// The least price per step (Node Recall) at which each episode's best trade fits the
    /// budget.
    pub price: f64,
    /// Beside it, mean Node Recall and length with every episode ended by Stop as step
    /// `floor(budget)` or at its own end before it (`at_step`).
    pub at_step_node_recall: f64,
    pub at_step_length: f64,
}

/// For each episode the ending that maximises `r - price * length`, the shorter on ties.
fn choose(eps: &[Vec<Ending>], price: f64) -> Vec<usize> {
    let trade = |x: &Ending| x.node_recall as f64 - price * x.length as f64;
    eps.iter()
        .map(|e| {
            let mut best = 0;
            for (k, x) in e.iter().enumerate() {
                let (v, b) = (trade(x), trade(&e[best]));
                if v > b + 1e-12 || ((v - b).abs() <= 1e-12 && x.length < e[best].length) {
                    best = k;
                }
            }
            best
        })
        .collect()
}

fn total_length(eps: &[Vec<Ending>], pick: &[usize]) -> u64 {
    eps.iter().zip(pick).map(|(e, &k)| e[k].length as u64).sum()
}

/// The most mean Node Recall that ending each of `eps` (their `endings`) where it pays can
/// give within a mean length of `budget` steps: exact, by dynamic programming over the
/// total length (episodes x allowed total x endings: 90 held-out episodes at 25 steps take
/// a few million steps), the shorter total on ties. `None` when there is no episode, one
/// has no step, or the budget is below one step (every ending takes at least one).
pub fn bound(eps: &[Vec<Ending>], budget: f64) -> Option<StopBound> {
    if eps.is_empty() || eps.iter().any(|e| e.is_empty()) || !(budget >= 1.0) {
        return None;
    }
    let n = eps.len();
    let allowed =
        ((budget * n as f64 + 1e-9).floor() as usize).min(eps.iter().map(|e| e.iter().map(|x| x.length as usize).max().unwrap_or(0)).sum());
    // best[t]: the most total Node Recall of the episodes so far with total length t.
    let mut best = vec![f64::NEG_INFINITY; allowed + 1];
    best[0] = 0.0;
    let mut took: Vec<Vec<u16>> = Vec::with_capacity(n);
    for e in eps {
        let mut next = vec![f64::NEG_INFINITY; allowed + 1];
        let mut pick = vec![u16::MAX; allowed + 1];
        for (t, &v) in best.iter().enumerate() {
            if v == f64::NEG_INFINITY {
                continue;
            }
            for (k, x) in e.iter().enumerate() {
                let to = t + x.length as usize;
                if to <= allowed && v + x.node_recall as f64 > next[to] {
                    next[to] = v + x.node_recall as f64;
                    pick[to] = k as u16;
                }
            }
        }
        best = next;
        took.push(pick);
    }
    let mut total = (0..=allowed).filter(|&t| best[t] > f64::NEG_INFINITY).max_by(|&a, &b| best[a].total_cmp(&best[b]).then(b.cmp(&a)))?;
    let value = best[total];
    let mut stops = 0usize;
    let length = total;
    for (e, pick) in eps.iter().zip(&took).rev() {
        let k = pick[total] as usize;
        stops += is_stop(e, k) as usize;
        total -= e[k].length as usize;
    }
    let (at_step_node_recall, at_step_length) = at_step(eps, budget.floor() as u32)?;
    Some(StopBound {
        budget,
        node_recall: value / n as f64,
        length: length as f64 / n as f64,
        stopped: stops as f64 / n as f64,
        price: price(eps, allowed as u64),
        at_step_node_recall,
        at_step_length,
    })
}

/// The least price per step at which every episode's best trade (`choose`) fits a total of
/// `allowed` steps (bisection; Node Recall rises at most 1 a step, so a price of 1 makes
/// every episode take its shortest ending).
fn price(eps: &[Vec<Ending>], allowed: u64) -> f64 {
    if total_length(eps, &choose(eps, 0.0)) <= allowed {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if total_length(eps, &choose(eps, mid)) <= allowed {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// Whether ending `k` of `e` is a Stop: every ending but a truncated episode's own end,
/// which is the last and the only one as long as the one before it.
fn is_stop(e: &[Ending], k: usize) -> bool {
    !(k + 1 == e.len() && k > 0 && e[k - 1].length == e[k].length)
}

/// Mean Node Recall and length with every episode ended by Stop as step `step`, or at its
/// own end where that comes first (the longest ending within `step`, the better on ties).
pub fn at_step(eps: &[Vec<Ending>], step: u32) -> Option<(f64, f64)> {
    if eps.is_empty() || step == 0 {
        return None;
    }
    let mut nr = 0.0;
    let mut len = 0.0;
    for e in eps {
        let best =
            e.iter().filter(|x| x.length <= step).max_by(|a, b| a.length.cmp(&b.length).then(a.node_recall.total_cmp(&b.node_recall)))?;
        nr += best.node_recall as f64;
        len += best.length as f64;
    }
    let n = eps.len() as f64;
    Some((nr / n, len / n))
}

/// The most steps (episodes x allowed total length x endings) `report` lets the dynamic
/// programme take: a few seconds. The paper's 90 held-out episodes at 25 steps take 8e6.
pub const MAX_WORK: f64 = 4e9;

/// The bound of `eps` within a mean length of `budget`, and beside it every episode ended as
/// step `budget`, as one line (`essg-eval --stop-bound`, `essg-learner --eval-only
/// --stop-bound`), with the bound itself.
pub fn report(label: &str, eps: &[FirstEpisode], budget: f64) -> Result<(String, StopBound), String> {
    let all: Vec<Vec<Ending>> = eps.iter().map(|f| endings(&f.recall, f.stats.stopped)).collect();
    let longest = all.iter().map(Vec::len).max().unwrap_or(0) as f64;
    let work = all.len() as f64 * (budget.max(0.0) * all.len() as f64).min(all.len() as f64 * longest) * longest;
    if work > MAX_WORK {
        return Err(format!(
            "--stop-bound {budget}: {} episodes of up to {longest} endings make a knapsack of {work:.1e} steps (at most {MAX_WORK:.0e}): evaluate fewer episodes or a shorter budget",
            all.len()
        ));
    }
    let b = bound(&all, budget)
        .ok_or_else(|| format!("--stop-bound {budget}: needs episodes with a step each and a mean length of at least one step"))?;
    let line = format!(
        "stop bound {label}: ended where it pays within a mean of {budget} steps: node recall {:.3} after {:.1} steps ({:.0} % by Stop, price {:.4} per step); every episode ended as step {}: {:.3} after {:.1}",
        b.node_recall,
        b.length,
        100.0 * b.stopped,
        b.price,
        budget.floor(),
        b.at_step_node_recall,
        b.at_step_length
    );
    Ok((line, b))
}

/// What an explorer's Stop rules read at one state of an episode, and what the graph holds
/// there (observed quantities only).
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct StateSignals {
    #[serde(flatten)]
    pub explorer: StopSignals,
    /// Objects the graph has seen (any visibility).
    pub seen: u32,
    /// Their summed deficit to tau, `max(0, tau - g)`.
    pub deficit: f32,
}

/// Replays each episode from its start and actions, an explorer (frontier weight
/// `frontier`, the world's frontier) acting at every state to keep its memory of the views
/// and reading its `StopSignals` there, before the episode's own action is taken. The
/// environment is deterministic: a replay that does not end as the episode did is an error.
pub fn replay_signals(
    world: &Arc<EgoWorld>,
    stage: u8,
    eps: &[FirstEpisode],
    frontier: f32,
    lookahead: bool,
) -> Result<Vec<Vec<StateSignals>>, String> {
    let tables = world.reach_tables(world.cfg.action_space, stage);
    let tau = world.cfg.graph.tau;
    let mut out = Vec::with_capacity(eps.len());
    for (i, e) in eps.iter().enumerate() {
        let scene = world.scene_index(&e.stats.scene).ok_or_else(|| format!("episode {i}: the world has no scene {}", e.stats.scene))?;
        let objects = world.scenes[scene].n_objects as u32;
        let mut env = EgoEnv::new(world, vec![scene], 0);
        env.set_stage(stage);
        env.reset_to(scene, e.start.0, e.start.1);
        let mut explorer = Oracle::explorer(Arc::clone(&tables), frontier).with_lookahead(lookahead);
        let mut sig = Vec::with_capacity(e.actions.len());
        for (t, &act) in e.actions.iter().enumerate() {
            explorer.act(&env);
            let g = env.graph();
            let (seen, deficit) =
                (0..objects).filter(|&o| g.is_seen(o)).fold((0, 0.0), |(n, d), o| (n + 1, d + (tau - g.g[o as usize]).max(0.0)));
            let explorer = explorer.stop_signals(&env).ok_or("the explorer has no frontier")?;
            sig.push(StateSignals { explorer, seen, deficit });
            let info = env.step(act).map_err(|e| format!("replaying episode {i}, step {}: {e}", t + 1))?;
            if info.done && t + 1 != e.actions.len() {
                return Err(format!("replaying episode {i} ended after {} of its {} steps", t + 1, e.actions.len()));
            }
        }
        let r = env.episode_stats().node_recall;
        if (r - e.stats.node_recall).abs() > 1e-6 {
            return Err(format!("replaying episode {i} diverged: Node Recall {r} against {}", e.stats.node_recall));
        }
        out.push(sig);
    }
    Ok(out)
}

/// One JSON line per episode: the policy's label, the scene, the episode's index in it, its
/// start pose, length, whether it ended by Stop, and its Node Recall after every step
/// (`recall[t]` after `t` steps).
/// With `signals` (`replay_signals`, one list per episode), each line also holds them.
pub fn write_curves(
    w: &mut impl std::io::Write,
    label: &str,
    eps: &[FirstEpisode],
    signals: Option<&[Vec<StateSignals>]>,
) -> std::io::Result<()> {
    let mut index = std::collections::HashMap::<&str, usize>::new();
    for (i, e) in eps.iter().enumerate() {
        let k = index.entry(e.stats.scene.as_str()).or_insert(0);
        let mut line = serde_json::json!({"policy": label, "scene": e.stats.scene, "episode": *k, "start": [e.start.0, e.start.1], "length": e.stats.length, "stopped": e.stats.stopped, "recall": e.recall});
        if let Some(sig) = signals.and_then(|s| s.get(i)) {
            line["signals"] = serde_json::to_value(sig).map_err(std::io::Error::other)?;
        }
        *k += 1;
        writeln!(w, "{line}")?;
    }
    w.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Episode A completes its nodes after 5 steps and stops at step 10; episode B finds 0.02
    /// more per step and runs to the budget of 40.
    fn two() -> Vec<Vec<Ending>> {
        let a: Vec<f32> = (0..=10).map(|t| if t >= 5 { 1.0 } else { 0.2 * t as f32 }).collect();
        let b: Vec<f32> = (0..=40).map(|t| 0.02 * t as f32).collect();
        vec![endings(&a, true), endings(&b, false)]
    }

    #[test]
    fn endings_are_stops_at_each_step_and_a_truncated_episodes_own_end() {
        let e = endings(&[0.1, 0.3, 0.5], false);
        assert_eq!(
            e,
            vec![Ending { length: 1, node_recall: 0.1 }, Ending { length: 2, node_recall: 0.3 }, Ending { length: 2, node_recall: 0.5 }]
        );
        assert!(is_stop(&e, 1) && !is_stop(&e, 2));
        let s = endings(&[0.1, 0.3, 0.3], true);
        assert_eq!(s.len(), 2);
        assert!(is_stop(&s, 1));
    }

    #[test]
    fn the_bound_spends_the_steps_where_they_still_find_something() {
        let eps = two();
        // A stops as step 6 (all of its nodes), B gets the other 34 steps: Stop as step 34
        // after 33 steps at 0.02 each.
        let b = bound(&eps, 20.0).unwrap();
        assert!((b.length - 20.0).abs() < 1e-9, "{b:?}");
        assert!((b.node_recall - (1.0 + 0.66) / 2.0).abs() < 1e-5, "{b:?}");
        assert_eq!(b.stopped, 1.0);
        // B's own end at the budget (0.80 after 40) puts its hull on the line from one step to it.
        assert!((b.price - 0.8 / 39.0).abs() < 1e-4, "{b:?}");
        // The clock alone: B stops as step 20, A at its own Stop (step 10).
        let (nr, len) = at_step(&eps, 20).unwrap();
        assert!((nr - (1.0 + 0.38) / 2.0).abs() < 1e-5 && (len - 15.0).abs() < 1e-9, "{nr} {len}");
        assert!(b.node_recall > nr);
    }

    #[test]
    fn a_loose_budget_keeps_every_gain_and_a_truncated_end() {
        let b = bound(&two(), 40.0).unwrap();
        // A ends as step 6 with everything, B runs out its budget: 40 steps, 0.80.
        assert_eq!(b.price, 0.0);
        assert!((b.node_recall - 0.9).abs() < 1e-5 && (b.length - 23.0).abs() < 1e-9, "{b:?}");
        assert_eq!(b.stopped, 0.5);
    }

    /// Every way of choosing one ending per episode, by brute force.
    fn brute(eps: &[Vec<Ending>], budget: f64) -> f64 {
        let mut best = f64::NEG_INFINITY;
        let mut idx = vec![0usize; eps.len()];
        loop {
            let len: u32 = eps.iter().zip(&idx).map(|(e, &k)| e[k].length).sum();
            if len as f64 <= budget * eps.len() as f64 + 1e-9 {
                best = best.max(eps.iter().zip(&idx).map(|(e, &k)| e[k].node_recall as f64).sum::<f64>() / eps.len() as f64);
            }
            let mut i = 0;
            while i < idx.len() {
                idx[i] += 1;
                if idx[i] < eps[i].len() {
                    break;
                }
                idx[i] = 0;
                i += 1;
            }
            if i == idx.len() {
                return best;
            }
        }
    }

    #[test]
    fn the_bound_is_the_best_choice_of_endings() {
        // Uneven, non-concave curves (a later view completes several nodes at once).
        let mut x = 12345u64;
        let mut next = || {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x >> 33) as f32 / (1u64 << 31) as f32
        };
        for trial in 0..40 {
            let eps: Vec<Vec<Ending>> = (0..4)
                .map(|_| {
                    let steps = 1 + (next() * 7.0) as usize;
                    let mut r = vec![next() * 0.2];
                    for _ in 0..steps {
                        let jump = if next() < 0.3 { next() * 0.4 } else { 0.0 };
                        r.push((r.last().unwrap() + jump).min(1.0));
                    }
                    endings(&r, next() < 0.5)
                })
                .collect();
            for budget in [1.0, 2.5, 4.0, 6.0] {
                let b = bound(&eps, budget).unwrap();
                let want = brute(&eps, budget);
                assert!((b.node_recall - want).abs() < 1e-6, "trial {trial} budget {budget}: {b:?} against {want}");
                assert!(b.length <= budget + 1e-9);
                assert!(b.node_recall >= b.at_step_node_recall - 1e-6, "{b:?}");
            }
        }
    }

    #[test]
    fn report_names_the_bound_and_refuses_a_knapsack_too_large() {
        let episode = |steps: usize, stopped: bool| FirstEpisode {
            start: (0, 0),
            actions: Vec::new(),
            stats: crate::env::EpisodeStats {
                scene: "s".into(),
                length: steps as u32,
                path_length: 0.0,
                translations: 0,
                successful_translations: 0,
                collisions: 0,
                episode_return: 0.0,
                node_recall: 1.0,
                edge_recall: 0.0,
                stopped,
                truncated: !stopped,
            },
            recall: (0..=steps).map(|t| (t as f32 / steps as f32).min(1.0)).collect(),
        };
        let (line, b) = report("explorer (mh)", &[episode(10, true), episode(40, false)], 25.0).unwrap();
        assert!(line.starts_with("stop bound explorer (mh): ") && line.contains("every episode ended as step 25"), "{line}");
        assert!(b.length <= 25.0 && b.node_recall > 0.0, "{b:?}");
        // 3000 episodes of 400 steps within a mean of 200: 7e11 steps of the programme.
        let many: Vec<FirstEpisode> = (0..3000).map(|_| episode(400, false)).collect();
        let err = report("big", &many, 200.0).unwrap_err();
        assert!(err.contains("--stop-bound 200") && err.contains("fewer episodes"), "{err}");
        assert!(report("none", &[], 25.0).unwrap_err().contains("--stop-bound"));
    }

    #[test]
    fn no_bound_without_episodes_or_below_one_step() {
        assert!(bound(&[], 25.0).is_none());
        assert!(bound(&two(), 0.5).is_none());
        assert!(bound(&two(), f64::NAN).is_none());
        assert!(at_step(&two(), 0).is_none());
        // One step each: Stop as the first step keeps the start's Node Recall (0 here).
        let b = bound(&two(), 1.0).unwrap();
        assert_eq!((b.node_recall, b.length), (0.0, 1.0));
    }
}
