//! The walk over the observed map: where to go when no motion's own view is worth anything.
//!
//! A [`Walk`] holds the known part of the occupancy map with a margin: the cells a body can
//! cross (free or likely free, with no occupied cell within the clearance: space below the
//! field of view is walked optimistically, the bump sensor corrects it; space never in view
//! is not, or walks would lead around the outside of walls), breadth-first distances from the
//! agent, and a summed-area table of the remaining worth (occupied cells not fully shown,
//! unknown cells next to free ones, `unknown_worth` each). Its target is the spot of the
//! best worth around it (within 0.8 view distances) per metre of walk, at least a metre
//! away, kept from step to step while it is still worth walking to, so the walk does not
//! turn back and forth between two spots; a target reached is not chosen again (what the
//! views there could not show, no view will).

use crate::map::{Grid, FREE, LIKELY_FREE, OCCUPIED, UNKNOWN};

pub struct Walk<'a> {
    g: &'a Grid,
    i0: usize,
    j0: usize,
    w: usize,
    h: usize,
    passable: Vec<bool>,
    from_agent: Vec<u32>,
}

impl<'a> Walk<'a> {
    /// The walk from `(x, z)` over `g`, for a body of `clearance` metres.
    pub fn new(g: &'a Grid, clearance: f32, x: f32, z: f32) -> Option<Walk<'a>> {
        let side = g.side;
        let start = g.index(x, z)?;
        let (si, sj) = (start % side, start / side);
        let (i0, j0, i1, j1) = g.known_box().unwrap_or((si, sj, si, sj));
        let m = 3;
        let (i0, j0) = (i0.min(si).saturating_sub(m), j0.min(sj).saturating_sub(m));
        let (i1, j1) = ((i1.max(si) + m).min(side - 1), (j1.max(sj) + m).min(side - 1));
        let (w, h) = (i1 - i0 + 1, j1 - j0 + 1);
        let mut walk = Walk { g, i0, j0, w, h, passable: vec![false; w * h], from_agent: Vec::new() };
        let r = ((clearance / g.cell).round() as usize).saturating_sub(1);
        // Occupied cells within r of each cell, from a summed-area table of the occupied ones.
        let mut sat = vec![0u32; (w + 1) * (h + 1)];
        for y in 0..h {
            for x in 0..w {
                let occ = (g.state(walk.global(y * w + x)) == OCCUPIED) as u32;
                sat[(y + 1) * (w + 1) + x + 1] = occ + sat[y * (w + 1) + x + 1] + sat[(y + 1) * (w + 1) + x] - sat[y * (w + 1) + x];
            }
        }
        for q in 0..w * h {
            let st = g.state(walk.global(q));
            if st != FREE && st != LIKELY_FREE {
                continue;
            }
            let (a, b) = (q % w, q / w);
            let (x0, y0, x1, y1) = (a.saturating_sub(r), b.saturating_sub(r), (a + r + 1).min(w), (b + r + 1).min(h));
            let near = sat[y1 * (w + 1) + x1] + sat[y0 * (w + 1) + x0] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0];
            walk.passable[q] = near == 0;
        }
        let s0 = walk.local(start)?;
        walk.passable[s0] = true;
        walk.from_agent = bfs(&walk.passable, w, h, s0);
        Some(walk)
    }

    fn global(&self, q: usize) -> usize {
        (q / self.w + self.j0) * self.g.side + (q % self.w + self.i0)
    }

    fn local(&self, k: usize) -> Option<usize> {
        let (i, j) = (k % self.g.side, k / self.g.side);
        (i >= self.i0 && i < self.i0 + self.w && j >= self.j0 && j < self.j0 + self.h).then(|| (j - self.j0) * self.w + (i - self.i0))
    }

    fn at(&self, x: f32, z: f32) -> Option<usize> {
        self.g.index(x, z).and_then(|k| self.local(k))
    }

    /// The remaining worth per cell.
    fn worth(&self, unknown_worth: f32) -> Vec<f32> {
        let (w, h, g) = (self.w, self.h, self.g);
        (0..w * h)
            .map(|q| {
                let k = self.global(q);
                match g.state(k) {
                    OCCUPIED => 1.0 - g.shown(k),
                    UNKNOWN => {
                        let (a, b) = (q % w, q / w);
                        let near_free = [(a.wrapping_sub(1), b), (a + 1, b), (a, b.wrapping_sub(1)), (a, b + 1)]
                            .iter()
                            .any(|&(x, y)| x < w && y < h && matches!(g.state(self.global(y * w + x)), FREE | LIKELY_FREE));
                        if near_free {
                            unknown_worth * (1.0 - g.shown(k))
                        } else {
                            0.0
                        }
                    }
                    _ => 0.0,
                }
            })
            .collect()
    }

