//! The imitation-learning expert of the REINFORCE baseline (paper, appendix on the IL
//! dataset): SH16 tours over the ground truth, each ending with an explicit Stop.
//!
//! 1. Viewpoint targets: a greedy set cover over the cache's viewpoint-to-objects map (the
//!    LSSG of every pose whose heading the start heading reaches in 45-degree turns), each
//!    pick maximising the aggregated visibility progress (the GSSG's multiplicative update
//!    with redundancy control, capped at `tau`) over ground-truth objects not yet covered.
//! 2. Tour order: a travelling-salesman heuristic over the viewpoints' geodesic (lattice
//!    Dijkstra) distances: nearest-neighbour construction, then 2-opt until no improving
//!    move (the paper uses ant-colony optimisation; any good heuristic is accepted). The
//!    closed tour is rotated to start at the viewpoint nearest the start and run in the
//!    direction that drops its longest edge at the start.
//! 3. Actions: a beam search (width 4, horizon 2) over the 15 SH16 motions, forward-simulated
//!    in a copy of the environment (snapshot/restore), scoring visibility gain, +1 per object
//!    crossing `tau`, +0.9 per lattice cell the trajectory enters for the first time and
//!    +1 per step of progress towards the current target viewpoint, measured as the exact
//!    number of collision-free SH16 actions to the target pose (breadth-first search over
//!    the reverse transition graph of the move-first kinematics, so that headings off the
//!    axes and narrow passages are accounted for). Targets the agent cannot reach, or does
//!    not reach within twice their action count plus 6, are skipped. Colliding candidates are discarded, and so are candidates after which no
//!    forward translation is possible (the move-first two-step check) unless nothing else
//!    is left.
//! 4. Termination: Stop once the tour is done; at >= 95 % of the coverable ground-truth
//!    objects with no new discovery for a few steps, or at the step budget (80) with that
//!    coverage, the stagnating tail after the last discovery is cut and Stop appended.
//!    Trajectories that reach neither are rejected (the dataset draws another start).

use crate::actions::{Action, ActionSpace};
use crate::env::{Env, EnvScene, World};
use crate::error::ConfigError;
use crate::freespace::NO_POSITION;
use crate::kinematics;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::sync::Arc;

/// Knobs of the expert (defaults: the paper's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// Step budget of a trajectory, the final Stop included.
    pub max_steps: u32,
    pub beam_width: usize,
    pub horizon: usize,
    /// Bonus per ground-truth object crossing the discovery threshold.
    pub discovery_bonus: f32,
    /// Bonus per lattice cell entered for the first time in the trajectory.
    pub new_cell_bonus: f32,
    /// Score per SH16 step of progress towards the target viewpoint (exact shortest
    /// collision-free action counts to the target pose).
    pub progress_weight: f32,
    /// Weight of the second step of the look-ahead.
    pub lookahead_discount: f32,
    /// Fraction of the coverable ground-truth objects that counts as complete.
    pub coverage_stop: f32,
    /// Steps without a new discovery (at complete coverage) that make a stagnating tail.
    pub stagnation_steps: u32,
    /// Most viewpoints of a tour.
    pub max_viewpoints: usize,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            max_steps: 80,
            beam_width: 4,
            horizon: 2,
            discovery_bonus: 1.0,
            new_cell_bonus: 0.9,
            progress_weight: 1.0,
            lookahead_discount: 0.9,
            coverage_stop: 0.95,
            stagnation_steps: 3,
            max_viewpoints: 48,
        }
    }
}

/// Why a trajectory ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Every viewpoint of the tour was served.
    TourDone,
    /// Near-complete coverage, then stagnation: tail cut, Stop appended.
    Coverage,
    /// Step budget reached with near-complete coverage: tail cut, Stop appended.
    Budget,
    /// No admissible motion left.
    Stuck,
    /// Step budget reached without near-complete coverage (rejected).
    Incomplete,
}

