//! The policy's inputs from the agent's memory ([`Agent`]): the layout of the privileged
//! egocentric inputs of `essg-sim` (`[env.ego]`), so that the same network reads either,
//! with every value computed from percepts:
//! - two egocentric maps (fine and coarse, row 0 ahead) with four channels: free,
//!   occupied, visited (fractions of each map cell, sampled on the occupancy map), and the
//!   remaining deficit `tau - g` of the detected objects still below tau at their box centre;
//! - `t / T`, the bump flag, the distance the last move covered (over 2 m); optionally a
//!   one-hot clock of the steps taken;
//! - optionally, per MH motion (24 rotations x 21 lengths, rotation-major): (0) the
//!   predicted collision, 1 where the move runs into an occupied cell, 0.25 where it enters
//!   unknown space, 0 where its way is seen free; (1) the distance it would cover (over 2 m);
//!   (2) the visibility gain toward tau of the detected objects below tau from its end pose,
//!   from their boxes, the distance, the field of view and the map's occlusion; (3) the
//!   worth of what its end view would show (occupied cells not yet shown at that distance
//!   band, unknown cells), over the cells of a view's cone; with `walk`, (4) where no
//!   motion's own view is worth anything, 1 for the motion that starts the shortest walk over
//!   the observed map to the spot of the best remaining worth per distance (`walk`).
//!
//! The motions' terms are the explorer's terms (`essg-sim`'s `plan::affordance`) over the
//! observed map instead of the floor plan, the move table and the cache's views.

use crate::map::{cone_worth, Grid, ViewRule, BINS, FREE, LIKELY_FREE, OCCUPIED};
use crate::memory::SceneMemory;
use crate::percept::{heading_xz, CameraModel, Percept, Pose, SightModel};
use crate::walk::Walk;
use serde::{Deserialize, Serialize};

/// Map channels: free, occupied, visited, node deficit.
pub const MAP_CHANNELS: usize = 4;
/// Scalars after the maps: t / T, bump, distance covered / 2 m.
pub const SCALARS: usize = 3;
/// The MH motions: 24 rotations of 15 degrees x 21 lengths of 0.1 m.
pub const ROTATIONS: usize = 24;
pub const LENGTHS: usize = 21;
pub const TURN_DEG: f32 = 15.0;
pub const LENGTH_STEP: f32 = 0.1;
/// Inputs per motion without the walk.
pub const MOTION_FEATURES: usize = 4;
/// The longest move, metres (the distances' unit).
const LONGEST: f32 = 2.0;
/// The explorer's weights of a motion's terms (`essg-sim` `plan::policy`): the worth of a
/// cell of `REFERENCE_CELL` metres against the visibility gain, and the cost of a collision.
pub const FRONTIER_WEIGHT: f32 = 0.001;
pub const COLLISION_COST: f32 = 0.01;
/// The cell the frontier's weight is given for (the privileged frontier's, 0.25 m).
pub const REFERENCE_CELL: f32 = 0.25;
/// A walk's target counts as reached within this distance, metres.
pub const REACHED: f32 = 0.35;
/// The predicted collision of a move into unknown space (a risk; 1 is a predicted collision).
pub const RISK: f32 = 0.25;
/// The walk's weight in a motion's score: more than any score where the walk is on.
pub const WALK_WEIGHT: f32 = 0.01;

/// What the inputs hold and where (the `[env.ego]` keys of the same names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub map_cells: usize,
    pub cell: f32,
    pub coarse_cells: usize,
    pub coarse_cell: f32,
    pub view_distance: f32,
    pub sight: Vec<f32>,
    pub clock: usize,
    pub motions: bool,
    pub walk: bool,
}

