//! Egocentric observations: options beyond the paper (its configs leave them off) that say
//! where to go, computed from what the agent has itself seen.
//!
//! With `[env.ego] enabled = true` a step's observation carries, besides the paper's inputs:
//! - GSSG and LSSG node positions in the agent's frame (forward, height, right, metres)
//!   instead of world coordinates, which differ in every kitchen;
//! - a top-down map of `map_cells` x `map_cells` cells of `cell` metres centred on the
//!   agent and turned to its heading (row 0 ahead), with four channels: floor seen and free,
//!   floor seen and blocked (obstacles), cells visited, and the remaining deficit
//!   `max(0, tau - g)` of the GSSG nodes whose box centre lies in the cell;
//! - `t / T`, whether the last step collided, and the distance it really travelled (in
//!   units of the longest move, 2 m).
//!
//! A cell counts as seen once its centre lay within `view_distance` of a visited pose and
//! inside its 90-degree field of view (the visibility rule's frustum, without occlusion:
//! the map is the agent's memory of where it looked, not a depth reconstruction).

use crate::freespace::FreeSpace;
use crate::geom::heading_xz;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// Map channels: floor seen and free, seen and blocked, visited, node deficit.
pub const MAP_CHANNELS: usize = 4;
/// Scalars after the map: t / T, collided, distance travelled / 2 m.
pub const SCALARS: usize = 3;
/// The longest MH move, metres (20 steps of 0.1 m): the travelled distance's unit.
const LONGEST_MOVE: f32 = 2.0;

/// `[env.ego]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EgoConfig {
    pub enabled: bool,
    /// Side of the map in cells (odd: the agent stands in the centre cell).
    pub map_cells: usize,
    /// Cell size, metres.
    pub cell: f32,
    /// How far a look reaches for the map, metres (the visibility distance).
    pub view_distance: f32,
}

impl Default for EgoConfig {
    fn default() -> Self {
        EgoConfig { enabled: false, map_cells: 11, cell: 0.25, view_distance: 1.5 }
    }
}

impl EgoConfig {
    pub fn validate(&self) -> Result<(), (String, String)> {
        if self.map_cells % 2 == 0 || !(3..=63).contains(&self.map_cells) {
            return Err(("ego.map_cells".into(), format!("{}: use an odd number from 3 to 63", self.map_cells)));
        }
        if !(self.cell >= 0.05 && self.cell <= 2.0) {
            return Err(("ego.cell".into(), format!("{} m: use 0.05 to 2 m", self.cell)));
        }
        if !(self.view_distance > 0.0 && self.view_distance <= 10.0) {
            return Err(("ego.view_distance".into(), format!("{} m: use (0, 10] m", self.view_distance)));
        }
        Ok(())
    }

