//! The frontier learnt from the labels of training scenes instead of set by hand (options
//! beyond the paper): the object prior (`ObjectPrior`, `[env.ego] prior_scenes`), what an
//! unseen cell of the frontier's grid (`frontier::SceneView`) is worth, and the sight model
//! (`SightModel`, `[env.ego] sight_scenes`), what a view shows of each cell; and the kinds'
//! near weights (`NearPrior`, `[env.ego] near_scenes`), how much what a seen object of each
//! kind adds around it (`frontier::Shown::note`) counts.
//!
//! Each cell of a scene's grid falls in one bin of its shape, read from the reachable
//! lattice alone, as the frontier's classes are: floor; or, for a cell without a reachable
//! position, its Chebyshev distance to the floor (1, 2, 3 or deeper), how many of its eight
//! neighbours are floor, and along how many of the eight compass rays floor lies within
//! `RAY_CELLS` cells (a wall of the room sees floor on one side only, an island or a table
//! on every side). The prior of a bin is the mean number of ground-truth nodes whose box
//! centre lies in a cell of it, over the cells of that bin in the prior's scenes, shrunk
//! toward the mean of its class (floor, edge, deep) by `SHRINK` cells' worth of evidence,
//! and scaled so that the mean edge cell of those scenes is worth 1 (the hand-set worth of
//! an edge cell, beside which the planners' weights were chosen). The explorer and the
//! per-motion inputs then count an unseen cell as what a kitchen of the prior's scenes
//! usually keeps there.
//!
//! The sight model learns the other half of the
//! frontier's estimate, what a view shows of a cell, from the same kind of labels: over every
//! pose of its scenes and every ground-truth node whose box centre lies within `SIGHT_RANGE`
//! of the pose and `SIGHT_DEG` of its heading, the share that this one view discovers
//! (local visibility at least tau, the cache's sightings, which know occlusion and the
//! simulator's field of view), per band of distance (`SIGHT_BANDS` of equal width), of angle
//! off the heading (`ANGLE_BANDS`) and of how squarely the view faces the cell's outward
//! normal (`FACINGS`: no normal, then cosine bands). The frontier then shows each cell of
//! such a view with that share, in place of its cone of 90 degrees and 1.5 m, the facing
//! rule and the `sight` bands.
//!
//! All three read the labels of their own scenes only: a run's `prior_scenes`,
//! `sight_scenes` and `near_scenes` must not include a scene it evaluates on (`essg-learner`
//! and `essg-eval` refuse that).
//!
//! Measured (README, "The frontier learned from labels"): learnt on FloorPlan1-18, the
//! two-step explorer gains 0.004-0.013 on FloorPlan19-27 after 25 steps; learnt on
//! FloorPlan1-27, it loses 0.017-0.058 on FloorPlan28-30, so no config turns them on. Told
//! where the objects are, with the learnt sight, it reaches 0.930 there after 25 steps.
//! The kinds' near weights do carry over: with `near_worth = 2`, `near_cells = 2` and the
//! `sight` bands, learnt on FloorPlan1-18 the explorer finds 0.941 on FloorPlan19-27 after
//! 25 steps instead of 0.929, learnt on FloorPlan1-27 0.917 on FloorPlan28-30 instead of 0.906
//! (README, "The kinds of seen objects").

use crate::env::EnvScene;
use crate::frontier::{SceneView, EDGE_CELLS};
use crate::graph::GraphParams;

/// How far (cells) the compass rays look for floor.
pub const RAY_CELLS: i32 = 8;
/// How many cells' worth of evidence pull a bin toward its class's mean.
pub const SHRINK: f64 = 20.0;

/// The distances to the floor the bins tell apart (1, 2, ..., deeper than the last).
pub const DISTANCES: i32 = 4;
/// The number of shape bins: floor, then per distance to the floor the buckets of floor
/// neighbours (4) times those of rays (4).
pub const BINS: usize = 1 + DISTANCES as usize * 4 * 4;

