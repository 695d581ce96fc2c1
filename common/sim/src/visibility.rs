//! Which objects a camera pose sees, the way the simulator decides it.
//!
//! AI2-THOR marks an object visible when an unobstructed ray from the camera reaches at
//! least one of a few visibility points spread over the object, inside the frustum and
//! within the visibility distance. This module reproduces that on the layout's boxes:
//!
//! - visibility points: a small grid over each box's surface (corners, edges, faces, inset
//!   slightly), denser on large boxes; drawers and stove knobs only on their front face,
//!   the face that looks into free space, and only from in front of it;
//! - occluders: boxes are bounds, not shapes, so they are turned into occlusion proxies:
//!   the floor, windows, blinds and curtains do not occlude; tables, stools, chairs and
//!   shelving units are open frames and occlude only with their top slab; a box that holds
//!   reachable cells (the agent stands inside it) is carved away; a box never occludes
//!   objects it (mostly) contains, nor its own receptacles or contents;
//! - closed containers (closed openable receptacles such as the fridge, cabinets,
//!   drawers, the microwave) hide what they hold; open receptacles do not;
//! - the visibility distance is measured on the floor plane by default: against the
//!   simulator's labels that gives recall 0.82 where the 3-D distance gives 0.71 at the same
//!   precision (the floor, 1.58 m below the camera, is reported visible).
//!
//! Its agreement with the simulator's own labels is measured by `essg-cache check-visibility`
//! and held by a test.

use crate::camera::Camera;
use crate::error::ConfigError;
use crate::freespace::FreeSpace;
use crate::geom::{inverse_dir, Aabb, Vec3};
use crate::scene::Scene;
use serde::{Deserialize, Serialize};

/// Camera and visibility parameters of a cache.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewParams {
    /// Horizontal field of view in degrees (the simulator's default is 90).
    pub hfov: f32,
    /// Objects farther than this from the camera are not visible (simulator default 1.5 m).
    pub visibility_distance: f32,
    /// Camera pitch of the cached views (0 = level).
    pub horizon: f32,
    /// Spacing of the visibility points on large boxes.
    pub point_spacing: f32,
    /// Thickness of the occluding top slab of open-frame furniture.
    pub frame_slab: f32,
    /// How the visibility distance is measured from the camera: on the floor plane
    /// (`horizontal`, which agrees best with the simulator's labels) or in 3-D.
    pub distance_metric: DistanceMetric,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DistanceMetric {
    #[default]
    Horizontal,
    Euclidean,
}

impl Default for ViewParams {
    fn default() -> Self {
        ViewParams {
            hfov: 90.0,
            visibility_distance: 1.5,
            horizon: 0.0,
            point_spacing: 0.4,
            frame_slab: 0.05,
            distance_metric: DistanceMetric::Horizontal,
        }
    }
}

impl ViewParams {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |k: &str, r: &str| Err(ConfigError::invalid(k, r));
        if !(self.hfov > 10.0 && self.hfov < 170.0) {
            return bad("view.hfov", "must be between 10 and 170 degrees");
        }
        if !(self.visibility_distance > 0.1 && self.visibility_distance <= 50.0) {
            return bad("view.visibility_distance", "must be between 0.1 and 50 metres");
        }
        if !(self.horizon > -90.0 && self.horizon < 90.0) {
            return bad("view.horizon", "must be between -90 and 90 degrees");
        }
        if !(self.point_spacing >= 0.05 && self.point_spacing <= 2.0) {
            return bad("view.point_spacing", "must be between 0.05 and 2 metres");
        }
        if !(self.frame_slab > 0.0 && self.frame_slab <= 0.5) {
            return bad("view.frame_slab", "must be between 0 and 0.5 metres");
        }
        Ok(())
    }
}

const NON_OCCLUDING: &[&str] = &["Floor", "Window", "Blinds", "Curtains", "ShowerGlass", "ShowerCurtain"];
const OPEN_FRAMES: &[&str] =
    &["DiningTable", "CoffeeTable", "SideTable", "Desk", "Stool", "Chair", "ArmChair", "ShelvingUnit", "Shelf", "TVStand", "Ottoman"];
const FRONT_ONLY: &[&str] = &["Drawer", "StoveKnob"];
const CONTAINERS: &[&str] = &["Fridge", "Cabinet", "Drawer", "Microwave", "Safe", "Box", "Dresser", "LaundryHamper"];

/// A visible object of a view and its camera distance (to the box centre).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sighting {
    pub object: u32,
    pub distance: f32,
}

struct ObjGeom {
    points: Vec<Vec3>,
    /// For front-only objects: the front face plane as (axis 0=x/2=z, sign, coordinate).
    front: Option<(u8, f32, f32)>,
    /// Objects whose boxes must not occlude this one (itself, receptacles, contents, containers).
    exempt: Vec<u32>,
    hidden: bool,
    center: Vec3,
    /// Closest-point test box for the distance cull.
    bbox: Aabb,
}