/// One expert trajectory: SH16 actions from a start pose, the last one Stop when accepted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub scene: usize,
    pub start_pos: u32,
    pub start_heading: u16,
    pub actions: Vec<Action>,
    /// Node recall at the end.
    pub coverage: f32,
    /// Ground-truth objects the tour's viewpoints can discover, over all of them.
    pub coverable: f32,
    pub viewpoints: usize,
    pub ending: Ending,
}

impl Trajectory {
    /// Kept for the dataset: ends with Stop (tour done, or near-complete coverage).
    pub fn accepted(&self) -> bool {
        matches!(self.ending, Ending::TourDone | Ending::Coverage | Ending::Budget)
            && self.actions.last() == Some(&ActionSpace::Sh16.stop())
    }
}

#[derive(Clone, Copy, PartialEq)]
struct HeapItem(f32, u32);
impl Eq for HeapItem {}
impl PartialOrd for HeapItem {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for HeapItem {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

/// Geodesic distances (metres) over the lattice's 8-neighbourhood from `start`
/// (`f32::INFINITY` where unreachable).
pub fn geodesic(s: &EnvScene, start: u32) -> Vec<f32> {
    let sp = &s.space;
    let mut dist = vec![f32::INFINITY; sp.num_positions()];
    let mut heap = BinaryHeap::new();
    dist[start as usize] = 0.0;
    heap.push(HeapItem(0.0, start));
    while let Some(HeapItem(d, p)) = heap.pop() {
        if d > dist[p as usize] {
            continue;
        }
        let (i, j) = sp.positions[p as usize];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
            let n = sp.lattice_lookup(i + di, j + dj);
            if n == NO_POSITION {
                continue;
            }
            let (x0, z0) = sp.position_xz(p);
            let (x1, z1) = sp.position_xz(n);
            if !sp.is_free((x0 + x1) / 2.0, (z0 + z1) / 2.0) {
                continue;
            }
            let nd = d + if di != 0 && dj != 0 { std::f32::consts::SQRT_2 } else { 1.0 } * sp.resolution;
            if nd < dist[n as usize] {
                dist[n as usize] = nd;
                heap.push(HeapItem(nd, n));
            }
        }
    }
    dist
}

/// Greedy viewpoint set cover: poses `(position, heading)` with `heading % step == residue`
/// (`step` heading indices per 45 degrees), in pick order, and the number of ground-truth
/// objects they discover.
pub fn viewpoint_cover(world: &World, scene: usize, residue: u16, max_viewpoints: usize) -> (Vec<(u32, u16)>, usize) {
    let s = &world.scenes[scene];
    let cfg = &world.cfg.graph;
    let hs = s.space.headings;
    let step = (hs / 8).max(1);
    let mut gt = vec![false; s.n_objects];
    for &o in &s.gt_nodes {
        gt[o as usize] = true;
    }
    let mut g = vec![0.0f32; s.n_objects];
    let mut seen = vec![false; s.n_objects];
    // (object, position) pairs already used (redundancy control).
    let mut used: std::collections::HashSet<(u16, u32)> = Default::default();
    let mut picked = Vec::new();
    let gain_of = |pos: u32, h: u16, g: &[f32], seen: &[bool], used: &std::collections::HashSet<(u16, u32)>| -> f32 {
        let mut gain = 0.0;
        for &(o, l) in s.local(s.pose(pos, h)) {
            if !gt[o as usize] || (cfg.redundancy_control && used.contains(&(o, pos))) {
                continue;
            }
            let cur = g[o as usize];
            let new = if seen[o as usize] { cfg.aggregate(cur, l) } else { l };
            gain += new.min(cfg.tau) - cur.min(cfg.tau);
        }
        gain
    };
    while picked.len() < max_viewpoints {
        let mut best: Option<(f32, u32, u16)> = None;
        for p in 0..s.space.num_positions() as u32 {
            for h in (residue % step..hs).step_by(step as usize) {
                let v = gain_of(p, h, &g, &seen, &used);
                if v > 1e-3 && best.is_none_or(|b| v > b.0) {
                    best = Some((v, p, h));
                }
            }
        }
        let Some((_, p, h)) = best else { break };
        for &(o, l) in s.local(s.pose(p, h)) {
            if cfg.redundancy_control && used.contains(&(o, p)) {
                continue;
            }
            used.insert((o, p));
            let cur = g[o as usize];
            g[o as usize] = if seen[o as usize] { cfg.aggregate(cur, l) } else { l };
            seen[o as usize] = true;
        }
        picked.push((p, h));
    }
    let covered = s.gt_nodes.iter().filter(|&&o| g[o as usize] >= cfg.tau).count();
    (picked, covered)
}

/// Closed-tour TSP heuristic over a symmetric distance matrix: nearest neighbour from node
/// 0, then 2-opt until no move shortens the tour.
pub fn tsp_tour(d: &[Vec<f32>]) -> Vec<usize> {
    let n = d.len();
    if n <= 3 {
        return (0..n).collect();
    }
    let mut tour = vec![0usize];
    let mut left: Vec<usize> = (1..n).collect();
    while !left.is_empty() {
        let last = *tour.last().unwrap();
        let (k, _) = left.iter().enumerate().min_by(|a, b| d[last][*a.1].total_cmp(&d[last][*b.1])).unwrap();
        tour.push(left.swap_remove(k));
    }
    let mut improved = true;
    while improved {
        improved = false;
        for i in 0..n - 1 {
            for j in i + 2..n {
                let (a, b, c, e) = (tour[i], tour[i + 1], tour[j], tour[(j + 1) % n]);
                if a == e {
                    continue;
                }
                if d[a][c] + d[b][e] < d[a][b] + d[c][e] - 1e-5 {
                    tour[i + 1..=j].reverse();
                    improved = true;
                }
            }
        }
    }
    tour
}

/// A start pose from which a translation is possible after some 45-degree turn (any
/// heading, like the environment's resets).
pub fn sample_start<R: Rng>(world: &World, scene: usize, rng: &mut R) -> Option<(u32, u16)> {
    let s = &world.scenes[scene];
    let hs = s.space.headings;
    for _ in 0..1000 {
        let pos = rng.gen_range(0..s.space.num_positions() as u32);
        let h = rng.gen_range(0..hs);
        if (0..8).any(|k| forward_ok(world, s, pos, (h + k * (hs / 8)) % hs)) {
            return Some((pos, h));
        }
    }
    None
}

/// Whether a 0.3 m forward translation from the pose does not collide.
fn forward_ok(world: &World, s: &EnvScene, pos: u32, h: u16) -> bool {
    let cfg = &world.cfg;
    let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, pos, h, 0.3, 0);
    !(m.blocked || m.actual_dist < 0.3 - cfg.reward.collision_tolerance)
}

