//! Benchmark: environment steps per second on one core, 32 envs, random SH16 and MH
//! actions, graph aggregation and reward included. Prints `name: value unit` lines.
//! Uses the real kitchens (FloorPlan1-30) when `../shared` is beside the checkout,
//! otherwise 30 procedural kitchens. Run: `cargo bench -p essg-sim --bench env_step`.

use essg_sim::actions::{Action, ActionSpace};
use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::env::{BatchEnv, EnvConfig, World};
use essg_sim::plan::policy::random_action;
use essg_sim::{procgen, sources};
use rand::SeedableRng;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().ok();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.lmdb");
    let kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ithor-kitchens/kitchens");
    let (label, scenes) = if kitchens.exists() {
        ("ithor30", sources::load_layouts(&kitchens, &sources::parse_scene_list("1-30").unwrap()).unwrap())
    } else {
        ("procgen30", sources::procedural(&procgen::ProcgenConfig::default(), 30, 0))
    };
    for (preset, mut params) in [("paper_lattice", CacheParams::paper()), ("small", CacheParams::small())] {
        params.image_size = 0;
        build_cache(&path, &scenes, &params, &|_| {}).unwrap();
        let cache = Cache::open(&path).unwrap();
        for space in [ActionSpace::Sh16, ActionSpace::Mh] {
            let world = World::new(&cache, EnvConfig { action_space: space, ..EnvConfig::default() }).unwrap();
            let motions = space.motions(4);
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
            let buf: Vec<Action> = (0..32 * 4096).map(|_| random_action(space, &motions, &mut rng)).collect();
            let mut rates = Vec::new();
            for rep in 0..5 {
                let mut b = BatchEnv::new(Arc::clone(&world), (0..world.scenes.len()).collect(), 32, rep);
                let steps = 2000;
                let t = Instant::now();
                for k in 0..steps {
                    let off = (k % 4096) * 32;
                    b.step(&buf[off..off + 32]).unwrap();
                }
                let el = t.elapsed().as_secs_f64();
                std::hint::black_box(b.take_finished());
                rates.push((steps * 32) as f64 / el);
            }
            rates.sort_by(|a, b| a.partial_cmp(b).unwrap());
            println!("env_steps_per_s_{}_{}_{}: {:.0} steps/s", label, preset, space.name(), rates[rates.len() / 2]);
        }
        drop(cache);
    }
}