impl Layout {
    pub fn per_motion(&self) -> usize {
        MOTION_FEATURES + self.walk as usize
    }
    pub fn motion_len(&self) -> usize {
        if self.motions {
            ROTATIONS * LENGTHS * self.per_motion()
        } else {
            0
        }
    }
    pub fn len(&self) -> usize {
        (self.map_cells * self.map_cells + self.coarse_cells * self.coarse_cells) * MAP_CHANNELS + SCALARS + self.clock + self.motion_len()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The agent's own options (`[env.ego.agent]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Occupancy map cell, metres.
    pub cell: f32,
    /// Side of the occupancy map in cells, centred on the first position.
    pub side: usize,
    /// Distance from the body's centre to its front, metres: a move is predicted to stop
    /// this far before an occupied cell.
    pub clearance: f32,
    /// What an unknown cell in view is worth, against 1 for an occupied cell never shown.
    pub unknown_worth: f32,
    /// How far a view sees into occupied cells (the tops of counters), metres.
    pub see_into: f32,
    /// The position grid of the agent's moves, metres: a move ends on the grid point nearest
    /// to where it stops (the action model, set from the env's lattice; 0: no grid).
    pub grid_step: f32,
    /// The walk starts where no motion's view adds this many cells' worth (cells of 0.25 m).
    pub walk_below_cells: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig { cell: 0.1, side: 200, clearance: 0.25, unknown_worth: 0.25, see_into: 0.5, grid_step: 0.0, walk_below_cells: 2.0 }
    }
}

impl AgentConfig {
    /// The first invalid key with its reason.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(self.cell >= 0.02 && self.cell <= 0.5) {
            return Err(("cell", format!("{} m: use 0.02 to 0.5 m", self.cell)));
        }
        if !(16..=1000).contains(&self.side) {
            return Err(("side", format!("{}: use 16 to 1000 cells", self.side)));
        }
        if !(self.clearance >= 0.0 && self.clearance <= 1.0) {
            return Err(("clearance", format!("{} m: use 0 to 1 m", self.clearance)));
        }
        if !(self.unknown_worth >= 0.0 && self.unknown_worth <= 1.0) {
            return Err(("unknown_worth", format!("{}: use 0 to 1", self.unknown_worth)));
        }
        if !(self.see_into >= 0.0 && self.see_into <= 3.0) {
            return Err(("see_into", format!("{} m: use 0 to 3 m", self.see_into)));
        }
        if !(self.grid_step >= 0.0 && self.grid_step <= 1.0) {
            return Err(("grid_step", format!("{} m: use 0 (none) to 1 m", self.grid_step)));
        }
        if !(self.walk_below_cells >= 0.0 && self.walk_below_cells <= 1000.0) {
            return Err(("walk_below_cells", format!("{}: use 0 to 1000", self.walk_below_cells)));
        }
        Ok(())
    }
}

/// The agent: its sensor models, options and the memory of the episode so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Agent {
    pub cfg: AgentConfig,
    pub camera: CameraModel,
    pub sight: SightModel,
    pub layout: Layout,
    pub grid: Grid,
    pub memory: SceneMemory,
    /// The last percept without its images and detections.
    last: Percept,
    /// The last percept's detections as (track index, visibility) and relations as
    /// (detection index, detection index, kind): the LSSG.
    view: Vec<(u16, f32)>,
    view_relations: Vec<(u16, u16, u8)>,
    /// The walk's target (with `walk`), kept until reached or worth nothing, the targets
    /// reached, and the motion (rotation-major index) that starts the walk from here.
    target: Option<(f32, f32)>,
    reached: Vec<(f32, f32)>,
    walk: Option<usize>,
}

/// One end of a motion: where it is predicted to end and whether on the way it collides.
#[derive(Clone, Copy, Debug)]
struct End {
    x: f32,
    z: f32,
    covered: f32,
    collided: f32,
}

impl Agent {
    pub fn new(cfg: AgentConfig, camera: CameraModel, sight: SightModel, layout: Layout) -> Agent {
        let grid = Grid::new(cfg.cell, 1, 0.0, 0.0);
        Agent {
            cfg,
            camera,
            sight,
            layout,
            grid,
            memory: SceneMemory::default(),
            last: Percept::default(),
            view: Vec::new(),
            view_relations: Vec::new(),
            target: None,
            reached: Vec::new(),
            walk: None,
        }
    }

