//! Small 3-D geometry: vectors, axis-aligned boxes and ray-box intersection, and the
//! agent's frame on the floor (a heading's forward and right, the 90-degree view cone, the
//! floor's square cells).
//!
//! World axes follow AI2-THOR: y is up, the floor is the x-z plane, heading 0 degrees looks
//! along +z and 90 degrees along +x.

use serde::{Deserialize, Serialize};
use std::ops::{Add, Mul, Sub};

#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Vec3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl Vec3 {
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Vec3 { x, y, z }
    }
    pub fn dot(self, o: Vec3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    pub fn norm(self) -> f32 {
        self.dot(self).sqrt()
    }
    pub fn max_elem(self) -> f32 {
        self.x.max(self.y).max(self.z)
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

impl Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for Vec3 {
    type Output = Vec3;
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for Vec3 {
    type Output = Vec3;
    fn mul(self, s: f32) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
}

/// An axis-aligned box given by its two corners.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub fn from_center_size(c: Vec3, s: Vec3) -> Self {
        let h = s * 0.5;
        Aabb { min: c - h, max: c + h }
    }
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
    pub fn contains(&self, p: Vec3) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y && p.z >= self.min.z && p.z <= self.max.z
    }
    /// Whether the point's floor projection lies inside the box's footprint.
    pub fn contains_xz(&self, x: f32, z: f32) -> bool {
        x >= self.min.x && x <= self.max.x && z >= self.min.z && z <= self.max.z
    }
    /// Whether `self` lies inside `other`, up to `tol` metres on every side.
    pub fn inside(&self, other: &Aabb, tol: f32) -> bool {
        self.min.x >= other.min.x - tol
            && self.min.y >= other.min.y - tol
            && self.min.z >= other.min.z - tol
            && self.max.x <= other.max.x + tol
            && self.max.y <= other.max.y + tol
            && self.max.z <= other.max.z + tol
    }
    /// Whether the footprint of `self` lies inside the footprint of `other`, up to `tol`.
    pub fn inside_xz(&self, other: &Aabb, tol: f32) -> bool {
        self.min.x >= other.min.x - tol
            && self.min.z >= other.min.z - tol
            && self.max.x <= other.max.x + tol
            && self.max.z <= other.max.z + tol
    }
    /// Volume of the intersection of two boxes (0 when disjoint).
    pub fn overlap_volume(&self, o: &Aabb) -> f32 {
        let dx = (self.max.x.min(o.max.x) - self.min.x.max(o.min.x)).max(0.0);
        let dy = (self.max.y.min(o.max.y) - self.min.y.max(o.min.y)).max(0.0);
        let dz = (self.max.z.min(o.max.z) - self.min.z.max(o.min.z)).max(0.0);
        dx * dy * dz
    }
    pub fn volume(&self) -> f32 {
        let s = self.size();
        s.x * s.y * s.z
    }
    /// Grows the box by `m` metres on every side.
    pub fn inflate(&self, m: f32) -> Aabb {
        let d = Vec3::new(m, m, m);
        Aabb { min: self.min - d, max: self.max + d }
    }

    /// Slab test of the ray `origin + t * dir` (with `inv = 1/dir` per axis) against the
    /// box. Returns the entry and exit parameters `(t0, t1)` when the ray meets the box
    /// for some `t` in `[0, tmax]`; `t0` is 0 when the origin is inside.
    #[inline]
    pub fn ray_interval(&self, origin: Vec3, inv: Vec3, tmax: f32) -> Option<(f32, f32)> {
        let (mut t0, mut t1) = (0.0f32, tmax);
        let axes = [
            (origin.x, inv.x, self.min.x, self.max.x),
            (origin.y, inv.y, self.min.y, self.max.y),
            (origin.z, inv.z, self.min.z, self.max.z),
        ];
        for (o, i, lo, hi) in axes {
            let mut ta = (lo - o) * i;
            let mut tb = (hi - o) * i;
            if ta.is_nan() || tb.is_nan() {
                // Ray parallel to the slab and origin exactly on its plane: inside iff between.
                if o < lo || o > hi {
                    return None;
                }
                continue;
            }
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        Some((t0, t1))
    }
}

/// Componentwise reciprocal of a direction, for the slab test.
#[inline]
pub fn inverse_dir(d: Vec3) -> Vec3 {
    Vec3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z)
}

/// Unit forward vector on the floor plane for a heading in degrees (0 = +z, 90 = +x).
#[inline]
pub fn heading_xz(deg: f32) -> (f32, f32) {
    let r = deg.to_radians();
    (r.sin(), r.cos())
}

/// The world cell of `cell` metres that holds `(x, z)`.
pub fn cell_key(cell: f32, x: f32, z: f32) -> (i32, i32) {
    ((x / cell).round() as i32, (z / cell).round() as i32)
}

/// Whether a look at `heading_deg` covers the world offset `(dx, dz)`: within
/// `view_distance` and inside the 90-degree field of view (|side| <= forward), no occlusion.
pub fn in_view(heading_deg: f32, dx: f32, dz: f32, view_distance: f32) -> bool {
    let (f, s) = to_agent(heading_deg, dx, dz);
    let d2 = dx * dx + dz * dz;
    d2 <= view_distance * view_distance && (d2 < 1e-6 || s.abs() <= f)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_box_in_front_and_misses_behind() {
        let b = Aabb::from_center_size(Vec3::new(0.0, 0.0, 2.0), Vec3::new(1.0, 1.0, 1.0));
        let o = Vec3::new(0.0, 0.0, 0.0);
        let d = Vec3::new(0.0, 0.0, 1.0);
        let (t0, t1) = b.ray_interval(o, inverse_dir(d), 10.0).unwrap();
        assert!((t0 - 1.5).abs() < 1e-6 && (t1 - 2.5).abs() < 1e-6);
        assert!(b.ray_interval(o, inverse_dir(d * -1.0), 10.0).is_none());
        assert!(b.ray_interval(o, inverse_dir(d), 1.0).is_none());
    }

    #[test]
    fn headings_follow_ai2thor_convention() {
        let (x, z) = heading_xz(0.0);
        assert!(x.abs() < 1e-6 && (z - 1.0).abs() < 1e-6);
        let (x, z) = heading_xz(90.0);
        assert!((x - 1.0).abs() < 1e-6 && z.abs() < 1e-6);
    }
}
