//! What an episode can reach at all, with no step limit: the kinematic successor table of a
//! scene, distances in actions over it, and the coverable set of an episode start.
//!
//! - `Reach`: for every pose (position, heading) the distinct end positions of every
//!   admissible translation, under the env's own kinematics (`kinematics::apply`, the same
//!   call, sub-step and mode as `Env::step`), colliding moves included (the env applies their
//!   partial move). Rotations are free in place and keep `heading mod hstep`, where `hstep`
//!   is the finest admissible rotation in heading steps. The 8-neighbour lattice BFS that the
//!   oracle used before is not a move the kinematics can make (a diagonal whose midpoint is
//!   free may still be blocked along the way), which is why navigation counts moves here.
//! - `Coverage` of a start pose: per object the best global visibility the agent can build
//!   from the positions reachable from the start. Redundancy control updates an object at
//!   most once per lattice position (`graph::GlobalGraph::observe`) and a sighting's local
//!   visibility does not depend on the heading (camera to box centre), so each reachable
//!   position that sees the object from some admissible heading adds one factor: the largest
//!   `l` first sets `g = l`, then `g = 1 - (1 - g)(1 - alpha l)` for the others (the order
//!   that maximises `g`; for `alpha = 1` it is `1 - prod(1 - l)`). A ground-truth node is
//!   coverable when that best `g` reaches tau; the Node Recall ceiling of the start is the
//!   coverable fraction of the ground truth.

use crate::actions::ActionSpace;
use crate::env::{EnvScene, World};
use crate::kinematics;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};

/// The kinematic successor table of one scene for one action set.
pub struct Reach {
    pub scene: usize,
    /// Rotations are multiples of `hstep` heading steps.
    pub hstep: u16,
    /// Per pose (`EnvScene::pose`): distinct end positions of the admissible translations.
    pub succ: Vec<Vec<u32>>,
    /// Per heading class (`heading mod hstep`) and position: the positions one translation
    /// from which ends there.
    pred: Vec<Vec<Vec<u32>>>,
    /// The distinct translation lengths of the action set, metres.
    pub lengths: Vec<f32>,
    /// Per pose and length (`pose * lengths.len() + l`): the translation's outcome (end
    /// position, distance really travelled, blocked), so that planners need not walk the
    /// kinematics again.
    moves: Vec<(u32, f32, bool)>,
}

fn gcd(a: u16, b: u16) -> u16 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

impl Reach {
    /// The table of scene `scene` for the admissible motions of `space` at `stage`.
    pub fn build(world: &World, scene: usize, space: ActionSpace, stage: u8) -> Reach {
        let cfg = &world.cfg;
        let s = &world.scenes[scene];
        let hs = s.space.headings;
        let mut lengths: Vec<f32> = Vec::new();
        let mut step = 0u16;
        for a in space.motions(stage) {
            if let Some(c) = space.decode(a) {
                if c.length > 0.0 && !lengths.iter().any(|l| (l - c.length).abs() < 1e-6) {
                    lengths.push(c.length);
                }
                step = gcd(step, (c.rotation_deg as u32 * hs as u32 / 360) as u16);
            }
        }
        let hstep = step.max(1);
        let n = s.space.num_positions() as u32;
        let mut succ = vec![Vec::new(); n as usize * hs as usize];
        let nl = lengths.len();
        let mut moves = vec![(0u32, 0f32, false); n as usize * hs as usize * nl];
        for p in 0..n {
            for h in 0..hs {
                let pose = s.pose(p, h) as usize;
                let v = &mut succ[pose];
                for (li, &l) in lengths.iter().enumerate() {
                    let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, p, h, l, 0);
                    moves[pose * nl + li] = (m.pos, m.actual_dist, m.blocked);
                    if m.pos != p && !v.contains(&m.pos) {
                        v.push(m.pos);
                    }
                }
            }
        }
        let mut pred = vec![vec![Vec::new(); n as usize]; hstep as usize];
        for (class, pc) in pred.iter_mut().enumerate() {
            for p in 0..n {
                for h in (class as u16..hs).step_by(hstep as usize) {
                    for &r in &succ[s.pose(p, h) as usize] {
                        if !pc[r as usize].contains(&p) {
                            pc[r as usize].push(p);
                        }
                    }
                }
            }
        }
        Reach { scene, hstep, succ, pred, lengths, moves }
    }

    /// The index of a translation length in [`Reach::lengths`].
    pub fn length_index(&self, length: f32) -> Option<usize> {
        self.lengths.iter().position(|l| (l - length).abs() < 1e-6)
    }

    /// The outcome of translating `lengths[li]` metres from `pos` along heading `h`: (end
    /// position, distance really travelled, blocked), as `kinematics::apply` gives it.
    pub fn translation(&self, s: &EnvScene, pos: u32, h: u16, li: usize) -> (u32, f32, bool) {
        self.moves[s.pose(pos, h) as usize * self.lengths.len() + li]
    }

    /// The headings reachable in place from heading `h0`.
    pub fn headings(&self, s: &EnvScene, h0: u16) -> impl Iterator<Item = u16> {
        (h0 % self.hstep..s.space.headings).step_by(self.hstep as usize)
    }

    /// Translations needed from `start` to every position (`u32::MAX`: unreachable), the
    /// heading free in its class after each step; `reverse`: from every position to `start`.
    pub fn distances(&self, s: &EnvScene, start: u32, h0: u16, reverse: bool) -> Vec<u32> {
        let n = s.space.num_positions();
        let mut dist = vec![u32::MAX; n];
        let mut q = VecDeque::new();
        dist[start as usize] = 0;
        q.push_back(start);
        let pred = &self.pred[(h0 % self.hstep) as usize];
        while let Some(p) = q.pop_front() {
            let mut visit = |r: u32| {
                if dist[r as usize] == u32::MAX {
                    dist[r as usize] = dist[p as usize] + 1;
                    q.push_back(r);
                }
            };
            if reverse {
                pred[p as usize].iter().for_each(|&r| visit(r));
            } else {
                for h in self.headings(s, h0) {
                    self.succ[s.pose(p, h) as usize].iter().for_each(|&r| visit(r));
                }
            }
        }
        dist
    }
}

