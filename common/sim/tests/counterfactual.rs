//! The sensor boundary holds (issue 37): a kitchen changed only where the agent has not
//! sensed yet gives the observation-only agent the same percepts and the same policy inputs,
//! bit for bit, until it senses the change.
//!
//! Each case takes a real kitchen, a seeded mutation far from the start (an object moved,
//! an object deleted, or a floor cell blocked by a new box), builds the cache of both
//! kitchens, and replays the same seeded MH actions (turns of at most 30 degrees) from the
//! same start pose, facing away from the change, in both. The
//! first step that senses the change is decided from the ground truth of both kitchens, not
//! from the percepts: the changed boxes (old and new place; for a blocked cell the cell and
//! the free space around it) reach into the camera's frustum at the step's pose, at any
//! depth, or the step's move passes within 0.6 m of them. Before that step, the percepts
//! (`sensors::percept`) and the observations (`obs::observe`: the GSSG, the LSSG and the
//! egocentric inputs) must be equal in the two kitchens.
//!
//! The same replay over the privileged inputs of `configs/recipe-sight.toml` (`sensing =
//! "privileged"`: the frontier over the floor plan, the move table, the views of unvisited
//! poses) must differ before the change is sensed in at least one case, so that the test
//! shows it can fail. When it was written (27 cases, 817 steps compared before sensing),
//! the observation-only percepts and inputs differed in none, recipe-sight's inputs in one
//! (a blocked cell that the per-motion inputs of the end views read from the floor plan).

use crate::support;
use essg_sim::actions::{Action, ActionSpace};
use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::camera::Camera;
use essg_sim::ego_config::{EgoConfig, Sensing};
use essg_sim::env::{EnvConfig, World};
use essg_sim::geom::{Aabb, Vec3};
use essg_sim::obs;
use essg_sim::plan::{EgoEnv, EgoWorld};
use essg_sim::scene::{Scene, SceneObject};
use essg_sim::sensors;
use essg_sim::vocab::ObjectType;
use rand::{Rng, SeedableRng};
use std::sync::Arc;

/// The embodied recipe's egocentric inputs (`configs/embodied.toml`).
fn embodied() -> EgoConfig {
    EgoConfig {
        enabled: true,
        coarse_cells: 9,
        motions: true,
        walk: true,
        sight: vec![0.2, 0.3, 0.5, 0.7, 0.85, 0.95],
        sight_nested: true,
        clock: 40,
        sensing: Sensing::Percepts,
        ..EgoConfig::default()
    }
}

/// Recipe-sight's privileged inputs.
fn privileged() -> EgoConfig {
    EgoConfig {
        sensing: Sensing::Privileged,
        ahead: true,
        floor_worth: 0.0,
        deep_worth: 0.05,
        near_worth: 2.0,
        near_cells: 2,
        ..embodied()
    }
}

#[derive(Clone, Copy, Debug)]
enum Mutation {
    Move,
    Delete,
    Block,
}

/// What changed, as boxes: the places the change can be sensed at.
struct Change {
    scene: Scene,
    boxes: Vec<Aabb>,
}

fn leaf_objects(s: &Scene) -> Vec<usize> {
    (0..s.objects.len()).filter(|&i| s.objects[i].pickupable && !s.objects.iter().any(|o| o.parents.contains(&(i as u32)))).collect()
}

