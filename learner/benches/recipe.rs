//! End-to-end training speed of `configs/recipe.toml` on this machine: env steps per second
//! of block time (collection with the oracle's labels plus the PPO update), over real
//! blocks of the recipe's own config. The cache holds the 30 real kitchens only (the
//! recipe's 200 procedural kitchens change the scene pool, not the cost of a step), built
//! into a temporary folder. Prints `name: value unit` lines:
//! - `recipe_env_steps_per_s_end_to_end`: median over the timed blocks;
//! - `recipe_collect_share`: the fraction of block time spent collecting;
//! - the same two for `configs/experiments/recipe-motions.toml` (`recipe_motions_...`, the per-motion
//!   inputs and the per-rotation length head) and for `configs/experiments/recipe-walk.toml`
//!   (`recipe_walk_...`, with the walk input and the libtorch threads of its config: all
//!   cores), for `configs/experiments/recipe-stop.toml` (`recipe_stop_...`, the two-step explorer as
//!   teacher), for `configs/experiments/recipe-ahead.toml` (`recipe_ahead_...`, with the look-ahead
//!   input) and for `configs/experiments/recipe-near.toml` (`recipe_near_...`, with seen objects in the
//!   frontier and the sight bands) and for `configs/experiments/recipe-kinds.toml` (`recipe_kinds_...`,
//!   what a seen object adds weighed by its kind) and for `configs/experiments/recipe-deadline.toml`
//!   (`recipe_deadline_...`, its reward's deadline) and for `configs/experiments/recipe-clock.toml`
//!   (`recipe_clock_...`, the clock among the inputs), for `configs/recipe-sight.toml`
//!   (`recipe_sight_...`) and for the observation-only `configs/embodied.toml` (`embodied_...`,
//!   the agent's map, detections and per-motion inputs from percepts, the explorer as
//!   teacher), and `recipe_motions_speed_ratio`,
//!   `recipe_walk_speed_ratio`, ..., their speed over the recipe's measured in the same run.
//!
//! Run: `cargo bench -p essg-learner --bench recipe` (`ESSG_BENCH_BLOCKS`, default 12;
//! `ESSG_BENCH_ONLY=recipe_kinds,recipe_near`: only those beside the recipe).

use essg_learner::config::RunConfig;
use essg_learner::Trainer;
use std::path::Path;
use tch::Device;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median env steps per second and collect share of `blocks` timed blocks of `config`.
fn measure(root: &Path, config: &str, blocks: usize) -> (f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = RunConfig::load(&root.join(config)).unwrap();
    cfg.data.cache = dir.path().join("bench.lmdb");
    cfg.data.kitchens = root.join("../shared/data/ithor-kitchens/kitchens");
    cfg.data.train_procgen = 0;
    cfg.train.eval_every = 0;
    cfg.validate().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let mut t = Trainer::new(cfg, Device::Cpu, Some(&run)).unwrap();
    // Two warm-up blocks (allocations, the oracle's tables), then the timed ones.
    for _ in 0..2 {
        t.train_block().unwrap();
    }
    let (mut rates, mut shares) = (Vec::new(), Vec::new());
    for _ in 0..blocks {
        let (m, _) = t.train_block().unwrap();
        rates.push(m.steps_per_s);
        shares.push(m.collect_seconds / m.seconds);
    }
    (median(rates), median(shares))
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let blocks: usize = std::env::var("ESSG_BENCH_BLOCKS").ok().and_then(|t| t.parse().ok()).unwrap_or(12);
    let only: Option<Vec<String>> = std::env::var("ESSG_BENCH_ONLY").ok().map(|v| v.split(',').map(|n| n.trim().to_string()).collect());
    let (rate, share) = measure(&root, "configs/recipe.toml", blocks);
    println!("recipe_env_steps_per_s_end_to_end: {rate:.0} steps/s");
    println!("recipe_collect_share: {share:.2} fraction");
    for (name, config) in [
        ("recipe_motions", "configs/experiments/recipe-motions.toml"),
        ("recipe_walk", "configs/experiments/recipe-walk.toml"),
        ("recipe_stop", "configs/experiments/recipe-stop.toml"),
        ("recipe_ahead", "configs/experiments/recipe-ahead.toml"),
        ("recipe_near", "configs/experiments/recipe-near.toml"),
        ("recipe_kinds", "configs/experiments/recipe-kinds.toml"),
        ("recipe_deadline", "configs/experiments/recipe-deadline.toml"),
        ("recipe_clock", "configs/experiments/recipe-clock.toml"),
        ("recipe_sight", "configs/recipe-sight.toml"),
        ("embodied", "configs/embodied.toml"),
    ] {
        if only.as_ref().is_some_and(|o| !o.iter().any(|n| n == name)) {
            continue;
        }
        let (r, sh) = measure(&root, config, blocks);
        println!("{name}_env_steps_per_s_end_to_end: {r:.0} steps/s");
        println!("{name}_collect_share: {sh:.2} fraction");
        println!("{name}_speed_ratio: {:.2} ratio", r / rate);
    }
}
