//! Benchmark: the per-motion inputs (`affordance::motion_terms`, `[env.ego] motions`, `walk`
//! and `ahead`: the explorer's terms of all 504 MH motions, its two-step look-ahead
//! included) of the states along the two-step explorer's episodes, on one core, with the
//! frontier of `configs/experiments/recipe-deadline.toml` (edges seen from in front, floor worth 0, deep
//! cells 0.05, the `sight` bands, near_worth 2 weighed by kind, learnt on FloorPlan1-27).
//! They are most of an actor's work per step for the recipe's stopping configs. Prints
//! `name: value unit` lines, the median of 5 passes. Uses the real kitchens (FloorPlan1-30,
//! the 0.25 m lattice) when `../shared` is beside the checkout, otherwise 30 procedural
//! kitchens. Run: `cargo bench -p essg-sim --bench motion_inputs`.
//!
//! Also `embodied_env_steps_per_s_{label}_small`: env steps per second of the
//! observation-only agent of `configs/embodied.toml` on one core, each step its percept
//! (the depth frame read from the cache, 32 x 32), the agent's map and memory update and
//! its inputs (maps, per-motion inputs, walk), along the agent's own greedy episodes.

use essg_sim::actions::ActionSpace;
use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::env::{EnvConfig, World};
use essg_sim::plan::affordance::{motion_terms, Extras};
use essg_sim::plan::ego::EgoConfig;
use essg_sim::plan::policy::{Oracle, EXPLORER_FRONTIER};
use essg_sim::plan::{EgoEnv, EgoWorld};
use essg_sim::{procgen, sources};
use std::path::Path;
use std::time::Instant;

fn main() {
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().ok();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.lmdb");
    let kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens");
    let real = kitchens.exists();
    let (label, scenes) = if real {
        ("ithor30", sources::load_layouts(&kitchens, &sources::parse_scene_list("1-30").unwrap()).unwrap())
    } else {
        ("procgen30", sources::procedural(&procgen::ProcgenConfig::default(), 30, 0))
    };
    let mut params = CacheParams::small();
    params.image_size = 0;
    build_cache(&path, &scenes, &params, &|_| {}).unwrap();
    let cache = Cache::open(&path).unwrap();
    let ego = EgoConfig {
        enabled: true,
        motions: true,
        walk: true,
        ahead: true,
        floor_worth: 0.0,
        deep_worth: 0.05,
        sight: vec![0.32, 0.72, 0.91],
        near_worth: 2.0,
        near_cells: 2,
        near_scenes: if real { "1-27".into() } else { String::new() },
        ..EgoConfig::default()
    };
    let world =
        EgoWorld::new(World::new(&cache, EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    let extras = Extras { walk: true, ahead: true };
    let mut rates = Vec::new();
    for rep in 0..5u64 {
        let (mut states, mut secs) = (0usize, 0.0f64);
        for scene in 0..world.scenes.len() {
            let mut e = EgoEnv::new(&world, vec![scene], rep);
            let reach = world.motion_reach().get(&world, scene);
            let mut teacher = Oracle::explorer(world.reach_tables(ActionSpace::Mh, 4), EXPLORER_FRONTIER).with_lookahead(true);
            e.reset();
            for _ in 0..25 {
                let t = Instant::now();
                let (inputs, worth) = motion_terms(&e, &reach, extras);
                secs += t.elapsed().as_secs_f64();
                states += 1;
                let a = teacher.act_given(&e, Some(&worth));
                std::hint::black_box(inputs);
                if e.step(a).unwrap().done {
                    break;
                }
            }
        }
        rates.push(states as f64 / secs);
    }
    rates.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("motion_inputs_states_per_s_{label}_small: {:.0} states/s", rates[rates.len() / 2]);
    embodied(&scenes, label, dir.path());
}

/// The observation-only agent's steps per second (`configs/embodied.toml`'s inputs).
fn embodied(scenes: &[essg_sim::scene::Scene], label: &str, dir: &Path) {
    use essg_sim::actions::Action;
    use essg_sim::ego_config::Sensing;
    let path = dir.join("embodied.lmdb");
    build_cache(&path, scenes, &CacheParams::small(), &|_| {}).unwrap();
    let cache = Cache::open(&path).unwrap();
    let ego = EgoConfig {
        enabled: true,
        coarse_cells: 9,
        motions: true,
        walk: true,
        sight: vec![0.2, 0.3, 0.5, 0.7, 0.85, 0.95],
        sight_nested: true,
        clock: 40,
        sensing: Sensing::Percepts,
        ..EgoConfig::default()
    };
    let world =
        EgoWorld::new(World::new(&cache, EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    let mut rates = Vec::new();
    for rep in 0..5u64 {
        let (mut steps, mut secs) = (0usize, 0.0f64);
        for scene in 0..world.scenes.len() {
            let mut e = EgoEnv::new(&world, vec![scene], rep);
            for _ in 0..40 {
                let t = Instant::now();
                let o = essg_sim::obs::observe(&e);
                secs += t.elapsed().as_secs_f64();
                // The agent's greedy motion from the same inputs (not timed: a policy's work).
                let (r, l) = e.agent().unwrap().greedy().unwrap();
                std::hint::black_box(o);
                let t = Instant::now();
                let done = e.step(Action::Multi { rotation: r as u8, length: l as u8, stop: false }).unwrap().done;
                secs += t.elapsed().as_secs_f64();
                steps += 1;
                if done {
                    break;
                }
            }
        }
        rates.push(steps as f64 / secs);
    }
    rates.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("embodied_env_steps_per_s_{label}_small: {:.0} steps/s", rates[rates.len() / 2]);
}