/// Viewpoints of a greedy cover and the ground-truth objects they discover.
type Cover = (Vec<(u32, u16)>, usize);
/// A graph as (offsets, neighbours).
type Csr = (Vec<u32>, Vec<u32>);

/// The expert over a world with an SH16 action space.
pub struct Expert {
    world: Arc<World>,
    pub cfg: ExpertConfig,
    /// Greedy covers per (scene, heading residue).
    covers: HashMap<(usize, u16), Cover>,
    geo: HashMap<(usize, u32), Arc<Vec<f32>>>,
    /// Reverse SH16 transition graphs per (scene, heading residue), CSR.
    graphs: HashMap<(usize, u16), Arc<Csr>>,
    /// Action counts to a target pose, per (scene, position, heading).
    dists: HashMap<(usize, u32, u16), Arc<Vec<u16>>>,
}

struct Target {
    pos: u32,
    heading: u16,
    /// Shortest collision-free SH16 action counts to the target pose, per state
    /// `pos * 8 + k` (heading `residue + k * step`); `u16::MAX` where unreachable.
    dist: Arc<Vec<u16>>,
    budget: u32,
}

/// The reverse graph of collision-free SH16 transitions between the states `pos * 8 + k`
/// (heading `residue + k * step`) of a scene, as CSR (offsets, predecessors).
fn reverse_motion_graph(world: &World, scene: usize, residue: u16) -> (Vec<u32>, Vec<u32>) {
    let s = &world.scenes[scene];
    let cfg = &world.cfg;
    let hs = s.space.headings;
    let step = (hs / 8).max(1);
    let n = s.space.num_positions() * 8;
    let motions: Vec<(f32, u16)> = ActionSpace::Sh16
        .motions(4)
        .iter()
        .filter_map(|&a| cfg.action_space.decode(a))
        .map(|c| (c.length, c.rotation_deg / (360 / hs)))
        .collect();
    let mut edges: Vec<(u32, u32)> = Vec::with_capacity(n * motions.len());
    for p in 0..s.space.num_positions() as u32 {
        for k in 0..8u16 {
            let h = residue + k * step;
            for &(len, turn) in &motions {
                let m = kinematics::apply(&s.space, cfg.kinematics, cfg.substep, p, h, len, turn);
                if len > 0.0 && (m.blocked || m.actual_dist < len - cfg.reward.collision_tolerance) {
                    continue;
                }
                let to = m.pos * 8 + ((m.heading - residue) / step) as u32;
                let from = p * 8 + k as u32;
                if to != from {
                    edges.push((to, from));
                }
            }
        }
    }
    edges.sort_unstable();
    edges.dedup();
    let mut off = vec![0u32; n + 1];
    for &(to, _) in &edges {
        off[to as usize + 1] += 1;
    }
    for i in 0..n {
        off[i + 1] += off[i];
    }
    (off, edges.into_iter().map(|e| e.1).collect())
}

