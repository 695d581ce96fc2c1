//! The environment over a cache: determinism, the reward terms, episode bookkeeping, and
//! the reference policies on held-out real kitchens.

use crate::support;

use essg_sim::actions::{Action, ActionSpace};
use essg_sim::cache::Cache;
use essg_sim::env::{Env, EnvConfig, World};
use essg_sim::plan::policy::{random_action, Oracle};
use essg_sim::plan::{EgoEnv, EgoWorld};
use rand::SeedableRng;
use std::sync::{Arc, OnceLock};

fn cache() -> &'static Cache {
    static C: OnceLock<(tempfile::TempDir, Cache)> = OnceLock::new();
    &C.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let scenes: Vec<_> = [1u32, 2, 28, 29, 30].iter().map(|&n| support::kitchen(n)).collect();
        let mut p = support::tiny_params();
        p.image_size = 0;
        let (_, c) = support::build(dir.path(), "env.lmdb", &scenes, &p);
        (dir, c)
    })
    .1
}

fn world(space: ActionSpace) -> Arc<EgoWorld> {
    EgoWorld::new(World::new(cache(), EnvConfig { action_space: space, ..EnvConfig::default() }).unwrap()).unwrap()
}

fn run_batch(seed: u64) -> (Vec<f32>, Vec<u32>) {
    let w = world(ActionSpace::Mh);
    let mut b = EgoEnv::batch(&w, vec![0, 1], 8, seed);
    let motions = ActionSpace::Mh.motions(4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let (mut rewards, mut poses) = (Vec::new(), Vec::new());
    for _ in 0..200 {
        let acts: Vec<Action> = (0..8).map(|_| random_action(ActionSpace::Mh, &motions, &mut rng)).collect();
        rewards.extend(b.step(&acts).unwrap().iter().map(|i| i.reward));
        poses.extend(b.envs.iter().map(|e| e.pose()));
    }
    (rewards, poses)
}

#[test]
fn batches_are_deterministic_for_a_seed() {
    let a = run_batch(7271);
    assert_eq!(a, run_batch(7271));
    assert_ne!(a.1, run_batch(861).1);
}

#[test]
fn rewards_follow_the_paper_terms() {
    let w = world(ActionSpace::Mh);
    let mut e = EgoEnv::new(&w, vec![0], 1);
    let r = w.cfg.reward.clone();
    // Idle: nothing new (redundancy), only the time penalty.
    let idle = e.step(Action::Multi { rotation: 0, length: 0, stop: false }).unwrap();
    assert!((idle.reward + r.rho).abs() < 1e-6, "idle reward {}", idle.reward);
    assert!(!idle.translation && !idle.collided);
    // Stop right away after 1 step since the last new object: no stop bonus.
    let st = e.step(ActionSpace::Mh.stop()).unwrap();
    assert!(st.done && st.stopped && !st.truncated);
    assert!((st.reward + r.rho).abs() < 1e-6);
    // A run into a wall collides; a stop after >= 5 stagnating steps earns the bonus.
    e.reset();
    let mut collided = None;
    for _ in 0..30 {
        let i = e.step(Action::Multi { rotation: 0, length: 20, stop: false }).unwrap();
        if i.collided {
            collided = Some(i);
            break;
        }
    }
    let c = collided.expect("2 m moves along one heading hit a wall within 30 steps");
    assert!(c.actual_dist < c.target_dist);
    for _ in 0..5 {
        e.step(Action::Multi { rotation: 0, length: 0, stop: false }).unwrap();
    }
    let stop = e.step(ActionSpace::Mh.stop()).unwrap();
    assert!((stop.reward - (r.stop_bonus - r.rho)).abs() < 1e-6, "stop reward {}", stop.reward);
    let s = e.episode_stats();
    assert!(s.collisions >= 1 && s.translations >= 1 && s.stopped);
}

#[test]
fn the_recall_reward_pays_progress_and_charges_time_collisions_and_what_stop_leaves() {
    use essg_sim::reward::{RewardKind, RewardParams};
    let reward = RewardParams { kind: RewardKind::Recall, ..RewardParams::default() };
    let w = EgoWorld::new(
        World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, reward: reward.clone(), ..EnvConfig::default() }).unwrap(),
    )
    .unwrap();
    let tau = w.cfg.graph.tau;
    let potential = |e: &Env| reward.recall_potential(e.graph().node_recall(), e.graph().progress(tau));
    let mut e = EgoEnv::new(&w, vec![0], 1);
    // Idle: only the step cost (the paper's reward paid its time penalty rho = 0.001).
    let idle = e.step(Action::Multi { rotation: 0, length: 0, stop: false }).unwrap();
    assert!((idle.reward + reward.step_cost).abs() < 1e-6, "idle reward {}", idle.reward);
    // Every step pays its potential difference less the step cost, a collision its penalty
    // (no movement bonus for the partial move).
    let (mut sum, mut collided, mut gained) = (0.0f32, false, false);
    let start = potential(&e);
    for k in 0..30 {
        let before = potential(&e);
        let i = e.step(Action::Multi { rotation: if k % 3 == 0 { 6 } else { 0 }, length: 20, stop: false }).unwrap();
        if i.done {
            break;
        }
        let expect = potential(&e) - before - reward.step_cost + if i.collided { reward.recall_collision } else { 0.0 };
        assert!((i.reward - expect).abs() < 1e-5, "step {k}: reward {} expected {expect}", i.reward);
        collided |= i.collided;
        gained |= potential(&e) > before;
        sum += i.reward;
    }
    assert!(collided && gained, "the walk should both collide and find something");
    assert!(sum.is_finite() && potential(&e) > start);
    // Stop is charged what is left to find.
    let nr = e.graph().node_recall();
    assert!(nr < 1.0);
    let stop = e.step(ActionSpace::Mh.stop()).unwrap();
    let expect = -reward.step_cost - reward.stop_left * (1.0 - nr);
    assert!(stop.stopped && (stop.reward - expect).abs() < 1e-5, "stop reward {} expected {expect}", stop.reward);
    // The budget's end pays nothing more than its step cost, unless `budget_left`: then it
    // is charged what is left as a Stop is, so stopping saves the step costs it skips.
    for budget_left in [false, true] {
        let r = RewardParams { budget_left, ..reward.clone() };
        let w = EgoWorld::new(
            World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps: 3, reward: r.clone(), ..EnvConfig::default() })
                .unwrap(),
        )
        .unwrap();
        let mut e = EgoEnv::new(&w, vec![0], 1);
        let idle = Action::Multi { rotation: 1, length: 0, stop: false };
        let mut last = None;
        for _ in 0..3 {
            let before = potential(&e);
            let i = e.step(idle).unwrap();
            last = Some((i, potential(&e) - before));
        }
        let (i, gain) = last.unwrap();
        assert!(i.truncated && !i.stopped);
        let left = if budget_left { r.stop_left * (1.0 - e.graph().node_recall()) } else { 0.0 };
        assert!(e.graph().node_recall() < 1.0);
        let expect = gain - r.step_cost - left;
        assert!((i.reward - expect).abs() < 1e-5, "budget_left {budget_left}: last reward {} expected {expect}", i.reward);
    }
    // The paper's configs keep the paper's reward.
    assert_eq!(EnvConfig::default().reward.kind, RewardKind::Paper);
    assert!(RewardParams { recall_collision: 0.1, ..reward.clone() }.validate().is_err());
}