    fn rule(&self) -> ViewRule {
        ViewRule {
            view_distance: self.layout.view_distance,
            sight: self.layout.sight.clone(),
            unknown_worth: self.cfg.unknown_worth,
            see_into: self.cfg.see_into,
        }
    }

    /// Takes in one percept; a percept of step 0 starts a new episode.
    pub fn observe(&mut self, p: &Percept) {
        let pose = p.pose;
        if p.step == 0 {
            self.grid = Grid::new(self.cfg.cell, self.cfg.side, pose.x, pose.z);
            self.memory.clear();
        } else {
            let prev = self.last.pose;
            self.grid.pass((prev.x, prev.z), (pose.x, pose.z));
            if p.bump {
                self.grid.bump(pose.x, pose.z, prev.heading_deg, self.cfg.clearance);
            }
        }
        self.grid.integrate(&self.camera, &pose, &p.depth);
        self.grid.stand(pose.x, pose.z);
        let rule = self.rule();
        self.grid.show(pose.x, pose.z, pose.heading_deg, &rule);
        self.memory.observe(p, &self.sight);
        self.view = p.detections.iter().filter_map(|d| self.memory.find(d.track).map(|i| (i as u16, d.visibility))).collect();
        let at = |t: u64| p.detections.iter().position(|d| d.track == t).map(|i| i as u16);
        self.view_relations = p.relations.iter().filter_map(|r| Some((at(r.a)?, at(r.b)?, r.kind))).collect();
        self.last = Percept { pose, step: p.step, budget: p.budget, bump: p.bump, travelled: p.travelled, ..Percept::default() };
        self.walk = None;
        if self.layout.walk {
            if p.step == 0 {
                self.target = None;
                self.reached.clear();
            }
            if let Some(t) = self.target {
                if (t.0 - pose.x).powi(2) + (t.1 - pose.z).powi(2) < REACHED * REACHED {
                    self.reached.push(t);
                }
            }
            // A target the walk cannot start toward (its way out of here is blocked) counts
            // as reached, and another is chosen.
            let ends = self.ends();
            if let Some(w) = Walk::new(&self.grid, self.cfg.clearance, pose.x, pose.z) {
                for _ in 0..3 {
                    let target =
                        w.target(self.target, &self.reached, self.cfg.unknown_worth, self.layout.view_distance, self.cfg.walk_below_cells);
                    match target.map(|t| (t, self.walk_with(&w, t, &ends))) {
                        Some((t, None | Some(0))) => {
                            self.reached.push(t);
                            self.target = None;
                        }
                        t => {
                            (self.target, self.walk) = (t.map(|t| t.0), t.and_then(|t| t.1));
                            break;
                        }
                    }
                }
            } else {
                self.target = None;
            }
        }
    }

    pub fn pose(&self) -> Pose {
        self.last.pose
    }

    /// The LSSG of the last view: (track index, local visibility) and relations among them.
    pub fn lssg(&self) -> (&[(u16, f32)], &[(u16, u16, u8)]) {
        (&self.view, &self.view_relations)
    }

    /// The policy's inputs (`layout.len()` values).
    pub fn features(&self) -> Vec<f32> {
        let l = &self.layout;
        let mut out = vec![0f32; l.len()];
        let fine = l.map_cells * l.map_cells * MAP_CHANNELS;
        self.map_into(&mut out[..fine], l.map_cells, l.cell);
        let mut k = fine;
        if l.coarse_cells > 0 {
            let coarse = l.coarse_cells * l.coarse_cells * MAP_CHANNELS;
            self.map_into(&mut out[k..k + coarse], l.coarse_cells, l.coarse_cell);
            k += coarse;
        }
        let p = &self.last;
        out[k] = if p.budget > 0 { p.step as f32 / p.budget as f32 } else { 0.0 };
        out[k + 1] = p.bump as u8 as f32;
        out[k + 2] = p.travelled / LONGEST;
        k += SCALARS;
        if l.clock > 0 {
            out[k + (p.step as usize).min(l.clock - 1)] = 1.0;
            k += l.clock;
        }
        if l.motions {
            self.motions_into(&mut out[k..]);
        }
        out
    }

