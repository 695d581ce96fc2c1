//! Box renderer: the depth and colour-coded RGB images of a view, ray cast against the
//! scene's occlusion proxies inside the room shell (floor, walls and ceiling from the room
//! bounds). Depth is the distance along the optical axis in millimetres (u16, like a
//! simulator depth frame); RGB colours encode the object type, shaded by face orientation.
//!
//! A box that spans free space without standing on the floor is the bound of a compound
//! mesh (a counter top's L or U, 2 cm thick, whose box reaches across the walkway; in 25 of
//! the 30 kitchens): drawn whole it is a plane floating at counter height over the floor the
//! agent walks on. Such a box is drawn only where it lies over no free space, the part its
//! mesh can occupy.

use crate::camera::Camera;
use crate::freespace::FreeSpace;
use crate::geom::{inverse_dir, Aabb, Vec3};
use crate::scene::Scene;
use crate::visibility::VisibilityModel;

/// One rendered view.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Row-major depth in millimetres.
    pub depth_mm: Vec<u16>,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

/// Per-scene renderer state: boxes with their colours and the room shell.
pub struct Renderer {
    boxes: Vec<(Aabb, [u8; 3])>,
    /// Per box: whether it is drawn only outside free space.
    carved: Vec<bool>,
    space: FreeSpace,
    room: Aabb,
}

/// A stable colour per object type id.
pub fn type_colour(t: u16) -> [u8; 3] {
    let mut h = (t as u32).wrapping_mul(2654435761) ^ 0x9e37_79b9;
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    [64 + (h & 0xbf) as u8, 64 + ((h >> 8) & 0xbf) as u8, 64 + ((h >> 16) & 0xbf) as u8]
}

impl Renderer {
    /// The renderer of `scene`'s occluders (`model`), carved by its free space `space`.
    pub fn new(scene: &Scene, model: &VisibilityModel, space: &FreeSpace) -> Renderer {
        let boxes: Vec<(Aabb, [u8; 3])> =
            model.occluders().iter().map(|&(i, b)| (b, type_colour(scene.objects[i as usize].kind.0))).collect();
        let carved = boxes.iter().map(|(b, _)| scene.reachable.iter().any(|&(x, z)| b.contains_xz(x, z))).collect();
        let mut room = scene.bounds;
        room.min.y = scene.floor_y;
        Renderer { boxes, carved, space: space.clone(), room }
    }

    /// Renders a `w x h` frame from `cam`.
    pub fn render(&self, cam: &Camera, w: u32, h: u32) -> Frame {
        self.render_impl(cam, w, h, true)
    }

    /// `cull` limits each box to the pixels its projection covers (the same image, faster).
    fn render_impl(&self, cam: &Camera, w: u32, h: u32, cull: bool) -> Frame {
        let mut depth_mm = Vec::with_capacity((w * h) as usize);
        let mut rgb = Vec::with_capacity((w * h * 3) as usize);
        // Cull boxes entirely behind the camera plane, and give each box the pixel
        // rectangle its corners project to (the whole image when a corner is behind).
        let fwd = cam.forward;
        let live: Vec<(&(Aabb, [u8; 3]), bool, [u32; 4])> = self
            .boxes
            .iter()
            .zip(&self.carved)
            .filter(|((b, _), _)| {
                let c = b.center() - cam.eye;
                let s = b.size();
                let r = 0.5 * (s.x * fwd.x.abs() + s.y * fwd.y.abs() + s.z * fwd.z.abs());
                c.dot(fwd) + r > 0.0 && !b.contains(cam.eye)
            })
            .filter_map(|(bc, &carved)| {
                if cull {
                    screen_rect(cam, &bc.0, w, h).map(|r| (bc, carved, r))
                } else {
                    Some((bc, carved, [0, w - 1, 0, h - 1]))
                }
            })
            .collect();
        for j in 0..h {
            for i in 0..w {
                let d = cam.pixel_dir(i, j, w, h);
                let inv = inverse_dir(d);
                // Room shell: the exit of the room box (the camera is inside).
                let (mut t, mut colour, mut normal_axis) = match self.room.ray_interval(cam.eye, inv, 1e4) {
                    Some((_, t1)) => {
                        let p = cam.eye + d * t1;
                        let axis = shell_axis(&self.room, p);
                        let grey = match axis {
                            1 if p.y < self.room.center().y => [110, 100, 90],
                            1 => [200, 200, 200],
                            _ => [170, 170, 160],
                        };
                        (t1, grey, axis)
                    }
                    None => (1e4, [0, 0, 0], 1),
                };
                for ((b, c), carved, r) in &live {
                    if i < r[0] || i > r[1] || j < r[2] || j > r[3] {
                        continue;
                    }
                    if let Some((t0, _)) = b.ray_interval(cam.eye, inv, t) {
                        let hit = cam.eye + d * t0;
                        if t0 > 1e-4 && t0 < t && !(*carved && self.space.is_free(hit.x, hit.z)) {
                            t = t0;
                            colour = *c;
                            normal_axis = entry_axis(b, cam.eye + d * t0);
                        }
                    }
                }
                // d has unit forward component, so t is the depth along the optical axis.
                depth_mm.push((t * 1000.0).round().clamp(0.0, u16::MAX as f32) as u16);
                let shade = [0.75f32, 1.0, 0.88][normal_axis as usize];
                rgb.extend(colour.iter().map(|&v| (v as f32 * shade) as u8));
            }
        }
        Frame { width: w, height: h, depth_mm, rgb }
    }
}

