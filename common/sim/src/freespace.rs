//! Free space and the pose lattice of a scene.
//!
//! The simulator only tells us where the agent can stand on a 0.25 m grid. Free space is
//! derived from it: every reachable cell owns the rectangle reaching half-way to each
//! reachable 4-neighbour and `boundary_margin` towards a non-reachable one, minus the
//! footprints of floor-standing objects that hold no reachable cell (boxes that do hold one,
//! such as an L-shaped counter's bounding box, are carved: the agent demonstrably stands
//! inside them). The union is rasterised into a fine occupancy bitmap for the kinematics,
//! and the lattice of agent positions (spacing `resolution`, aligned to the world origin so
//! that grid points that are multiples of the resolution are lattice points) keeps the
//! lattice points that fall in free space.

use crate::error::ConfigError;
use crate::error::RecordError;
use crate::geom::Aabb;
use crate::scene::Scene;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// Parameters of free-space extraction and of the position lattice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LatticeParams {
    /// Spacing of the agent position lattice in metres (the paper caches a 0.1 m grid).
    pub resolution: f32,
    /// Number of headings per position (24: 15 degree steps).
    pub headings: u16,
    /// How far free space extends beyond a reachable cell towards a non-reachable neighbour.
    pub boundary_margin: f32,
    /// Cell size of the occupancy bitmap used by the kinematics.
    pub fine_cell: f32,
    /// Boxes whose bottom is within this height of the floor stand on the floor.
    pub floor_standing_max_bottom: f32,
}

impl Default for LatticeParams {
    fn default() -> Self {
        LatticeParams { resolution: 0.1, headings: 24, boundary_margin: 0.05, fine_cell: 0.01, floor_standing_max_bottom: 0.25 }
    }
}

impl LatticeParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |k: &str, r: &str| Err(ConfigError::invalid(k, r));
        if !(self.resolution >= 0.02 && self.resolution <= 1.0) {
            return bad("lattice.resolution", "must be between 0.02 and 1.0 metres");
        }
        if self.headings == 0 || 360 % self.headings != 0 || !self.headings.is_multiple_of(8) {
            return bad("lattice.headings", "must divide 360 and be a multiple of 8 (the actions turn in 45 and 15 degree steps)");
        }
        if !(self.boundary_margin >= 0.0 && self.boundary_margin <= 0.125) {
            return bad("lattice.boundary_margin", "must be between 0 and 0.125 metres");
        }
        if !(self.fine_cell >= 0.002 && self.fine_cell <= self.resolution / 2.0) {
            return bad("lattice.fine_cell", "must be between 0.002 m and half the lattice resolution");
        }
        if !(self.floor_standing_max_bottom >= 0.0 && self.floor_standing_max_bottom.is_finite()) {
            return bad("lattice.floor_standing_max_bottom", "must be a non-negative height");
        }
        Ok(())
    }
}

/// Occupancy bitmap of the floor plane plus the lattice of free agent positions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FreeSpace {
    /// World coordinates of the bitmap's cell (0, 0) lower corner.
    pub origin: (f32, f32),
    pub fine_cell: f32,
    pub nx: u32,
    pub nz: u32,
    /// Row-major (z-major) bitmap, one bit per fine cell, set = free.
    pub bits: Vec<u64>,
    /// Lattice spacing and headings.
    pub resolution: f32,
    pub headings: u16,
    /// Integer lattice coordinates `(i, j)` of the free positions (`x = i * resolution`).
    pub positions: Vec<(i32, i32)>,
    /// Lattice bounding box and a dense index from lattice coordinates to position index.
    pub lat_min: (i32, i32),
    pub lat_dims: (u32, u32),
    pub lat_index: Vec<u32>,
}

pub const NO_POSITION: u32 = u32::MAX;