    /// One map of `n` x `n` cells of `size` metres around the agent, turned to its heading.
    fn map_into(&self, out: &mut [f32], n: usize, size: f32) {
        let pose = self.last.pose;
        let c = (n / 2) as f32;
        let (fx, fz) = heading_xz(pose.heading_deg);
        let (rx, rz) = (fz, -fx);
        let sub = (((size / self.grid.cell).round() as usize).max(1) | 1).min(5);
        let w = 1.0 / (sub * sub) as f32;
        let offs: Vec<f32> = (0..sub).map(|i| (i as f32 + 0.5) / sub as f32 - 0.5).collect();
        let plane = |ch: usize, a: usize, b: usize| (ch * n + a) * n + b;
        for a in 0..n {
            for b in 0..n {
                for &da in &offs {
                    for &db in &offs {
                        let fwd = (c - a as f32 - da) * size;
                        let side = (b as f32 - c + db) * size;
                        let (x, z) = (pose.x + fwd * fx + side * rx, pose.z + fwd * fz + side * rz);
                        let Some(k) = self.grid.index(x, z) else { continue };
                        match self.grid.state(k) {
                            FREE | LIKELY_FREE => out[plane(0, a, b)] += w,
                            OCCUPIED => out[plane(1, a, b)] += w,
                            _ => {}
                        }
                        if self.grid.was_visited(x, z) {
                            out[plane(2, a, b)] += w;
                        }
                    }
                }
            }
        }
        for t in self.memory.below(&self.sight) {
            let ctr = t.centre();
            let (dx, dz) = (ctr[0] - pose.x, ctr[2] - pose.z);
            let (f, s) = (dx * fx + dz * fz, dx * rx + dz * rz);
            let (a, b) = ((c - f / size).round(), (c + s / size).round());
            if a >= 0.0 && b >= 0.0 && (a as usize) < n && (b as usize) < n {
                let v = &mut out[plane(3, a as usize, b as usize)];
                *v = (*v + self.sight.tau - t.g).min(1.0);
            }
        }
    }

    /// Where each length's move ends (the moves go along the current heading).
    fn ends(&self) -> Vec<End> {
        let pose = self.last.pose;
        let (dx, dz) = heading_xz(pose.heading_deg);
        let cl = self.cfg.clearance;
        let (occ, unk) = self.grid.march(pose.x, pose.z, pose.heading_deg, 0.15, LONGEST + cl);
        let stop = (occ - cl).max(0.0);
        (0..LENGTHS)
            .map(|l| {
                let len = l as f32 * LENGTH_STEP;
                let d = len.min(stop);
                let collided = if len > stop + 1e-4 {
                    1.0
                } else if len > 0.0 && len > unk - cl + 1e-4 {
                    RISK
                } else {
                    0.0
                };
                let (x, z) = self.snap(pose.x + dx * d, pose.z + dz * d);
                End { x, z, covered: d, collided }
            })
            .collect()
    }

    /// The explorer's score of each motion (rotation-major) from the per-motion inputs
    /// `inputs` (`features()`'s last `layout.motion_len()` values): the weighting that
    /// `essg-sim`'s `affordance::explorer_weights` gives the network's prior.
    pub fn scores(&self, inputs: &[f32]) -> Vec<f32> {
        let per = self.layout.per_motion();
        let w_unseen = FRONTIER_WEIGHT * self.cone_cells() * (self.grid.cell / REFERENCE_CELL).powi(2);
        inputs
            .chunks(per)
            .map(|m| m[2] + w_unseen * m[3] - COLLISION_COST * m[0] + if per > MOTION_FEATURES { WALK_WEIGHT * m[4] } else { 0.0 })
            .collect()
    }