#[test]
fn a_deadline_charges_the_steps_after_it_and_the_budget_s_end_what_is_left() {
    use essg_sim::reward::{RewardKind, RewardParams};
    let reward = RewardParams {
        kind: RewardKind::Recall,
        step_cost: 0.005,
        budget_left: true,
        deadline: 6,
        late_cost: 0.2,
        ..RewardParams::default()
    };
    let w = EgoWorld::new(
        World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps: 10, reward: reward.clone(), ..EnvConfig::default() })
            .unwrap(),
    )
    .unwrap();
    let tau = w.cfg.graph.tau;
    let potential = |e: &Env| reward.recall_potential(e.graph().node_recall(), e.graph().progress(tau));
    // Steps 1-6 cost step_cost, steps 7-10 late_cost; the 10th is also charged what is left.
    let mut e = EgoEnv::new(&w, vec![0], 1);
    let mut costs = Vec::new();
    for t in 1..=10u32 {
        let before = potential(&e);
        let i = e.step(Action::Multi { rotation: if t % 3 == 0 { 6 } else { 0 }, length: 10, stop: false }).unwrap();
        let mut cost = potential(&e) - before - i.reward + if i.collided { reward.recall_collision } else { 0.0 };
        if t == 10 {
            assert!(i.truncated && !i.stopped);
            cost -= reward.stop_left * (1.0 - e.graph().node_recall());
        } else {
            assert!(!i.done, "step {t} ended the episode");
        }
        costs.push(cost);
    }
    for (k, c) in costs.iter().enumerate() {
        let expect = if k < 6 { 0.005 } else { 0.2 };
        assert!((c - expect).abs() < 1e-5, "step {}: cost {c} expected {expect}", k + 1);
    }
    // A Stop at the deadline costs only the step's own step_cost and what is left; a Stop
    // one step later pays the late cost too.
    for (moves, cost) in [(5u32, 0.005f32), (6, 0.2)] {
        let mut e = EgoEnv::new(&w, vec![0], 1);
        for _ in 0..moves {
            e.step(Action::Multi { rotation: 1, length: 0, stop: false }).unwrap();
        }
        let nr = e.graph().node_recall();
        let stop = e.step(ActionSpace::Mh.stop()).unwrap();
        let expect = -cost - reward.stop_left * (1.0 - nr);
        assert!(stop.stopped && (stop.reward - expect).abs() < 1e-5, "stop after {moves}: reward {} expected {expect}", stop.reward);
    }
    // Refused: a deadline at or past the budget, one with no late cost above the step cost,
    // one on the paper's reward.
    let bad = |r: RewardParams, max_steps: u32| {
        EnvConfig { action_space: ActionSpace::Mh, max_steps, reward: r, ..EnvConfig::default() }.validate().unwrap_err().to_string()
    };
    assert!(bad(reward.clone(), 6).contains("env.reward.deadline"), "{}", bad(reward.clone(), 6));
    let e = bad(RewardParams { late_cost: 0.005, ..reward.clone() }, 10);
    assert!(e.contains("late_cost"), "{e}");
    let e = bad(RewardParams { kind: RewardKind::Paper, ..reward.clone() }, 10);
    assert!(e.contains("reward.deadline"), "{e}");
    assert!(EnvConfig { action_space: ActionSpace::Mh, max_steps: 10, reward: reward.clone(), ..EnvConfig::default() }.validate().is_ok());
    assert_eq!(RewardParams::default().deadline, 0);
}

#[test]
fn episodes_truncate_at_the_budget() {
    let w = world(ActionSpace::Sh16);
    let mut e = EgoEnv::new(&w, vec![2], 3);
    let mut last = None;
    for t in 1..=40 {
        let i = e.step(Action::Single(2)).unwrap(); // 45 degree turn in place
        assert_eq!(i.done, t == 40);
        last = Some(i);
    }
    assert!(last.unwrap().truncated);
    assert_eq!(e.episode_stats().length, 40);
    assert!(e.step(Action::Single(99)).is_err(), "foreign actions are refused");
}

#[test]
fn curriculum_masks_refuse_inadmissible_actions() {
    let w = world(ActionSpace::Mh);
    let mut e = EgoEnv::new(&w, vec![0], 5);
    e.set_stage(1);
    assert!(e.step(Action::Multi { rotation: 1, length: 3, stop: false }).is_err(), "15 degrees is not in stage 1");
    assert!(e.step(Action::Multi { rotation: 3, length: 3, stop: false }).is_ok());
}

#[test]
fn oracle_beats_random_on_heldout_kitchens() {
    let w = world(ActionSpace::Mh);
    let motions = ActionSpace::Mh.motions(4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let (mut r_sum, mut o_sum, mut n) = (0.0, 0.0, 0);
    for scene in 2..5 {
        let mut e = EgoEnv::new(&w, vec![scene], scene as u64);
        let mut oracle = Oracle::new(ActionSpace::Mh, 4);
        for _ in 0..4 {
            e.reset();
            while !e.step(random_action(ActionSpace::Mh, &motions, &mut rng)).unwrap().done {}
            r_sum += e.episode_stats().node_recall;
            e.reset();
            while !e.step(oracle.act(&e)).unwrap().done {}
            o_sum += e.episode_stats().node_recall;
            n += 1;
        }
    }
    let (r, o) = (r_sum / n as f32, o_sum / n as f32);
    assert!(o > r + 0.1 && o > 0.8, "oracle {o:.3} vs random {r:.3}");
}

/// Regression: the oracle used to take the idle motion forever once its lattice walk found
/// no move that shortened the distance (with 100 and 400 steps it kept its 40-step Node
/// Recall while its episodes grew to 68 and 254 steps). With no effective step limit every
/// episode must end by its own Stop, having completed at least what it completes in 40
/// steps, and never more than the start's coverable set.
#[test]
fn oracle_ends_its_episodes_by_stop() {
    use essg_sim::plan::coverage::{Coverage, Reach};
    let long =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps: 400, ..EnvConfig::default() }).unwrap())
            .unwrap();
    let short = world(ActionSpace::Mh);
    for scene in 2..5 {
        let reach = Reach::build(&long, scene, ActionSpace::Mh, 4);
        let (mut el, mut es) = (EgoEnv::new(&long, vec![scene], 11), EgoEnv::new(&short, vec![scene], 11));
        let (mut ol, mut os) = (Oracle::new(ActionSpace::Mh, 4), Oracle::new(ActionSpace::Mh, 4));
        for _ in 0..3 {
            el.reset();
            es.reset();
            assert_eq!((el.position(), el.heading()), (es.position(), es.heading()), "same starts");
            let cov = Coverage::of_start(&long, &reach, el.position(), el.heading());
            while !el.step(ol.act(&el)).unwrap().done {}
            while !es.step(os.act(&es)).unwrap().done {}
            let (l, s) = (el.episode_stats(), es.episode_stats());
            assert!(
                l.stopped && !l.truncated,
                "{}: the oracle ran to the 400-step budget ({} steps, recall {:.3})",
                l.scene,
                l.length,
                l.node_recall
            );
            assert!(l.length < 150, "{}: {} steps", l.scene, l.length);
            assert!(
                l.node_recall + 1e-6 >= s.node_recall,
                "{}: {:.3} with 400 steps, {:.3} with 40",
                l.scene,
                l.node_recall,
                s.node_recall
            );
            let found = el.graph().n_discovered;
            assert!(found as usize <= cov.n_coverable(), "{}: discovered {found}, coverable {}", l.scene, cov.n_coverable());
            assert!(cov.node_recall_ceiling() >= l.node_recall - 1e-6);
        }
    }
}

/// The explorer reads nothing of the ground truth: with every scene's ground-truth node list
/// emptied (which the oracle reads: it then stops at once), the explorer takes exactly the
/// same actions from the same starts. And on its own it beats the random policy at 40 steps.
/// The MH world with every scene's ground-truth node list emptied: what a policy that reads
/// no ground truth cannot tell from the real one.
fn blind_world() -> Arc<EgoWorld> {
    let mut blind = World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ..EnvConfig::default() }).unwrap();
    for s in &mut Arc::get_mut(&mut blind).expect("a fresh world").scenes {
        s.gt_nodes.clear();
    }
    EgoWorld::new(blind).unwrap()
}