impl FreeSpace {
    /// Derives free space and the lattice of `scene`.
    pub fn build(scene: &Scene, p: &LatticeParams) -> FreeSpace {
        let g = scene.grid_size;
        let h = g / 2.0;
        let cells: HashSet<(i64, i64)> = scene.reachable.iter().map(|&(x, z)| ((x / g).round() as i64, (z / g).round() as i64)).collect();
        let mut rects: Vec<Aabb> = Vec::with_capacity(cells.len());
        for &(x, z) in &scene.reachable {
            let (kx, kz) = ((x / g).round() as i64, (z / g).round() as i64);
            let ext = |dx: i64, dz: i64| if cells.contains(&(kx + dx, kz + dz)) { h } else { p.boundary_margin };
            let mut r = Aabb::from_center_size(crate::geom::Vec3::new(x, 0.0, z), crate::geom::Vec3::new(0.0, 0.0, 0.0));
            r.min.x -= ext(-1, 0);
            r.max.x += ext(1, 0);
            r.min.z -= ext(0, -1);
            r.max.z += ext(0, 1);
            rects.push(r);
        }
        // Obstacles: floor-standing boxes that contain no reachable cell.
        let obstacles: Vec<Aabb> = scene
            .objects
            .iter()
            .filter(|o| !o.kind.is("Floor") && o.bbox.min.y <= scene.floor_y + p.floor_standing_max_bottom && o.bbox.size().y > 0.05)
            .filter(|o| !scene.reachable.iter().any(|&(x, z)| o.bbox.contains_xz(x, z)))
            .map(|o| o.bbox)
            .collect();

        let fc = p.fine_cell;
        let (mut x0, mut z0, mut x1, mut z1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for r in &rects {
            x0 = x0.min(r.min.x);
            z0 = z0.min(r.min.z);
            x1 = x1.max(r.max.x);
            z1 = z1.max(r.max.z);
        }
        let origin = ((x0 / fc).floor() * fc - fc, (z0 / fc).floor() * fc - fc);
        let nx = (((x1 - origin.0) / fc).ceil() as u32 + 2).max(1);
        let nz = (((z1 - origin.1) / fc).ceil() as u32 + 2).max(1);
        let mut fs = FreeSpace {
            origin,
            fine_cell: fc,
            nx,
            nz,
            bits: vec![0u64; (nx as usize * nz as usize).div_ceil(64)],
            resolution: p.resolution,
            headings: p.headings,
            positions: Vec::new(),
            lat_min: (0, 0),
            lat_dims: (0, 0),
            lat_index: Vec::new(),
        };
        // Rasterise: a fine cell is free when its centre is in a rectangle and in no obstacle.
        // Rectangles are grown by half a cell so that zero-width ones (margin 0) still mark
        // the cells their edges run through.
        let eps = 1e-4;
        let grow = fc / 2.0 + eps;
        for r in &rects {
            let (ia, ib) = fs.cell_range(r.min.x - grow, r.max.x + grow, origin.0, nx);
            let (ja, jb) = fs.cell_range(r.min.z - grow, r.max.z + grow, origin.1, nz);
            for j in ja..jb {
                for i in ia..ib {
                    fs.set(i, j, true);
                }
            }
        }
        // Obstacles are shrunk by the same half cell: a reachable cell that touches a box
        // (the data has cells a few millimetres from chairs) stays free.
        for o in &obstacles {
            let (ia, ib) = fs.cell_range(o.min.x + grow, o.max.x - grow, origin.0, nx);
            let (ja, jb) = fs.cell_range(o.min.z + grow, o.max.z - grow, origin.1, nz);
            for j in ja..jb {
                for i in ia..ib {
                    fs.set(i, j, false);
                }
            }
        }
        // Lattice points in free space. A point on a rectangle's edge counts as inside.
        let res = p.resolution;
        let li0 = (x0 / res).floor() as i32 - 1;
        let lj0 = (z0 / res).floor() as i32 - 1;
        let li1 = (x1 / res).ceil() as i32 + 1;
        let lj1 = (z1 / res).ceil() as i32 + 1;
        let dims = ((li1 - li0 + 1) as u32, (lj1 - lj0 + 1) as u32);
        let mut index = vec![NO_POSITION; dims.0 as usize * dims.1 as usize];
        let mut positions = Vec::new();
        for j in lj0..=lj1 {
            for i in li0..=li1 {
                let (x, z) = (i as f32 * res, j as f32 * res);
                let in_rect = rects.iter().any(|r| x >= r.min.x - eps && x <= r.max.x + eps && z >= r.min.z - eps && z <= r.max.z + eps);
                let blocked = obstacles.iter().any(|o| x > o.min.x && x < o.max.x && z > o.min.z && z < o.max.z);
                if in_rect && !blocked && fs.is_free(x, z) {
                    index[((j - lj0) as u32 * dims.0 + (i - li0) as u32) as usize] = positions.len() as u32;
                    positions.push((i, j));
                }
            }
        }
        fs.lat_min = (li0, lj0);
        fs.lat_dims = dims;
        fs.lat_index = index;
        fs.positions = positions;
        fs
    }

    fn cell_range(&self, a: f32, b: f32, o: f32, n: u32) -> (u32, u32) {
        // Cells whose centre lies in [a, b].
        let lo = (((a - o) / self.fine_cell) - 0.5).ceil().max(0.0) as u32;
        let hi = ((((b - o) / self.fine_cell) - 0.5).floor() + 1.0).clamp(0.0, n as f32) as u32;
        (lo.min(n), hi)
    }

    fn set(&mut self, i: u32, j: u32, v: bool) {
        let k = j as usize * self.nx as usize + i as usize;
        if v {
            self.bits[k / 64] |= 1 << (k % 64);
        } else {
            self.bits[k / 64] &= !(1 << (k % 64));
        }
    }

    /// Whether the floor point `(x, z)` is free (outside the bitmap is blocked).
    #[inline]
    pub fn is_free(&self, x: f32, z: f32) -> bool {
        let inv = 1.0 / self.fine_cell;
        self.is_free_cell((x - self.origin.0) * inv, (z - self.origin.1) * inv)
    }

    /// Whether the point at fractional bitmap coordinates `(fi, fj)` (units of fine cells
    /// from the origin) is free.
    #[inline]
    pub fn is_free_cell(&self, fi: f32, fj: f32) -> bool {
        if !(fi >= 0.0 && fj >= 0.0) {
            return false;
        }
        let (i, j) = (fi as u32, fj as u32);
        if i >= self.nx || j >= self.nz {
            return false;
        }
        let k = j as usize * self.nx as usize + i as usize;
        self.bits[k / 64] >> (k % 64) & 1 == 1
    }

    pub fn num_positions(&self) -> usize {
        self.positions.len()
    }

    pub fn num_poses(&self) -> usize {
        self.positions.len() * self.headings as usize
    }

    /// World coordinates of a position index.
    #[inline]
    pub fn position_xz(&self, pos: u32) -> (f32, f32) {
        let (i, j) = self.positions[pos as usize];
        (i as f32 * self.resolution, j as f32 * self.resolution)
    }

    /// Position index of lattice coordinates, or [`NO_POSITION`].
    #[inline]
    pub fn lattice_lookup(&self, i: i32, j: i32) -> u32 {
        let (di, dj) = (i - self.lat_min.0, j - self.lat_min.1);
        if di < 0 || dj < 0 || di as u32 >= self.lat_dims.0 || dj as u32 >= self.lat_dims.1 {
            return NO_POSITION;
        }
        self.lat_index[(dj as u32 * self.lat_dims.0 + di as u32) as usize]
    }

    /// The free lattice position nearest to `(x, z)` by rounding, or [`NO_POSITION`].
    #[inline]
    pub fn snap(&self, x: f32, z: f32) -> u32 {
        self.lattice_lookup((x / self.resolution).round() as i32, (z / self.resolution).round() as i32)
    }

    /// Heading in degrees of a heading index.
    #[inline]
    pub fn heading_deg(&self, h: u16) -> f32 {
        h as f32 * (360.0 / self.headings as f32)
    }

    /// Fraction of the bitmap that is free, and its free area in square metres.
    pub fn free_area(&self) -> f32 {
        let ones: u32 = self.bits.iter().map(|w| w.count_ones()).sum();
        ones as f32 * self.fine_cell * self.fine_cell
    }

    /// Checks the internal consistency of a free space read back from a cache.
    pub fn check(&self) -> Result<(), RecordError> {
        if self.nx == 0 || self.nz == 0 || self.bits.len() != (self.nx as usize * self.nz as usize).div_ceil(64) {
            return Err(format!("occupancy bitmap of {}x{} cells has {} words", self.nx, self.nz, self.bits.len()).into());
        }
        if self.lat_index.len() != self.lat_dims.0 as usize * self.lat_dims.1 as usize {
            return Err("lattice index size does not match its dimensions".into());
        }
        if self.positions.is_empty() {
            return Err("no free lattice position".into());
        }
        if !(self.resolution > 0.0 && self.fine_cell > 0.0) || self.headings == 0 {
            return Err("non-positive lattice resolution, cell size or heading count".into());
        }
        for (k, &(i, j)) in self.positions.iter().enumerate() {
            if self.lattice_lookup(i, j) != k as u32 {
                return Err(format!("lattice index does not map position {k} back to itself").into());
            }
        }
        Ok(())
    }
}
