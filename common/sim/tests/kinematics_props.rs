//! Property tests of the move-first kinematics and regression tests of the reference
//! switch (the authors' lattice rounding that collides off the cardinal headings).

use crate::support;

use essg_sim::freespace::{FreeSpace, LatticeParams};
use essg_sim::geom::{Aabb, Vec3};
use essg_sim::kinematics::{apply, KinematicsMode};
use essg_sim::scene::{Scene, SceneLabels, SceneObject};
use essg_sim::vocab::ObjectType;
use proptest::prelude::*;
use std::sync::OnceLock;

/// An empty 6 m x 6 m room: reachable cells every 0.25 m inside [-2.5, 2.5].
fn open_room() -> Scene {
    let mut reachable = Vec::new();
    for i in -10..=10 {
        for j in -10..=10 {
            reachable.push((i as f32 * 0.25, j as f32 * 0.25));
        }
    }
    Scene {
        name: "OpenRoom".into(),
        grid_size: 0.25,
        bounds: Aabb::from_center_size(Vec3::new(0.0, 1.25, 0.0), Vec3::new(6.0, 2.5, 6.0)),
        floor_y: 0.0,
        agent_y: 0.9,
        objects: vec![SceneObject {
            id: "Floor|0".into(),
            kind: ObjectType::from_name("Floor").unwrap(),
            bbox: Aabb::from_center_size(Vec3::new(0.0, -0.05, 0.0), Vec3::new(6.0, 0.1, 6.0)),
            parents: vec![],
            pickupable: false,
            receptacle: true,
            openable: false,
            is_open: false,
        }],
        reachable,
        agent_start: None,
        labels: SceneLabels::default(),
        notes: vec![],
    }
}

fn paper_lattice() -> LatticeParams {
    LatticeParams::default()
}

fn spaces() -> &'static [(String, FreeSpace)] {
    static S: OnceLock<Vec<(String, FreeSpace)>> = OnceLock::new();
    S.get_or_init(|| {
        let mut v = vec![("open".to_string(), FreeSpace::build(&open_room(), &paper_lattice()))];
        for n in [1u32, 7, 16, 28] {
            let s = support::kitchen(n);
            v.push((s.name.clone(), FreeSpace::build(&s, &paper_lattice())));
            let mut small = paper_lattice();
            small.resolution = 0.25;
            small.boundary_margin = 0.0;
            v.push((format!("{} small", s.name), FreeSpace::build(&s, &small)));
        }
        v
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn moves_stay_in_free_space_and_never_overshoot(which in 0usize..9, pos in any::<prop::sample::Index>(),
            heading in 0u16..24, len in 0u8..=20, turn in 0u16..24, reference in any::<bool>()) {
        let (name, sp) = &spaces()[which];
        let p = pos.index(sp.num_positions()) as u32;
        let mode = if reference { KinematicsMode::Reference } else { KinematicsMode::Continuous };
        let target = len as f32 * 0.1;
        let m = apply(sp, mode, 0.02, p, heading, target, turn);
        let (x, z) = sp.position_xz(m.pos);
        prop_assert!(sp.is_free(x, z), "{name}: ended outside free space at ({x}, {z})");
        prop_assert!(m.actual_dist <= target + 1e-5, "{name}: travelled {} for a target of {target}", m.actual_dist);
        prop_assert_eq!(m.heading, (heading + turn) % 24);
        if target == 0.0 {
            prop_assert!(!m.blocked && m.pos == p && m.actual_dist == 0.0, "pure rotation moved or collided");
        }
        if !m.blocked && mode == KinematicsMode::Continuous {
            prop_assert!((m.actual_dist - target).abs() < 1e-4, "unblocked move fell short");
        }
    }
}

#[test]
fn every_heading_translates_in_open_space() {
    let sp = &spaces()[0].1;
    let centre = sp.snap(0.0, 0.0);
    for h in 0..24u16 {
        let m = apply(sp, KinematicsMode::Continuous, 0.02, centre, h, 1.0, 0);
        assert!(!m.blocked, "heading {h} blocked in an open room");
        assert!((m.actual_dist - 1.0).abs() < 1e-4, "heading {h} travelled {}", m.actual_dist);
        let (x, z) = sp.position_xz(m.pos);
        let want = essg_sim::geom::heading_xz(h as f32 * 15.0);
        assert!((x - want.0).abs() <= 0.051 && (z - want.1).abs() <= 0.051, "heading {h} ended at ({x}, {z})");
    }
}

#[test]
fn reference_switch_reproduces_off_cardinal_collisions() {
    // Regression guard for the authors' flaw: rounding sub-steps off the lattice.
    let sp = &spaces()[0].1;
    let centre = sp.snap(0.0, 0.0);
    for h in 0..24u16 {
        let m = apply(sp, KinematicsMode::Reference, 0.02, centre, h, 0.3, 0);
        if h % 6 == 0 {
            assert!(!m.blocked && (m.actual_dist - 0.3).abs() < 1e-4, "cardinal heading {h} must move");
        } else {
            assert!(m.blocked && m.actual_dist == 0.0 && m.pos == centre, "heading {h} must collide at once in the reference");
        }
        let fixed = apply(sp, KinematicsMode::Continuous, 0.02, centre, h, 0.3, 0);
        assert!(!fixed.blocked, "the fixed kinematics move at heading {h}");
    }
}

#[test]
fn walls_block_and_stop_at_the_boundary() {
    let sp = &spaces()[0].1;
    let centre = sp.snap(0.0, 0.0);
    let m = apply(sp, KinematicsMode::Continuous, 0.02, centre, 0, 2.0, 0);
    assert!(!m.blocked);
    let m2 = apply(sp, KinematicsMode::Continuous, 0.02, m.pos, 0, 2.0, 0);
    assert!(m2.blocked, "the room ends 0.55 m further");
    assert!(m2.actual_dist > 0.4 && m2.actual_dist < 0.6, "stopped after {}", m2.actual_dist);
}

#[test]
fn real_kitchen_lattices_cover_their_reachable_cells() {
    for n in [1u32, 7, 16, 28] {
        let s = support::kitchen(n);
        let sp = FreeSpace::build(&s, &paper_lattice());
        sp.check().unwrap();
        // Paper lattice: at least 0.1 m^2 per... about 1/0.01 positions per square metre.
        let per_m2 = sp.num_positions() as f32 / sp.free_area();
        assert!(per_m2 > 60.0 && per_m2 < 140.0, "{}: {per_m2} positions per m^2", s.name);
        for &(x, z) in &s.reachable {
            assert!(sp.is_free(x, z), "{}: reachable cell ({x}, {z}) is not free", s.name);
        }
    }
}
