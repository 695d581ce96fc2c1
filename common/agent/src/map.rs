//! The agent's occupancy map, built from its own percepts: depth frames projected with the
//! camera's intrinsics, the cells its body passed through, the cells it bumped into.
//!
//! A [`Grid`] of square cells (0.1 m by default) centred on the episode's first position
//! holds per cell one of unknown / free / occupied, whether the agent stood in it, and the
//! largest share of its objects any view has shown so far (by the distance band of that
//! view, `sight`). A depth pixel whose point lies near the floor marks its cell free; one
//! above the floor marks it occupied (occupied cells stay occupied); along each image
//! column the cells between the camera and the column's nearest obstacle are carved free
//! (the column saw past them), from where its lowest ray passes within 0.35 m of the floor;
//! nearer, the floor lies below a level camera's field of view (a counter within 0.7 m of
//! it is out of view), and the cells are only likely free (`LIKELY_FREE`) until a view from
//! farther away or the body's own path shows them.
//!
//! Views are counted by marching rays through the map ([`Grid::polar`]): from a position,
//! one ray per angular bin out to the view distance, each sample weighted by the area it
//! stands for; a ray passes through free and unknown space, goes `see_into` metres into
//! occupied cells (the tops of counters are seen from above) and stops there or at the first
//! unknown cell behind an obstacle.

use crate::percept::{heading_xz, CameraModel, DepthImage, Pose};
use serde::{Deserialize, Serialize};

pub const UNKNOWN: u8 = 0;
pub const FREE: u8 = 1;
pub const OCCUPIED: u8 = 2;
/// In view, but only above the floor: the lowest ray of its column passed higher than
/// `CARVE_HEIGHT` over it, so something short could stand there.
pub const LIKELY_FREE: u8 = 3;

/// Angular bins of a polar view count (3.75 degrees each: a 90-degree cone is 24 bins).
pub const BINS: usize = 96;
const BIN_DEG: f32 = 360.0 / BINS as f32;

/// How rays count what they cross (`Grid::polar`).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRule {
    /// How far a view shows objects, metres.
    pub view_distance: f32,
    /// The share of a cell's objects a view shows per band of equal width over the view
    /// distance (empty: all of them at any distance).
    pub sight: Vec<f32>,
    /// What an unknown cell in view is worth, against 1 for an occupied cell never shown.
    pub unknown_worth: f32,
    /// How far rays see into occupied cells, metres.
    pub see_into: f32,
}

impl ViewRule {
    /// The share a view at distance `r` shows of a cell.
    pub fn share(&self, r: f32) -> f32 {
        if self.sight.is_empty() {
            return 1.0;
        }
        let n = self.sight.len();
        let b = ((r / (self.view_distance / n as f32)) as usize).min(n - 1);
        self.sight[b]
    }
}

/// The occupancy map of one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub cell: f32,
    pub side: usize,
    /// World coordinates of cell (0, 0)'s lower corner.
    pub origin: (f32, f32),
    #[serde(with = "serde_bytes")]
    state: Vec<u8>,
    /// Whether the agent stood in the cell.
    #[serde(with = "serde_bytes")]
    visited: Vec<u8>,
    /// The largest share of the cell's objects a view has shown, times 255.
    #[serde(with = "serde_bytes")]
    shown: Vec<u8>,
    /// The highest obstacle point seen in the cell above the floor, centimetres (255: a
    /// bump, of unknown height).
    #[serde(with = "serde_bytes")]
    top: Vec<u8>,
    /// The bounding box of the known cells, `(i0, j0, i1, j1)` inclusive (`None`: none).
    known: Option<(usize, usize, usize, usize)>,
}

/// Heights above the floor: below `FLOOR_BAND` a depth point is floor; more than
/// `HEADROOM` above the camera it is ignored (hanging lamps, hoods, wall cabinets and the
/// ceiling, which a body of the camera's height passes below).
const FLOOR_BAND: f32 = 0.1;
const HEADROOM: f32 = 0.1;
/// The lowest obstacle the carving allows for: cells the lowest ray of a column passes
/// higher over than this stay unknown.
const CARVE_HEIGHT: f32 = 0.35;