/// The kitchen `s` changed by `m` far (at least `far` metres on the floor) from `start`.
fn mutate(s: &Scene, m: Mutation, start: (f32, f32), far: f32, rng: &mut impl Rng) -> Option<Change> {
    let dist = |b: &Aabb| {
        let c = b.center();
        ((c.x - start.0).powi(2) + (c.z - start.1).powi(2)).sqrt()
    };
    let mut t = s.clone();
    t.labels = Default::default();
    match m {
        Mutation::Move | Mutation::Delete => {
            let far_leaves: Vec<usize> = leaf_objects(s).into_iter().filter(|&i| dist(&s.objects[i].bbox) >= far).collect();
            if far_leaves.is_empty() {
                return None;
            }
            let i = far_leaves[rng.gen_range(0..far_leaves.len())];
            let old = s.objects[i].bbox;
            if let Mutation::Move = m {
                let (dx, dz) = (rng.gen_range(-0.5f32..0.5), rng.gen_range(-0.5f32..0.5));
                let b = &mut t.objects[i].bbox;
                b.min.x += dx;
                b.max.x += dx;
                b.min.z += dz;
                b.max.z += dz;
                let new = *b;
                Some(Change { scene: t, boxes: vec![old, new] })
            } else {
                t.objects.remove(i);
                for o in &mut t.objects {
                    o.parents.retain(|&p| p as usize != i);
                    o.parents.iter_mut().for_each(|p| *p -= (*p as usize > i) as u32);
                }
                Some(Change { scene: t, boxes: vec![old] })
            }
        }
        Mutation::Block => {
            let cells: Vec<usize> = (0..s.reachable.len())
                .filter(|&k| {
                    let (x, z) = s.reachable[k];
                    ((x - start.0).powi(2) + (z - start.1).powi(2)).sqrt() >= far
                })
                .collect();
            if cells.is_empty() {
                return None;
            }
            let (x, z) = t.reachable.remove(cells[rng.gen_range(0..cells.len())]);
            let y = s.floor_y;
            let cube = Aabb { min: Vec3::new(x - 0.15, y, z - 0.15), max: Vec3::new(x + 0.15, y + 0.3, z + 0.15) };
            t.objects.push(SceneObject {
                id: format!("BlockedCell|{x:.2}|{z:.2}"),
                kind: ObjectType::from_name("GarbageCan").expect("a vocabulary type"),
                bbox: cube,
                parents: Vec::new(),
                pickupable: false,
                receptacle: false,
                openable: false,
                is_open: false,
            });
            // The free space of the cell's neighbours shrinks too, up to counter height.
            let around = Aabb { min: Vec3::new(x - 0.4, y, z - 0.4), max: Vec3::new(x + 0.4, y + 1.5, z + 0.4) };
            Some(Change { scene: t, boxes: vec![cube, around] })
        }
    }
}

/// Whether a box reaches into the camera's frustum (a 5 x 5 x 5 grid of its points).
fn in_frustum(cam: &Camera, b: &Aabb) -> bool {
    let f = |lo: f32, hi: f32, k: usize| lo + (hi - lo) * k as f32 / 4.0;
    (0..125)
        .any(|n| cam.in_view(Vec3::new(f(b.min.x, b.max.x, n % 5), f(b.min.y, b.max.y, n / 5 % 5), f(b.min.z, b.max.z, n / 25))).is_some())
}

/// Floor distance from a box to the segment `a`-`b`.
fn segment_distance(bx: &Aabb, a: (f32, f32), b: (f32, f32)) -> f32 {
    (0..=20)
        .map(|k| {
            let t = k as f32 / 20.0;
            let (x, z) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            let dx = (bx.min.x - x).max(0.0).max(x - bx.max.x);
            let dz = (bx.min.z - z).max(0.0).max(z - bx.max.z);
            (dx * dx + dz * dz).sqrt()
        })
        .fold(f32::INFINITY, f32::min)
}

