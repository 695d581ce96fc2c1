//! It must learn: a short PPO run (SH16 + depth, `small` network, 25 blocks of 32 envs x 60
//! steps) on the real kitchens FloorPlan1-27 ends with a held-out Node Recall on
//! FloorPlan28-30 clearly above the uniform random policy on the same scenes and start poses;
//! so does a short run of the recipe (MH) against the random MH policy.

use essg_learner::config::RunConfig;
use essg_learner::Trainer;
use essg_sim::actions::ActionSpace;
use essg_sim::env::{Env, EnvConfig, World};
use essg_sim::plan::policy::random_action;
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

/// The run config `configs/NAME` with its cache in `dir` and the real kitchens of
/// `../shared`.
fn config_in(name: &str, dir: &Path) -> RunConfig {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut cfg = RunConfig::load(&root.join("../configs").join(name)).unwrap();
    cfg.data.cache = dir.join("ithor-small.lmdb");
    cfg.data.kitchens = root.join("../../shared/data/ithor-kitchens/kitchens");
    cfg
}

#[test]
fn ppo_beats_random_on_heldout_kitchens() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config_in("small/sh16.toml", dir.path());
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
    let mut cfg = config_in("recipe.toml", dir.path());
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

/// configs/experiments/recipe-motions.toml: with the per-motion inputs (the terms the explorer scores
/// motions by) the student follows the explorer teacher within a few blocks. Without them
/// the recipe's students took their teacher's motion in 1.4-2.8 % of their states (README,
/// "The recipe"); a uniform policy would in 1 of 505.
#[test]
fn the_per_motion_student_follows_the_explorer() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config_in("experiments/recipe-motions.toml", dir.path());
    cfg.data.train_procgen = 0;
    cfg.train.eval_every = 0;
    let mut t = Trainer::new(cfg, tch::Device::Cpu, Some(dir.path())).unwrap();
    let mut agreement = Vec::new();
    while t.block < 16 {
        let (m, _) = t.train_block().unwrap();
        agreement.push(m.teacher_agreement);
        t.block += 1;
    }
    let late = agreement[12..].iter().sum::<f64>() / 4.0;
    eprintln!("teacher agreement per block: {agreement:.3?}");
    assert!(agreement[0] < 0.02, "a fresh student does not know the explorer's choice: {:.3}", agreement[0]);
    assert!(late > 0.05, "after 12 blocks the student should take the explorer's motion in more than 5 % of its states: {late:.3}");
}

/// `net.motion_prior`: a fresh student whose motion weights start at the explorer's
/// weighting of the per-motion inputs already moves as the explorer does in its first block
/// (measured: it collides in 0.5 % of its steps against 66 % for the plain fresh student, and
/// takes the explorer teacher's motion twenty times as often), where the plain fresh student
/// draws nearly uniformly.
#[test]
fn a_motion_prior_starts_the_student_at_the_explorer() {
    let dir = tempfile::tempdir().unwrap();
    let first_block = |prior: f64| {
        let mut cfg = config_in("experiments/recipe-motions.toml", dir.path());
        cfg.data.train_procgen = 0;
        cfg.train.eval_every = 0;
        cfg.net.as_mut().expect("the config has a [net]").motion_prior = prior;
        let mut t = Trainer::new(cfg, tch::Device::Cpu, Some(dir.path())).unwrap();
        t.train_block().unwrap().0
    };
    let (plain, prior) = (first_block(0.0), first_block(1000.0));
    eprintln!(
        "first block, plain / net.motion_prior = 1000: collisions {:.3} / {:.3}, teacher agreement {:.3} / {:.3}, score {:.3} / {:.3}",
        plain.collision_rate, prior.collision_rate, plain.teacher_agreement, prior.teacher_agreement, plain.score, prior.score
    );
    assert!(
        prior.collision_rate < 0.1 && plain.collision_rate > 0.3,
        "collisions: plain {:.3}, prior {:.3}",
        plain.collision_rate,
        prior.collision_rate
    );
    assert!(
        prior.teacher_agreement > 5.0 * plain.teacher_agreement.max(0.002),
        "agreement: plain {:.3}, prior {:.3}",
        plain.teacher_agreement,
        prior.teacher_agreement
    );
    assert!(prior.score > plain.score + 0.05, "training score: plain {:.3}, prior {:.3}", plain.score, prior.score);
}