impl Grid {
    /// An empty map of `side` x `side` cells of `cell` metres centred on `(x, z)`.
    pub fn new(cell: f32, side: usize, x: f32, z: f32) -> Grid {
        let half = side as f32 * cell / 2.0;
        let n = side * side;
        Grid {
            cell,
            side,
            origin: (x - half, z - half),
            state: vec![UNKNOWN; n],
            visited: vec![0; n],
            shown: vec![0; n],
            top: vec![0; n],
            known: None,
        }
    }

    /// The cell holding `(x, z)`, if inside the map.
    #[inline]
    pub fn index(&self, x: f32, z: f32) -> Option<usize> {
        let i = ((x - self.origin.0) / self.cell).floor();
        let j = ((z - self.origin.1) / self.cell).floor();
        let s = self.side as f32;
        (i >= 0.0 && j >= 0.0 && i < s && j < s).then(|| j as usize * self.side + i as usize)
    }

    /// The centre of cell `k`.
    pub fn centre(&self, k: usize) -> (f32, f32) {
        let (i, j) = (k % self.side, k / self.side);
        (self.origin.0 + (i as f32 + 0.5) * self.cell, self.origin.1 + (j as f32 + 0.5) * self.cell)
    }

    /// The state of the cell holding `(x, z)` (unknown outside the map).
    #[inline]
    pub fn at(&self, x: f32, z: f32) -> u8 {
        self.index(x, z).map_or(UNKNOWN, |k| self.state[k])
    }

    pub fn state(&self, k: usize) -> u8 {
        self.state[k]
    }

    /// Sets cell `k`'s state (never back to unknown) and grows the known box.
    fn set(&mut self, k: usize, s: u8) {
        self.state[k] = s;
        let (i, j) = (k % self.side, k / self.side);
        self.known = Some(match self.known {
            None => (i, j, i, j),
            Some((i0, j0, i1, j1)) => (i0.min(i), j0.min(j), i1.max(i), j1.max(j)),
        });
    }

    /// The bounding box of the cells that are not unknown, `(i0, j0, i1, j1)` inclusive.
    pub fn known_box(&self) -> Option<(usize, usize, usize, usize)> {
        self.known
    }

    pub fn was_visited(&self, x: f32, z: f32) -> bool {
        self.index(x, z).is_some_and(|k| self.visited[k] != 0)
    }

    /// The share of cell `k`'s objects shown so far.
    pub fn shown(&self, k: usize) -> f32 {
        self.shown[k] as f32 / 255.0
    }

    fn mark_free(&mut self, x: f32, z: f32) {
        if let Some(k) = self.index(x, z) {
            if self.state[k] == UNKNOWN || self.state[k] == LIKELY_FREE {
                self.set(k, FREE);
            }
        }
    }

    fn mark_likely_free(&mut self, x: f32, z: f32) {
        if let Some(k) = self.index(x, z) {
            if self.state[k] == UNKNOWN {
                self.set(k, LIKELY_FREE);
            }
        }
    }

    fn mark_occupied(&mut self, x: f32, z: f32, height: f32) {
        if let Some(k) = self.index(x, z) {
            if self.visited[k] == 0 {
                self.set(k, OCCUPIED);
                self.top[k] = self.top[k].max((height * 100.0).clamp(0.0, 255.0) as u8);
            }
        }
    }

    /// The highest obstacle seen in cell `k`, metres above the floor (0 where none).
    pub fn top(&self, k: usize) -> f32 {
        self.top[k] as f32 / 100.0
    }

    /// The agent's body stood at `(x, z)`: its cell is free and visited.
    pub fn stand(&mut self, x: f32, z: f32) {
        if let Some(k) = self.index(x, z) {
            self.set(k, FREE);
            self.visited[k] = 1;
        }
    }

