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
//! - optionally (`coarse_cells` > 0) a second, coarse map of `coarse_cells` x
//!   `coarse_cells` cells of `coarse_cell` metres, also centred on the agent and turned to
//!   its heading, with the same four channels as fractions of each cell (sampled on the
//!   fine cells' spacing): the memory of the rest of the room, beyond the fine map's reach;
//! - `t / T`, whether the last step collided, and the distance it really travelled (in
//!   units of the longest move, 2 m); optionally (`clock` = K > 0) the one-hot of the steps
//!   taken over K inputs;
//! - optionally (`motions = true`, MH) the per-motion inputs of `affordance`, with
//!   `walk = true` a fifth one per motion, the explorer's walk, with `ahead = true` a sixth, its
//!   two-step look-ahead.
//!
//! A cell counts as seen once its centre lay within `view_distance` of a visited pose and
//! inside its 90-degree field of view (the visibility rule's frustum, without occlusion:
//! the map is the agent's memory of where it looked, not a depth reconstruction).

use crate::freespace::FreeSpace;
use crate::plan::frontier::Shown;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The `[env.ego]` options and the maps' layout (in the env core's config).
pub use crate::ego_config::{EgoConfig, MAP_CHANNELS, SCALARS};
/// The agent's frame and the view cone (geometry of the env core).
pub use crate::geom::{cell_key, frame, in_view, to_agent};

/// The longest MH move, metres (20 steps of 0.1 m): the travelled distance's unit.
const LONGEST_MOVE: f32 = 2.0;

/// What an episode has seen and visited, in world cells of `cell` metres.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EgoMemory {
    seen: BTreeSet<(i32, i32)>,
    visited: BTreeSet<(i32, i32)>,
    /// The cells of the scene's frontier grid (`frontier::SceneView`) the episode's views
    /// have shown (kept with the per-motion inputs only).
    pub shown: Shown,
    pub collided: bool,
    pub travelled: f32,
}

/// The seen (bit 0) and visited (bit 1) cells of a square window of world cells, for the
/// maps' thousands of look-ups per step (a cell outside it is looked up in the sets).
struct CellWindow<'a> {
    mem: &'a EgoMemory,
    i0: i32,
    j0: i32,
    w: i32,
    bits: Vec<u8>,
}

impl<'a> CellWindow<'a> {
    /// The window of the cells within `r` of `centre` along each axis.
    fn around(mem: &'a EgoMemory, centre: (i32, i32), r: i32) -> CellWindow<'a> {
        let (i0, j0, w) = (centre.0 - r, centre.1 - r, 2 * r + 1);
        let mut bits = vec![0u8; (w * w) as usize];
        for (set, bit) in [(&mem.seen, 1u8), (&mem.visited, 2u8)] {
            for &(i, j) in set.range((i0, i32::MIN)..=(i0 + w - 1, i32::MAX)) {
                if (j0..j0 + w).contains(&j) {
                    bits[((i - i0) * w + (j - j0)) as usize] |= bit;
                }
            }
        }
        CellWindow { mem, i0, j0, w, bits }
    }

    /// Bit 0: cell `k` seen; bit 1: visited.
    fn get(&self, k: (i32, i32)) -> u8 {
        let (a, b) = (k.0 - self.i0, k.1 - self.j0);
        if (0..self.w).contains(&a) && (0..self.w).contains(&b) {
            self.bits[(a * self.w + b) as usize]
        } else {
            self.mem.seen.contains(&k) as u8 | (self.mem.visited.contains(&k) as u8) << 1
        }
    }
}

impl EgoMemory {
    pub fn clear(&mut self) {
        self.seen.clear();
        self.visited.clear();
        self.shown.clear();
        self.collided = false;
        self.travelled = 0.0;
    }

    /// Whether the episode has seen cell `k` (`cell_key`).
    pub fn is_seen(&self, k: (i32, i32)) -> bool {
        self.seen.contains(&k)
    }

    /// Records a view from `(x, z)` at `heading_deg`.
    pub fn look(&mut self, cfg: &EgoConfig, x: f32, z: f32, heading_deg: f32) {
        self.visited.insert(cell_key(cfg.cell, x, z));
        let r = (cfg.view_distance / cfg.cell).ceil() as i32;
        let (c0, c1) = cell_key(cfg.cell, x, z);
        for i in c0 - r..=c0 + r {
            for j in c1 - r..=c1 + r {
                if in_view(heading_deg, i as f32 * cfg.cell - x, j as f32 * cfg.cell - z, cfg.view_distance) {
                    self.seen.insert((i, j));
                }
            }
        }
    }