#[test]
fn the_explorer_acts_on_what_it_has_seen_only() {
    let w = world(ActionSpace::Mh);
    let blind = blind_world();
    // One copy of each (space, stage)'s tables per world, for every planner that asks.
    let tables = w.reach_tables(ActionSpace::Mh, 4);
    assert!(Arc::ptr_eq(&tables, &w.reach_tables(ActionSpace::Mh, 4)) && Arc::ptr_eq(&tables, &w.motion_reach()));
    assert!(!Arc::ptr_eq(&tables, &w.reach_tables(ActionSpace::Mh, 3)) && !Arc::ptr_eq(&tables, &w.reach_tables(ActionSpace::Sh504, 4)));
    let explorer = || Oracle::explorer(Arc::clone(&tables), essg_sim::plan::policy::EXPLORER_FRONTIER);
    let motions = ActionSpace::Mh.motions(4);
    let (mut recall_explorer, mut recall_random) = (0.0, 0.0);
    for scene in 2..5 {
        let (mut a, mut b) = (EgoEnv::new(&w, vec![scene], 5), EgoEnv::new(&blind, vec![scene], 5));
        let (mut ea, mut eb) = (explorer(), explorer());
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(scene as u64);
        let mut r = EgoEnv::new(&w, vec![scene], 5);
        for _ in 0..3 {
            a.reset();
            b.reset();
            let (mut acts_a, mut acts_b) = (Vec::new(), Vec::new());
            loop {
                let x = ea.act(&a);
                acts_a.push(x);
                if a.step(x).unwrap().done {
                    break;
                }
            }
            loop {
                let x = eb.act(&b);
                acts_b.push(x);
                if b.step(x).unwrap().done {
                    break;
                }
            }
            assert_eq!(acts_a, acts_b, "scene {scene}: the explorer's actions changed with the ground truth");
            assert!(acts_a.len() > 1, "the explorer went on exploring");
            recall_explorer += a.episode_stats().node_recall;
            r.reset();
            while !r.step(essg_sim::plan::policy::random_action(ActionSpace::Mh, &motions, &mut rng)).unwrap().done {}
            recall_random += r.episode_stats().node_recall;
        }
        // Positive control: the oracle reads the ground truth, and stops at once without it.
        let mut o = Oracle::new(ActionSpace::Mh, 4);
        b.reset();
        assert_eq!(o.act(&b), ActionSpace::Mh.stop(), "the oracle stops when the ground truth holds nothing");
    }
    assert!(
        recall_explorer > recall_random + 0.3,
        "explorer {:.3} against random {:.3} (sums over 9 episodes)",
        recall_explorer,
        recall_random
    );
}

/// The one evaluation loop: every env of a batch runs to the end of its first episode (Stop
/// or the step budget), its recorded actions replay to the same statistics, and policies
/// evaluated with the same seed start from the same poses (paired rows).
#[test]
fn the_evaluation_loop_runs_each_env_to_the_end_of_its_first_episode_from_shared_starts() {
    use essg_sim::eval::first_episodes;
    use essg_sim::plan::policy::ReferenceBatch;
    let w = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, max_steps: 12, ..EnvConfig::default() }).unwrap())
        .unwrap();
    let run =
        |policy: &str, seed: u64| first_episodes(&mut ReferenceBatch::new(&w, 1, 6, 4, seed, policy, Default::default()).unwrap()).unwrap();
    let (random, oracle) = (run("random", 3), run("oracle", 3));
    assert_eq!(random.len(), 6);
    let starts = |v: &[essg_sim::eval::FirstEpisode]| v.iter().map(|f| f.start).collect::<Vec<_>>();
    assert_eq!(starts(&random), starts(&oracle), "the same seed gives every policy the same start poses");
    assert_ne!(starts(&random), starts(&run("random", 4)), "another seed, other starts");
    assert!(starts(&random).windows(2).any(|p| p[0] != p[1]), "the envs of a batch start apart");
    for f in random.iter().chain(&oracle) {
        assert_eq!(f.actions.len() as u32, f.stats.length, "one action per step");
        assert!(f.stats.stopped || (f.stats.truncated && f.stats.length == 12), "an episode ends by Stop or at the budget: {:?}", f.stats);
        let mut e = EgoEnv::new(&w, vec![1], 0);
        e.set_stage(4);
        e.reset_to(1, f.start.0, f.start.1);
        for &a in &f.actions {
            e.step(a).unwrap();
        }
        assert_eq!(e.episode_stats().node_recall, f.stats.node_recall, "the actions replay to the same recall");
    }
    assert!(
        oracle.iter().map(|f| f.stats.node_recall).sum::<f32>() > random.iter().map(|f| f.stats.node_recall).sum::<f32>(),
        "the oracle beats random on the same starts"
    );
}

/// `[env.ego] motions`: each motion's inputs say what taking it does, as stepping the env
/// with it shows: whether it collides, how far it goes, and the gain toward tau of the nodes
/// already seen; the view's unseen fraction falls once the agent has looked.
#[test]
fn the_per_motion_inputs_foretell_each_motion() {
    use essg_sim::plan::affordance::{motion_features, Extras, MOTION_FEATURES, MOTION_INPUTS};
    use essg_sim::plan::ego::EgoConfig;
    let ego = EgoConfig { enabled: true, motions: true, ..EgoConfig::default() };
    let w =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego.clone(), ..EnvConfig::default() }).unwrap())
            .unwrap();
    assert!(World::new(cache(), EnvConfig { action_space: ActionSpace::Sh16, ego, ..EnvConfig::default() }).is_err(), "MH motions only");
    // Walk at random until some motion would add to a node seen below tau.
    let mut e = EgoEnv::new(&w, vec![0, 1, 2, 3, 4], 4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    let motions = ActionSpace::Mh.motions(4);
    let mut f = motion_features(&e, &w.motion_reach().get(&w, e.scene()), Extras::walk(false));
    for _ in 0..2000 {
        if e.steps() > 0 && f.chunks(MOTION_FEATURES).any(|x| x[2] > 0.0) {
            break;
        }
        let a = motions[rand::Rng::gen_range(&mut rng, 0..motions.len())];
        if e.step(a).unwrap().done {
            e.reset();
        }
        f = motion_features(&e, &w.motion_reach().get(&w, e.scene()), Extras::walk(false));
    }
    let tau = w.cfg.graph.tau;
    assert_eq!(f.len(), MOTION_INPUTS);
    let o = essg_sim::obs::observe(&e);
    assert_eq!(o.ego.len(), w.cfg.ego.len());
    assert_eq!(o.ego[o.ego.len() - MOTION_INPUTS..], f[..], "the observation ends with them");
    let seen: Vec<u32> = e.graph().nodes().map(|(o, _)| o).filter(|&o| e.graph().is_gt_node(o)).collect();
    let held = |e: &Env| seen.iter().map(|&o| e.graph().g[o as usize].min(tau)).sum::<f32>();
    let (mut collisions, mut gains) = (0, 0);
    for r in 0..24u8 {
        for l in 0..21u8 {
            let x = &f[(r as usize * 21 + l as usize) * MOTION_FEATURES..][..MOTION_FEATURES];
            let mut c = EgoEnv::restore(&w, e.snapshot()).unwrap();
            let (x0, z0) = c.world().scenes[c.scene()].space.position_xz(c.position());
            let before = held(&c);
            let i = c.step(Action::Multi { rotation: r, length: l, stop: false }).unwrap();
            let (x1, z1) = c.world().scenes[c.scene()].space.position_xz(c.position());
            assert_eq!(x[0] == 1.0, i.collided, "({r}, {l}) collides");
            assert!((x[1] - ((x1 - x0).powi(2) + (z1 - z0).powi(2)).sqrt() / 2.0).abs() < 1e-5, "({r}, {l}) covers");
            assert!((x[2] - (held(&c) - before)).abs() < 1e-5, "({r}, {l}) gains {} for the seen nodes, not {}", held(&c) - before, x[2]);
            assert!((0.0..=1.0).contains(&x[3]));
            // The frontier: the worth of the cells the step's view newly shows.
            let view = &w.views[c.scene()];
            let shown_before: Vec<bool> = (0..view.len()).map(|k| e.memory().shown.contains(k)).collect();
            let new: f32 = (0..view.len()).filter(|&k| c.memory().shown.contains(k) && !shown_before[k]).map(|k| view.value(k)).sum();
            let cone = view.cone_len(c.heading()) as f32;
            assert!((x[3] * cone - new).abs() < 1e-3, "({r}, {l}) shows {new} of unseen worth, not {}", x[3] * cone);
            collisions += i.collided as u32;
            gains += (x[2] > 0.0) as u32;
            if (r, l) == (0, 0) {
                assert_eq!(x[3], 0.0, "the current view has been shown");
            }
        }
    }
    assert!(collisions > 0 && collisions < 504, "{collisions} of 504 motions collide");
    assert!(gains > 0, "some motion adds to a seen node");
}

/// A scene's lattice positions by the world cell (`ego::cell_key`) of `cell` metres that holds
/// each: the frontier's floor cells.
fn positions_by_cell(s: &essg_sim::env::EnvScene, cell: f32) -> std::collections::HashMap<(i32, i32), u32> {
    (0..s.space.num_positions() as u32)
        .map(|p| {
            let (x, z) = s.space.position_xz(p);
            (essg_sim::plan::ego::cell_key(cell, x, z), p)
        })
        .collect()
}

