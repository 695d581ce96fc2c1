//! The agent over a synthetic room: depth frames ray cast here against a 4 m x 4 m room
//! (floor, four walls) and one counter, so that what the map and the per-motion inputs
//! should hold is known exactly.

use essg_agent::features::{LENGTHS, MOTION_FEATURES, RISK, ROTATIONS};
use essg_agent::map::OCCUPIED;
use essg_agent::{Agent, AgentConfig, CameraModel, DepthImage, Detection, Layout, Percept, Pose, SightModel};

const EYE: f32 = 1.5;

fn camera() -> CameraModel {
    CameraModel { hfov_deg: 90.0, horizon_deg: 0.0, eye_height: EYE, floor_y: 0.0 }
}

fn sight() -> SightModel {
    SightModel::paper()
}

fn layout(walk: bool) -> Layout {
    Layout {
        map_cells: 11,
        cell: 0.25,
        coarse_cells: 9,
        coarse_cell: 1.0,
        view_distance: 1.5,
        sight: vec![0.5, 1.0],
        clock: 40,
        motions: true,
        walk,
    }
}

/// The counter: x in [1, 2], z in [-2, 2], 0.9 m high (along the room's +x wall).
const COUNTER: ([f32; 3], [f32; 3]) = ([1.0, 0.0, -2.0], [2.0, 0.9, 2.0]);