    /// The map around `(x, z)` at `heading_deg`, the scalars and the clock (`len() -
    /// motion_len()` values): `nodes` are the GSSG's (box centre x, z, remaining deficit) of
    /// nodes below tau; `steps` the steps taken of a budget of `max_steps`.
    #[allow(clippy::too_many_arguments)]
    pub fn features(
        &self,
        cfg: &EgoConfig,
        space: &FreeSpace,
        x: f32,
        z: f32,
        heading_deg: f32,
        nodes: &[(f32, f32, f32)],
        steps: u32,
        max_steps: u32,
    ) -> Vec<f32> {
        // The per-motion block (`motions`) is appended by the caller.
        let mut out = vec![0f32; cfg.len() - cfg.motion_len()];
        let fine = cfg.map_cells * cfg.map_cells * MAP_CHANNELS;
        // Both maps read the seen and visited cells from one dense window around the agent.
        let half = |n: usize, size: f32| (n / 2) as f32 * size + size / 2.0;
        let extent = half(cfg.map_cells, cfg.cell).max(if cfg.coarse_cells > 0 { half(cfg.coarse_cells, cfg.coarse_cell) } else { 0.0 });
        let win = CellWindow::around(self, cell_key(cfg.cell, x, z), (extent * std::f32::consts::SQRT_2 / cfg.cell).ceil() as i32 + 1);
        Self::map_into(&win, &mut out[..fine], cfg, space, (x, z, heading_deg), nodes, cfg.map_cells, cfg.cell, 1);
        if cfg.coarse_cells > 0 {
            // An odd count keeps the samples off the fine cells' borders (the coarse map is
            // centred on the agent, which stands at a fine cell's centre on the lattice).
            let sub = ((cfg.coarse_cell / cfg.cell).round() as usize).max(1) | 1;
            let coarse = cfg.coarse_cells * cfg.coarse_cells * MAP_CHANNELS;
            Self::map_into(
                &win,
                &mut out[fine..fine + coarse],
                cfg,
                space,
                (x, z, heading_deg),
                nodes,
                cfg.coarse_cells,
                cfg.coarse_cell,
                sub,
            );
        }
        let k = out.len() - SCALARS - cfg.clock;
        out[k] = steps as f32 / max_steps as f32;
        out[k + 1] = if self.collided { 1.0 } else { 0.0 };
        out[k + 2] = self.travelled / LONGEST_MOVE;
        if cfg.clock > 0 {
            out[k + SCALARS + (steps as usize).min(cfg.clock - 1)] = 1.0;
        }
        out
    }

    /// One map of `n` x `n` cells of `size` metres around the pose `(x, z, heading)`, each
    /// sampled at `sub` x `sub` points: channels 0-2 the fraction of points seen and free,
    /// seen and blocked, and visited; channel 3 the deficit of the nodes in the cell
    /// (summed, at most 1).
    #[allow(clippy::too_many_arguments)]
    fn map_into(
        win: &CellWindow,
        out: &mut [f32],
        cfg: &EgoConfig,
        space: &FreeSpace,
        pose: (f32, f32, f32),
        nodes: &[(f32, f32, f32)],
        n: usize,
        size: f32,
        sub: usize,
    ) {
        let (x, z, heading_deg) = pose;
        let c = (n / 2) as f32;
        let ((fx, fz), (rx, rz)) = frame(heading_deg);
        let plane = |ch: usize, a: usize, b: usize| (ch * n + a) * n + b;
        let w = 1.0 / (sub * sub) as f32;
        // Sample offsets inside a cell, in cell units, centred on the cell's centre.
        let offs: Vec<f32> = (0..sub).map(|i| (i as f32 + 0.5) / sub as f32 - 0.5).collect();
        for a in 0..n {
            for b in 0..n {
                for &da in &offs {
                    for &db in &offs {
                        // Row 0 is the farthest ahead.
                        let fwd = (c - a as f32 - da) * size;
                        let side = (b as f32 - c + db) * size;
                        let (wx, wz) = (x + fwd * fx + side * rx, z + fwd * fz + side * rz);
                        let bits = win.get(cell_key(cfg.cell, wx, wz));
                        if bits & 1 != 0 {
                            let ch = if space.is_free(wx, wz) { 0 } else { 1 };
                            out[plane(ch, a, b)] += w;
                        }
                        if bits & 2 != 0 {
                            out[plane(2, a, b)] += w;
                        }
                    }
                }
            }
        }
        for &(ox, oz, deficit) in nodes {
            let (f, s) = to_agent(heading_deg, ox - x, oz - z);
            let a = (c - f / size).round();
            let b = (c + s / size).round();
            if a >= 0.0 && b >= 0.0 && (a as usize) < n && (b as usize) < n {
                let v = &mut out[plane(3, a as usize, b as usize)];
                *v = (*v + deficit).min(1.0);
            }
        }
    }