    /// Length of the egocentric vector of a step (0 when off).
    pub fn len(&self) -> usize {
        if self.enabled { self.map_cells * self.map_cells * MAP_CHANNELS + SCALARS } else { 0 }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What an episode has seen and visited, in world cells of `cell` metres.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EgoMemory {
    seen: BTreeSet<(i32, i32)>,
    visited: BTreeSet<(i32, i32)>,
    pub collided: bool,
    pub travelled: f32,
}

fn key(cell: f32, x: f32, z: f32) -> (i32, i32) {
    ((x / cell).round() as i32, (z / cell).round() as i32)
}

/// The agent's frame: forward and right unit vectors of a heading in degrees.
pub fn frame(heading_deg: f32) -> ((f32, f32), (f32, f32)) {
    let (fx, fz) = heading_xz(heading_deg);
    ((fx, fz), (fz, -fx))
}

/// World offset `(dx, dz)` in the agent's frame: (forward, right).
pub fn to_agent(heading_deg: f32, dx: f32, dz: f32) -> (f32, f32) {
    let ((fx, fz), (rx, rz)) = frame(heading_deg);
    (dx * fx + dz * fz, dx * rx + dz * rz)
}

impl EgoMemory {
    pub fn clear(&mut self) {
        self.seen.clear();
        self.visited.clear();
        self.collided = false;
        self.travelled = 0.0;
    }

    /// Records a view from `(x, z)` at `heading_deg`.
    pub fn look(&mut self, cfg: &EgoConfig, x: f32, z: f32, heading_deg: f32) {
        self.visited.insert(key(cfg.cell, x, z));
        let r = (cfg.view_distance / cfg.cell).ceil() as i32;
        let (c0, c1) = key(cfg.cell, x, z);
        for i in c0 - r..=c0 + r {
            for j in c1 - r..=c1 + r {
                let (dx, dz) = (i as f32 * cfg.cell - x, j as f32 * cfg.cell - z);
                let (f, s) = to_agent(heading_deg, dx, dz);
                let d2 = dx * dx + dz * dz;
                // Inside the view distance and the 90-degree field of view (|side| <= forward).
                if d2 <= cfg.view_distance * cfg.view_distance && (d2 < 1e-6 || s.abs() <= f) {
                    self.seen.insert((i, j));
                }
            }
        }
    }

    /// The map around `(x, z)` at `heading_deg` and the scalars: `nodes` are the GSSG's
    /// (box centre x, z, remaining deficit) of nodes below tau.
    #[allow(clippy::too_many_arguments)]
    pub fn features(&self, cfg: &EgoConfig, space: &FreeSpace, x: f32, z: f32, heading_deg: f32, nodes: &[(f32, f32, f32)], t_frac: f32) -> Vec<f32> {
        let n = cfg.map_cells;
        let c = (n / 2) as f32;
        let mut out = vec![0f32; n * n * MAP_CHANNELS + SCALARS];
        let ((fx, fz), (rx, rz)) = frame(heading_deg);
        let plane = |ch: usize, a: usize, b: usize| (ch * n + a) * n + b;
        for a in 0..n {
            // Row 0 is the farthest ahead.
            let fwd = (c - a as f32) * cfg.cell;
            for b in 0..n {
                let side = (b as f32 - c) * cfg.cell;
                let (wx, wz) = (x + fwd * fx + side * rx, z + fwd * fz + side * rz);
                let k = key(cfg.cell, wx, wz);
                if self.seen.contains(&k) {
                    let ch = if space.is_free(wx, wz) { 0 } else { 1 };
                    out[plane(ch, a, b)] = 1.0;
                }
                if self.visited.contains(&k) {
                    out[plane(2, a, b)] = 1.0;
                }
            }
        }
        for &(ox, oz, deficit) in nodes {
            let (f, s) = to_agent(heading_deg, ox - x, oz - z);
            let a = (c - f / cfg.cell).round();
            let b = (c + s / cfg.cell).round();
            if a >= 0.0 && b >= 0.0 && (a as usize) < n && (b as usize) < n {
                let v = &mut out[plane(3, a as usize, b as usize)];
                *v = (*v + deficit).min(1.0);
            }
        }
        let k = n * n * MAP_CHANNELS;
        out[k] = t_frac;
        out[k + 1] = if self.collided { 1.0 } else { 0.0 };
        out[k + 2] = self.travelled / LONGEST_MOVE;
        out
    }

    pub fn seen_cells(&self) -> usize {
        self.seen.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_turns_with_the_heading() {
        // Heading 0 looks along +z; its right is +x.
        let (f, s) = to_agent(0.0, 0.0, 1.0);
        assert!((f - 1.0).abs() < 1e-6 && s.abs() < 1e-6);
        let (f, s) = to_agent(0.0, 1.0, 0.0);
        assert!(f.abs() < 1e-6 && (s - 1.0).abs() < 1e-6);
        // Heading 90 looks along +x.
        let (f, _) = to_agent(90.0, 1.0, 0.0);
        assert!((f - 1.0).abs() < 1e-5);
    }

    #[test]
    fn a_look_marks_the_cone_ahead_only() {
        let cfg = EgoConfig { enabled: true, ..EgoConfig::default() };
        let mut m = EgoMemory::default();
        m.look(&cfg, 0.0, 0.0, 0.0);
        assert!(m.seen.contains(&(0, 4)), "1 m ahead");
        assert!(!m.seen.contains(&(0, -4)), "1 m behind");
        assert!(!m.seen.contains(&(0, 8)), "2 m ahead is past the view distance");
        assert!(m.visited.contains(&(0, 0)));
        assert_eq!(cfg.len(), 11 * 11 * 4 + 3);
        assert!(EgoConfig { map_cells: 10, ..cfg.clone() }.validate().is_err());
    }
}