/// The class of a bin: 0 floor, 1 edge, 2 deep.
pub fn class(bin: u8) -> usize {
    match bin {
        0 => 0,
        b if ((b - 1) / 16) < EDGE_CELLS as u8 => 1,
        _ => 2,
    }
}

/// The bin of a non-floor cell at Chebyshev distance `dist` (1 = next to the floor) with
/// `neighbours` floor cells among its eight and floor along `rays` of the eight compass rays.
pub fn bin(dist: i32, neighbours: u32, rays: u32) -> u8 {
    let d = (dist.clamp(1, DISTANCES) - 1) as u8;
    let n = match neighbours {
        0 => 0,
        1..=2 => 1,
        3..=4 => 2,
        _ => 3,
    };
    let r = match rays {
        0..=2 => 0,
        3..=4 => 1,
        5..=6 => 2,
        _ => 3,
    };
    1 + d * 16 + n * 4 + r
}

/// The shape bin of every cell of a grid of `size` cells, `floor` per cell (row-major,
/// `a * size.1 + b`).
pub fn bins(size: (i32, i32), floor: &[bool]) -> Vec<u8> {
    let is_floor = |a: i32, b: i32| a >= 0 && b >= 0 && a < size.0 && b < size.1 && floor[(a * size.1 + b) as usize];
    let mut out = vec![0u8; floor.len()];
    for a in 0..size.0 {
        for b in 0..size.1 {
            let k = (a * size.1 + b) as usize;
            if floor[k] {
                continue;
            }
            // Chebyshev distance to the floor, up to DISTANCES (deeper counts as that).
            let dist = (1..DISTANCES).find(|&r| (-r..=r).any(|da| (-r..=r).any(|db| is_floor(a + da, b + db)))).unwrap_or(DISTANCES);
            let neighbours = (-1..=1)
                .flat_map(|da| (-1..=1).map(move |db| (da, db)))
                .filter(|&(da, db)| (da, db) != (0, 0) && is_floor(a + da, b + db))
                .count() as u32;
            let rays = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
                .iter()
                .filter(|&&(da, db)| (1..=RAY_CELLS).any(|t| is_floor(a + t * da, b + t * db)))
                .count() as u32;
            out[k] = bin(dist, neighbours, rays);
        }
    }
    out
}

/// A learned worth per shape bin.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectPrior {
    worth: [f32; BINS],
    /// Cells and objects per bin in the prior's scenes (what it was fit on).
    pub cells: [u64; BINS],
    pub objects: [u64; BINS],
}

impl ObjectPrior {
    /// The prior from per-bin counts of cells and of ground-truth objects in them.
    pub fn from_counts(cells: [u64; BINS], objects: [u64; BINS]) -> ObjectPrior {
        let mut class_cells = [0u64; 3];
        let mut class_objects = [0u64; 3];
        for b in 0..BINS {
            class_cells[class(b as u8)] += cells[b];
            class_objects[class(b as u8)] += objects[b];
        }
        let class_mean = |c: usize| if class_cells[c] == 0 { 0.0 } else { class_objects[c] as f64 / class_cells[c] as f64 };
        let mut raw = [0.0f64; BINS];
        for b in 0..BINS {
            let m = class_mean(class(b as u8));
            raw[b] = (objects[b] as f64 + SHRINK * m) / (cells[b] as f64 + SHRINK);
        }
        let edge_mean = class_mean(1);
        let scale = if edge_mean > 0.0 { 1.0 / edge_mean } else { 0.0 };
        let mut worth = [0.0f32; BINS];
        for b in 0..BINS {
            worth[b] = (raw[b] * scale) as f32;
        }
        ObjectPrior { worth, cells, objects }
    }