    pub fn seen_cells(&self) -> usize {
        self.seen.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `clock`: K one-hot inputs of the steps taken after the three scalars, the last one
    /// from K - 1 steps on; the map and the scalars are where they are without it.
    #[test]
    fn the_clock_marks_the_steps_taken() {
        let plain = EgoConfig { enabled: true, ..EgoConfig::default() };
        let cfg = EgoConfig { clock: 5, ..plain.clone() };
        cfg.validate().unwrap();
        assert_eq!(cfg.len(), plain.len() + 5);
        let scene = crate::procgen::generate(&Default::default(), 0);
        let space = FreeSpace::build(&scene, &crate::freespace::LatticeParams::default());
        let mut m = EgoMemory::default();
        m.look(&cfg, 0.0, 0.0, 0.0);
        for (steps, hot) in [(0u32, 0usize), (2, 2), (4, 4), (9, 4)] {
            let base = m.features(&plain, &space, 0.0, 0.0, 0.0, &[], steps, 40);
            let f = m.features(&cfg, &space, 0.0, 0.0, 0.0, &[], steps, 40);
            assert_eq!(f.len(), cfg.len());
            assert_eq!(&f[..base.len()], &base[..], "maps and scalars unchanged");
            let clock = &f[base.len()..];
            assert!(clock.iter().enumerate().all(|(i, &v)| v == if i == hot { 1.0 } else { 0.0 }), "{steps} steps: {clock:?}");
        }
        assert!(EgoConfig { clock: 1001, ..plain }.validate().unwrap_err().to_string().contains("ego.clock"));
    }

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
        assert!(EgoConfig { coarse_cells: 4, ..cfg.clone() }.validate().is_err());
        assert!(EgoConfig { coarse_cells: 9, coarse_cell: 0.1, ..cfg.clone() }.validate().is_err());
    }

    #[test]
    fn the_coarse_map_remembers_what_the_fine_map_cannot_reach() {
        let cfg = EgoConfig { enabled: true, coarse_cells: 9, coarse_cell: 1.0, ..EgoConfig::default() };
        cfg.validate().unwrap();
        let scene = crate::procgen::generate(&Default::default(), 0);
        let space = FreeSpace::build(&scene, &crate::freespace::LatticeParams::default());
        let mut m = EgoMemory::default();
        // Look along +z from the origin, then stand 3 m behind it (-z), facing +z again.
        m.look(&cfg, 0.0, 0.0, 0.0);
        let f = m.features(&cfg, &space, 0.0, -3.0, 0.0, &[(0.0, 1.0, 0.5)], 20, 40);
        assert_eq!(f.len(), cfg.len());
        assert_eq!(cfg.len(), (11 * 11 + 9 * 9) * 4 + 3);
        let fine = 11 * 11 * 4;
        let seen = |ch0: usize, ch1: usize| f[ch0] + f[ch1];
        // The fine map reaches 1.25 m ahead: nothing of the first look, 3-4.5 m ahead.
        assert!((0..11 * 11).all(|i| seen(i, 11 * 11 + i) == 0.0), "the fine map saw nothing");
        let plane = |ch: usize, a: usize, b: usize| fine + (ch * 9 + a) * 9 + b;
        // Coarse row 4 is the agent's; row 1 is 3 m ahead, row 0 4 m ahead.
        let s1 = seen(plane(0, 1, 4), plane(1, 1, 4));
        assert!(s1 > 0.0 && s1 <= 1.0, "3 m ahead was seen, as a fraction: {s1}");
        assert_eq!(seen(plane(0, 8, 4), plane(1, 8, 4)), 0.0, "4 m behind was never seen");
        assert!(f[plane(2, 1, 4)] > 0.0, "the first pose, 3 m ahead, was visited");
        assert_eq!(f[plane(2, 4, 4)], 0.0, "the current pose is not visited yet");
        assert!((f[plane(3, 0, 4)] - 0.5).abs() < 1e-6, "the node's deficit lies 4 m ahead");
        assert_eq!(f[f.len() - 3], 0.5);
    }

    /// The maps read the seen and visited cells from a dense window around the agent: they
    /// hold exactly what the sets' own look-ups give, at every pose of a walk.
    #[test]
    fn the_window_reads_the_maps_as_the_sets_do() {
        let cfg = EgoConfig { enabled: true, coarse_cells: 9, coarse_cell: 1.0, ..EgoConfig::default() };
        let scene = crate::procgen::generate(&Default::default(), 3);
        let space = FreeSpace::build(&scene, &crate::freespace::LatticeParams::default());
        let mut m = EgoMemory::default();
        let nodes = [(0.5, 1.0, 0.5), (-2.0, 3.0, 1.0)];
        let (fine, coarse) = (11 * 11 * MAP_CHANNELS, 9 * 9 * MAP_CHANNELS);
        let mut marked = 0.0;
        for k in 0..30 {
            let (x, z, h) = ((k % 7) as f32 * 0.5 - 1.5, (k / 3) as f32 * 0.25 - 1.0, (k * 75 % 360) as f32);
            m.look(&cfg, x, z, h);
            let f = m.features(&cfg, &space, x, z, h, &nodes, 0, 40);
            // A window of one far cell: every look-up falls through to the sets.
            let sets = CellWindow::around(&m, (10_000, 10_000), 0);
            let mut want = vec![0f32; fine + coarse];
            EgoMemory::map_into(&sets, &mut want[..fine], &cfg, &space, (x, z, h), &nodes, 11, cfg.cell, 1);
            EgoMemory::map_into(&sets, &mut want[fine..], &cfg, &space, (x, z, h), &nodes, 9, 1.0, 5);
            assert_eq!(&f[..fine + coarse], &want[..], "the maps at step {k}");
            marked += want.iter().sum::<f32>();
        }
        assert!(marked > 100.0, "the walk's maps hold seen and visited cells ({marked})");
    }
}