impl Expert {
    pub fn new(world: Arc<World>, cfg: ExpertConfig) -> Result<Expert, ConfigError> {
        if world.cfg.action_space != ActionSpace::Sh16 {
            return Err(ConfigError::invalid(
                "env.action_space",
                format!("the expert plans SH16 actions, the world has {}", world.cfg.action_space.name()),
            ));
        }
        if world.cfg.max_steps < cfg.max_steps {
            return Err(ConfigError::invalid(
                "imitation.max_steps",
                format!("the world's step budget {} is below the expert's {}", world.cfg.max_steps, cfg.max_steps),
            ));
        }
        if cfg.beam_width == 0 || cfg.horizon == 0 || cfg.horizon > 3 {
            return Err(ConfigError::invalid("imitation.beam_width", "beam_width must be >= 1 and horizon in 1..=3"));
        }
        Ok(Expert { world, cfg, covers: HashMap::new(), geo: HashMap::new(), graphs: HashMap::new(), dists: HashMap::new() })
    }

    pub fn world(&self) -> &Arc<World> {
        &self.world
    }

    fn geodesic_from(&mut self, scene: usize, pos: u32) -> Arc<Vec<f32>> {
        let world = Arc::clone(&self.world);
        Arc::clone(self.geo.entry((scene, pos)).or_insert_with(|| Arc::new(geodesic(&world.scenes[scene], pos))))
    }

    /// Action counts to the pose `(pos, heading)` from every state of its heading residue.
    fn steps_to(&mut self, scene: usize, pos: u32, heading: u16) -> Arc<Vec<u16>> {
        if let Some(d) = self.dists.get(&(scene, pos, heading)) {
            return Arc::clone(d);
        }
        if self.dists.keys().any(|k| k.0 != scene) {
            // One scene at a time: the dataset walks the scenes in order.
            self.dists.clear();
            self.graphs.clear();
            self.geo.clear();
        }
        let hs = self.world.scenes[scene].space.headings;
        let step = (hs / 8).max(1);
        let residue = heading % step;
        let world = Arc::clone(&self.world);
        let g = Arc::clone(self.graphs.entry((scene, residue)).or_insert_with(|| Arc::new(reverse_motion_graph(&world, scene, residue))));
        let (off, pred) = (&g.0, &g.1);
        let mut dist = vec![u16::MAX; off.len() - 1];
        let start = pos * 8 + (heading / step) as u32;
        dist[start as usize] = 0;
        let mut q = std::collections::VecDeque::from([start]);
        while let Some(v) = q.pop_front() {
            let d = dist[v as usize];
            for &u in &pred[off[v as usize] as usize..off[v as usize + 1] as usize] {
                if dist[u as usize] == u16::MAX {
                    dist[u as usize] = d + 1;
                    q.push_back(u);
                }
            }
        }
        let d = Arc::new(dist);
        self.dists.insert((scene, pos, heading), Arc::clone(&d));
        d
    }