    /// The prior fit on `scenes` (each with its grid): per bin its cells, and the
    /// ground-truth nodes whose box centre lies in one of them (a centre off the grid lies
    /// beyond every view and is left out).
    pub fn fit<'a>(scenes: impl IntoIterator<Item = (&'a EnvScene, &'a SceneView)>) -> ObjectPrior {
        let mut cells = [0u64; BINS];
        let mut objects = [0u64; BINS];
        for (s, v) in scenes {
            for k in 0..v.len() {
                cells[v.bin(k) as usize] += 1;
            }
            for (_, k) in v.node_cells(s) {
                objects[v.bin(k) as usize] += 1;
            }
        }
        ObjectPrior::from_counts(cells, objects)
    }

    /// The worth of an unseen cell of bin `b` (1 for the mean edge cell of the prior's scenes).
    pub fn worth(&self, b: u8) -> f32 {
        self.worth[b as usize]
    }

    /// The mean worth of a class's cells in the prior's scenes (the edge class's is 1).
    pub fn class_worth(&self, c: usize) -> f32 {
        let (mut w, mut n) = (0.0f64, 0u64);
        for b in 0..BINS {
            if class(b as u8) == c {
                w += self.worth[b] as f64 * self.cells[b] as f64;
                n += self.cells[b];
            }
        }
        if n == 0 {
            0.0
        } else {
            (w / n as f64) as f32
        }
    }
}

/// How far from a pose (metres) the sight model looks for the cells a view shows.
pub const SIGHT_RANGE: f32 = 2.0;
/// How far off the heading (degrees, either side) the sight model looks.
pub const SIGHT_DEG: f32 = 60.0;
/// Bands of distance over `SIGHT_RANGE`.
pub const SIGHT_BANDS: usize = 8;
/// Bands of angle off the heading over `SIGHT_DEG`.
pub const ANGLE_BANDS: usize = 4;
/// Facing bands: no normal (floor, deep, a pillar), then the cosine between the cell's
/// outward normal and the direction to the viewer below 0, below 0.5, below 0.866, above.
pub const FACINGS: usize = 5;
/// Pseudo-counts of the sight model's estimates (toward a half).
const SIGHT_PSEUDO: f64 = 1.0;

/// The band of an offset `(dx, dz)` metres from a viewer facing `heading_deg`: distance and
/// angle off the heading, `None` outside the model's range and sector.
pub fn sight_band(heading_deg: f32, dx: f32, dz: f32) -> Option<u16> {
    let (f, side) = crate::ego::to_agent(heading_deg, dx, dz);
    let d = (dx * dx + dz * dz).sqrt();
    if d > SIGHT_RANGE {
        return None;
    }
    let angle = if d < 1e-6 { 0.0 } else { side.atan2(f).abs().to_degrees() };
    if angle > SIGHT_DEG {
        return None;
    }
    let db = ((d / SIGHT_RANGE * SIGHT_BANDS as f32) as usize).min(SIGHT_BANDS - 1);
    let ab = ((angle / SIGHT_DEG * ANGLE_BANDS as f32) as usize).min(ANGLE_BANDS - 1);
    Some((db * ANGLE_BANDS + ab) as u16)
}

/// The facing band of a cell with outward normal `normal` (`None`: band 0) at the offset
/// `(di, dj)` cells from the viewer: the cosine between the normal and the direction from
/// the cell to the viewer, in the bands of `FACINGS`.
pub fn facing_band(normal: Option<(f32, f32)>, di: i32, dj: i32) -> usize {
    let Some((nx, nz)) = normal else { return 0 };
    let d = ((di * di + dj * dj) as f32).sqrt();
    if d == 0.0 {
        return 0;
    }
    let c = (-(di as f32) * nx - dj as f32 * nz) / d;
    if c < 0.0 {
        1
    } else if c < 0.5 {
        2
    } else if c < 0.866 {
        3
    } else {
        4
    }
}

/// The learned share of a cell's objects that one view discovers, per sight band and facing.
#[derive(Clone, Debug, PartialEq)]
pub struct SightModel {
    /// Per `band * FACINGS + facing`: nodes in range, and of them the ones the view discovered.
    pub seen: Vec<u64>,
    pub found: Vec<u64>,
    share: Vec<f32>,
}

