//! What the sensors give the agent at one step ([`Percept`]), and the fixed models of its
//! own sensors that it knows before the first step: the camera's intrinsics and mounting
//! ([`CameraModel`]) and its detector's visibility model and aggregation ([`SightModel`]).
//! Nothing else about the scene reaches the agent.

use serde::{Deserialize, Serialize};

/// The agent's own pose: floor position (metres, world frame of odometry) and heading
/// (degrees; 0 looks along +z, 90 along +x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub x: f32,
    pub z: f32,
    pub heading_deg: f32,
}

/// Unit vector of a heading in degrees on the floor plane `(x, z)`.
pub fn heading_xz(deg: f32) -> (f32, f32) {
    let r = deg.to_radians();
    (r.sin(), r.cos())
}

/// A depth frame: distance along the optical axis in metres, row-major, row 0 at the top.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

/// One object the detector found in this view.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// The detector's track id: the same object keeps it from view to view.
    pub track: u64,
    /// Object class (the vocabulary's type id).
    pub class: u16,
    /// Axis-aligned 3-D box, world frame, metres.
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Soft visibility of the object in this view, in [0, 1] (what the LSSG node carries).
    pub visibility: f32,
}

/// A relation between two detections of the same view (an LSSG edge).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Relation {
    pub a: u64,
    pub b: u64,
    pub kind: u8,
}

/// Everything the agent senses at one step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percept {
    pub pose: Pose,
    /// Steps taken so far in the episode, and the episode's budget.
    pub step: u32,
    pub budget: u32,
    /// Whether the last move stopped against something (the bump sensor).
    pub bump: bool,
    /// Distance the last move really covered, metres (odometry).
    pub travelled: f32,
    pub depth: DepthImage,
    /// RGB bytes of the view (row-major), empty where the agent has no colour camera.
    #[serde(with = "serde_bytes")]
    pub rgb: Vec<u8>,
    pub detections: Vec<Detection>,
    pub relations: Vec<Relation>,
}

/// The camera's intrinsics and mounting: what a robot knows of its own camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Horizontal field of view, degrees.
    pub hfov_deg: f32,
    /// Pitch, degrees (positive looks down).
    pub horizon_deg: f32,
    /// Height of the camera above the floor, metres.
    pub eye_height: f32,
    /// World height of the floor (the frame of the detections' boxes).
    pub floor_y: f32,
}

impl CameraModel {
    /// Forward, right and up vectors (x, y, z) of the camera at `heading_deg`.
    pub fn axes(&self, heading_deg: f32) -> ([f32; 3], [f32; 3], [f32; 3]) {
        let (sx, cz) = heading_xz(heading_deg);
        let p = self.horizon_deg.to_radians();
        let f = [sx * p.cos(), -p.sin(), cz * p.cos()];
        let r = [cz, 0.0, -sx];
        // up = forward x right: row 0 of a frame looks up.
        let u = [f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]];
        (f, r, u)
    }

    /// tan of half the horizontal field of view.
    pub fn tan_half_h(&self) -> f32 {
        (self.hfov_deg.to_radians() / 2.0).tan()
    }
}

/// The detector's visibility model and the GSSG's aggregation (the paper's): known to the
/// agent as part of its own perception, not of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SightModel {
    /// Discovery threshold of the global visibility.
    pub tau: f32,
    /// Factor on a local visibility in the global update.
    pub alpha: f32,
    /// Soft visibility `1 / (1 + exp(omega (d - (c_base + k_size (s - s_ref)))))`.
    pub omega: f32,
    pub c_base: f32,
    pub k_size: f32,
    pub s_ref: f32,
    /// A second sighting from a position already seen from adds nothing.
    pub redundancy_control: bool,
    /// How far the detector reaches, metres on the floor plane.
    pub visibility_distance: f32,
}

impl SightModel {
    /// The paper's model: tau 0.8, alpha 1, omega 1, c_base 3.5, k_size 1.5, s_ref 0.5, with
    /// redundancy control, 1.5 m (the env's `[env.graph]` defaults).
    pub fn paper() -> SightModel {
        SightModel {
            tau: 0.8,
            alpha: 1.0,
            omega: 1.0,
            c_base: 3.5,
            k_size: 1.5,
            s_ref: 0.5,
            redundancy_control: true,
            visibility_distance: 1.5,
        }
    }

    /// The soft visibility of an object of largest side `s_max` at camera distance `d`.
    pub fn soft_visibility(&self, d: f32, s_max: f32) -> f32 {
        let c = self.c_base + self.k_size * (s_max - self.s_ref);
        1.0 / (1.0 + (self.omega * (d - c)).exp())
    }

    /// The global visibility after one more sighting of local visibility `l` (`seen`:
    /// whether the object was sighted before; a first sighting sets it to `l`).
    pub fn aggregate(&self, g: f32, seen: bool, l: f32) -> f32 {
        if seen {
            1.0 - (1.0 - g) * (1.0 - self.alpha * l)
        } else {
            l
        }
    }
}