/// The frontier grid (`frontier::SceneView`) of a real kitchen: an edge cell of a straight
/// counter is shown to a viewer 1 m in front of it facing it, and not to one beside the
/// counter looking along it, though the cell lies in that view's cone; floor cells are shown
/// from any side; deep cells are worth `DEEP_VALUE`, the others 1.
#[test]
fn the_room_s_edges_are_shown_from_in_front_only() {
    use essg_sim::plan::ego::{cell_key, in_view};
    use essg_sim::plan::frontier::{DEEP_VALUE, EDGE_CELLS};
    let w = world(ActionSpace::Mh);
    let cell = w.cfg.ego.cell;
    let (mut front, mut side) = (0, 0);
    for (si, s) in w.scenes.iter().enumerate() {
        let view = &w.views[si];
        let at = positions_by_cell(s, cell);
        // The heading that looks most nearly along (dx, dz).
        let facing = |dx: f32, dz: f32| {
            (0..s.space.headings)
                .max_by(|&a, &b| {
                    let d = |h: u16| {
                        essg_sim::geom::heading_xz(s.space.heading_deg(h)).0 * dx
                            + essg_sim::geom::heading_xz(s.space.heading_deg(h)).1 * dz
                    };
                    d(a).total_cmp(&d(b))
                })
                .unwrap()
        };
        for k in 0..view.len() {
            let (i, j) = view.cell_of(k);
            let floor = at.contains_key(&(i, j));
            let near_floor = (-EDGE_CELLS..=EDGE_CELLS).any(|a| (-EDGE_CELLS..=EDGE_CELLS).any(|b| at.contains_key(&(i + a, j + b))));
            let expected = if floor || near_floor { 1.0 } else { DEEP_VALUE };
            assert_eq!(view.value(k), expected, "{}: worth of cell {:?}", s.name, (i, j));
            if floor {
                assert_eq!(view.normal(k), None, "floor cells have no face");
            }
            // A straight counter: the normal along a grid axis.
            let Some((nx, nz)) = view.normal(k) else { continue };
            let (ax, az) = (nx.round() as i32, nz.round() as i32);
            if (nx.abs().max(nz.abs())) < 0.99 {
                continue;
            }
            // 1 m (4 cells) in front.
            if let Some(&p) = at.get(&(i + 4 * ax, j + 4 * az)) {
                let h = facing(-ax as f32, -az as f32);
                assert!(view.shown(s, p, h).any(|x| x == k), "{}: edge cell {:?} not shown from 1 m in front", s.name, (i, j));
                front += 1;
            }
            // Beside it along the counter, 1 m away and 0.25 m out, looking back along it:
            // in the cone, yet not shown.
            let (tx, tz) = (-az, ax);
            if let Some(&p) = at.get(&(i + 4 * tx + ax, j + 4 * tz + az)) {
                let (px, pz) = s.space.position_xz(p);
                let (dx, dz) = (i as f32 * cell - px, j as f32 * cell - pz);
                let h = facing(dx, dz);
                if in_view(s.space.heading_deg(h), dx, dz, w.cfg.ego.view_distance) {
                    assert!(!view.shown(s, p, h).any(|x| x == k), "{}: edge cell {:?} shown from its side", s.name, (i, j));
                    side += 1;
                }
            }
        }
        // Floor cells from any heading that covers them: the viewer's own cell, every heading.
        let p = 0;
        let (x, z) = s.space.position_xz(p);
        let own = view.index(cell_key(cell, x, z)).unwrap();
        for h in 0..s.space.headings {
            assert!(view.shown(s, p, h).any(|x| x == own), "{}: a view shows the viewer's own floor cell", s.name);
        }
    }
    assert!(front > 20 && side > 20, "the kitchens hold straight counters seen from in front ({front}) and from the side ({side})");
}

/// The poses of the explorer's first episode on the third kitchen of `w`.
fn explorer_path(w: &Arc<EgoWorld>) -> Vec<u32> {
    let mut e = EgoEnv::new(w, vec![2], 5);
    let mut x = Oracle::explorer(w.reach_tables(ActionSpace::Mh, 4), essg_sim::plan::policy::EXPLORER_FRONTIER);
    let mut poses = Vec::new();
    while !e.step(x.act(&e)).unwrap().done {
        poses.push(e.pose());
    }
    poses
}

/// `[env.ego] floor_worth` and `deep_worth` set what the frontier's floor and deep cells are
/// worth (edge cells stay 1; the facing rule is unchanged), a view's unseen worth is the
/// sum of its cells' worths, and the explorer follows them: its episode changes.
#[test]
fn the_frontier_s_worths_are_the_config_s() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::frontier::{Shown, DEEP_VALUE};
    let plain = world(ActionSpace::Mh);
    let ego = EgoConfig { floor_worth: 0.0, deep_worth: 0.05, ..EgoConfig::default() };
    let w = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    let (mut floors, mut edges, mut deeps) = (0, 0, 0);
    for si in 0..w.scenes.len() {
        let (a, b) = (&plain.views[si], &w.views[si]);
        let s = &w.scenes[si];
        let floor = positions_by_cell(s, w.cfg.ego.cell);
        assert_eq!(a.len(), b.len());
        for k in 0..a.len() {
            let expected = if floor.contains_key(&a.cell_of(k)) {
                floors += 1;
                0.0
            } else if a.value(k) == DEEP_VALUE {
                deeps += 1;
                0.05
            } else {
                edges += 1;
                1.0
            };
            assert_eq!(b.value(k), expected, "{}: cell {k}", s.name);
            assert_eq!(a.normal(k), b.normal(k), "the facing rule does not depend on the worths");
        }
        // A view's unseen worth is the sum of its cells' worths: none from floor now.
        let (p, h) = (0, 0);
        let fresh = Shown::default();
        let sum: f32 = b.shown(s, p, h).map(|k| b.value(k)).sum();
        assert_eq!(fresh.unseen_worth(b, s, p, h), sum);
        assert!(
            fresh.unseen_worth(a, s, p, h) > fresh.unseen_worth(b, s, p, h),
            "the start's own floor is worth something only by default"
        );
    }
    assert!(floors > 100 && edges > 100 && deeps > 100, "each class is present ({floors}, {edges}, {deeps})");
    // The explorer follows the worths: its first episode on a kitchen differs.
    assert_ne!(explorer_path(&plain), explorer_path(&w), "the explorer reads the frontier's worths");
    let bad = EgoConfig { floor_worth: -0.1, ..EgoConfig::default() };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("ego.floor_worth"), "{err}");
}

