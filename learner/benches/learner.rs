//! Benchmarks of the learner and the actor on CPU. Prints `name: value unit` lines:
//! - PPO update throughput (block transitions per second of update time, 4 epochs, full
//!   batch of 32 envs x 60 steps) for the `small` and `paper` network presets;
//! - actor inference (env steps per second of `collect`, 16 envs) for both presets.
//! The `paper` preset runs on 64 px images here (the CNN stacks need at least 36 px; the
//! paper's 224 px only changes the CNN cost). Uses FloorPlan1-3 of ../shared.
//! Run: `cargo bench -p essg-learner --bench learner`.

use essg_common::actions::ActionSpace;
use essg_common::cache::{build_cache, Cache, CacheParams};
use essg_common::env::{EnvConfig, World};
use essg_common::net::{obs::visual_needs, NetConfig, PolicyNet};
use essg_common::sources;
use essg_learner::adam::Adam;
use essg_learner::config::PpoConfig;
use essg_learner::rollout::Actor;
use essg_learner::updates::ppo_update;
use std::path::Path;
use std::time::Instant;
use tch::{nn, Device};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let threads = std::env::var("ESSG_BENCH_THREADS").ok().and_then(|t| t.parse().ok()).unwrap_or(2);
    tch::set_num_threads(threads);
    let dir = tempfile::tempdir().unwrap();
    let kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens");
    let scenes = sources::load_layouts(&kitchens, &sources::parse_scene_list("1-3").unwrap()).unwrap();
    for (name, cfg, size) in [("small", NetConfig::small(), 32u32), ("paper", NetConfig::paper(), 64)] {
        let mut p = CacheParams::small();
        p.image_size = size;
        let path = dir.path().join(format!("{name}.lmdb"));
        build_cache(&path, &scenes, &p, &|_| {}).unwrap();
        let cache = Cache::open(&path).unwrap();
        let world = World::new(&cache, EnvConfig { action_space: ActionSpace::Mh, ..EnvConfig::default() }).unwrap();
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
        let needs = visual_needs(&cfg, &cache);
        let mut adam = Adam::new(&vs, 1e-4);
        // Actor inference, 16 envs.
        let mut actor16 = Actor::new(&world, vec![0, 1, 2], 16, 1, &net, needs);
        let mut rates = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            actor16.collect(&net, &cache, 20, 4).unwrap();
            rates.push((16 * 20) as f64 / t.elapsed().as_secs_f64());
        }
        println!("actor_steps_per_s_{name}_16envs_{threads}threads: {:.0} steps/s", median(rates));
        // PPO update on a full block.
        let mut actor = Actor::new(&world, vec![0, 1, 2], 32, 2, &net, needs);
        let blk = actor.collect(&net, &cache, 60, 4).unwrap();
        let cfgp = PpoConfig { target_kl: 10.0, ..PpoConfig::default() };
        let mut times = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let s = ppo_update(&net, &vs, &mut adam, &blk, &cache, needs, &cfgp, 0.05).unwrap();
            assert_eq!(s.epochs, 4);
            times.push(t.elapsed().as_secs_f64());
        }
        let secs = median(times);
        println!("ppo_update_transitions_per_s_{name}_{threads}threads: {:.0} transitions/s", (32 * 60) as f64 / secs);
        println!("ppo_update_seconds_per_block_{name}_{threads}threads: {secs:.2} s");
    }
}