    /// The tour's viewpoints from a start pose, in visiting order, and the coverable count.
    pub fn tour(&mut self, scene: usize, start_pos: u32, start_heading: u16) -> (Vec<(u32, u16)>, usize) {
        let hs = self.world.scenes[scene].space.headings;
        let residue = start_heading % (hs / 8).max(1);
        let world = Arc::clone(&self.world);
        let max_v = self.cfg.max_viewpoints;
        let (vps, covered) = self.covers.entry((scene, residue)).or_insert_with(|| viewpoint_cover(&world, scene, residue, max_v)).clone();
        let from_start = self.geodesic_from(scene, start_pos);
        let vps: Vec<(u32, u16)> = vps.into_iter().filter(|v| from_start[v.0 as usize].is_finite()).collect();
        if vps.len() <= 1 {
            return (vps, covered);
        }
        let geos: Vec<Arc<Vec<f32>>> = vps.iter().map(|v| self.geodesic_from(scene, v.0)).collect();
        let d: Vec<Vec<f32>> = geos.iter().map(|g| vps.iter().map(|b| g[b.0 as usize]).collect()).collect();
        let tour = tsp_tour(&d);
        let n = tour.len();
        let c = (0..n).min_by(|&a, &b| from_start[vps[tour[a]].0 as usize].total_cmp(&from_start[vps[tour[b]].0 as usize])).unwrap();
        // Forward drops the edge (c-1, c), backward the edge (c, c+1): drop the longer.
        let prev = d[tour[(c + n - 1) % n]][tour[c]];
        let next = d[tour[c]][tour[(c + 1) % n]];
        let order: Vec<usize> =
            if prev >= next { (0..n).map(|k| tour[(c + k) % n]).collect() } else { (0..n).map(|k| tour[(c + n - k) % n]).collect() };
        (order.into_iter().map(|k| vps[k]).collect(), covered)
    }

    /// Remaining visibility gain (towards tau) of a viewpoint under the env's GSSG.
    fn remaining_gain(&self, env: &Env, pos: u32, h: u16) -> f32 {
        let s = &self.world.scenes[env.scene()];
        let cfg = &self.world.cfg.graph;
        let g = env.graph();
        let mut gain = 0.0;
        for &(o, l) in s.local(s.pose(pos, h)) {
            if !s.gt_nodes.contains(&(o as u32)) || (cfg.redundancy_control && g.was_observed(o as u32, pos)) {
                continue;
            }
            let cur = g.g[o as usize];
            let new = if g.is_seen(o as u32) { cfg.aggregate(cur, l) } else { l };
            gain += new.min(cfg.tau) - cur.min(cfg.tau);
        }
        gain
    }

    fn target_dist(&self, t: &Target, pos: u32, h: u16, hs: u16) -> f32 {
        let step = (hs / 8).max(1);
        match t.dist[(pos * 8 + (h / step) as u32) as usize] {
            u16::MAX => f32::INFINITY,
            d => d as f32,
        }
    }