/// The tables of a world's scenes for one action set, built on first use and shared (by the
/// oracles of a batch of envs, for instance).
pub struct ReachTables {
    pub space: ActionSpace,
    pub stage: u8,
    map: Mutex<HashMap<usize, Arc<Reach>>>,
}

impl ReachTables {
    pub fn new(space: ActionSpace, stage: u8) -> ReachTables {
        ReachTables { space, stage, map: Mutex::new(HashMap::new()) }
    }

    /// The table of `scene` (built now if it is the first request).
    pub fn get(&self, world: &World, scene: usize) -> Arc<Reach> {
        if let Some(r) = self.map.lock().expect("reach tables lock").get(&scene) {
            return Arc::clone(r);
        }
        let r = Arc::new(Reach::build(world, scene, self.space, self.stage));
        Arc::clone(self.map.lock().expect("reach tables lock").entry(scene).or_insert(r))
    }
}

/// Why a ground-truth node of a start can never be completed.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Uncoverable {
    /// Every pose that sees it lies in positions the kinematics cannot reach from the start.
    Unreachable { positions_seeing: usize },
    /// Seen from `positions` reachable positions, but one sighting per position adds up to
    /// at most `best` < tau.
    BelowTau { positions: usize, best: f32 },
}

/// What a start pose can reach: per object, the best achievable global visibility.
#[derive(Clone, Debug)]
pub struct Coverage {
    /// Per object: best achievable global visibility (0 when no reachable position sees it).
    pub best: Vec<f32>,
    /// Per object: reachable positions that see it.
    pub positions: Vec<u32>,
    /// Per object: every cached position that sees it (reachable or not).
    pub positions_any: Vec<u32>,
    /// Positions reachable from the start.
    pub reachable: usize,
    tau: f32,
    gt: Vec<u32>,
}

impl Coverage {
    /// The coverage of an episode that starts at (`pos`, `heading`).
    pub fn of_start(world: &World, reach: &Reach, pos: u32, heading: u16) -> Coverage {
        let g = &world.cfg.graph;
        let s = &world.scenes[reach.scene];
        let from = reach.distances(s, pos, heading, false);
        let mut ls: Vec<Vec<f32>> = vec![Vec::new(); s.n_objects];
        let mut any = vec![0u32; s.n_objects];
        let mut at: Vec<(u16, f32)> = Vec::new();
        for p in 0..s.space.num_positions() as u32 {
            at.clear();
            for h in 0..s.space.headings {
                let admissible = (h % reach.hstep) == (heading % reach.hstep);
                for &(o, l) in s.local(s.pose(p, h)) {
                    match at.iter_mut().find(|x| x.0 == o) {
                        Some(x) => {
                            if admissible {
                                x.1 = x.1.max(l);
                            }
                        }
                        None => at.push((o, if admissible { l } else { -1.0 })),
                    }
                }
            }
            for &(o, l) in &at {
                any[o as usize] += 1;
                if from[p as usize] != u32::MAX && l >= 0.0 {
                    ls[o as usize].push(l);
                }
            }
        }
        let best = ls
            .iter_mut()
            .map(|v| {
                if v.is_empty() {
                    return 0.0;
                }
                if !g.redundancy_control {
                    return 1.0; // repeated views from one position accumulate towards 1
                }
                v.sort_by(|a, b| b.total_cmp(a));
                v[1..].iter().fold(v[0], |acc, &l| g.aggregate(acc, l))
            })
            .collect();
        Coverage {
            best,
            positions: ls.iter().map(|v| v.len() as u32).collect(),
            positions_any: any,
            reachable: from.iter().filter(|&&d| d != u32::MAX).count(),
            tau: g.tau,
            gt: s.gt_nodes.clone(),
        }
    }

    /// Whether object `o` can reach tau from this start.
    pub fn coverable(&self, o: u32) -> bool {
        self.best[o as usize] >= self.tau
    }

    /// The coverable fraction of the ground-truth nodes (the Node Recall ceiling).
    pub fn node_recall_ceiling(&self) -> f32 {
        if self.gt.is_empty() {
            return 0.0;
        }
        self.gt.iter().filter(|&&o| self.coverable(o)).count() as f32 / self.gt.len() as f32
    }

    /// Number of coverable ground-truth nodes.
    pub fn n_coverable(&self) -> usize {
        self.gt.iter().filter(|&&o| self.coverable(o)).count()
    }

    /// The ground-truth nodes that can never be completed from this start, and why.
    pub fn uncoverable(&self) -> Vec<(u32, Uncoverable)> {
        self.gt
            .iter()
            .filter(|&&o| !self.coverable(o))
            .map(|&o| {
                let i = o as usize;
                let why = if self.positions[i] == 0 {
                    Uncoverable::Unreachable { positions_seeing: self.positions_any[i] as usize }
                } else {
                    Uncoverable::BelowTau { positions: self.positions[i] as usize, best: self.best[i] }
                };
                (o, why)
            })
            .collect()
    }
}
