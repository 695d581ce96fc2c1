//! Per-motion inputs (an option beyond the paper, `[env.ego] motions = true`): for each of
//! the 504 MH motions (rotation-major, `rotation * 21 + length`), what the agent would get
//! by taking it, from what it has itself seen and the scene's kinematics:
//! 0. whether the motion collides (the move table: the kinematics walked once per pose);
//! 1. the distance it really covers, in units of the longest move (2 m);
//! 2. the visibility gain toward tau, from its end pose, of the scene-graph nodes already
//!    seen (the explorer's gain: no object it has not seen counts, and a position an object
//!    was already observed from adds nothing under redundancy control; the nodes are those
//!    the map's deficit channel shows);
//! 3. the fraction of the end pose's view (the egocentric map's 90-degree cone of
//!    `view_distance`) not yet seen: the frontier.
//!
//! These are the terms the explorer (`policy::Oracle::explorer`) scores motions by, given
//! to the network per motion, so that its length head can weigh them (`net.motion_inputs`)
//! instead of having to compute ray casts and view cones out of a flattened map.

use crate::actions::{Action, MH_LENGTHS, MH_ROTATIONS};
use crate::coverage::Reach;
use crate::ego::{cell_key, in_view};
use crate::env::{Env, EnvScene};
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
    let cones = view_cones(s, world.cfg.ego.cell, world.cfg.ego.view_distance);
    let mut out = Vec::with_capacity(MOTION_INPUTS);
    // Many motions end at the same pose (blocked ones, for one): each pose once.
    let mut ends: HashMap<(u32, u16), (f32, f32)> = HashMap::new();
    for r in 0..MH_ROTATIONS as u8 {
        for l in 0..MH_LENGTHS as u8 {
            let a = Action::Multi { rotation: r, length: l, stop: false };
            let (p1, h1, collided) = Oracle::motion(env, s, reach, pos, h, a).expect("a motion, not a Stop");
            let (x1, z1) = s.space.position_xz(p1);
            let covered = ((x1 - x0).powi(2) + (z1 - z0).powi(2)).sqrt() / LONGEST_MOVE;
            let (gain, unseen) = *ends.entry((p1, h1)).or_insert_with(|| (seen_gain(env, s, p1, h1), unseen_fraction(env, s, &cones, p1, h1)));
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
        let new = 1.0 - (1.0 - cur) * (1.0 - cfg.alpha * l);
        gain += new.min(cfg.tau) - cur.min(cfg.tau);
    }
    gain
}

/// Per heading of the scene: the cell offsets a view from a cell's centre covers (the
/// explorer's frontier uses the same cones).
pub(crate) fn view_cones(s: &EnvScene, cell: f32, view: f32) -> Vec<Vec<(i32, i32)>> {
    let r = (view / cell).ceil() as i32;
    (0..s.space.headings)
        .map(|h| {
            let deg = s.space.heading_deg(h);
            let mut v = Vec::new();
            for di in -r..=r {
                for dj in -r..=r {
                    if in_view(deg, di as f32 * cell, dj as f32 * cell, view) {
                        v.push((di, dj));
                    }
                }
            }
            v
        })
        .collect()
}

/// The fraction of the view from `(p, h)` the episode has not seen yet.
fn unseen_fraction(env: &Env, s: &EnvScene, cones: &[Vec<(i32, i32)>], p: u32, h: u16) -> f32 {
    let cell = env.world().cfg.ego.cell;
    let (x, z) = s.space.position_xz(p);
    let (i, j) = cell_key(cell, x, z);
    let cone = &cones[h as usize];
    let mem = env.ego_memory();
    let unseen = cone.iter().filter(|&&(di, dj)| !mem.is_seen((i + di, j + dj))).count();
    unseen as f32 / cone.len().max(1) as f32
}