/// Per-scene precomputed visibility geometry.
pub struct VisibilityModel {
    objs: Vec<ObjGeom>,
    occluders: Vec<(u32, Aabb)>,
    params: ViewParams,
    camera_y: f32,
}

impl VisibilityModel {
    pub fn new(scene: &Scene, space: &FreeSpace, params: &ViewParams) -> VisibilityModel {
        let n = scene.objects.len();
        // Ancestors (transitive parents) and children lists.
        let mut children: Vec<Vec<u32>> = vec![Vec::new(); n];
        for (i, o) in scene.objects.iter().enumerate() {
            for &p in &o.parents {
                children[p as usize].push(i as u32);
            }
        }
        let ancestors = |i: usize| {
            let mut out: Vec<u32> = Vec::new();
            let mut stack: Vec<u32> = scene.objects[i].parents.clone();
            while let Some(p) = stack.pop() {
                if !out.contains(&p) && p as usize != i {
                    out.push(p);
                    stack.extend(scene.objects[p as usize].parents.iter().copied());
                }
            }
            out
        };
        let carved = |b: &Aabb| scene.reachable.iter().any(|&(x, z)| b.contains_xz(x, z)) && b.min.y <= scene.floor_y + 0.25;
        let mut objs = Vec::with_capacity(n);
        let mut occluders = Vec::new();
        for (i, o) in scene.objects.iter().enumerate() {
            let b = o.bbox;
            let occluder = if o.kind.is_any(NON_OCCLUDING) || carved(&b) {
                None
            } else if o.kind.is_any(OPEN_FRAMES) {
                let mut slab = b;
                slab.min.y = (b.max.y - params.frame_slab).max(b.min.y);
                Some(slab)
            } else {
                Some(b)
            };
            if let Some(a) = occluder {
                occluders.push((i as u32, a));
            }
            let anc = ancestors(i);
            let mut exempt = vec![i as u32];
            exempt.extend(anc.iter().copied());
            exempt.extend(children[i].iter().copied());
            // Boxes that (mostly) contain this one, and boxes this one (mostly) contains.
            let vol = b.volume().max(1e-9);
            for (j, q) in scene.objects.iter().enumerate() {
                if j != i {
                    let ov = b.overlap_volume(&q.bbox);
                    if ov >= 0.6 * vol || ov >= 0.6 * q.bbox.volume().max(1e-9) {
                        exempt.push(j as u32);
                    }
                }
            }
            exempt.sort_unstable();
            exempt.dedup();
            // Hidden inside a closed container: by receptacle links, or (for small
            // pickupable objects) by lying inside the container's box.
            let closed = |c: &crate::scene::SceneObject| c.openable && !c.is_open && c.kind.is_any(CONTAINERS);
            let hidden = anc.iter().any(|&a| closed(&scene.objects[a as usize]))
                || (o.pickupable
                    && scene
                        .objects
                        .iter()
                        .enumerate()
                        .any(|(j, q)| j != i && closed(q) && q.bbox.volume() > vol && b.overlap_volume(&q.bbox) >= 0.8 * vol));
            let front = if o.kind.is_any(FRONT_ONLY) { front_face(&b, space) } else { None };
            let points = surface_points(&b, params.point_spacing, front);
            objs.push(ObjGeom { points, front, exempt, hidden, center: b.center(), bbox: b });
        }
        VisibilityModel { objs, occluders, params: params.clone(), camera_y: scene.camera_y() }
    }

    pub fn params(&self) -> &ViewParams {
        &self.params
    }

    /// The camera of an agent pose with the model's field of view (square image).
    pub fn camera(&self, x: f32, z: f32, heading: f32, horizon: f32) -> Camera {
        Camera::new(x, self.camera_y, z, heading, horizon, self.params.hfov, 1.0)
    }

    /// Objects visible from `cam`, in object order, with their camera distances.
    pub fn visible(&self, cam: &Camera) -> Vec<Sighting> {
        let maxd = self.params.visibility_distance;
        let horizontal = self.params.distance_metric == DistanceMetric::Horizontal;
        let mut out = Vec::new();
        for (i, g) in self.objs.iter().enumerate() {
            let cull = if horizontal { box_distance_xz(&g.bbox, cam.eye) } else { box_distance(&g.bbox, cam.eye) };
            if g.hidden || cull > maxd {
                continue;
            }
            if let Some((axis, sign, plane)) = g.front {
                let e = if axis == 0 { cam.eye.x } else { cam.eye.z };
                if (e - plane) * sign <= 0.0 {
                    continue;
                }
            }
            let seen = g.points.iter().any(|&p| {
                let d = p - cam.eye;
                let dist = if horizontal { (d.x * d.x + d.z * d.z).sqrt() } else { d.norm() };
                dist <= maxd && cam.in_view(p).is_some() && !self.blocked(cam.eye, d, &g.exempt)
            });
            if seen {
                out.push(Sighting { object: i as u32, distance: (g.center - cam.eye).norm() });
            }
        }
        out
    }