    /// The target: `prev` while it is still reachable, a metre away or more and worth at
    /// least `min_worth` cells (of 0.25 m) around it; else the best new one at least a
    /// metre from every target reached before (`reached`: what views could not show there,
    /// the walk does not come back for).
    pub fn target(
        &self,
        prev: Option<(f32, f32)>,
        reached: &[(f32, f32)],
        unknown_worth: f32,
        view_distance: f32,
        min_worth: f32,
    ) -> Option<(f32, f32)> {
        let (w, h, g) = (self.w, self.h, self.g);
        let worth = self.worth(unknown_worth);
        let mut sat = vec![0f32; (w + 1) * (h + 1)];
        for y in 0..h {
            for x in 0..w {
                sat[(y + 1) * (w + 1) + x + 1] =
                    worth[y * w + x] + sat[y * (w + 1) + x + 1] + sat[(y + 1) * (w + 1) + x] - sat[y * (w + 1) + x];
            }
        }
        let rad = (view_distance * 0.8 / g.cell).round() as usize;
        let per_ref = (g.cell / crate::features::REFERENCE_CELL).powi(2);
        let around = |q: usize| {
            let (a, b) = (q % w, q / w);
            let (x0, y0, x1, y1) = (a.saturating_sub(rad), b.saturating_sub(rad), (a + rad + 1).min(w), (b + rad + 1).min(h));
            (sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0] + sat[y0 * (w + 1) + x0]) * per_ref
        };
        let min_dist = (0.5 / g.cell) as u32;
        if let Some(q) = prev.and_then(|(x, z)| self.at(x, z)) {
            let d = self.from_agent[q];
            if d != u32::MAX && d >= min_dist && around(q) >= min_worth {
                return prev;
            }
        }
        let mut best: Option<(usize, f32)> = None;
        for q in 0..w * h {
            let d = self.from_agent[q];
            if d == u32::MAX || d < min_dist {
                continue;
            }
            let a = around(q);
            if a < min_worth {
                continue;
            }
            let (x, z) = g.centre(self.global(q));
            if reached.iter().any(|r| (r.0 - x).powi(2) + (r.1 - z).powi(2) < 0.5) {
                continue;
            }
            let score = a / (d as f32 * g.cell + 1.0);
            if best.is_none_or(|b| score > b.1) {
                best = Some((q, score));
            }
        }
        best.map(|(q, _)| g.centre(self.global(q)))
    }

    /// Breadth-first distances to `(x, z)` over the passable cells.
    pub fn field_to(&self, x: f32, z: f32) -> Option<Vec<u32>> {
        let q = self.at(x, z)?;
        Some(bfs(&self.passable, self.w, self.h, q))
    }

    /// The distance in cells of `(x, z)` in a field (`u32::MAX` where unknown).
    pub fn dist(&self, field: &[u32], x: f32, z: f32) -> u32 {
        self.at(x, z).map_or(u32::MAX, |q| field[q])
    }

    /// The heading (degrees) from `(x, z)` toward the point `ahead` metres on along the
    /// field's steepest descent.
    pub fn heading_along(&self, field: &[u32], x: f32, z: f32, ahead: f32) -> Option<f32> {
        let (w, h) = (self.w, self.h);
        let mut q = self.at(x, z)?;
        for _ in 0..(ahead / self.g.cell) as usize {
            let (a, b) = ((q % w) as i64, (q / w) as i64);
            let mut next = q;
            for (da, db) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)] {
                let (x, y) = (a + da, b + db);
                if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                    let n = y as usize * w + x as usize;
                    if field[n] < field[next] {
                        next = n;
                    }
                }
            }
            if next == q {
                break;
            }
            q = next;
        }
        let (qx, qz) = self.g.centre(self.global(q));
        let (dx, dz) = (qx - x, qz - z);
        (dx.abs() + dz.abs() > 1e-6).then(|| dx.atan2(dz).to_degrees())
    }
}

/// 4-connected breadth-first distances (cells) from `start` over `passable` cells.
fn bfs(passable: &[bool], w: usize, h: usize, start: usize) -> Vec<u32> {
    let mut d = vec![u32::MAX; w * h];
    let mut queue = std::collections::VecDeque::new();
    d[start] = 0;
    queue.push_back(start);
    while let Some(q) = queue.pop_front() {
        let (a, b) = (q % w, q / w);
        let nd = d[q] + 1;
        let mut visit = |n: usize| {
            if passable[n] && d[n] == u32::MAX {
                d[n] = nd;
                queue.push_back(n);
            }
        };
        if a > 0 {
            visit(q - 1);
        }
        if a + 1 < w {
            visit(q + 1);
        }
        if b > 0 {
            visit(q - w);
        }
        if b + 1 < h {
            visit(q + w);
        }
    }
    d
}
