//! Move-first kinematics on the cached lattice.
//!
//! An action translates along the current heading, then rotates. The translation walks
//! through continuous free space in sub-steps of `substep` metres and stops at the first
//! blocked point; the end point is snapped to the nearest free lattice position (walking
//! back along the path if the rounding lands in an obstacle), and `actual_dist` is the
//! distance really travelled before snapping. This is correct at every heading.
//!
//! [`KinematicsMode::Reference`] reproduces the authors' code for comparison: 0.1 m
//! sub-steps whose positions are rounded to two decimals and looked up in the lattice; off
//! the cardinal headings the rounded point leaves the lattice and the move "collides".

use crate::freespace::{FreeSpace, NO_POSITION};
use crate::geom::heading_xz;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum KinematicsMode {
    /// Continuous translation through free space, snapped to the lattice (this project).
    #[default]
    Continuous,
    /// The reference code's lattice rounding (moves off 0/90/180/270 degrees fail).
    Reference,
}

/// Result of one action's motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    pub pos: u32,
    pub heading: u16,
    /// Distance really travelled, metres.
    pub actual_dist: f32,
    /// The translation stopped before its target because the way was blocked.
    pub blocked: bool,
}

/// Applies a translation of `length` metres along the current heading, then a rotation of
/// `turn` heading steps. `pos` must be a free lattice position.
#[inline]
pub fn apply(space: &FreeSpace, mode: KinematicsMode, substep: f32, pos: u32, heading: u16, length: f32, turn: u16) -> Motion {
    let new_heading = (heading + turn) % space.headings;
    if length <= 0.0 {
        return Motion { pos, heading: new_heading, actual_dist: 0.0, blocked: false };
    }
    let (p, d, blocked) = match mode {
        KinematicsMode::Continuous => translate(space, substep, pos, heading, length),
        KinematicsMode::Reference => translate_reference(space, pos, heading, length),
    };
    Motion { pos: p, heading: new_heading, actual_dist: d, blocked }
}

fn translate(space: &FreeSpace, substep: f32, pos: u32, heading: u16, length: f32) -> (u32, f32, bool) {
    let (x0, z0) = space.position_xz(pos);
    let (dx, dz) = heading_xz(space.heading_deg(heading));
    let n = (length / substep).ceil().max(1.0) as u32;
    let mut travelled = 0.0f32;
    let mut blocked = false;
    // Walk in bitmap units: one multiply-add per sub-step.
    let inv = 1.0 / space.fine_cell;
    let (fi0, fj0) = ((x0 - space.origin.0) * inv, (z0 - space.origin.1) * inv);
    let (di, dj) = (dx * inv, dz * inv);
    for k in 1..=n {
        let t = (k as f32 * substep).min(length);
        if !space.is_free_cell(fi0 + di * t, fj0 + dj * t) {
            blocked = true;
            break;
        }
        travelled = t;
    }
    // Snap the continuous end point; walk back if the rounding lands outside the lattice.
    let mut t = travelled;
    loop {
        let p = space.snap(x0 + dx * t, z0 + dz * t);
        if p != NO_POSITION {
            return (p, travelled, blocked);
        }
        if t <= 0.0 {
            return (pos, travelled, blocked);
        }
        t = (t - substep).max(0.0);
    }
}

fn translate_reference(space: &FreeSpace, pos: u32, heading: u16, length: f32) -> (u32, f32, bool) {
    let step = 0.1f32;
    let (mut x, mut z) = space.position_xz(pos);
    let (dx, dz) = heading_xz(space.heading_deg(heading));
    let n = (length / step).round() as u32;
    let mut cur = pos;
    let mut travelled = 0.0;
    let round2 = |v: f32| (v * 100.0).round() / 100.0;
    for _ in 0..n {
        let (nx, nz) = (round2(x + dx * step), round2(z + dz * step));
        // The reference looks the rounded key up: it exists only on an exact lattice point.
        let (fi, fj) = (nx / space.resolution, nz / space.resolution);
        let (i, j) = (fi.round(), fj.round());
        let exact = (fi - i).abs() < 1e-3 && (fj - j).abs() < 1e-3;
        let p = if exact { space.lattice_lookup(i as i32, j as i32) } else { NO_POSITION };
        if p == NO_POSITION {
            return (cur, travelled, true);
        }
        cur = p;
        x = nx;
        z = nz;
        travelled += step;
    }
    (cur, travelled, false)
}