    /// The body moved in a straight line from `a` to `b`: every cell on the way is free.
    pub fn pass(&mut self, a: (f32, f32), b: (f32, f32)) {
        let d = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let n = (d / (self.cell / 2.0)).ceil() as usize;
        for s in 0..=n {
            let t = if n == 0 { 0.0 } else { s as f32 / n as f32 };
            let (x, z) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            if let Some(k) = self.index(x, z) {
                self.set(k, FREE);
            }
        }
        self.stand(b.0, b.1);
    }

    /// A move along `heading_deg` from `(x, z)` stopped against something: the cell just
    /// beyond the body's front (`clearance` ahead) is occupied.
    pub fn bump(&mut self, x: f32, z: f32, heading_deg: f32, clearance: f32) {
        let (dx, dz) = heading_xz(heading_deg);
        let r = clearance + self.cell / 2.0;
        self.mark_occupied(x + dx * r, z + dz * r, f32::INFINITY);
    }

    /// Projects a depth frame taken at `pose` with camera `cam` into the map.
    pub fn integrate(&mut self, cam: &CameraModel, pose: &Pose, depth: &DepthImage) {
        let (w, h) = (depth.width as usize, depth.height as usize);
        if w == 0 || h == 0 || depth.metres.len() != w * h {
            return;
        }
        let (f, r, u) = cam.axes(pose.heading_deg);
        let tan_h = cam.tan_half_h();
        let tan_v = tan_h * h as f32 / w as f32;
        let eye_h = cam.eye_height;
        for i in 0..w {
            let uu = (2.0 * (i as f32 + 0.5) / w as f32 - 1.0) * tan_h;
            let mut block = f32::INFINITY;
            let mut floor_far = 0f32;
            for j in 0..h {
                let d = depth.metres[j * w + i];
                if !(d > 0.0 && d.is_finite()) {
                    continue;
                }
                let vv = (1.0 - 2.0 * (j as f32 + 0.5) / h as f32) * tan_v;
                let dir = [f[0] + r[0] * uu + u[0] * vv, f[1] + r[1] * uu + u[1] * vv, f[2] + r[2] * uu + u[2] * vv];
                let (px, py, pz) = (pose.x + dir[0] * d, eye_h + dir[1] * d, pose.z + dir[2] * d);
                let s = ((px - pose.x).powi(2) + (pz - pose.z).powi(2)).sqrt();
                if py < FLOOR_BAND {
                    self.mark_free(px, pz);
                    floor_far = floor_far.max(s);
                } else if py <= eye_h + HEADROOM {
                    self.mark_occupied(px, pz, py);
                    block = block.min(s);
                }
            }
            // Carve the column's floor line up to its nearest obstacle (or farthest floor),
            // from where its lowest ray passes below `CARVE_HEIGHT`: nearer, something
            // short could stand below the field of view.
            let reach = if block.is_finite() { block - self.cell } else { floor_far };
            let (hx, hz) = (f[0] + r[0] * uu, f[2] + r[2] * uu);
            let flat = (hx * hx + hz * hz).sqrt().max(1e-6);
            // The lowest ray of the column: the first or the last row, whichever looks lower.
            let edge = tan_v * (1.0 - 1.0 / h as f32);
            let dy = (f[1] + r[1] * uu + u[1] * edge).min(f[1] + r[1] * uu - u[1] * edge) / flat;
            let from = if dy < 0.0 { ((eye_h - CARVE_HEIGHT) / -dy).max(0.0) } else { f32::INFINITY };
            let (cx, cz) = (hx / flat, hz / flat);
            let step = self.cell / 2.0;
            let mut t = self.cell;
            while t <= reach {
                if t < from {
                    self.mark_likely_free(pose.x + cx * t, pose.z + cz * t);
                } else {
                    self.mark_free(pose.x + cx * t, pose.z + cz * t);
                }
                t += step;
            }
        }
    }