fn world(cache: &Cache, ego: EgoConfig) -> Arc<EgoWorld> {
    EgoWorld::new(World::new(cache, EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap()
}

/// One replay: the steps compared before the change was sensed, and the first step whose
/// (percept, observation) differed before it, if any, for the observation-only agent and
/// for the privileged inputs.
struct Replay {
    compared: usize,
    percept_diff: Option<usize>,
    obs_diff: Option<usize>,
    privileged_diff: Option<usize>,
}

fn replay(dir: &std::path::Path, kitchen: u32, m: Mutation, seed: u64) -> Option<Replay> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let scene = support::kitchen(kitchen);
    let start = scene.reachable[rng.gen_range(0..scene.reachable.len())];
    let change = mutate(&scene, m, start, 1.6, &mut rng)?;
    let mut params = CacheParams::small();
    params.image_size = 16;
    let paths = [dir.join(format!("a-{kitchen}-{seed}.lmdb")), dir.join(format!("b-{kitchen}-{seed}.lmdb"))];
    build_cache(&paths[0], std::slice::from_ref(&scene), &params, &|_| {}).unwrap();
    build_cache(&paths[1], std::slice::from_ref(&change.scene), &params, &|_| {}).unwrap();
    let caches = [Cache::open(&paths[0]).unwrap(), Cache::open(&paths[1]).unwrap()];
    let sensing = [world(&caches[0], embodied()), world(&caches[1], embodied())];
    let plain = [world(&caches[0], privileged()), world(&caches[1], privileged())];
    // Start facing away from the change, so that some steps pass before it comes into view.
    let c = change.boxes[0].center();
    let away = (start.0 - c.x).atan2(start.1 - c.z).to_degrees().rem_euclid(360.0);
    let heading = ((away / 15.0).round() as u16) % 24;
    let start_env = |w: &Arc<EgoWorld>| {
        let s = &w.scenes[0];
        let pos = s.space.snap(start.0, start.1);
        let mut e = EgoEnv::new(w, vec![0], 1);
        e.reset_to(0, pos, heading);
        e
    };
    let mut envs: Vec<EgoEnv> = sensing.iter().map(start_env).collect();
    let mut refs: Vec<EgoEnv> = plain.iter().map(start_env).collect();
    assert_eq!(envs[0].position(), refs[0].position());
    let cam_y = scene.camera_y();
    let mut out = Replay { compared: 0, percept_diff: None, obs_diff: None, privileged_diff: None };
    let mut last = ((0.0, 0.0), (0.0, 0.0));
    let (mut bump, mut travelled) = (false, 0.0);
    for t in 0..40 {
        // Does this step's view or the move into it sense the change, in either kitchen?
        let sensed = envs.iter().any(|e| {
            let s = &e.world().scenes[0];
            let (x, z) = s.space.position_xz(e.position());
            let cam = Camera::new(x, cam_y, z, s.space.heading_deg(e.heading()), 0.0, 90.0, 1.0);
            change.boxes.iter().any(|b| in_frustum(&cam, b) || (t > 0 && segment_distance(b, last.0, last.1) <= 0.6))
        });
        if sensed {
            break;
        }
        let p: Vec<_> = envs.iter().map(|e| sensors::percept(e.env(), bump, travelled).unwrap()).collect();
        let o: Vec<_> = envs.iter().map(|e| strip_keys(obs::observe(e))).collect();
        let r: Vec<_> = refs.iter().map(|e| obs::observe(e).ego).collect();
        if p[0] != p[1] && out.percept_diff.is_none() {
            out.percept_diff = Some(t);
        }
        if o[0] != o[1] && out.obs_diff.is_none() {
            out.obs_diff = Some(t);
        }
        if r[0] != r[1] && out.privileged_diff.is_none() {
            out.privileged_diff = Some(t);
        }
        out.compared += 1;
        // Turns of at most 30 degrees either way (the replay explores; any actions would do).
        let turn = [0u8, 1, 2, 22, 23][rng.gen_range(0..5)];
        let a = Action::Multi { rotation: turn, length: rng.gen_range(0..21), stop: false };
        let s = &envs[0].world().scenes[0];
        let (x, z) = s.space.position_xz(envs[0].position());
        let (dx, dz) = essg_sim::geom::heading_xz(s.space.heading_deg(envs[0].heading()));
        let Action::Multi { length, .. } = a else { unreachable!() };
        let len = length as f32 * 0.1;
        last = ((x, z), (x + dx * len, z + dz * len));
        let mut infos = Vec::new();
        for e in envs.iter_mut().chain(refs.iter_mut()) {
            infos.push(e.step(a).unwrap());
        }
        (bump, travelled) = (infos[0].collided, infos[0].actual_dist);
        if infos[0].done {
            break;
        }
    }
    Some(out)
}

/// An observation without the keys of the pose's cached images (`scene`, `pose`: the lattice
/// index, which a blocked cell renumbers; the inputs themselves are the other fields).
fn strip_keys(o: obs::StepObs) -> obs::StepObs {
    obs::StepObs { scene: 0, pose: 0, ..o }
}

#[test]
fn the_agent_senses_nothing_of_a_change_it_has_not_seen_yet() {
    let dir = tempfile::tempdir().unwrap();
    let mutations = [Mutation::Move, Mutation::Delete, Mutation::Block];
    let (mut cases, mut compared, mut leaks) = (0, 0, 0);
    for (k, kitchen) in [1u32, 4, 7, 10, 13, 16, 19, 22, 26].into_iter().enumerate() {
        for (j, &m) in mutations.iter().enumerate() {
            let seed = 1000 + (k * 3 + j) as u64;
            let Some(r) = replay(dir.path(), kitchen, m, seed) else { continue };
            cases += 1;
            compared += r.compared;
            assert_eq!(r.percept_diff, None, "FloorPlan{kitchen} {m:?} (seed {seed}): the percepts differ before the change is sensed");
            assert_eq!(r.obs_diff, None, "FloorPlan{kitchen} {m:?} (seed {seed}): the inputs differ before the change is sensed");
            leaks += r.privileged_diff.is_some() as usize;
        }
    }
    eprintln!("counterfactual replays: {cases} cases, {compared} steps compared, privileged inputs differed early in {leaks}");
    assert!(cases >= 20, "{cases} cases ran");
    assert!(compared >= 3 * cases, "only {compared} steps were compared before the changes were sensed ({cases} cases)");
    assert!(leaks > 0, "the privileged inputs never differed before the change was sensed: the test would not catch a leak");
}