/// Along the explorer's own episodes on three real kitchens (one-step or two-step, with
/// the per-motion inputs of `extras`): each motion it scores has the score
/// `gain + frontier * worth + 0.8 * ahead - 0.01 * collided` read from that motion's inputs (worth = the
/// frontier input times the view's cone, ahead the look-ahead input or 0 without it), and
/// the motion it takes is one the inputs rank first. Returns the greedy choices, the
/// motions scored, those whose look-ahead input is worth something, and the states with one
/// step left (where every look-ahead input must be 0).
fn explorer_scores_from_inputs(lookahead: bool, extras: essg_sim::plan::affordance::Extras) -> (usize, usize, usize, usize) {
    use essg_sim::plan::affordance::{features_per_motion, motion_features};
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::policy::{EXPLORER_FRONTIER, LOOKAHEAD};
    let ego = EgoConfig { enabled: true, motions: true, walk: extras.walk, ahead: extras.ahead, ..EgoConfig::default() };
    let w = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    let k = features_per_motion(extras);
    let (mut scored, mut greedy, mut ahead_pays, mut last) = (0, 0, 0, 0);
    for scene in [0, 2, 4] {
        let mut e = EgoEnv::new(&w, vec![scene], 11);
        let mut x = Oracle::explorer(w.reach_tables(ActionSpace::Mh, 4), EXPLORER_FRONTIER).with_lookahead(lookahead);
        e.reset();
        loop {
            let f = motion_features(&e, &w.motion_reach().get(&w, e.scene()), extras);
            assert_eq!(f.len(), 504 * k);
            let a = x.act(&e);
            let view = &w.views[e.scene()];
            let ahead = |r: usize, l: usize| if extras.ahead { f[(r * 21 + l) * k + k - 1] } else { 0.0 };
            let score = |r: usize, l: usize, h1: u16| {
                let m = &f[(r * 21 + l) * k..][..k];
                m[2] + EXPLORER_FRONTIER * m[3] * view.cone_len(h1) as f32 + LOOKAHEAD * ahead(r, l) - if m[0] == 1.0 { 0.01 } else { 0.0 }
            };
            let heading_after = |r: usize| ((e.heading() as usize + r) % 24) as u16;
            if w.cfg.max_steps - e.steps() <= 1 {
                assert!((0..24).all(|r| (0..21).all(|l| ahead(r, l) == 0.0)), "no look-ahead with one step left");
                last += 1;
            }
            if !x.last_scores.is_empty() {
                greedy += 1;
                let mut best = f32::MIN;
                for &(b, s, _) in &x.last_scores {
                    let Action::Multi { rotation, length, .. } = b else { panic!("an MH motion") };
                    let (r, l) = (rotation as usize, length as usize);
                    let from_inputs = score(r, l, heading_after(r));
                    assert!((s - from_inputs).abs() < 1e-4, "({r}, {l}): the explorer scores {s}, the inputs {from_inputs}");
                    ahead_pays += (ahead(r, l) > 1e-4) as usize;
                    best = best.max(from_inputs);
                    scored += 1;
                }
                let Action::Multi { rotation, length, .. } = a else { panic!("a motion") };
                let taken = score(rotation as usize, length as usize, heading_after(rotation as usize));
                assert!(taken >= best - 1e-4, "the explorer took a motion the inputs rank {taken}, below their best {best}");
            }
            if e.step(a).unwrap().done {
                break;
            }
        }
    }
    (greedy, scored, ahead_pays, last)
}

/// The per-motion inputs hold every term of the one-step explorer's choice
/// (`explorer_scores_from_inputs`, without the look-ahead input).
#[test]
fn the_one_step_explorer_s_scores_are_read_from_the_per_motion_inputs() {
    let (greedy, scored, _, _) = explorer_scores_from_inputs(false, essg_sim::plan::affordance::Extras::walk(false));
    assert!(greedy > 30 && scored > 10_000, "{greedy} greedy choices, {scored} motions scored");
}

/// `[env.ego] ahead`: the sixth per-motion input holds the two-step explorer's look-ahead,
/// so its every score too is a weighting of the motion's inputs
/// (`explorer_scores_from_inputs`), and the prior weighs the look-ahead as the explorer does.
/// Validation: the look-ahead needs the walk.
#[test]
fn the_two_step_explorer_s_scores_are_read_from_the_per_motion_inputs() {
    use essg_sim::plan::affordance::{explorer_weights, features_per_motion, Extras};
    use essg_sim::plan::ego::EgoConfig;
    let ego = EgoConfig { enabled: true, motions: true, walk: false, ahead: true, ..EgoConfig::default() };
    let err = ego.validate().unwrap_err().to_string();
    assert!(err.contains("ego.ahead"), "{err}");
    let extras = Extras { walk: true, ahead: true };
    assert_eq!(EgoConfig { walk: true, ..ego }.motion_len(), 504 * 6);
    assert_eq!(explorer_weights(features_per_motion(extras))[5], essg_sim::plan::policy::LOOKAHEAD);
    let (greedy, scored, ahead_pays, last) = explorer_scores_from_inputs(true, extras);
    assert!(
        greedy > 30 && scored > 10_000 && ahead_pays > 1000,
        "{greedy} greedy choices, {scored} motions scored, {ahead_pays} with a look-ahead worth something"
    );
    assert!(last > 0, "an episode reached its last step");
}

/// `[env.ego] sight`: a view shows a share of each cell by its distance band, the memory
/// keeps the share still unshown, and a view's unseen worth is each cell's worth times both:
/// a second view from the same pose is worth what the first left. Without bands a view
/// shows all of a cell (the default's frontier). Shares outside (0, 1] are refused.
#[test]
fn the_frontier_s_sight_shares_a_cell_between_views() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::frontier::{sight_share, Shown};
    let sight = vec![0.32, 0.72, 0.91];
    assert_eq!(
        (sight_share(&sight, 1.5, 0.1), sight_share(&sight, 1.5, 0.7), sight_share(&sight, 1.5, 1.4), sight_share(&sight, 1.5, 1.6)),
        (0.32, 0.72, 0.91, 0.91)
    );
    assert_eq!(sight_share(&[], 1.5, 0.7), 1.0);
    let plain = world(ActionSpace::Mh);
    let w = EgoWorld::new(
        World::new(
            cache(),
            EnvConfig {
                action_space: ActionSpace::Mh,
                ego: EgoConfig { sight: sight.clone(), ..EgoConfig::default() },
                ..EnvConfig::default()
            },
        )
        .unwrap(),
    )
    .unwrap();
    let (mut checked, mut bands) = (0, [0usize; 3]);
    for si in 0..w.scenes.len() {
        let (a, b) = (&plain.views[si], &w.views[si]);
        let s = &w.scenes[si];
        for p in (0..s.space.num_positions() as u32).step_by(7) {
            let h = (p % s.space.headings as u32) as u16;
            let cells: Vec<usize> = a.shown(s, p, h).collect();
            let shares: Vec<(usize, f32)> = b.sights(s, p, h).collect();
            assert_eq!(cells, shares.iter().map(|x| x.0).collect::<Vec<_>>(), "the bands change no cell a view shows");
            assert!(a.sights(s, p, h).all(|x| x.1 == 1.0), "without bands a view shows all of a cell");
            for &(_, q) in &shares {
                bands[sight.iter().position(|&x| x == q).expect("a band's share")] += 1;
            }
            let mut m = Shown::default();
            let fresh: f32 = shares.iter().map(|&(k, q)| b.value(k) * q).sum();
            assert!((m.unseen_worth(b, s, p, h) - fresh).abs() < 1e-4);
            m.show(b, s, p, h);
            let left: f32 = shares.iter().map(|&(k, q)| b.value(k) * (1.0 - q) * q).sum();
            assert!((m.unseen_worth(b, s, p, h) - left).abs() < 1e-4, "{}: a second view is worth what the first left", s.name);
            assert!(shares.iter().all(|&(k, q)| m.contains(k) && (m.unshown(k) - (1.0 - q)).abs() < 1e-6));
            let mut full = Shown::default();
            full.show(a, s, p, h);
            assert_eq!(full.unseen_worth(a, s, p, h), 0.0, "without bands a view leaves nothing of what it showed");
            checked += 1;
        }
    }
    assert!(checked > 50 && bands.iter().all(|&n| n > 100), "{checked} views, cells per band {bands:?}");
    // A state saved before the shares (one flag per cell) still restores: shown is 0 left.
    let flags = rmp_serde::to_vec_named(&vec![true, false, true]).unwrap();
    let old: Shown = rmp_serde::from_slice(&flags).expect("the flags of an earlier version restore");
    assert_eq!((old.unshown(0), old.unshown(1), old.unshown(2), old.contains(1)), (0.0, 1.0, 0.0, false));
    let mut now = Shown::default();
    now.show(&w.views[0], &w.scenes[0], 0, 0);
    assert_eq!(rmp_serde::from_slice::<Shown>(&rmp_serde::to_vec_named(&now).unwrap()).unwrap(), now, "the shares round-trip");
    for bad in [vec![0.0], vec![1.5], vec![f32::NAN], vec![0.5; 17]] {
        let err = EgoConfig { sight: bad.clone(), ..EgoConfig::default() }.validate().unwrap_err().to_string();
        assert!(err.contains("ego.sight"), "{bad:?}: {err}");
    }
}

/// The actions of one episode of the explorer with Stop rule `rule` on `scene` (seed 5).
fn explorer_episode(
    w: &Arc<EgoWorld>,
    tables: &Arc<essg_sim::plan::coverage::ReachTables>,
    scene: usize,
    rule: essg_sim::plan::policy::StopRule,
) -> Vec<Action> {
    let mut e = EgoEnv::new(w, vec![scene], 5);
    let mut x = Oracle::explorer(Arc::clone(tables), essg_sim::plan::policy::EXPLORER_FRONTIER).with_stop(rule);
    e.reset();
    let mut acts = Vec::new();
    loop {
        let a = x.act(&e);
        acts.push(a);
        if e.step(a).unwrap().done {
            break;
        }
    }
    acts
}