impl SightModel {
    /// The model from its counts.
    pub fn from_counts(seen: Vec<u64>, found: Vec<u64>) -> SightModel {
        let share = seen.iter().zip(&found).map(|(&n, &k)| ((k as f64 + 0.5 * SIGHT_PSEUDO) / (n as f64 + SIGHT_PSEUDO)) as f32).collect();
        SightModel { seen, found, share }
    }

    /// The model fit on `scenes` (each with its grid, for the cells' normals): every pose,
    /// every ground-truth node within range, discovered by the pose's own view or not.
    pub fn fit<'a>(scenes: impl IntoIterator<Item = (&'a EnvScene, &'a SceneView)>, graph: &GraphParams) -> SightModel {
        let n = SIGHT_BANDS * ANGLE_BANDS * FACINGS;
        let (mut seen, mut found) = (vec![0u64; n], vec![0u64; n]);
        for (s, v) in scenes {
            for pos in 0..s.space.num_positions() as u32 {
                let (x, z) = s.space.position_xz(pos);
                let (i, j) = v.key_at(x, z);
                for h in 0..s.space.headings {
                    let deg = s.space.heading_deg(h);
                    let local = s.local(s.pose(pos, h));
                    for (o, k) in v.node_cells(s) {
                        let (ci, cj) = v.cell_of(k);
                        let (di, dj) = (ci - i, cj - j);
                        let Some(band) = sight_band(deg, di as f32 * v.cell(), dj as f32 * v.cell()) else { continue };
                        let b = band as usize * FACINGS + facing_band(v.normal(k), di, dj);
                        seen[b] += 1;
                        if local.iter().any(|&(q, l)| q as u32 == o && l >= graph.tau) {
                            found[b] += 1;
                        }
                    }
                }
            }
        }
        SightModel::from_counts(seen, found)
    }

    /// The share of a cell's objects that a view discovers, from the cell's sight band and
    /// facing band.
    pub fn share(&self, band: u16, facing: usize) -> f32 {
        self.share[band as usize * FACINGS + facing]
    }

    /// Every share, per `band * FACINGS + facing`.
    pub fn shares(&self) -> &[f32] {
        &self.share
    }

    /// The share of the nodes in range that one view discovered in the model's scenes, over
    /// the (distance band, facing band) pairs that `keep` admits.
    pub fn rate(&self, keep: impl Fn(usize, usize) -> bool) -> f64 {
        let (mut n, mut k) = (0u64, 0u64);
        for b in 0..SIGHT_BANDS * ANGLE_BANDS {
            for f in 0..FACINGS {
                if keep(b / ANGLE_BANDS, f) {
                    n += self.seen[b * FACINGS + f];
                    k += self.found[b * FACINGS + f];
                }
            }
        }
        k as f64 / n.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_tell_a_wall_from_an_island() {
        // 9 x 9 room: floor everywhere inside a one-cell border, a one-cell island at (4, 4).
        let size = (9, 9);
        let mut floor = vec![false; 81];
        for a in 1..8 {
            for b in 1..8 {
                floor[a * 9 + b] = (a, b) != (4, 4);
            }
        }
        let bins = bins(size, &floor);
        let wall = bins[9 + 0]; // (1, 0): the border beside the floor
        let island = bins[4 * 9 + 4];
        assert_eq!(class(wall), 1);
        assert_eq!(class(island), 1);
        assert_ne!(wall, island, "an island sees floor all round, a wall on one side");
        assert_eq!(island, bin(1, 8, 8));
        assert_eq!(bins[9 + 1], 0, "floor cells are bin 0");
    }

    #[test]
    fn the_prior_is_the_shrunk_mean_scaled_to_the_edge_mean() {
        let (wall, island) = (bin(1, 3, 3), bin(1, 8, 8));
        let mut cells = [0u64; BINS];
        let mut objects = [0u64; BINS];
        cells[0] = 100;
        cells[wall as usize] = 80;
        objects[wall as usize] = 8;
        cells[island as usize] = 20;
        objects[island as usize] = 12;
        let p = ObjectPrior::from_counts(cells, objects);
        // Edge mean 20 / 100 = 0.2; the island (12 + 20 x 0.2) / 40 = 0.4, scaled 2.
        assert!((p.worth(island) - 2.0).abs() < 1e-5, "{}", p.worth(island));
        assert!((p.worth(wall) - (8.0 + 4.0) / 100.0 / 0.2).abs() < 1e-5, "{}", p.worth(wall));
        assert!((p.class_worth(1) - 1.0).abs() < 0.2);
        assert_eq!(p.worth(0), 0.0, "floor holding nothing is worth nothing");
        // A bin never seen takes its class's mean.
        assert!((p.worth(bin(2, 0, 0)) - 1.0).abs() < 1e-5);
    }
}