/// Inclusive pixel rectangle `[i0, i1, j0, j1]` covering the projection of a box, or
/// `None` when it projects outside the image.
fn screen_rect(cam: &Camera, b: &Aabb, w: u32, h: u32) -> Option<[u32; 4]> {
    let (mut u0, mut u1, mut v0, mut v1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for k in 0..8 {
        let p = Vec3::new(
            if k & 1 == 0 { b.min.x } else { b.max.x },
            if k & 2 == 0 { b.min.y } else { b.max.y },
            if k & 4 == 0 { b.min.z } else { b.max.z },
        );
        let d = p - cam.eye;
        let zc = d.dot(cam.forward);
        if zc <= 1e-3 {
            return Some([0, w - 1, 0, h - 1]);
        }
        let u = d.dot(cam.right) / (zc * cam.tan_h);
        let v = d.dot(cam.up) / (zc * cam.tan_v);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    if u1 < -1.0 || u0 > 1.0 || v1 < -1.0 || v0 > 1.0 {
        return None;
    }
    // Pixel i covers u in [2i/w - 1, 2(i+1)/w - 1]; rows run top (v = 1) to bottom.
    let px = |u: f32| (((u + 1.0) * 0.5 * w as f32).floor() as i64).clamp(0, w as i64 - 1) as u32;
    let py = |v: f32| (((1.0 - v) * 0.5 * h as f32).floor() as i64).clamp(0, h as i64 - 1) as u32;
    Some([px(u0), px(u1), py(v1), py(v0)])
}

fn shell_axis(room: &Aabb, p: Vec3) -> u8 {
    let dx = (p.x - room.min.x).abs().min((p.x - room.max.x).abs());
    let dy = (p.y - room.min.y).abs().min((p.y - room.max.y).abs());
    let dz = (p.z - room.min.z).abs().min((p.z - room.max.z).abs());
    if dy <= dx && dy <= dz {
        1
    } else if dx <= dz {
        0
    } else {
        2
    }
}

fn entry_axis(b: &Aabb, p: Vec3) -> u8 {
    shell_axis(b, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::freespace::{FreeSpace, LatticeParams};
    use crate::visibility::ViewParams;

    #[test]
    fn screen_rectangles_do_not_change_the_image() {
        for seed in 0..3 {
            let scene = crate::procgen::generate(&Default::default(), seed);
            let space = FreeSpace::build(&scene, &LatticeParams::default());
            let model = VisibilityModel::new(&scene, &space, &ViewParams::default());
            let r = Renderer::new(&scene, &model, &space);
            for k in 0..12u32 {
                let (x, z) = space.position_xz(k * 37 % space.num_positions() as u32);
                let cam = model.camera(x, z, (k * 30) as f32, if k % 3 == 0 { 30.0 } else { 0.0 });
                let fast = r.render(&cam, 48, 40);
                let full = r.render_impl(&cam, 48, 40, false);
                assert_eq!(fast, full, "scene {seed} view {k}");
                assert!(fast.depth_mm.iter().all(|&d| d > 0));
            }
        }
    }
}
