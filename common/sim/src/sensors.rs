//! The env's side of the sensor boundary: what the agent senses at its current pose, as an
//! `essg_agent::Percept`, and the models of its own sensors it knows beforehand.
//!
//! A percept holds the agent's pose (odometry: the lattice position's coordinates and the
//! heading), the step count and budget, the last move's bump flag and distance, the depth
//! frame the cache holds for the visited pose, and the detections of that pose's view: each
//! visible object's class, box, local soft visibility and a track id derived from its layout
//! id, with the relations among them. Nothing of a pose not visited, of the floor plan or
//! of an object not in view goes in (`tests/counterfactual.rs` holds this).

/// The depth sensor of a world (`env::Sensors`) and the detector's track ids (`scene::track_id`).
pub use crate::env::Sensors;
pub use crate::scene::track_id;

use crate::env::{Env, World};
use crate::error::CacheError;
use essg_agent::{CameraModel, DepthImage, Detection, Percept, Pose, Relation, SightModel};

/// The agent's camera in `scene` of `world`.
pub fn camera_model(world: &World, scene: usize) -> CameraModel {
    let s = &world.scenes[scene];
    let (hfov, horizon) = world.sensors.as_ref().map_or((90.0, 0.0), |x| (x.hfov, x.horizon));
    CameraModel { hfov_deg: hfov, horizon_deg: horizon, eye_height: s.eye_height, floor_y: s.floor_y }
}

/// The agent's detector model: the env's soft visibility and the GSSG's aggregation.
pub fn sight_model(world: &World) -> SightModel {
    let g = &world.cfg.graph;
    SightModel {
        tau: g.tau,
        alpha: g.alpha,
        omega: g.omega,
        c_base: g.c_base,
        k_size: g.k_size,
        s_ref: g.s_ref,
        redundancy_control: g.redundancy_control,
        visibility_distance: world.sensors.as_ref().map_or(1.5, |x| x.visibility_distance),
    }
}

/// What `env`'s agent senses at its current pose; `bump` and `travelled` are the last
/// move's (false and 0 at an episode's start).
pub fn percept(env: &Env, bump: bool, travelled: f32) -> Result<Percept, CacheError> {
    let world = env.world();
    let s = &world.scenes[env.scene()];
    let (x, z) = s.space.position_xz(env.position());
    let pose = Pose { x, z, heading_deg: s.space.heading_deg(env.heading()) };
    let depth = match &world.sensors {
        Some(sensors) => {
            let n = sensors.depth.size;
            let mut metres = vec![0f32; (n * n) as usize];
            sensors.depth.read(env.scene(), env.pose(), &mut metres)?;
            DepthImage { width: n, height: n, metres }
        }
        None => DepthImage::default(),
    };
    let (local, edge_ids) = env.lssg();
    let detections = local
        .iter()
        .map(|&(o, v)| {
            let (t, _) = s.objects[o as usize];
            let (min, max) = s.boxes[o as usize];
            Detection { track: s.tracks[o as usize], class: t, min, max, visibility: v }
        })
        .collect();
    let in_view = |o: u32| local.iter().any(|&(l, _)| l as u32 == o);
    let relations = edge_ids
        .iter()
        .map(|&e| s.gt_edges[e as usize])
        .filter(|&(a, b, _)| in_view(a) && in_view(b))
        .map(|(a, b, r)| Relation { a: s.tracks[a as usize], b: s.tracks[b as usize], kind: r as u8 })
        .collect();
    Ok(Percept { pose, step: env.steps(), budget: world.cfg.max_steps, bump, travelled, depth, rgb: Vec::new(), detections, relations })
}