/// How many objects' worth of evidence pull a kind's near weight toward 1.
pub const NEAR_SHRINK: f64 = 5.0;

/// The kinds' weights of what a seen object adds to the worth of the unseen cells around it
/// (`[env.ego] near_scenes`, `frontier::Shown::note`), learnt from the labels of the
/// prior's scenes: per object kind, the mean number of ground-truth nodes (the object
/// itself left out) whose box centre's cell lies within `near_cells` (Chebyshev) of the
/// cell of an object of that kind, over the same mean for all objects; shrunk toward 1 by
/// [`NEAR_SHRINK`] objects. Stove knobs and drawers come in rows and weigh more than 1; a
/// fridge, a window or a light switch stands alone and weighs less.
#[derive(Clone, Debug, PartialEq)]
pub struct NearPrior {
    weights: Vec<f32>,
    /// Objects counted, and the mean number of nodes around one.
    objects: usize,
    mean: f64,
}

impl NearPrior {
    /// Learns the weights from `scenes` (each with its frontier grid) for radius `near_cells`.
    pub fn fit<'a>(scenes: impl Iterator<Item = (&'a EnvScene, &'a SceneView)>, near_cells: i32) -> NearPrior {
        // Per kind: (objects, nodes around them).
        let mut per: Vec<(f64, f64)> = Vec::new();
        for (s, v) in scenes {
            let cell = |o: u32| {
                let c = s.objects[o as usize].1;
                v.key_at(c[0], c[2])
            };
            let nodes: Vec<(u32, (i32, i32))> = s.gt_nodes.iter().map(|&o| (o, cell(o))).collect();
            for o in 0..s.n_objects as u32 {
                let (i, j) = cell(o);
                let around =
                    nodes.iter().filter(|&&(q, (a, b))| q != o && (a - i).abs() <= near_cells && (b - j).abs() <= near_cells).count();
                let kind = s.objects[o as usize].0 as usize;
                if per.len() <= kind {
                    per.resize(kind + 1, (0.0, 0.0));
                }
                per[kind].0 += 1.0;
                per[kind].1 += around as f64;
            }
        }
        let (n, sum) = per.iter().fold((0.0, 0.0), |a, x| (a.0 + x.0, a.1 + x.1));
        let mean = if n > 0.0 { sum / n } else { 0.0 };
        let weights =
            per.iter().map(|&(k, m)| if mean > 0.0 { ((m + NEAR_SHRINK * mean) / (k + NEAR_SHRINK) / mean) as f32 } else { 1.0 }).collect();
        NearPrior { weights, objects: n as usize, mean }
    }

    /// Per object kind (the vocabulary's index), its weight.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// The number of objects the weights were learnt from.
    pub fn objects(&self) -> usize {
        self.objects
    }

    /// The mean number of ground-truth nodes around an object of the prior's scenes.
    pub fn mean(&self) -> f64 {
        self.mean
    }
}