    /// Per angular bin from `(x, z)` (bin `k` looks along heading `(k + 0.5) * 3.75` degrees),
    /// the worth of what a view would show, in cells: an occupied cell the share of the
    /// view's band above what was shown of it, an unknown cell `unknown_worth` times that,
    /// a free cell nothing.
    pub fn polar(&self, x: f32, z: f32, rule: &ViewRule) -> [f32; BINS] {
        let mut out = [0f32; BINS];
        let dr = self.cell / 2.0;
        let area = BIN_DEG.to_radians() * dr / (self.cell * self.cell);
        for (b, o) in out.iter_mut().enumerate() {
            let mut sum = 0f32;
            self.ray(x, z, b, rule, |k, r, st| {
                let base = if st == OCCUPIED { 1.0 } else { rule.unknown_worth };
                sum += base * (rule.share(r) - self.shown(k)).max(0.0) * r * area;
            });
            *o = sum;
        }
        out
    }

    /// Calls `f(cell, distance, state)` for each occupied or unknown cell sample that bin
    /// `b`'s ray from `(x, z)` reaches within the view distance.
    fn ray(&self, x: f32, z: f32, b: usize, rule: &ViewRule, mut f: impl FnMut(usize, f32, u8)) {
        let dr = self.cell / 2.0;
        let n = (rule.view_distance / dr).ceil() as usize;
        let (dx, dz) = heading_xz((b as f32 + 0.5) * BIN_DEG);
        let mut inside = 0f32;
        for s in 0..n {
            let r = (s as f32 + 0.5) * dr;
            let Some(k) = self.index(x + dx * r, z + dz * r) else { break };
            match self.state[k] {
                OCCUPIED => {
                    f(k, r, OCCUPIED);
                    inside += dr;
                    if inside >= rule.see_into {
                        break;
                    }
                }
                UNKNOWN => {
                    if inside > 0.0 {
                        break;
                    }
                    f(k, r, UNKNOWN);
                }
                _ => {}
            }
        }
    }

    /// The view from `(x, z)` at `heading_deg` has shown its cells: each occupied or
    /// unknown cell its rays reach keeps the largest share shown of it.
    pub fn show(&mut self, x: f32, z: f32, heading_deg: f32, rule: &ViewRule) {
        let mut marks = Vec::new();
        for b in cone_bins(heading_deg) {
            self.ray(x, z, b, rule, |k, r, _| marks.push((k, (rule.share(r) * 255.0).round() as u8)));
        }
        for (k, q) in marks {
            self.shown[k] = self.shown[k].max(q);
        }
    }

    /// The distance along `heading_deg` from `(x, z)` to the first cell that stops a body
    /// of half-width `side` (occupied), and to the first cell it would enter unseen, each up
    /// to `max` (`max` when none).
    pub fn march(&self, x: f32, z: f32, heading_deg: f32, side: f32, max: f32) -> (f32, f32) {
        let (dx, dz) = heading_xz(heading_deg);
        let (rx, rz) = (dz, -dx);
        let step = self.cell / 2.0;
        let (mut occ, mut unk) = (max, max);
        let mut t = step;
        while t <= max + 1e-4 && t < occ {
            let lanes: &[f32] = if t >= side * 2.0 { &[0.0, -1.0, 1.0] } else { &[0.0] };
            for &l in lanes {
                let (px, pz) = (x + dx * t + rx * side * l, z + dz * t + rz * side * l);
                match self.at(px, pz) {
                    OCCUPIED => occ = occ.min(t),
                    UNKNOWN | LIKELY_FREE => unk = unk.min(t),
                    _ => {}
                }
            }
            t += step;
        }
        (occ, unk.min(occ))
    }
}

/// The bins of the 90-degree cone around `heading_deg`.
pub fn cone_bins(heading_deg: f32) -> impl Iterator<Item = usize> {
    let first = ((heading_deg - 45.0) / BIN_DEG).round() as i64;
    let n = (90.0 / BIN_DEG).round() as i64;
    (first..first + n).map(|b| b.rem_euclid(BINS as i64) as usize)
}

