//! The imitation-learning expert on a real kitchen: SH16 trajectories from movable start
//! poses end with Stop, fit the 80-step budget and reach high coverage of the ground truth.

use crate::support;

use essg_sim::actions::ActionSpace;
use essg_sim::env::{Env, EnvConfig, World};
use essg_sim::plan::expert::{sample_start, Expert, ExpertConfig};
use rand::SeedableRng;
use std::sync::Arc;

#[test]
fn expert_tours_end_with_stop_and_cover_a_real_kitchen() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = vec![support::kitchen(1), support::kitchen(2)];
    let (_, cache) = support::build(dir.path(), "k.lmdb", &scenes, &support::tiny_params());
    let cfg = EnvConfig { action_space: ActionSpace::Sh16, max_steps: 80, ..EnvConfig::default() };
    let world = World::new(&cache, cfg).unwrap();
    let mut expert = Expert::new(Arc::clone(&world), ExpertConfig::default()).unwrap();
    let mut env = Env::new(Arc::clone(&world), vec![0, 1], 1);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let (mut cov, mut coverable, mut n, mut accepted, mut len) = (0.0f32, 0.0f32, 0, 0, 0usize);
    for scene in 0..2 {
        for _ in 0..5 {
            let (p, h) = sample_start(&world, scene, &mut rng).expect("a movable start pose");
            let t = expert.run(&mut env, scene, p, h);
            assert!(t.actions.len() <= 80, "{} actions", t.actions.len());
            if t.accepted() {
                accepted += 1;
                assert_eq!(t.actions.last(), Some(&ActionSpace::Sh16.stop()), "{t:?}");
                assert!(t.actions[..t.actions.len() - 1].iter().all(|&a| a != ActionSpace::Sh16.stop()));
                // The actions replay from the start pose and the Stop ends the episode there.
                env.reset_to(scene, p, h);
                for (k, &a) in t.actions.iter().enumerate() {
                    let info = env.step(a).unwrap();
                    assert!(!info.collided, "the expert never collides");
                    assert_eq!(info.done, k + 1 == t.actions.len());
                }
                assert!((env.episode_stats().node_recall - t.coverage).abs() < 1e-6);
            }
            eprintln!(
                "scene {scene} start ({p}, {h}): {:?}, {} actions, {} viewpoints, coverage {:.3} of coverable {:.3}",
                t.ending,
                t.actions.len(),
                t.viewpoints,
                t.coverage,
                t.coverable
            );
            cov += t.coverage;
            coverable += t.coverable;
            len += t.actions.len();
            n += 1;
        }
    }
    let (cov, coverable) = (cov / n as f32, coverable / n as f32);
    eprintln!(
        "expert: {accepted}/{n} accepted, mean coverage {cov:.3} (coverable {coverable:.3}), mean length {:.1}",
        len as f32 / n as f32
    );
    assert!(accepted >= 8, "{accepted}/{n} trajectories accepted");
    assert!(cov >= 0.8, "mean node recall {cov:.3}");
    assert!(cov >= 0.9 * coverable, "mean node recall {cov:.3} of coverable {coverable:.3}");
}

/// The paper's lattice (0.1 m, 24 headings; tiny images): the expert's coverage on three
/// real kitchens of different sizes.
#[test]
fn expert_on_the_paper_lattice() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = vec![support::kitchen(1), support::kitchen(10), support::kitchen(20)];
    let mut params = essg_sim::cache::CacheParams::paper();
    params.image_size = 8;
    let (_, cache) = support::build(dir.path(), "p.lmdb", &scenes, &params);
    let cfg = EnvConfig { action_space: ActionSpace::Sh16, max_steps: 80, ..EnvConfig::default() };
    let world = World::new(&cache, cfg).unwrap();
    let mut expert = Expert::new(Arc::clone(&world), ExpertConfig::default()).unwrap();
    let mut env = Env::new(Arc::clone(&world), vec![0, 1, 2], 1);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let t0 = std::time::Instant::now();
    let (mut cov, mut n, mut acc, mut len) = (0.0f32, 0, 0, 0usize);
    for scene in 0..3 {
        for _ in 0..5 {
            let (p, h) = sample_start(&world, scene, &mut rng).unwrap();
            let t = expert.run(&mut env, scene, p, h);
            eprintln!(
                "{} start ({p}, {h}): {:?}, {} actions, {} viewpoints, coverage {:.3} of coverable {:.3}",
                world.scenes[scene].name,
                t.ending,
                t.actions.len(),
                t.viewpoints,
                t.coverage,
                t.coverable
            );
            acc += t.accepted() as usize;
            cov += t.coverage;
            len += t.actions.len();
            n += 1;
        }
    }
    eprintln!(
        "paper lattice: {acc}/{n} accepted, mean coverage {:.3}, mean length {:.1}, {:.1} s",
        cov / n as f32,
        len as f32 / n as f32,
        t0.elapsed().as_secs_f64()
    );
    assert!(acc >= 12 && cov / n as f32 >= 0.8);
}
