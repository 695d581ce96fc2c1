//! The agent's pinhole camera: pose, field of view, per-pixel rays and the frustum test.

use crate::geom::{heading_xz, Vec3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub forward: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    /// tan(hfov / 2) and tan(vfov / 2).
    pub tan_h: f32,
    pub tan_v: f32,
}

impl Camera {
    /// Camera at floor position `(x, z)` and height `y`, heading in degrees (0 = +z), pitch
    /// `horizon` in degrees (positive looks down, as in AI2-THOR), horizontal field of view
    /// `hfov` degrees and image aspect `width / height`.
    pub fn new(x: f32, y: f32, z: f32, heading: f32, horizon: f32, hfov: f32, aspect: f32) -> Camera {
        let (sx, cz) = heading_xz(heading);
        let p = horizon.to_radians();
        let forward = Vec3::new(sx * p.cos(), -p.sin(), cz * p.cos());
        let right = Vec3::new(cz, 0.0, -sx);
        // up = forward x right (+y for a level camera: row 0 of an image looks up).
        let up = Vec3::new(
            forward.y * right.z - forward.z * right.y,
            forward.z * right.x - forward.x * right.z,
            forward.x * right.y - forward.y * right.x,
        );
        let tan_h = (hfov.to_radians() / 2.0).tan();
        Camera { eye: Vec3::new(x, y, z), forward, right, up, tan_h, tan_v: tan_h / aspect }
    }

    /// Direction (not normalised; forward component 1) through pixel `(i, j)` of a
    /// `w x h` image, row 0 at the top.
    #[inline]
    pub fn pixel_dir(&self, i: u32, j: u32, w: u32, h: u32) -> Vec3 {
        let u = (2.0 * (i as f32 + 0.5) / w as f32 - 1.0) * self.tan_h;
        let v = (1.0 - 2.0 * (j as f32 + 0.5) / h as f32) * self.tan_v;
        self.forward + self.right * u + self.up * v
    }

    /// Whether the world point lies in the view frustum (in front, within both fields of
    /// view), and its depth along the optical axis.
    #[inline]
    pub fn in_view(&self, p: Vec3) -> Option<f32> {
        let d = p - self.eye;
        let zc = d.dot(self.forward);
        if zc <= 1e-4 {
            return None;
        }
        let xc = d.dot(self.right);
        let yc = d.dot(self.up);
        (xc.abs() <= zc * self.tan_h + 1e-6 && yc.abs() <= zc * self.tan_v + 1e-6).then_some(zc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frustum_is_ninety_degrees_wide() {
        let c = Camera::new(0.0, 1.5, 0.0, 0.0, 0.0, 90.0, 1.0);
        assert!(c.in_view(Vec3::new(0.0, 1.5, 1.0)).is_some());
        assert!(c.in_view(Vec3::new(0.99, 1.5, 1.0)).is_some());
        assert!(c.in_view(Vec3::new(1.01, 1.5, 1.0)).is_none());
        assert!(c.in_view(Vec3::new(0.0, 1.5, -1.0)).is_none());
        // Looking down 30 degrees brings a floor point at 1 m into view's lower part.
        let down = Camera::new(0.0, 1.5, 0.0, 0.0, 30.0, 90.0, 1.0);
        assert!(down.forward.y < 0.0);
        assert!(down.in_view(Vec3::new(0.0, 0.0, 0.6)).is_some());
    }

    /// Row 0 of an image looks up, the last row down (the floor is at the bottom).
    #[test]
    fn images_have_the_floor_at_the_bottom() {
        let c = Camera::new(0.0, 1.5, 0.0, 30.0, 0.0, 90.0, 1.0);
        assert!((c.up.y - 1.0).abs() < 1e-6, "a level camera's up is +y: {:?}", c.up);
        assert!(c.pixel_dir(4, 0, 8, 8).y > 0.0 && c.pixel_dir(4, 7, 8, 8).y < 0.0);
        let down = Camera::new(0.0, 1.5, 0.0, 30.0, 20.0, 90.0, 1.0);
        assert!(down.up.y > 0.0 && down.forward.y < 0.0);
    }
}