    /// Score of one simulated (non-colliding) step from `before` to `after`.
    fn step_score(&self, before: &Env, after: &Env, visited: &[bool], target: Option<&Target>) -> f32 {
        let (gb, ga) = (before.graph(), after.graph());
        let tau = self.world.cfg.graph.tau;
        let s = &self.world.scenes[after.scene()];
        let mut vis = 0.0;
        for &o in &s.gt_nodes {
            vis += ga.g[o as usize].min(tau) - gb.g[o as usize].min(tau);
        }
        let disc = (ga.n_discovered - gb.n_discovered) as f32;
        let cell = if visited[after.position() as usize] { 0.0 } else { 1.0 };
        let prog = match target {
            Some(t) => {
                let hs = s.space.headings;
                let (d0, d1) = (
                    self.target_dist(t, before.position(), before.heading(), hs),
                    self.target_dist(t, after.position(), after.heading(), hs),
                );
                if d0.is_finite() && d1.is_finite() {
                    d0 - d1
                } else {
                    0.0
                }
            }
            None => 0.0,
        };
        vis + self.cfg.discovery_bonus * disc + self.cfg.new_cell_bonus * cell + self.cfg.progress_weight * prog
    }

    /// Non-colliding successors of an env state: (action, env after, forward possible after).
    fn successors(&self, env: &Env) -> Vec<(Action, Env, bool)> {
        let snap = env.snapshot();
        let mut out = Vec::with_capacity(15);
        for a in ActionSpace::Sh16.motions(4) {
            let mut e = Env::restore(Arc::clone(&self.world), snap.clone()).expect("own snapshot restores");
            let Ok(info) = e.step(a) else { continue };
            if info.collided {
                continue;
            }
            let s = &self.world.scenes[e.scene()];
            let fwd = forward_ok(&self.world, s, e.position(), e.heading());
            out.push((a, e, fwd));
        }
        // The two-step check: drop dead ends (no forward translation after) unless nothing else is left.
        if out.iter().any(|x| x.2) {
            out.retain(|x| x.2);
        }
        out
    }

    /// Beam search: the first action of the best `horizon`-step sequence.
    fn plan(&self, env: &Env, visited: &[bool], target: Option<&Target>) -> Option<Action> {
        // (first action, env, cumulative score, cells visited along the sequence)
        let mut beam: Vec<(Action, Env, f32, Vec<u32>)> = Vec::new();
        for (a, e, _) in self.successors(env) {
            let sc = self.step_score(env, &e, visited, target);
            let p = e.position();
            beam.push((a, e, sc, vec![p]));
        }
        if beam.is_empty() {
            return None;
        }
        let mut best: Option<(f32, Action)> = None;
        let mut weight = 1.0;
        for depth in 1..=self.cfg.horizon {
            beam.sort_by(|a, b| b.2.total_cmp(&a.2));
            if depth == self.cfg.horizon {
                for b in &beam {
                    if best.is_none_or(|x| b.2 > x.0) {
                        best = Some((b.2, b.0));
                    }
                }
                break;
            }
            beam.truncate(self.cfg.beam_width);
            weight *= self.cfg.lookahead_discount;
            let mut next = Vec::new();
            for (a0, e, sc, cells) in &beam {
                let succ = self.successors(e);
                if succ.is_empty() {
                    if best.is_none_or(|x| *sc > x.0) {
                        best = Some((*sc, *a0));
                    }
                    continue;
                }
                let mut vis = visited.to_vec();
                for &c in cells {
                    vis[c as usize] = true;
                }
                for (_, e2, _) in succ {
                    let s2 = sc + weight * self.step_score(e, &e2, &vis, target);
                    let mut c2 = cells.clone();
                    c2.push(e2.position());
                    next.push((*a0, e2, s2, c2));
                }
            }
            if next.is_empty() {
                break;
            }
            beam = next;
        }
        best.map(|b| b.1)
    }

