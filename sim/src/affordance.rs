//! Per-motion inputs (an option beyond the paper, `[env.ego] motions = true`): for each of
//! the 504 MH motions (rotation-major, `rotation * 21 + length`), what the agent would get
//! by taking it, from what it has itself seen and the scene's kinematics:
//! 0. whether the motion collides (the move table: the kinematics walked once per pose);
//! 1. the distance it really covers, in units of the longest move (2 m);
//! 2. the visibility gain toward tau, from its end pose, of the scene-graph nodes already
//!    seen (the explorer's gain: no object it has not seen counts, and a position an object
//!    was already observed from adds nothing under redundancy control; the nodes are those
//!    the map's deficit channel shows);
//! 3. the frontier: the worth of what the end pose's view would show that no view of the
//!    episode has shown (`frontier::SceneView`: floor and the room's edges seen from in front
//!    count 1 per cell, deeper cells 0.1), over the number of cells of a view's cone.
//!
//! These are the terms the explorer (`policy::Oracle::explorer`) scores motions by, given
//! to the network per motion, so that its length head can weigh them (`net.motion_inputs`)
//! instead of having to compute ray casts and view cones out of a flattened map.

use crate::actions::{Action, MH_LENGTHS, MH_ROTATIONS};
use crate::coverage::Reach;
use crate::env::{Env, EnvScene};
use crate::frontier::SceneView;
use crate::policy::Oracle;
use std::collections::HashMap;

/// Inputs per motion.
pub const MOTION_FEATURES: usize = 4;
/// Length of a step's per-motion block.
pub const MOTION_INPUTS: usize = MH_ROTATIONS * MH_LENGTHS * MOTION_FEATURES;
/// The longest MH move, metres: the distance's unit.
const LONGEST_MOVE: f32 = 2.0;

/// The per-motion inputs of `env`'s current state (`MOTION_INPUTS` values), `reach` the
/// scene's move table for the MH motions.
pub fn motion_features(env: &Env, reach: &Reach) -> Vec<f32> {
    let world = env.world();
    let s = &world.scenes[env.scene()];
    let (pos, h) = (env.position(), env.heading());
    let (x0, z0) = s.space.position_xz(pos);
    let view = &world.views[env.scene()];
    let mut out = Vec::with_capacity(MOTION_INPUTS);
    // Many motions end at the same pose (blocked ones, for one): each pose once.
    let mut ends: HashMap<(u32, u16), (f32, f32)> = HashMap::new();
    for r in 0..MH_ROTATIONS as u8 {
        for l in 0..MH_LENGTHS as u8 {
            let a = Action::Multi { rotation: r, length: l, stop: false };
            let (p1, h1, collided) = Oracle::motion(env, s, reach, pos, h, a).expect("a motion, not a Stop");
            let (x1, z1) = s.space.position_xz(p1);
            let covered = ((x1 - x0).powi(2) + (z1 - z0).powi(2)).sqrt() / LONGEST_MOVE;
            let (gain, unseen) = *ends.entry((p1, h1)).or_insert_with(|| (seen_gain(env, s, p1, h1), unseen_worth(env, s, view, p1, h1)));
            out.extend([collided as u8 as f32, covered, gain, unseen]);
        }
    }
    out
}

/// Visibility gain toward tau of a view from `(p, h)`, over the objects already seen.
fn seen_gain(env: &Env, s: &EnvScene, p: u32, h: u16) -> f32 {
    let cfg = &env.world().cfg.graph;
    let g = env.graph();
    let mut gain = 0.0;
    for &(o, l) in s.local(s.pose(p, h)) {
        let o = o as u32;
        if !g.is_seen(o) || !g.is_gt_node(o) || (cfg.redundancy_control && g.was_observed(o, p)) {
            continue;
        }
        let cur = g.g[o as usize];
        let new = cfg.aggregate(cur, l);
        gain += new.min(cfg.tau) - cur.min(cfg.tau);
    }
    gain
}

/// The worth of what the view from `(p, h)` shows that the episode has not been shown, over
/// the size of the view's cone (at most 1).
fn unseen_worth(env: &Env, s: &EnvScene, view: &SceneView, p: u32, h: u16) -> f32 {
    env.ego_memory().shown.unseen_worth(view, s, p, h) / view.cone_len(h).max(1) as f32
}
