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
//!    episode has shown (`frontier::SceneView`: the room's edges seen from in front count 1
//!    per cell, floor and deeper cells `[env.ego] floor_worth` and `deep_worth`, by default 1
//!    and 0.1), over the number of cells of a view's cone;
//! 4. with `[env.ego] walk = true`, the explorer's walk: where no motion's own view gains
//!    anything (each motion's `gain + frontier * worth - collision cost` at most 1e-4, the
//!    explorer's own test), 1 for the motions that the explorer's walk toward the pose of
//!    best gain per distance would take (`policy::walk_target`, `policy::walk_keys`: the
//!    same target and the same ranking, the target chosen afresh each step), 0 elsewhere
//!    and in every other state. Without it a student has nothing to go on where its
//!    surroundings have been seen: the one-step explorer that takes a fixed arbitrary
//!    motion there instead of walking falls from 0.904 to 0.778 held out.
//! 5. with `[env.ego] ahead = true` (and `walk`), the explorer's two-step look-ahead: what
//!    the best second step after the motion adds to the score of its own view
//!    (`policy::lookahead`, over the planners' coarse set of second steps: the second view's
//!    frontier term and gain toward tau, counted as the first's, less its collision cost; at
//!    least 0); 0 when one step is left. The two-step explorer scores a motion
//!    `gain + frontier * worth + 0.8 * ahead - collision cost`: with this input its score
//!    too is a weighting of the motion's inputs, so a student can follow the two-step
//!    teacher (before, it took the teacher's motion in about 0.29 of its states, the
//!    one-step teacher's in 0.50). The walk's test then counts the look-ahead as the
//!    two-step explorer's does.
//!
//! These are the terms the explorer (`policy::Oracle::explorer`) scores motions by, given
//! to the network per motion, so that its length head can weigh them (`net.motion_inputs`)
//! instead of having to compute ray casts and view cones out of a flattened map.

use crate::actions::ActionSpace;
use crate::actions::{Action, MH_LENGTHS, MH_ROTATIONS};
use crate::env::EnvScene;
use crate::plan::coverage::Reach;
use crate::plan::frontier::SceneView;
use crate::plan::policy::{
    look_set, lookahead, view_gain, walk_keys, walk_target, Oracle, ViewMemo, COLLISION_COST, EXPLORER_FRONTIER, LOOKAHEAD, WORTH,
};
use crate::plan::world::EgoEnv;
use std::collections::HashMap;
use std::sync::OnceLock;

/// The per-motion block's layout (in the env core's `[env.ego]` config).
pub use crate::ego_config::{features_per_motion, motion_index, motion_inputs, Extras, MOTIONS, MOTION_FEATURES, MOTION_INPUTS};

/// The longest MH move, metres: the distance's unit.
const LONGEST_MOVE: f32 = 2.0;

/// The cells of a view's cone at the default egocentric settings (90 degrees, 1.5 m, cells
/// of 0.25 m: a quarter disc of radius 6 cells; each heading's count differs a little).
pub const NOMINAL_CONE_CELLS: f32 = std::f32::consts::PI * 36.0 / 4.0;

/// The explorer's score of a motion as a weighting of its `features` inputs
/// (`net.motion_prior`): the gain toward tau, the frontier weight per unseen cell's worth (the
/// input is that worth over the cone's size, so a nominal cone's cells multiply it), the
/// collision cost, with the walk a hundredth of tau for the walk's motions (more than any
/// score in the states where the walk is on, which are at most 1e-4), and with the
/// look-ahead its weight in the two-step score (`policy::LOOKAHEAD`). With four or five
/// inputs this is the one-step explorer's score, with six the two-step explorer's.
pub fn explorer_weights(features: usize) -> Vec<f32> {
    let mut w = vec![-COLLISION_COST, 0.0, 1.0, EXPLORER_FRONTIER * NOMINAL_CONE_CELLS, 0.01, LOOKAHEAD];
    w.truncate(features);
    w.resize(features, 0.0);
    w
}

/// The per-motion inputs of `env`'s current state (`motion_inputs(extras)` values), `reach`
/// the scene's move table for the MH motions.
pub fn motion_features(env: &EgoEnv, reach: &Reach, extras: Extras) -> Vec<f32> {
    motion_terms(env, reach, extras).0
}