    /// The motion `(rotation, length)` of the best explorer score over the agent's own
    /// inputs (the staying motion excepted): the observation-only one-step explorer.
    pub fn greedy(&self) -> Option<(usize, usize)> {
        if !self.layout.motions {
            return None;
        }
        let f = self.features();
        let scores = self.scores(&f[f.len() - self.layout.motion_len()..]);
        let best = (1..scores.len()).fold(1, |b, m| if scores[m] > scores[b] { m } else { b });
        Some((best / LENGTHS, best % LENGTHS))
    }

    /// The grid point nearest to `(x, z)` (`grid_step`).
    fn snap(&self, x: f32, z: f32) -> (f32, f32) {
        let g = self.cfg.grid_step;
        if g > 0.0 {
            ((x / g).round() * g, (z / g).round() * g)
        } else {
            (x, z)
        }
    }

    /// The cells of a view's cone at the map's cell size.
    fn cone_cells(&self) -> f32 {
        let r = self.layout.view_distance / self.grid.cell;
        std::f32::consts::PI * r * r / 4.0
    }

    fn motions_into(&self, out: &mut [f32]) {
        let per = self.layout.per_motion();
        let pose = self.last.pose;
        let rule = self.rule();
        let ends = self.ends();
        let cone = self.cone_cells();
        let per_ref = (self.grid.cell / REFERENCE_CELL).powi(2);
        let below: Vec<_> = self.memory.below(&self.sight).collect();
        // Each distinct end position once: its polar worth and which objects it sees past
        // the map's obstacles.
        let mut best = f32::NEG_INFINITY;
        let mut cache: Vec<((f32, f32), [f32; BINS], Vec<bool>)> = Vec::new();
        for (l, e) in ends.iter().enumerate() {
            let key = (e.x, e.z);
            let idx = match cache.iter().position(|c| (c.0 .0 - key.0).abs() < 1e-4 && (c.0 .1 - key.1).abs() < 1e-4) {
                Some(i) => i,
                None => {
                    let polar = self.grid.polar(e.x, e.z, &rule);
                    let clear = below.iter().map(|t| self.line_of_sight(e.x, e.z, t.centre(), t.min, t.max)).collect();
                    cache.push((key, polar, clear));
                    cache.len() - 1
                }
            };
            let (_, polar, clear) = &cache[idx];
            for r in 0..ROTATIONS {
                let h = pose.heading_deg + r as f32 * TURN_DEG;
                let worth = cone_worth(polar, h);
                let gain = self.gain(e, h, &below, clear);
                let m = r * LENGTHS + l;
                let o = &mut out[m * per..m * per + MOTION_FEATURES];
                o[0] = e.collided;
                o[1] = e.covered / LONGEST;
                o[2] = gain;
                o[3] = worth / cone;
                let stays = (e.x - pose.x).abs() < 1e-4 && (e.z - pose.z).abs() < 1e-4 && r == 0;
                if !stays {
                    best = best.max(gain + FRONTIER_WEIGHT * worth * per_ref - COLLISION_COST * e.collided);
                }
            }
        }
        if self.layout.walk && best <= FRONTIER_WEIGHT * self.cfg.walk_below_cells {
            if let Some(m) = self.walk {
                out[m * per + MOTION_FEATURES] = 1.0;
            }
        }
    }