/// The explorer's Stop below a score (`StopRule::below`): without it the explorer walks every
/// episode to the budget; with a threshold above any score it stops at once; with one in
/// between its episodes end by Stop, shorter, and it takes the same actions until then.
#[test]
fn the_explorer_stops_below_its_threshold() {
    let w = world(ActionSpace::Mh);
    let tables = w.reach_tables(ActionSpace::Mh, 4);
    let budget = w.cfg.max_steps as usize;
    let (mut stopped, mut shorter) = (0, 0);
    for scene in 2..5 {
        let run = |t: Option<f32>| explorer_episode(&w, &tables, scene, essg_sim::plan::policy::StopRule::below(t));
        let free = run(None);
        assert_eq!(free.len(), budget, "scene {scene}: without a threshold the explorer walks to the budget");
        assert!(!free.contains(&ActionSpace::Mh.stop()));
        assert_eq!(run(Some(1e9)), vec![ActionSpace::Mh.stop()], "above every score it stops at once");
        let some = run(Some(0.01));
        if some.last() == Some(&ActionSpace::Mh.stop()) {
            stopped += 1;
            shorter += (some.len() < budget) as usize;
            assert_eq!(&some[..some.len() - 1], &free[..some.len() - 1], "scene {scene}: the same walk until the Stop");
        }
    }
    assert!(stopped >= 2 && shorter == stopped, "{stopped} of 3 episodes stopped at 0.01, {shorter} before the budget");
}

/// The explorer's other Stop rules (`StopRule`): with `at` it ends every episode by Stop as
/// that step and walks as it does without until then; with the score threshold above every
/// score, a rate or a worth left that nothing reaches leaves the rule stopping at once,
/// while one that every walk's start reaches walks on; exceptions without the threshold,
/// and thresholds that are not positive, are refused by name.
#[test]
fn the_explorer_stops_by_its_clock_its_walk_s_rate_and_what_is_left() {
    use essg_sim::plan::policy::StopRule;
    let w = world(ActionSpace::Mh);
    let tables = w.reach_tables(ActionSpace::Mh, 4);
    let run = |scene: usize, rule: StopRule| explorer_episode(&w, &tables, scene, rule);
    let stop = ActionSpace::Mh.stop();
    let always = Some(1e9);
    for scene in 2..5 {
        let free = run(scene, StopRule::default());
        let clock = run(scene, StopRule { at: Some(7), ..StopRule::default() });
        assert_eq!(clock.len(), 7, "scene {scene}: Stop as step 7");
        assert_eq!(clock[6], stop);
        assert_eq!(&clock[..6], &free[..6], "scene {scene}: the same walk until the clock's Stop");
        assert_eq!(
            run(scene, StopRule { below: always, rate: Some(1e9), ..StopRule::default() }),
            vec![stop],
            "no walk reaches a rate of 1e9"
        );
        assert_eq!(run(scene, StopRule { below: always, left: Some(1e9), ..StopRule::default() }), vec![stop], "no kitchen holds 1e9 left");
        for rule in [
            StopRule { below: always, rate: Some(1e-6), ..StopRule::default() },
            StopRule { below: always, left: Some(1e-3), ..StopRule::default() },
        ] {
            let walked = run(scene, rule);
            assert!(walked.len() > 3 && walked[0] != stop, "scene {scene}: {rule:?} walks on at first, {} steps", walked.len());
        }
    }
    let key = |f: &str| format!("x.{f}");
    assert!(StopRule { below: Some(0.01), rate: Some(0.005), rise: 4.0, left: Some(50.0), at: Some(30) }.validate(key).is_ok());
    for (bad, field) in [
        (StopRule { rate: Some(0.005), ..StopRule::default() }, "x.below"),
        (StopRule { left: Some(5.0), ..StopRule::default() }, "x.below"),
        (StopRule { below: Some(0.0), ..StopRule::default() }, "x.below"),
        (StopRule { below: Some(0.01), rate: Some(f32::NAN), ..StopRule::default() }, "x.rate"),
        (StopRule { below: Some(0.01), rise: -1.0, ..StopRule::default() }, "x.rise"),
        (StopRule { below: Some(0.01), left: Some(-2.0), ..StopRule::default() }, "x.left"),
        (StopRule { at: Some(0), ..StopRule::default() }, "x.at"),
    ] {
        let e = bad.validate(key).unwrap_err().to_string();
        assert!(e.contains(field), "{bad:?}: {e}");
    }
}

/// `Shown::edge_left`, the worth the edge cells still hold that some pose can show: more
/// than 0 before any view, never rising as views add up without new objects noted, and 0
/// once every pose of the scene has looked (nested bands: each cell then holds the largest
/// share any pose shows; without bands every shown cell is shown whole).
#[test]
fn the_worth_left_falls_to_zero_once_every_pose_has_looked() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::frontier::Shown;
    for ego in [EgoConfig::default(), EgoConfig { sight: vec![0.2, 0.5, 0.9], sight_nested: true, ..EgoConfig::default() }] {
        let w = EgoWorld::new(
            World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego.clone(), ..EnvConfig::default() }).unwrap(),
        )
        .unwrap();
        for si in 0..w.scenes.len() {
            let (v, s) = (&w.views[si], &w.scenes[si]);
            let mut m = Shown::default();
            let mut last = m.edge_left(v, s);
            assert!(last > 0.0, "{}: edges to see", s.name);
            for p in 0..s.space.num_positions() as u32 {
                for h in 0..s.space.headings {
                    m.show(v, s, p, h);
                }
                let now = m.edge_left(v, s);
                assert!(now <= last + 1e-3, "{}: {now} after {last}", s.name);
                last = now;
            }
            assert!(last.abs() < 1e-3, "{} ({:?}): {last} left after every pose", s.name, ego.sight);
        }
    }
}

/// `[env.ego] sight_nested`: a cell keeps the largest share any view has shown of it, so a
/// view is worth per cell only what its share exceeds that by: a second view from the same
/// pose is worth nothing, two views of a cell from the near band add up to no more than one,
/// and a farther view still adds its band's excess. The kept products and the memory
/// restored from its stored shares (which has none) give the same worths. Nesting without
/// bands or a sight model is refused.
#[test]
fn nested_sight_keeps_the_largest_share_a_view_has_shown() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::frontier::Shown;
    let sight = vec![0.32, 0.72, 0.91];
    let ego = |nested| EgoConfig { sight: sight.clone(), sight_nested: nested, ..EgoConfig::default() };
    let apart =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego(false), ..EnvConfig::default() }).unwrap())
            .unwrap();
    let w =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego(true), ..EnvConfig::default() }).unwrap())
            .unwrap();
    let (mut pairs, mut excess, mut differs) = (0, 0, 0);
    for si in 0..w.scenes.len() {
        let (v, s) = (&w.views[si], &w.scenes[si]);
        let n = s.space.num_positions() as u32;
        for p in (0..n).step_by(5) {
            let h = (p % s.space.headings as u32) as u16;
            let shares: Vec<(usize, f32)> = v.sights(s, p, h).collect();
            assert_eq!(shares, apart.views[si].sights(s, p, h).collect::<Vec<_>>(), "nesting changes no view's shares");
            let mut m = Shown::default();
            let fresh: f32 = shares.iter().map(|&(k, q)| v.value(k) * q).sum();
            assert!((m.unseen_worth(v, s, p, h) - fresh).abs() < 1e-4, "a first view is worth what it is without nesting");
            m.show(v, s, p, h);
            assert!(shares.iter().all(|&(k, q)| (m.unshown(k) - (1.0 - q)).abs() < 1e-6));
            assert_eq!(m.unseen_worth(v, s, p, h), 0.0, "{}: a second view from the same pose adds nothing", s.name);
            m.show(v, s, p, h);
            assert!(shares.iter().all(|&(k, q)| (m.unshown(k) - (1.0 - q)).abs() < 1e-6), "a view shown twice keeps its share");
            // Another pose: per cell, what its share exceeds the first view's by.
            let (p2, h2) = ((p * 7 + 3) % n, (h + 1) % s.space.headings);
            let want: f32 = v.sights(s, p2, h2).map(|(k, q)| v.value(k) * (q - (1.0 - m.unshown(k))).max(0.0)).sum();
            let got = m.unseen_worth(v, s, p2, h2);
            assert!((got - want).abs() < 1e-4, "{}: {got} against {want}", s.name);
            let restored: Shown = rmp_serde::from_slice(&rmp_serde::to_vec_named(&m).unwrap()).unwrap();
            assert_eq!(restored.unseen_worth(v, s, p2, h2).to_bits(), got.to_bits(), "the kept worths and the stored shares agree");
            let mut indep = Shown::default();
            indep.show(&apart.views[si], s, p, h);
            differs += ((indep.unseen_worth(&apart.views[si], s, p2, h2) - got).abs() > 1e-4) as usize;
            excess += v.sights(s, p2, h2).any(|(k, q)| m.contains(k) && q > 1.0 - m.unshown(k) + 1e-6) as usize;
            pairs += 1;
        }
    }
    assert!(
        pairs > 50 && excess > 10 && differs > 10,
        "{pairs} pairs of views, {excess} with a cell shown better the second time, {differs} worth another sum than without nesting"
    );
    let err = EgoConfig { sight_nested: true, ..EgoConfig::default() }.validate().unwrap_err().to_string();
    assert!(err.contains("ego.sight_nested"), "{err}");
}