/// [`motion_features`], and per motion (rotation-major) the frontier's worth of its end
/// view as the explorer counts it (`Shown::unseen_worth`, before the cone's size divides
/// it), then with `extras.ahead` a second block of the same length, each motion's
/// look-ahead: what an explorer teacher of the same state reads instead of counting them
/// again (`Oracle::act_given`).
pub fn motion_terms(env: &EgoEnv, reach: &Reach, extras: Extras) -> (Vec<f32>, Vec<f32>) {
    let world = env.world();
    let s = &world.scenes[env.scene()];
    let (pos, h) = (env.position(), env.heading());
    let (x0, z0) = s.space.position_xz(pos);
    let view = env.view();
    let shown = &env.memory().shown;
    let g = env.graph();
    let k = features_per_motion(extras);
    let look_ahead = extras.ahead && world.cfg.max_steps.saturating_sub(env.steps()) > 1;
    let mut out = Vec::with_capacity(MOTIONS * k);
    let mut worths = Vec::with_capacity(MOTIONS);
    // Many motions end at the same pose (blocked ones, for one): each pose once.
    let mut ends: HashMap<(u32, u16), (f32, f32, f32)> = HashMap::new();
    let mut best = f32::NEG_INFINITY;
    let mut memo: Option<(ViewMemo, ViewMemo)> = None;
    for a in mh_motions() {
        let (p1, h1, collided) = Oracle::motion(env, s, reach, pos, h, a).expect("a motion, not a Stop");
        let (x1, z1) = s.space.position_xz(p1);
        let covered = ((x1 - x0).powi(2) + (z1 - z0).powi(2)).sqrt() / LONGEST_MOVE;
        let (gain, worth, ahead) = *ends.entry((p1, h1)).or_insert_with(|| {
            let (gain, worth) = (seen_gain(env, s, p1, h1), shown.unseen_worth(view, s, p1, h1));
            let ahead = if look_ahead {
                let (memo, gains) = memo.get_or_insert_with(|| (ViewMemo::new(s), ViewMemo::new(s)));
                let mut frontier = |p, hh| memo.get(s, p, hh, || EXPLORER_FRONTIER * shown.unseen_worth(view, s, p, hh));
                lookahead(env, s, reach, mh_look(), (p1, h1), &mut frontier, gains, |o| g.is_seen(o) && g.is_gt_node(o))
            } else {
                0.0
            };
            (gain, worth, ahead)
        });
        let cone = view.cone_len(h1).max(1) as f32;
        let unseen = worth / cone;
        if (p1, h1) != (pos, h) {
            best = best.max(gain + EXPLORER_FRONTIER * worth + LOOKAHEAD * ahead - if collided { COLLISION_COST } else { 0.0 });
        }
        out.extend([collided as u8 as f32, covered, gain, unseen]);
        worths.push(worth);
        if extras.walk {
            out.push(0.0);
        }
        if extras.ahead {
            out.push(ahead);
        }
    }
    if extras.ahead {
        // The teacher's block of look-aheads: each motion's last input.
        worths.extend((0..MOTIONS).map(|m| out[m * k + k - 1]));
    }
    if extras.walk && best <= WORTH {
        for m in walking(env, s, reach, view) {
            out[m * k + MOTION_FEATURES] = 1.0;
        }
    }
    (out, worths)
}

/// The planners' coarse set of second steps among the MH motions (`policy::look_set`).
fn mh_look() -> &'static [Action] {
    static LOOK: OnceLock<Vec<Action>> = OnceLock::new();
    LOOK.get_or_init(|| look_set(ActionSpace::Mh, &mh_motions().collect::<Vec<_>>()))
}

/// The MH motions without Stop, rotation-major (`rotation * 21 + length`).
fn mh_motions() -> impl Iterator<Item = Action> {
    (0..MH_ROTATIONS as u8).flat_map(|r| (0..MH_LENGTHS as u8).map(move |l| Action::Multi { rotation: r, length: l, stop: false }))
}

/// The motions (rotation-major indices) the explorer's walk would take from `env`'s pose:
/// those of the least key toward the pose of best gain per distance (none when no
/// reachable pose gains anything).
fn walking(env: &EgoEnv, s: &EnvScene, reach: &Reach, view: &SceneView) -> Vec<usize> {
    let motions: Vec<Action> = mh_motions().collect();
    let gain = |p: u32, h: u16| seen_gain(env, s, p, h) + EXPLORER_FRONTIER * env.memory().shown.unseen_worth(view, s, p, h);
    let Some(target) = walk_target(s, reach, env.position(), env.heading(), gain) else { return Vec::new() };
    let Some(keys) = walk_keys(env, s, reach, &motions, target) else { return Vec::new() };
    let Some(least) = keys.iter().map(|k| k.1).min() else { return Vec::new() };
    keys.iter().filter(|k| k.1 == least).filter_map(|k| motion_index(k.0)).collect()
}

/// Visibility gain toward tau of a view from `(p, h)`, over the objects already seen (the
/// look-ahead's `policy::view_gain` for the seen ground-truth nodes).
fn seen_gain(env: &EgoEnv, s: &EnvScene, p: u32, h: u16) -> f32 {
    let g = env.graph();
    view_gain(env, s, (p, h), &|o| g.is_seen(o) && g.is_gt_node(o))
}
