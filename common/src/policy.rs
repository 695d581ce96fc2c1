//! Reference policies: uniform random, and an oracle planner that reads the cache and plans
//! greedily for recall (the upper bound of what the step budget can reach).
//!
//! The random policy draws uniformly from the admissible actions, Stop counted as one of
//! them (for MH this is the uniform distribution over the joint action, not over each
//! head). The oracle scores every admissible motion by the visibility it adds, with a
//! two-step look-ahead over a coarse action set; when nothing nearby adds anything it walks
//! (lattice breadth-first distances) to the pose with the best gain per distance, and it
//! stops when the ground-truth graph is complete or no pose adds anything.

use crate::actions::{Action, ActionSpace};
use crate::env::{Env, EnvScene};
use crate::freespace::NO_POSITION;
use crate::kinematics;
use rand::Rng;
use std::collections::VecDeque;

/// Uniform random action among the admissible ones (Stop included once).
pub fn random_action<R: Rng>(space: ActionSpace, motions: &[Action], rng: &mut R) -> Action {
    let k = rng.gen_range(0..=motions.len());
    if k == motions.len() {
        space.stop()
    } else {
        motions[k]
    }
}

/// The oracle planner's per-episode scratch state.
pub struct Oracle {
    motions: Vec<Action>,
    look: Vec<Action>,
    scratch: Vec<(u16, f32)>,
}

impl Oracle {
    pub fn new(space: ActionSpace, stage: u8) -> Oracle {
        let motions = space.motions(stage);
        // Coarse look-ahead set: 45-degree turns with a few lengths (subset of admissible).
        let look: Vec<Action> = motions
            .iter()
            .copied()
            .filter(|&a| match space.decode(a) {
                Some(c) => c.rotation_deg % 45 == 0 && [0.0f32, 0.3, 0.6, 1.0, 1.5].iter().any(|l| (c.length - l).abs() < 1e-4),
                None => false,
            })
            .collect();
        Oracle { motions, look, scratch: Vec::new() }
    }

    /// Visibility gain (towards the discovery threshold) of visiting `poses` in order,
    /// with the environment's aggregation and redundancy rules (an object already observed
    /// from a position, in the episode or earlier in `poses`, adds nothing from it again).
    fn gain(&mut self, env: &Env, s: &EnvScene, poses: &[(u32, u16)]) -> f32 {
        let cfg = &env.world().cfg.graph;
        let g = env.graph();
        // (object, global visibility so far, positions of `poses` it was observed from)
        self.scratch.clear();
        let mut gain = 0.0;
        for (k, &(pos, h)) in poses.iter().enumerate() {
            for &(o, l) in s.local(s.pose(pos, h)) {
                let earlier = poses[..k].iter().any(|&(p, hh)| p == pos && s.local(s.pose(p, hh)).iter().any(|x| x.0 == o));
                if cfg.redundancy_control && (g.was_observed(o as u32, pos) || earlier) {
                    continue;
                }
                let (cur, seen) = match self.scratch.iter().find(|x| x.0 == o) {
                    Some(x) => (x.1, true),
                    None => (g.g[o as usize], g.is_seen(o as u32)),
                };
                let new = if seen { 1.0 - (1.0 - cur) * (1.0 - cfg.alpha * l) } else { l };
                gain += new.min(cfg.tau) - cur.min(cfg.tau);
                match self.scratch.iter_mut().find(|x| x.0 == o) {
                    Some(x) => x.1 = new,
                    None => self.scratch.push((o, new)),
                }
            }
        }
        gain
    }