/// Distance along `d` from `o` to an axis-aligned box, if the ray enters it.
fn hit_box(o: [f32; 3], d: [f32; 3], min: [f32; 3], max: [f32; 3]) -> Option<f32> {
    let (mut t0, mut t1) = (0f32, f32::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-9 {
            if o[k] < min[k] || o[k] > max[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((min[k] - o[k]) / d[k], (max[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 <= t1 && t0 > 1e-4).then_some(t0)
}

/// The z-depth frame of the room from `pose` (n x n pixels).
fn frame(pose: Pose, n: u32) -> DepthImage {
    let cam = camera();
    let (f, r, u) = cam.axes(pose.heading_deg);
    let tan = cam.tan_half_h();
    let o = [pose.x, EYE, pose.z];
    let mut metres = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let uu = (2.0 * (i as f32 + 0.5) / n as f32 - 1.0) * tan;
            let vv = (1.0 - 2.0 * (j as f32 + 0.5) / n as f32) * tan;
            let d = [f[0] + r[0] * uu + u[0] * vv, f[1] + r[1] * uu + u[1] * vv, f[2] + r[2] * uu + u[2] * vv];
            // Inside the room shell: the exit through the walls, floor or ceiling.
            let mut t = f32::INFINITY;
            for k in 0..3 {
                let (lo, hi) = if k == 1 { (0.0, 2.5) } else { (-2.0, 2.0) };
                if d[k] > 1e-9 {
                    t = t.min((hi - o[k]) / d[k]);
                } else if d[k] < -1e-9 {
                    t = t.min((lo - o[k]) / d[k]);
                }
            }
            if let Some(c) = hit_box(o, d, COUNTER.0, COUNTER.1) {
                t = t.min(c);
            }
            metres.push(t);
        }
    }
    DepthImage { width: n, height: n, metres }
}

fn percept(pose: Pose, step: u32, detections: Vec<Detection>) -> Percept {
    Percept { pose, step, budget: 40, depth: frame(pose, 32), detections, ..Percept::default() }
}

fn agent(walk: bool) -> Agent {
    Agent::new(AgentConfig { grid_step: 0.25, ..AgentConfig::default() }, camera(), sight(), layout(walk))
}

/// The per-motion block of the agent's inputs.
fn motions(a: &Agent) -> Vec<f32> {
    let f = a.features();
    assert_eq!(f.len(), a.layout.len());
    f[f.len() - a.layout.motion_len()..].to_vec()
}

#[test]
fn the_map_holds_the_counter_and_the_floor_in_front_of_it() {
    let mut a = agent(false);
    // At the room's centre looking at the counter (+x).
    a.observe(&percept(Pose { x: 0.0, z: 0.0, heading_deg: 90.0 }, 0, Vec::new()));
    let g = &a.grid;
    assert_eq!(g.at(1.05, 0.0), OCCUPIED, "the counter's front");
    let top = (11..19).filter(|&k| g.at(k as f32 * 0.1, 0.05) == OCCUPIED).count();
    assert!(top >= 2, "its top, seen from above: {top} cells");
    // The floor before it lies below the field of view (within about 1.2 m): likely free.
    assert_eq!(g.at(0.9, 0.5), essg_agent::map::LIKELY_FREE, "the floor before it");
    assert_eq!(g.at(-1.0, 0.0), essg_agent::map::UNKNOWN, "behind the agent");
}

#[test]
fn moves_into_the_counter_are_predicted_to_collide_and_moves_along_seen_floor_not() {
    let mut a = agent(false);
    a.observe(&percept(Pose { x: -0.5, z: 0.0, heading_deg: 90.0 }, 0, Vec::new()));
    let m = motions(&a);
    let per = a.layout.per_motion();
    assert_eq!(per, MOTION_FEATURES);
    let input = |r: usize, l: usize, k: usize| m[(r * LENGTHS + l) * per + k];
    // The counter is 1.5 m ahead: a 0.5 m move is free or a risk, a 2 m one collides,
    // stopping about the clearance before the counter.
    assert!(input(0, 5, 0) <= RISK, "0.5 m ahead: {}", input(0, 5, 0));
    assert_eq!(input(0, 20, 0), 1.0, "2 m ahead runs into the counter");
    let covered = input(0, 20, 1) * 2.0;
    assert!((1.0..=1.35).contains(&covered), "covers {covered} m of 2");
    // The rotation does not change the translation (moves go first, then turn).
    for r in 0..ROTATIONS {
        assert_eq!(input(r, 20, 0), input(0, 20, 0));
        assert_eq!(input(r, 20, 1), input(0, 20, 1));
    }
    // Turning around shows unknown space: worth more than looking at the counter again.
    assert!(input(12, 0, 3) > input(0, 0, 3), "behind {} vs ahead {}", input(12, 0, 3), input(0, 0, 3));
}

#[test]
fn a_detected_object_below_tau_is_worth_approaching_and_not_from_where_it_was_seen() {
    let mut a = agent(false);
    // A mug on the counter 1.15 m ahead, seen poorly.
    let mug = Detection { track: 9, class: 3, min: [1.1, 0.9, -0.05], max: [1.2, 1.0, 0.05], visibility: 0.3 };
    a.observe(&percept(Pose { x: 0.0, z: 0.0, heading_deg: 90.0 }, 0, vec![mug]));
    assert_eq!(a.memory.tracks.len(), 1);
    let m = motions(&a);
    let per = a.layout.per_motion();
    let gain = |r: usize, l: usize| m[(r * LENGTHS + l) * per + 2];
    assert_eq!(gain(0, 0), 0.0, "the position it was seen from adds nothing (redundancy)");
    assert!(gain(0, 5) > 0.3, "0.5 m closer, facing it: {}", gain(0, 5));
    assert_eq!(gain(12, 5), 0.0, "0.5 m closer, turned away");
    // The deficit channel marks it on the fine map, ahead of the agent.
    let f = a.features();
    let n = 11;
    let deficit: f32 = f[3 * n * n..4 * n * n].iter().sum();
    assert!((deficit - 0.5).abs() < 1e-5, "tau - g = 0.5 on the map: {deficit}");
}

#[test]
fn the_walk_leads_away_from_what_has_been_shown() {
    let mut a = agent(true);
    // Look all around from near the counter: its front gets shown, the far side of the
    // room stays beyond the view distance.
    for (step, h) in [90.0, 180.0, 270.0, 0.0, 90.0].into_iter().enumerate() {
        a.observe(&percept(Pose { x: 0.75, z: 0.0, heading_deg: h }, step as u32, Vec::new()));
    }
    let m = motions(&a);
    let per = a.layout.per_motion();
    let walk: Vec<usize> = (0..ROTATIONS * LENGTHS).filter(|&k| m[k * per + MOTION_FEATURES] == 1.0).collect();
    // Where the walk is on, it marks one motion; it never marks the staying motion.
    assert!(walk.len() <= 1, "{walk:?}");
    assert!(!walk.contains(&0));
    // The greedy explorer over its own inputs moves or turns, never stays.
    let (r, l) = a.greedy().unwrap();
    assert!(r != 0 || l != 0);
}

#[test]
fn a_new_episode_forgets_the_last() {
    let mut a = agent(true);
    let mug = Detection { track: 9, class: 3, min: [1.1, 0.9, -0.05], max: [1.2, 1.0, 0.05], visibility: 0.3 };
    a.observe(&percept(Pose { x: 0.0, z: 0.0, heading_deg: 90.0 }, 0, vec![mug]));
    a.observe(&percept(Pose { x: 0.25, z: 0.0, heading_deg: 90.0 }, 1, vec![mug]));
    assert!(a.memory.tracks[0].g > 0.3);
    let before = a.features();
    a.observe(&percept(Pose { x: -1.0, z: -1.0, heading_deg: 0.0 }, 0, Vec::new()));
    assert!(a.memory.tracks.is_empty());
    let fresh = {
        let mut b = agent(true);
        b.observe(&percept(Pose { x: -1.0, z: -1.0, heading_deg: 0.0 }, 0, Vec::new()));
        b.features()
    };
    assert_eq!(a.features(), fresh, "the same inputs as an agent that never saw the last episode");
    assert_ne!(before, fresh);
}

/// The boundary by construction: the agent's crate depends on no crate of the workspace (so
/// neither on `essg-sim`, its cache, floor plans nor move tables; `essg-sim` depends on it,
/// and Cargo refuses the cycle the other way).
#[test]
fn the_agent_depends_on_no_workspace_crate() {
    let manifest = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")).unwrap();
    let deps = manifest.split("[dependencies]").nth(1).expect("a [dependencies] table");
    let deps = deps.split("\n[").next().unwrap();
    let named: Vec<&str> =
        deps.lines().filter_map(|l| l.split(['.', '=', ' ']).next()).filter(|n| !n.is_empty() && !n.starts_with('#')).collect();
    assert!(!named.is_empty());
    assert!(named.iter().all(|n| !n.starts_with("essg")), "essg-agent depends on {named:?}");
}