    /// Whether the segment `eye .. eye + d` is blocked by an occluder not in `exempt`.
    fn blocked(&self, eye: Vec3, d: Vec3, exempt: &[u32]) -> bool {
        let inv = inverse_dir(d);
        self.occluders.iter().any(|(j, b)| {
            if exempt.binary_search(j).is_ok() || b.contains(eye) {
                return false;
            }
            matches!(b.ray_interval(eye, inv, 0.999), Some((t0, _)) if t0 > 1e-4)
        })
    }

    /// Occlusion proxies, for the renderer.
    pub fn occluders(&self) -> &[(u32, Aabb)] {
        &self.occluders
    }
}

/// Distance on the floor plane from a point to a box's footprint (0 above or below it).
pub fn box_distance_xz(b: &Aabb, p: Vec3) -> f32 {
    let dx = (b.min.x - p.x).max(0.0).max(p.x - b.max.x);
    let dz = (b.min.z - p.z).max(0.0).max(p.z - b.max.z);
    (dx * dx + dz * dz).sqrt()
}

/// Euclidean distance from a point to a box (0 inside).
pub fn box_distance(b: &Aabb, p: Vec3) -> f32 {
    let dx = (b.min.x - p.x).max(0.0).max(p.x - b.max.x);
    let dy = (b.min.y - p.y).max(0.0).max(p.y - b.max.y);
    let dz = (b.min.z - p.z).max(0.0).max(p.z - b.max.z);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// The horizontal face of `b` that looks into free space the farthest, as (axis, sign, plane).
fn front_face(b: &Aabb, space: &FreeSpace) -> Option<(u8, f32, f32)> {
    let c = b.center();
    let mut best: Option<((u8, f32, f32), f32)> = None;
    for (axis, sign) in [(0u8, 1.0f32), (0, -1.0), (2, 1.0), (2, -1.0)] {
        let plane = match (axis, sign > 0.0) {
            (0, true) => b.max.x,
            (0, false) => b.min.x,
            (_, true) => b.max.z,
            (_, false) => b.min.z,
        };
        // Free run in front of the face, probed up to 1 m.
        let mut run = 0.0;
        let mut t = 0.1;
        while t <= 1.0 {
            let (x, z) = if axis == 0 { (plane + sign * t, c.z) } else { (c.x, plane + sign * t) };
            if !space.is_free(x, z) {
                break;
            }
            run = t;
            t += 0.1;
        }
        if run > 0.0 && best.is_none_or(|(_, r)| run > r) {
            best = Some(((axis, sign, plane), run));
        }
    }
    best.map(|(f, _)| f)
}

/// Visibility points on the surface of `b`: a grid of `ceil(size / spacing) + 1` samples
/// per axis (at least 2), inset by 10 % of the size, keeping points on the box's shell.
/// With a front face, only the points on that face.
fn surface_points(b: &Aabb, spacing: f32, front: Option<(u8, f32, f32)>) -> Vec<Vec3> {
    let s = b.size();
    let axis_samples = |lo: f32, len: f32| -> Vec<f32> {
        let inset = (0.1 * len).min(0.05);
        let n = ((len / spacing).ceil() as usize + 1).clamp(2, 9);
        (0..n).map(|k| lo + inset + (len - 2.0 * inset) * k as f32 / (n - 1) as f32).collect()
    };
    let xs = axis_samples(b.min.x, s.x);
    let ys = axis_samples(b.min.y, s.y);
    let zs = axis_samples(b.min.z, s.z);
    let mut pts = vec![b.center()];
    for (a, &x) in xs.iter().enumerate() {
        for (c, &y) in ys.iter().enumerate() {
            for (e, &z) in zs.iter().enumerate() {
                let on_x = a == 0 || a == xs.len() - 1;
                let on_y = c == 0 || c == ys.len() - 1;
                let on_z = e == 0 || e == zs.len() - 1;
                let keep = match front {
                    Some((0, sign, _)) => (sign > 0.0 && a == xs.len() - 1) || (sign < 0.0 && a == 0),
                    Some((_, sign, _)) => (sign > 0.0 && e == zs.len() - 1) || (sign < 0.0 && e == 0),
                    None => on_x || on_y || on_z,
                };
                if keep {
                    pts.push(Vec3::new(x, y, z));
                }
            }
        }
    }
    if front.is_some() {
        pts.remove(0);
    }
    pts
}