    fn motion(env: &Env, s: &EnvScene, pos: u32, h: u16, a: Action) -> Option<(u32, u16, bool)> {
        let cfg = &env.world().cfg;
        let c = cfg.action_space.decode(a)?;
        if c.stop {
            return None;
        }
        let turn = c.rotation_deg / (360 / s.space.headings);
        let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, pos, h, c.length, turn);
        let collided = c.length > 0.0 && (m.blocked || m.actual_dist < c.length - cfg.reward.collision_tolerance);
        Some((m.pos, m.heading, collided))
    }

    /// The oracle's action for the env's current state.
    pub fn act(&mut self, env: &Env) -> Action {
        let space = env.world().cfg.action_space;
        let g = env.graph();
        if g.n_discovered >= g.n_gt_nodes {
            return space.stop();
        }
        let world = std::sync::Arc::clone(env.world());
        let s = &world.scenes[env.scene()];
        let (pos, h) = (env.position(), env.heading());
        let mut best: Option<(f32, Action)> = None;
        let motions = std::mem::take(&mut self.motions);
        let look = std::mem::take(&mut self.look);
        let left = env.world().cfg.max_steps.saturating_sub(env.steps());
        for &a in &motions {
            let Some((p1, h1, col)) = Self::motion(env, s, pos, h, a) else { continue };
            let g1 = self.gain(env, s, &[(p1, h1)]);
            let mut g2 = g1;
            if left > 1 {
                for &b in &look {
                    if let Some((p2, h2, _)) = Self::motion(env, s, p1, h1, b) {
                        g2 = g2.max(self.gain(env, s, &[(p1, h1), (p2, h2)]));
                    }
                }
            }
            let score = g1 + 0.8 * (g2 - g1) - if col { 0.01 } else { 0.0 };
            if best.map_or(true, |(b, _)| score > b) {
                best = Some((score, a));
            }
        }
        self.motions = motions;
        self.look = look;
        match best {
            Some((score, a)) if score > 1e-4 => a,
            _ => self.navigate(env, s).unwrap_or(space.stop()),
        }
    }

    /// Walks towards the pose with the best gain per distance; `None` when no pose gains.
    fn navigate(&mut self, env: &Env, s: &EnvScene) -> Option<Action> {
        let n = s.space.num_positions();
        let hs = s.space.headings;
        let from = bfs(s, env.position());
        let mut best: Option<(f32, u32, u16)> = None;
        for p in 0..n as u32 {
            if from[p as usize] == u32::MAX {
                continue;
            }
            for h in 0..hs {
                let gain = self.gain(env, s, &[(p, h)]);
                if gain > 1e-4 {
                    let v = gain / (1.0 + from[p as usize] as f32);
                    if best.map_or(true, |(b, _, _)| v > b) {
                        best = Some((v, p, h));
                    }
                }
            }
        }
        let (_, target, th) = best?;
        let to = bfs(s, target);
        let mut choice: Option<(u32, u16, Action)> = None;
        for &a in &self.motions {
            if let Some((p1, h1, col)) = Self::motion(env, s, env.position(), env.heading(), a) {
                if col {
                    continue;
                }
                let d = to[p1 as usize];
                let turn_err = ((h1 as i32 - th as i32).rem_euclid(hs as i32)).min((th as i32 - h1 as i32).rem_euclid(hs as i32)) as u16;
                if choice.map_or(true, |(bd, bt, _)| (d, turn_err) < (bd, bt)) {
                    choice = Some((d, turn_err, a));
                }
            }
        }
        choice.map(|c| c.2)
    }
}

/// Breadth-first lattice distances (8-neighbourhood) from a position.
fn bfs(s: &EnvScene, start: u32) -> Vec<u32> {
    let sp = &s.space;
    let mut dist = vec![u32::MAX; sp.num_positions()];
    let mut q = VecDeque::new();
    dist[start as usize] = 0;
    q.push_back(start);
    while let Some(p) = q.pop_front() {
        let (i, j) = sp.positions[p as usize];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
            let n = sp.lattice_lookup(i + di, j + dj);
            if n != NO_POSITION && dist[n as usize] == u32::MAX {
                let (x0, z0) = sp.position_xz(p);
                let (x1, z1) = sp.position_xz(n);
                if sp.is_free((x0 + x1) / 2.0, (z0 + z1) / 2.0) {
                    dist[n as usize] = dist[p as usize] + 1;
                    q.push_back(n);
                }
            }
        }
    }
    dist
}