/// The worth of the cone around `heading_deg` out of a polar count.
pub fn cone_worth(polar: &[f32; BINS], heading_deg: f32) -> f32 {
    cone_bins(heading_deg).map(|b| polar[b]).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        CameraModel { hfov_deg: 90.0, horizon_deg: 0.0, eye_height: 1.5, floor_y: 0.0 }
    }

    /// A synthetic frame of a wall `d` metres ahead (z-depth) of a camera looking along +z,
    /// floor below it.
    fn wall_frame(d: f32, n: u32) -> DepthImage {
        let c = cam();
        let (_, _, u) = c.axes(0.0);
        let tan = c.tan_half_h();
        let mut m = Vec::new();
        for j in 0..n {
            for _ in 0..n {
                let v = (1.0 - 2.0 * (j as f32 + 0.5) / n as f32) * tan;
                // The ray's height change per metre of depth, and the floor 1.5 m below.
                let dy = u[1] * v;
                let floor = if dy < 0.0 { 1.5 / -dy } else { f32::INFINITY };
                m.push(floor.min(d));
            }
        }
        DepthImage { width: n, height: n, metres: m }
    }

    #[test]
    fn a_wall_ahead_is_occupied_and_the_floor_before_it_free() {
        let mut g = Grid::new(0.1, 100, 0.0, 0.0);
        g.integrate(&cam(), &Pose { x: 0.0, z: 0.0, heading_deg: 0.0 }, &wall_frame(3.0, 32));
        assert_eq!(g.at(0.0, 3.02), OCCUPIED, "the wall 3 m ahead");
        assert_eq!(g.at(0.0, 2.0), FREE, "the floor 2 m ahead");
        assert_eq!(g.at(0.0, 1.5), FREE, "carved where the lowest ray passes near the floor");
        assert_eq!(g.at(0.0, 0.5), LIKELY_FREE, "below the field of view");
        assert_eq!(g.at(0.0, -1.0), UNKNOWN, "behind");
        let (occ, unk) = g.march(0.0, 0.0, 0.0, 0.15, 4.0);
        assert!((2.9..=3.1).contains(&occ), "{occ}");
        assert!(unk < 1.2, "unknown {unk} below the field of view");
        let (occ, unk) = g.march(0.0, 0.0, 180.0, 0.15, 2.0);
        assert_eq!(occ, 2.0);
        assert!(unk < 0.2, "behind is unknown: {unk}");
    }

    #[test]
    fn a_shown_wall_is_worth_less_and_unknown_space_something() {
        let rule = ViewRule { view_distance: 1.5, sight: vec![0.5, 1.0], unknown_worth: 0.25, see_into: 0.3 };
        let mut g = Grid::new(0.1, 100, 0.0, 0.0);
        g.integrate(&cam(), &Pose { x: 0.0, z: 0.0, heading_deg: 0.0 }, &wall_frame(3.0, 32));
        // From 1 m before the wall, looking at it: it has not been shown within 1.5 m yet.
        let p = g.polar(0.0, 2.0, &rule);
        let ahead = cone_worth(&p, 0.0);
        assert!(ahead > 1.0, "the wall is worth seeing: {ahead}");
        g.show(0.0, 2.0, 0.0, &rule);
        let again = cone_worth(&g.polar(0.0, 2.0, &rule), 0.0);
        assert!(again < ahead * 0.2, "shown: {again} of {ahead}");
        // Behind the first pose lies unknown space, worth something until a view shows it.
        let behind = cone_worth(&g.polar(0.0, 0.0, &rule), 180.0);
        assert!(behind > 0.0);
        g.show(0.0, 0.0, 180.0, &rule);
        assert_eq!(cone_worth(&g.polar(0.0, 0.0, &rule), 180.0), 0.0, "shown from where it would be shown");
        assert_eq!(cone_bins(0.0).count(), 24);
    }

    #[test]
    fn a_bump_marks_the_cell_ahead_and_a_pass_frees_the_path() {
        let mut g = Grid::new(0.1, 60, 0.0, 0.0);
        g.pass((0.0, 0.0), (0.0, 1.0));
        assert!(g.was_visited(0.0, 1.0) && g.at(0.0, 0.5) == FREE);
        g.bump(0.0, 1.0, 0.0, 0.2);
        assert_eq!(g.at(0.0, 1.25), OCCUPIED);
        let (occ, _) = g.march(0.0, 0.0, 0.0, 0.15, 2.0);
        assert!((1.1..=1.3).contains(&occ), "{occ}");
    }
}
