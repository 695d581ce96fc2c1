//! It must learn: a short PPO run (SH16 + depth, `small` network, 25 blocks of 32 envs x 60
//! steps) on the real kitchens FloorPlan1-27 ends with a held-out Node Recall on
//! FloorPlan28-30 clearly above the uniform random policy on the same scenes and start poses;
//! so does a short run of the recipe (MH) against the random MH policy.

use essg_sim::actions::ActionSpace;
use essg_sim::env::{Env, EnvConfig, World};
use essg_sim::policy::random_action;
use essg_learner::config::RunConfig;
use essg_learner::Trainer;
use rand::SeedableRng;
use std::path::Path;
use std::sync::Arc;

/// Mean Node Recall of the uniform random policy in `space`, 30 episodes per held-out scene
/// of the trainer's cache.
fn random_node_recall(t: &Trainer, space: ActionSpace) -> f64 {
    let world = World::new(&t.cache, EnvConfig { action_space: space, ..EnvConfig::default() }).unwrap();
    let motions = space.motions(4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(99);
    let (mut sum, mut n) = (0.0, 0);
    for &s in &t.eval_pool {
        let mut e = Env::new(Arc::clone(&world), vec![s], 99 + s as u64);
        for _ in 0..30 {
            e.reset();
            while !e.step(random_action(space, &motions, &mut rng)).unwrap().done {}
            sum += e.episode_stats().node_recall as f64;
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn ppo_beats_random_on_heldout_kitchens() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sh16-small.toml");
    let mut cfg = RunConfig::load(&cfg_path).unwrap();
    cfg.data.cache = dir.path().join("ithor-small.lmdb");
    cfg.data.kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens");
    cfg.train.blocks = 25;
    let mut t = Trainer::new(cfg.clone(), tch::Device::Cpu, Some(dir.path())).unwrap();
    while t.block < cfg.train.blocks {
        t.train_block().unwrap();
        t.block += 1;
    }
    let eps = t.evaluate(10, 99).unwrap();
    let learned = eps.iter().map(|e| e.node_recall as f64).sum::<f64>() / eps.len() as f64;
    // The uniform random policy on the same held-out scenes.
    let random = random_node_recall(&t, ActionSpace::Sh16);
    eprintln!("held-out node recall after 25 blocks: PPO {learned:.3}, random {random:.3}");
    assert!(learned > random + 0.05, "PPO {learned:.3} is not clearly above random {random:.3}");
}

/// The recipe (configs/recipe.toml: the oracle teacher mixed into PPO, the egocentric maps,
/// the recall reward, the lean feed-forward network) learns the MH task fast: after a short
/// run on FloorPlan1-27 (and 40 procedural kitchens) its
/// held-out Node Recall on FloorPlan28-30 is clearly above the uniform random MH policy's
/// on the same scenes.
#[test]
fn recipe_beats_random_mh_on_heldout_kitchens() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recipe.toml");
    let mut cfg = RunConfig::load(&cfg_path).unwrap();
    cfg.data.cache = dir.path().join("ithor-small.lmdb");
    cfg.data.kitchens = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ithor-kitchens/kitchens");
    // Fewer extra procedural kitchens than the recipe's 200: a faster cache build here.
    cfg.data.train_procgen = 40;
    let blocks = 60;
    let mut t = Trainer::new(cfg.clone(), tch::Device::Cpu, Some(dir.path())).unwrap();
    let t0 = std::time::Instant::now();
    while t.block < blocks {
        t.train_block().unwrap();
        t.block += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    let eps = t.evaluate(30, 99).unwrap();
    let learned = eps.iter().map(|e| e.node_recall as f64).sum::<f64>() / eps.len() as f64;
    let random = random_node_recall(&t, ActionSpace::Mh);
    eprintln!("held-out node recall after {blocks} recipe blocks ({secs:.0} s): recipe {learned:.3}, random MH {random:.3}");
    assert!(learned > random + 0.05, "recipe {learned:.3} is not clearly above random MH {random:.3}");
}