/// The explorer reads the frontier's worth of its motions' end views from what the
/// per-motion inputs of the same state counted (`Oracle::act_given`, the teacher's way)
/// instead of counting it again, the two-step explorer their look-ahead too (`[env.ego]
/// ahead`): along its own episodes on real kitchens, one-step and two-step, it scores every
/// motion as it does alone, to the last bit, and takes the same action in every state.
#[test]
fn the_explorer_given_the_inputs_worth_acts_as_it_does_alone() {
    use essg_sim::plan::affordance::{motion_terms, Extras, MOTIONS};
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::policy::EXPLORER_FRONTIER;
    let ego = EgoConfig { enabled: true, motions: true, walk: true, ..EgoConfig::default() };
    let w = EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego, ..EnvConfig::default() }).unwrap()).unwrap();
    for lookahead in [false, true] {
        let (mut states, mut scored) = (0, 0);
        for scene in [0, 2, 4] {
            let mut e = EgoEnv::new(&w, vec![scene], 7);
            let explorer = || Oracle::explorer(w.reach_tables(ActionSpace::Mh, 4), EXPLORER_FRONTIER).with_lookahead(lookahead);
            let (mut alone, mut given) = (explorer(), explorer());
            for _ in 0..2 {
                e.reset();
                loop {
                    // The two-step explorer reads the look-ahead too.
                    let (_, worth) = motion_terms(&e, &w.motion_reach().get(&w, e.scene()), Extras { walk: true, ahead: lookahead });
                    assert_eq!(worth.len(), MOTIONS * (1 + lookahead as usize));
                    let a = alone.act(&e);
                    let b = given.act_given(&e, Some(&worth));
                    assert_eq!(a, b, "lookahead {lookahead}, step {} of scene {scene}", e.steps());
                    assert_eq!(alone.last_scores, given.last_scores, "the same scores");
                    states += 1;
                    scored += alone.last_scores.len();
                    if e.step(a).unwrap().done {
                        break;
                    }
                }
            }
        }
        assert!(states >= 200 && scored > 10_000, "lookahead {lookahead}: {states} states, {scored} motions scored");
    }
}

/// `[env.ego] walk`: the fifth per-motion input is the one-step explorer's walk. Along its own
/// episodes on real kitchens, where it chooses among scored motions no motion has the walk's
/// input; where it walks to a far target, its motion is one the input marks (the input
/// chooses its target afresh each step, the explorer holds its own, so they may part after
/// the first step of a walk: most of its walking steps must still agree).
#[test]
fn the_walk_input_marks_the_explorer_s_walk() {
    use essg_sim::plan::affordance::{features_per_motion, motion_features, motion_inputs, Extras, MOTION_FEATURES};
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::policy::EXPLORER_FRONTIER;
    let ego = EgoConfig { enabled: true, motions: true, walk: true, ..EgoConfig::default() };
    assert!(EgoConfig { motions: false, ..ego.clone() }.validate().is_err(), "the walk is a per-motion input");
    let w =
        EgoWorld::new(World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego.clone(), ..EnvConfig::default() }).unwrap())
            .unwrap();
    assert_eq!(w.cfg.ego.motion_len(), motion_inputs(Extras::walk(true)));
    let k = features_per_motion(Extras::walk(true));
    let (mut greedy, mut walking, mut marked) = (0, 0, 0);
    for scene in [0, 1, 2, 3, 4] {
        let mut e = EgoEnv::new(&w, vec![scene], 5);
        let mut x = Oracle::explorer(w.reach_tables(ActionSpace::Mh, 4), EXPLORER_FRONTIER).with_lookahead(false);
        for _ in 0..3 {
            e.reset();
            loop {
                let f = motion_features(&e, &w.motion_reach().get(&w, e.scene()), Extras::walk(true));
                assert_eq!(f.len(), motion_inputs(Extras::walk(true)));
                let walk: Vec<usize> = (0..f.len() / k).filter(|&m| f[m * k + MOTION_FEATURES] == 1.0).collect();
                let a = x.act(&e);
                match a {
                    Action::Multi { stop: true, .. } => {}
                    Action::Multi { rotation, length, .. } if x.last_scores.is_empty() => {
                        walking += 1;
                        marked += walk.contains(&(rotation as usize * 21 + length as usize)) as usize;
                    }
                    _ => {
                        greedy += 1;
                        assert!(walk.is_empty(), "a state with a motion worth taking has no walk");
                    }
                }
                if e.step(a).unwrap().done {
                    break;
                }
            }
        }
    }
    eprintln!("{greedy} greedy steps, {walking} walking steps, {marked} of them marked");
    assert!(greedy > 100 && walking >= 10, "{greedy} greedy and {walking} walking steps");
    assert!(marked as f64 >= 0.8 * walking as f64, "the walk input marks {marked} of the explorer's {walking} walking motions");
}