    /// Runs the expert from a start pose; `env` must be over this expert's world (it is
    /// reset to the start). The trajectory's actions replay exactly from the same start.
    pub fn run(&mut self, env: &mut Env, scene: usize, start_pos: u32, start_heading: u16) -> Trajectory {
        env.reset_to(scene, start_pos, start_heading);
        let (tour, covered) = self.tour(scene, start_pos, start_heading);
        let world = Arc::clone(&self.world);
        let s = &world.scenes[scene];
        let n_gt = s.gt_nodes.len().max(1);
        let goal = ((self.cfg.coverage_stop * covered as f32).ceil() as u32).max(1);
        let mut visited = vec![false; s.space.num_positions()];
        visited[start_pos as usize] = true;
        let mut actions: Vec<Action> = Vec::new();
        let mut last_discovery = 0usize; // number of actions up to the last discovery
        let mut since = 0u32;
        let mut k = 0usize;
        let mut target_steps = 0u32;
        let mut target: Option<Target> = None;
        let stop = ActionSpace::Sh16.stop();
        let ending;
        loop {
            let g = env.graph();
            let complete = g.n_discovered >= goal || g.n_discovered >= g.n_gt_nodes;
            if complete && since >= self.cfg.stagnation_steps {
                actions.truncate(last_discovery);
                ending = Ending::Coverage;
                break;
            }
            // Advance past served, unreachable or overdue targets.
            loop {
                if let Some(t) = &target {
                    let served =
                        self.remaining_gain(env, t.pos, t.heading) < 1e-3 || (env.position() == t.pos && env.heading() == t.heading);
                    let overdue = target_steps > t.budget;
                    let reachable = self.target_dist(t, env.position(), env.heading(), s.space.headings).is_finite();
                    if !(served || overdue || !reachable) {
                        break;
                    }
                    target = None;
                }
                if k >= tour.len() {
                    break;
                }
                let (p, h) = tour[k];
                k += 1;
                let dist = self.steps_to(scene, p, h);
                let t = Target { pos: p, heading: h, dist, budget: 0 };
                // Steps allowed to reach it: twice its shortest action count, plus a few.
                let d = self.target_dist(&t, env.position(), env.heading(), s.space.headings);
                target = Some(Target { budget: 6 + 2 * d.min(200.0) as u32, ..t });
                target_steps = 0;
            }
            if target.is_none() && !complete {
                ending = Ending::TourDone;
                break;
            }
            if target.is_none() && complete {
                actions.truncate(last_discovery);
                ending = Ending::Coverage;
                break;
            }
            if actions.len() + 1 >= self.cfg.max_steps as usize {
                if complete {
                    actions.truncate(last_discovery);
                    ending = Ending::Budget;
                } else {
                    ending = Ending::Incomplete;
                }
                break;
            }
            let Some(a) = self.plan(env, &visited, target.as_ref()) else {
                ending = Ending::Stuck;
                break;
            };
            let before = env.graph().n_discovered;
            env.step(a).expect("the expert's actions are admissible");
            actions.push(a);
            visited[env.position() as usize] = true;
            target_steps += 1;
            if env.graph().n_discovered > before {
                last_discovery = actions.len();
                since = 0;
            } else {
                since += 1;
            }
        }
        if ending != Ending::Incomplete {
            actions.push(stop);
        }
        // Coverage of the kept actions (replayed: the tail may have been cut).
        env.reset_to(scene, start_pos, start_heading);
        for &a in &actions {
            if env.step(a).map(|i| i.done).unwrap_or(true) {
                break;
            }
        }
        Trajectory {
            scene,
            start_pos,
            start_heading,
            actions,
            coverage: env.graph().node_recall(),
            coverable: covered as f32 / n_gt as f32,
            viewpoints: tour.len(),
            ending,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_opt_untangles_a_square() {
        // Four corners of a unit square, listed so that nearest neighbour from 0 is fine but
        // a crossing order would be longer.
        let pts = [(0.0f32, 0.0f32), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)];
        let d: Vec<Vec<f32>> =
            pts.iter().map(|a| pts.iter().map(|b| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()).collect()).collect();
        let t = tsp_tour(&d);
        let len: f32 = (0..4).map(|i| d[t[i]][t[(i + 1) % 4]]).sum();
        assert!((len - 4.0).abs() < 1e-4, "tour {t:?} of length {len}");
        let mut s = t.clone();
        s.sort();
        assert_eq!(s, vec![0, 1, 2, 3]);
    }
}
