//! Benchmarks of the learner and the actor on CPU. Prints `name: value unit` lines:
//! - PPO update throughput (block transitions per second of update time, 4 epochs, full
//!   batch of 32 envs x 60 steps) for the `small` and `paper` network presets;
//! - actor inference (env steps per second of `collect`, 16 envs) for both presets.
//!
//! The `paper` preset runs on 64 px images here (the CNN stacks need at least 36 px; the
//! paper's 224 px only changes the CNN cost). Uses FloorPlan1-3 of ../shared.
//! Run: `cargo bench -p essg-learner --bench learner` (`ESSG_BENCH_THREADS`: libtorch's
//! threads, default 2; `ESSG_BENCH_PRESETS`: `small`, `paper` or both, the default;
//! `ESSG_TORCH_PYTHON`: a Python with torch and safetensors, which times
//! `benches/ppo_torch.py` on the same block and prints the ratio of the two).

use essg_learner::adam::Adam;
use essg_learner::config::PpoConfig;
use essg_learner::rollout::Actor;
use essg_learner::updates::ppo_update;
use essg_net::{visual_needs, NetConfig, PolicyNet};
use essg_sim::actions::ActionSpace;
use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::env::{EnvConfig, World};
use essg_sim::plan::EgoWorld;
use essg_sim::sources;
use std::path::Path;
use std::time::Instant;
use tch::{nn, Device};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Writes a block as the tensors `ppo_torch.py` reads.
fn export_block(blk: &essg_learner::rollout::Block, cache: &Cache, needs: essg_net::VisualNeeds, file: &Path) {
    use essg_net::graph::{GraphBatch, GraphRef, GraphTensors};
    use essg_net::{ObsTensors, StepObs};
    use tch::Tensor;
    let refs: Vec<&StepObs> = blk.obs.iter().collect();
    let o = ObsTensors::build(&refs, cache, needs, Device::Cpu).unwrap();
    let (adv, ret) = essg_learner::updates::gae(blk, &blk.values, 0.99, 0.97);
    let m = essg_sim::actions::StageMask::new(ActionSpace::Mh, 4);
    // The reference reads one image per row: the learner's distinct poses spread back.
    let per_row = |x: &Tensor| essg_net::obs::per_row(x.shallow_clone(), o.image_rows.as_ref());
    let mut named: Vec<(String, Tensor)> = vec![
        ("rgb".into(), per_row(o.rgb_images.as_ref().unwrap())),
        ("depth".into(), per_row(o.depth.as_ref().unwrap())),
        ("prev_action".into(), o.prev_action.shallow_clone()),
        ("stagnation".into(), o.stagnation.shallow_clone()),
        ("starts".into(), Tensor::from_slice(&blk.starts.iter().map(|&x| x as i64).collect::<Vec<_>>())),
        ("h0".into(), blk.h0.0.shallow_clone()),
        ("c0".into(), blk.h0.1.shallow_clone()),
        ("actions".into(), Tensor::from_slice(&essg_learner::rollout::action_indices(&blk.actions)).view([-1, 3])),
        ("adv".into(), Tensor::from_slice(&adv)),
        ("ret".into(), Tensor::from_slice(&ret)),
        ("old_logp".into(), Tensor::from_slice(&blk.logp)),
        ("old_v".into(), Tensor::from_slice(&blk.values)),
        ("mask_rot".into(), Tensor::from_slice(&m.rotation)),
        ("mask_len".into(), Tensor::from_slice(&m.length)),
        ("translation".into(), Tensor::from_slice(&blk.translation)),
        ("collided".into(), Tensor::from_slice(&blk.collided)),
        ("t".into(), Tensor::from_slice(&[blk.t as i64])),
        ("b".into(), Tensor::from_slice(&[blk.b as i64])),
    ];
    // The reference reads one graph per row: batches without the learner's deduplication.
    let rows = |f: fn(&StepObs) -> &essg_sim::obs::GraphObs| {
        let refs: Vec<GraphRef> = blk.obs.iter().map(|st| GraphRef { nodes: &f(st).nodes, edges: &f(st).edges }).collect();
        GraphTensors::new(&GraphBatch::build(&refs), Device::Cpu)
    };
    let (lssg, gssg) = (rows(|st| &st.lssg), rows(|st| &st.gssg));
    for (p, g) in [("lssg", &lssg), ("gssg", &gssg)] {
        for (k, t) in [
            ("node_type", &g.node_type),
            ("node_feat", &g.node_feat),
            ("node_graph", &g.node_graph),
            ("src", &g.src),
            ("dst", &g.dst),
            ("rel", &g.rel),
            ("edge_graph", &g.edge_graph),
        ] {
            named.push((format!("{p}.{k}"), t.shallow_clone()));
        }
    }
    Tensor::write_safetensors(&named.iter().map(|(k, t)| (k.as_str(), t.contiguous())).collect::<Vec<_>>(), file).unwrap();
}

fn main() {
    let threads = std::env::var("ESSG_BENCH_THREADS").ok().and_then(|t| t.parse().ok()).unwrap_or(2);
    tch::set_num_threads(threads);
    let dir = tempfile::tempdir().unwrap();
    let kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens");
    let scenes = sources::load_layouts(&kitchens, &sources::parse_scene_list("1-3").unwrap()).unwrap();
    // ESSG_BENCH_PRESETS: the presets to run, comma separated (default both).
    let presets = std::env::var("ESSG_BENCH_PRESETS").unwrap_or_else(|_| "small,paper".into());
    for (name, cfg, size) in [("small", NetConfig::small(), 32u32), ("paper", NetConfig::paper(), 64)] {
        if !presets.split(',').any(|p| p.trim() == name) {
            continue;
        }
        let mut p = CacheParams::small();
        p.image_size = size;
        let path = dir.path().join(format!("{name}.lmdb"));
        build_cache(&path, &scenes, &p, &|_| {}).unwrap();
        let cache = Cache::open(&path).unwrap();
        let world =
            EgoWorld::new(World::new(&cache, EnvConfig { action_space: ActionSpace::Mh, ..EnvConfig::default() }).unwrap()).unwrap();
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
            let s = ppo_update(&net, &vs, &mut adam, &blk, &cache, needs, &cfgp, 0.05, 0.0).unwrap();
            assert_eq!(s.epochs, 4);
            times.push(t.elapsed().as_secs_f64());
        }
        let secs = median(times);
        println!("ppo_update_{name}_threads: {threads} threads");
        println!("ppo_update_{name}_transitions_per_s: {:.0} transitions/s", (32 * 60) as f64 / secs);
        println!("ppo_update_{name}_seconds_per_block: {secs:.2} s");
        // The same update in PyTorch on the same block, when a Python with torch is given.
        if let Ok(py) = std::env::var("ESSG_TORCH_PYTHON") {
            let file = dir.path().join(format!("block-{name}.safetensors"));
            export_block(&blk, &cache, needs, &file);
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/ppo_torch.py");
            let out = std::process::Command::new(&py)
                .arg(&script)
                .arg(&file)
                .arg(name)
                .arg(threads.to_string())
                .output()
                .expect("running the PyTorch benchmark");
            let text = String::from_utf8_lossy(&out.stdout);
            print!("{text}");
            if let Some(torch_secs) = text.lines().find_map(|l| l.split(": ").nth(1)?.trim_end_matches(" s").parse::<f64>().ok()) {
                println!("ppo_update_speedup_over_torch_{name}: {:.2} x", torch_secs / secs);
            } else {
                eprintln!("PyTorch benchmark failed: {}", String::from_utf8_lossy(&out.stderr));
            }
        }
    }
}