/// `[env.ego] near_worth`: each object the episode has seen (what the agent saw, not which
/// are ground-truth nodes) adds `near_worth` times their own worth to the unseen cells within
/// `near_cells` of its box centre's cell; the per-motion inputs' memory notes it after every
/// view, a snapshot stores only the shares and a restore notes it again, and the explorer
/// follows it.
#[test]
fn seen_objects_raise_the_worth_of_the_cells_around_them() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::frontier::Shown;
    let ego = |near_worth: f32| EgoConfig { enabled: true, motions: true, near_worth, near_cells: 1, ..EgoConfig::default() };
    let mk = |near_worth: f32| {
        EgoWorld::new(
            World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego(near_worth), ..EnvConfig::default() }).unwrap(),
        )
        .unwrap()
    };
    let (plain, w) = (mk(0.0), mk(2.0));
    let mut e = EgoEnv::new(&w, vec![0], 3);
    let motions = ActionSpace::Mh.motions(4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    while e.graph().nodes().count() < 3 {
        let a = motions[rand::Rng::gen_range(&mut rng, 0..motions.len())];
        if e.step(a).unwrap().done {
            e.reset();
        }
    }
    let (s, view) = (&w.scenes[e.scene()], &w.views[e.scene()]);
    let seen: Vec<(i32, i32)> =
        e.graph().nodes().map(|(o, _)| view.key_at(s.objects[o as usize].1[0], s.objects[o as usize].1[2])).collect();
    let near = |k: usize| {
        let (i, j) = view.cell_of(k);
        seen.iter().filter(|&&(a, b)| (a - i).abs() <= 1 && (b - j).abs() <= 1).count() as f32
    };
    let mem = &e.memory().shown;
    // The same shares without the notes: what the frontier would count with near_worth = 0.
    let bare: Shown = rmp_serde::from_slice(&rmp_serde::to_vec_named(mem).unwrap()).unwrap();
    assert_eq!(rmp_serde::to_vec_named(&bare).unwrap(), rmp_serde::to_vec_named(mem).unwrap(), "only the shares are stored");
    let (mut raised, mut checked) = (0, 0);
    for p in 0..s.space.num_positions() as u32 {
        for h in (0..s.space.headings).step_by(3) {
            let want: f32 = view.sights(s, p, h).map(|(k, q)| view.value(k) * (1.0 + 2.0 * near(k)) * mem.unshown(k) * q).sum();
            let got = mem.unseen_worth(view, s, p, h);
            assert!((got - want).abs() < 1e-3 * want.max(1.0), "pose ({p}, {h}): {got} against {want}");
            let base = bare.unseen_worth(view, s, p, h);
            assert!(got >= base);
            assert!(
                (base
                    - plain.views[e.scene()]
                        .sights(s, p, h)
                        .map(|(k, q)| plain.views[e.scene()].value(k) * mem.unshown(k) * q)
                        .sum::<f32>())
                .abs()
                    < 1e-3
            );
            raised += (got > base + 1e-3) as usize;
            checked += 1;
        }
    }
    assert!(raised > 0 && raised < checked, "{raised} of {checked} views near seen objects are worth more");
    // A restore notes the objects again: the same memory, the same inputs.
    let r = EgoEnv::restore(&w, e.snapshot()).unwrap();
    assert_eq!(r.memory(), e.memory());
    assert_eq!(essg_sim::obs::observe(&r).ego, essg_sim::obs::observe(&e).ego);
    // The explorer follows it.
    let explorer = |near_worth: f32| {
        let w = EgoWorld::new(
            World::new(
                cache(),
                EnvConfig {
                    action_space: ActionSpace::Mh,
                    ego: EgoConfig { near_worth, floor_worth: 0.0, deep_worth: 0.05, ..EgoConfig::default() },
                    ..EnvConfig::default()
                },
            )
            .unwrap(),
        )
        .unwrap();
        explorer_path(&w)
    };
    assert_ne!(explorer(0.0), explorer(2.0), "the explorer reads what seen objects add");
    for (worth, cells) in [(-1.0, 1), (f32::NAN, 1), (101.0, 1), (1.0, 0), (1.0, 5)] {
        let err = EgoConfig { near_worth: worth, near_cells: cells, ..EgoConfig::default() }.validate().unwrap_err().to_string();
        assert!(err.contains(if cells == 1 { "ego.near_worth" } else { "ego.near_cells" }), "{worth} {cells}: {err}");
    }
}

/// `[env.ego] near_scenes`: what a seen object adds around it is weighed by its kind, learnt
/// from those scenes' labels (`prior::NearPrior`): per kind, the mean number of ground-truth
/// nodes within `near_cells` of its objects over the mean of all objects, shrunk toward 1.
/// The memory's worths follow the weights, the explorer follows them, and a scene that is
/// not in the cache is refused with the key named.
#[test]
fn the_kinds_of_seen_objects_weigh_what_they_add_around_them() {
    use essg_sim::plan::ego::EgoConfig;
    use essg_sim::plan::prior::NEAR_SHRINK;
    let ego = |near_scenes: &str| EgoConfig {
        enabled: true,
        motions: true,
        near_worth: 2.0,
        near_cells: 1,
        near_scenes: near_scenes.into(),
        floor_worth: 0.0,
        deep_worth: 0.05,
        ..EgoConfig::default()
    };
    let mk = |near_scenes: &str| {
        World::new(cache(), EnvConfig { action_space: ActionSpace::Mh, ego: ego(near_scenes), ..EnvConfig::default() })
            .and_then(EgoWorld::new)
    };
    let (plain, w) = (mk("").unwrap(), mk("1,2").unwrap());
    assert!(plain.near.is_none());
    let prior = w.near.as_ref().expect("near weights");
    // Counted by hand over the two kitchens: every object, the nodes in the 3 x 3 cells around its own.
    let fit: Vec<usize> = ["FloorPlan1", "FloorPlan2"].iter().map(|n| w.scene_index(n).unwrap()).collect();
    let mut per: std::collections::HashMap<u16, (f64, f64)> = Default::default();
    for &i in &fit {
        let (s, v) = (&w.scenes[i], &w.views[i]);
        let cell = |o: u32| v.key_at(s.objects[o as usize].1[0], s.objects[o as usize].1[2]);
        for o in 0..s.n_objects as u32 {
            let (a, b) = cell(o);
            let around = s
                .gt_nodes
                .iter()
                .filter(|&&q| {
                    q != o && {
                        let (x, y) = cell(q);
                        (x - a).abs() <= 1 && (y - b).abs() <= 1
                    }
                })
                .count();
            let e = per.entry(s.objects[o as usize].0).or_default();
            e.0 += 1.0;
            e.1 += around as f64;
        }
    }
    let n: f64 = per.values().map(|x| x.0).sum();
    let mean = per.values().map(|x| x.1).sum::<f64>() / n;
    assert_eq!(prior.objects(), fit.iter().map(|&i| w.scenes[i].n_objects).sum::<usize>());
    assert!((prior.mean() - mean).abs() < 1e-9 && mean > 1.0, "{} nodes around an object, by hand {mean}", prior.mean());
    for (&kind, &(k, m)) in &per {
        let want = (m + NEAR_SHRINK * mean) / (k + NEAR_SHRINK) / mean;
        assert!(
            (prior.weights()[kind as usize] as f64 - want).abs() < 1e-5,
            "kind {kind}: {} against {want}",
            prior.weights()[kind as usize]
        );
    }
    let weighs = |name: &str| w.views[0].near_weight(essg_sim::vocab::ObjectType::from_name(name).unwrap().0);
    assert!(weighs("StoveKnob") > 1.0 && weighs("Fridge") < 1.0, "knobs {} and a fridge {}", weighs("StoveKnob"), weighs("Fridge"));
    assert_eq!(w.views[0].near_weight(u16::MAX), 1.0, "a kind the labels never held weighs 1");
    assert!(plain.views.iter().all(|v| v.near_weight(0) == 1.0));
    // The memory's worths: each seen object adds near_worth times its kind's weight.
    let mut e = EgoEnv::new(&w, vec![2], 3);
    let motions = ActionSpace::Mh.motions(4);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    while e.graph().nodes().count() < 4 {
        if e.step(motions[rand::Rng::gen_range(&mut rng, 0..motions.len())]).unwrap().done {
            e.reset();
        }
    }
    let (s, view) = (&w.scenes[e.scene()], &w.views[e.scene()]);
    let seen: Vec<((i32, i32), f32)> = e
        .graph()
        .nodes()
        .map(|(o, _)| {
            let (kind, c) = s.objects[o as usize];
            (view.key_at(c[0], c[2]), view.near_weight(kind))
        })
        .collect();
    let mem = &e.memory().shown;
    let mut differs = false;
    for p in (0..s.space.num_positions() as u32).step_by(2) {
        for h in (0..s.space.headings).step_by(4) {
            let want: f32 = view
                .sights(s, p, h)
                .map(|(k, q)| {
                    let (i, j) = view.cell_of(k);
                    let near: f32 = seen.iter().filter(|((a, b), _)| (a - i).abs() <= 1 && (b - j).abs() <= 1).map(|x| x.1).sum();
                    view.value(k) * (1.0 + 2.0 * near) * mem.unshown(k) * q
                })
                .sum();
            let got = mem.unseen_worth(view, s, p, h);
            assert!((got - want).abs() < 1e-3 * want.max(1.0), "pose ({p}, {h}): {got} against {want}");
            let unweighed: f32 = view
                .sights(s, p, h)
                .map(|(k, q)| {
                    let (i, j) = view.cell_of(k);
                    let near = seen.iter().filter(|((a, b), _)| (a - i).abs() <= 1 && (b - j).abs() <= 1).count() as f32;
                    view.value(k) * (1.0 + 2.0 * near) * mem.unshown(k) * q
                })
                .sum();
            differs |= (got - unweighed).abs() > 1e-3;
        }
    }
    assert!(differs, "the kinds' weights change what some views are worth");
    assert_ne!(explorer_path(&plain), explorer_path(&w), "the explorer reads the kinds' weights");
    let err = mk("1,FloorPlan99").err().expect("refused").to_string();
    assert!(err.contains("ego.near_scenes") && err.contains("FloorPlan99"), "{err}");
    let err = EgoConfig { near_scenes: "1-".into(), ..EgoConfig::default() }.validate().unwrap_err().to_string();
    assert!(err.contains("ego.near_scenes"), "{err}");
}