    /// Whether the line from the camera at `(x, z)` to the box's centre passes above every
    /// obstacle the map holds (the box's own footprint and its rim excepted).
    fn line_of_sight(&self, x: f32, z: f32, ctr: [f32; 3], min: [f32; 3], max: [f32; 3]) -> bool {
        let g = &self.grid;
        let (dx, dz) = (ctr[0] - x, ctr[2] - z);
        let d = (dx * dx + dz * dz).sqrt();
        if d < 1e-3 {
            return true;
        }
        let (ux, uz) = (dx / d, dz / d);
        let eye = self.camera.eye_height;
        let target = ctr[1] - self.camera.floor_y;
        let rim = g.cell;
        let step = g.cell / 2.0;
        let mut t = step;
        while t < d {
            let (px, pz) = (x + ux * t, z + uz * t);
            if px >= min[0] - rim && px <= max[0] + rim && pz >= min[2] - rim && pz <= max[2] + rim {
                return true;
            }
            if let Some(k) = g.index(px, pz) {
                if g.state(k) == OCCUPIED && g.top(k) > eye + (target - eye) * t / d + 0.05 {
                    return false;
                }
            }
            t += step;
        }
        true
    }

    /// The visibility gain toward tau of the objects below tau from the end `e` at heading `h`.
    fn gain(&self, e: &End, h: f32, below: &[&crate::memory::Track], clear: &[bool]) -> f32 {
        let s = &self.sight;
        let (fx, fz) = heading_xz(h);
        let (rx, rz) = (fz, -fx);
        let tan = self.camera.tan_half_h();
        let eye_y = self.camera.floor_y + self.camera.eye_height;
        let mut sum = 0.0;
        for (t, &ok) in below.iter().zip(clear) {
            if !ok || (s.redundancy_control && t.seen_from(e.x, e.z)) {
                continue;
            }
            if box_distance_xz(t.min, t.max, e.x, e.z) > s.visibility_distance {
                continue;
            }
            // In the field of view: the centre or a corner of the box's floor footprint.
            let ctr = t.centre();
            let pts = [(ctr[0], ctr[2]), (t.min[0], t.min[2]), (t.min[0], t.max[2]), (t.max[0], t.min[2]), (t.max[0], t.max[2])];
            let inside = pts.iter().any(|&(px, pz)| {
                let (dx, dz) = (px - e.x, pz - e.z);
                let (f, side) = (dx * fx + dz * fz, dx * rx + dz * rz);
                f > 0.05 && side.abs() <= f * tan
            });
            if !inside {
                continue;
            }
            let d = ((ctr[0] - e.x).powi(2) + (ctr[1] - eye_y).powi(2) + (ctr[2] - e.z).powi(2)).sqrt();
            let v = s.soft_visibility(d, t.max_extent());
            let g = s.aggregate(t.g, true, v);
            sum += g.min(s.tau) - t.g.min(s.tau);
        }
        sum
    }

    /// The motion (rotation-major index) that starts the walk over `plan` toward target
    /// `t`; `None` without a way to it.
    fn walk_with(&self, plan: &Walk, t: (f32, f32), ends: &[End]) -> Option<usize> {
        let pose = self.last.pose;
        let field = plan.field_to(t.0, t.1)?;
        let here = plan.dist(&field, pose.x, pose.z);
        let mut best = (0, here);
        for (l, e) in ends.iter().enumerate() {
            if e.collided >= 1.0 {
                continue;
            }
            let d = plan.dist(&field, e.x, e.z);
            if d < best.1 {
                best = (l, d);
            }
        }
        let e = ends[best.0];
        let want = plan.heading_along(&field, e.x, e.z, 1.0).unwrap_or(pose.heading_deg);
        let turn = (want - pose.heading_deg).rem_euclid(360.0);
        let r = ((turn / TURN_DEG).round() as usize) % ROTATIONS;
        Some(r * LENGTHS + best.0)
    }
}

/// Distance on the floor plane from `(x, z)` to a box.
pub fn box_distance_xz(min: [f32; 3], max: [f32; 3], x: f32, z: f32) -> f32 {
    let dx = (min[0] - x).max(0.0).max(x - max[0]);
    let dz = (min[2] - z).max(0.0).max(z - max[2]);
    (dx * dx + dz * dz).sqrt()
}
