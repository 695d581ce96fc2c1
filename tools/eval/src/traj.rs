//! Episode trajectories for the top-down maps: the pose after every step of an episode of a
//! reference or a learned policy (run in the one evaluation loop,
//! `essg_sim::eval::first_episodes`, then replayed from its start pose and actions), or of
//! any replayed action sequence, and what the episode saw of each object.

use anyhow::{bail, Result};
use essg_net::rollout::{first_episodes, Acting};
use essg_net::{PolicyNet, VisualNeeds};
use essg_sim::actions::Action;
use essg_sim::cache::Cache;
use essg_sim::env::{Env, EpisodeStats, World};
use essg_sim::eval::FirstEpisode;
use essg_sim::plan::policy::ReferenceBatch;
use essg_sim::plan::EgoWorld;
use std::sync::Arc;

/// What an episode's GSSG holds of an object at its end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seen {
    /// A ground-truth node discovered (global visibility reached the threshold tau).
    Discovered,
    /// Seen, but below tau (or not a ground-truth node).
    Glimpsed,
    /// A ground-truth node never seen.
    Missed,
    /// Neither seen nor a ground-truth node.
    Other,
}

/// A pose of the agent on the floor plane: world x, z (metres) and heading (degrees, 0 = +z,
/// 90 = +x).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub x: f32,
    pub z: f32,
    pub heading_deg: f32,
}

/// One episode: the start pose, the pose after each step, the steps' collisions and the
/// objects' state at its end.
#[derive(Clone, Debug)]
pub struct Trajectory {
    pub scene: usize,
    /// `poses[0]` is the start; `poses[t]` the pose after step `t`.
    pub poses: Vec<Pose>,
    /// Per step: the translation collided.
    pub collided: Vec<bool>,
    pub actions: Vec<Action>,
    /// Per object of the scene.
    pub objects: Vec<Seen>,
    pub stats: EpisodeStats,
}

fn pose_of(env: &Env) -> Pose {
    let s = &env.world().scenes[env.scene()];
    let (x, z) = s.space.position_xz(env.position());
    Pose { x, z, heading_deg: s.space.heading_deg(env.heading()) }
}

fn objects_of(env: &Env) -> Vec<Seen> {
    let w = env.world();
    let s = &w.scenes[env.scene()];
    let g = env.graph();
    let tau = w.cfg.graph.tau;
    let mut gt = vec![false; s.n_objects];
    for &o in &s.gt_nodes {
        gt[o as usize] = true;
    }
    (0..s.n_objects as u32)
        .map(|o| match (gt[o as usize], g.is_seen(o)) {
            (true, true) if g.g[o as usize] >= tau => Seen::Discovered,
            (_, true) => Seen::Glimpsed,
            (true, false) => Seen::Missed,
            (false, false) => Seen::Other,
        })
        .collect()
}

/// Steps `env` (whose episode has just started) to the end with `policy`, recording it.
fn record(env: &mut Env, policy: &mut dyn FnMut(&Env) -> Action) -> Result<Trajectory> {
    let mut t = Trajectory {
        scene: env.scene(),
        poses: vec![pose_of(env)],
        collided: Vec::new(),
        actions: Vec::new(),
        objects: Vec::new(),
        stats: env.episode_stats(),
    };
    loop {
        let a = policy(env);
        let info = env.step(a).map_err(anyhow::Error::msg)?;
        t.poses.push(pose_of(env));
        t.collided.push(info.collided);
        t.actions.push(a);
        if info.done {
            break;
        }
    }
    t.objects = objects_of(env);
    t.stats = env.episode_stats();
    Ok(t)
}

/// `episodes` episodes of a reference policy (`random`, `oracle`, `explorer`) on one scene,
/// seeded as `essg-eval --heldout SCENE` seeds its first scene (same start poses and random
/// actions), and as a learned policy's maps are: the same start poses. `opts` say how the
/// oracle and the explorer plan.
pub fn reference(
    world: &Arc<EgoWorld>,
    scene: usize,
    policy: &str,
    stage: u8,
    episodes: usize,
    seed: u64,
    opts: essg_sim::plan::policy::PlannerOpts,
) -> Result<Vec<Trajectory>> {
    let mut batch = ReferenceBatch::new(world, scene, episodes, stage, seed, policy, opts)?;
    let firsts = essg_sim::eval::first_episodes(&mut batch)?;
    replayed(&world.world, scene, stage, &firsts)
}

/// Replays an action sequence from a start (position index, heading index) of a scene: the
/// environment is deterministic given the actions, so this reproduces an episode recorded
/// elsewhere (a learned policy's) with its poses and its GSSG. Stops early when the
/// episode ends before the actions do.
pub fn replay(world: &Arc<World>, scene: usize, pos: u32, heading: u16, stage: u8, actions: &[Action]) -> Result<Trajectory> {
    let mut env = Env::new(Arc::clone(world), vec![scene], 0);
    env.set_stage(stage);
    env.reset_to(scene, pos, heading);
    let mut k = 0;
    let t = record(&mut env, &mut |_| {
        let a = actions.get(k).copied().unwrap_or(world.cfg.action_space.stop());
        k += 1;
        a
    })?;
    Ok(t)
}

/// `episodes` episodes of a learned policy on one scene at curriculum `stage`: each env's
/// first episode under the rollout actor (`rollout::first_episodes`, the loop the held-out
/// evaluation uses, seeded as the learner seeds it), then its start pose and actions replayed
/// for the poses and the GSSG. `greedy` takes the most probable action instead of sampling.
/// A replay that does not end as the actor's episode did is an error (the environment must
/// be deterministic).
#[allow(clippy::too_many_arguments)]
pub fn learned(
    world: &Arc<EgoWorld>,
    cache: &Cache,
    net: &PolicyNet,
    needs: VisualNeeds,
    scene: usize,
    stage: u8,
    episodes: usize,
    seed: u64,
    greedy: bool,
    stop: Option<essg_net::rollout::RuleStop>,
) -> Result<Vec<Trajectory>> {
    let acting = Acting { greedy, stop };
    let firsts = first_episodes(world, cache, net, needs, scene, episodes, stage, seed, acting).map_err(anyhow::Error::msg)?;
    replayed(&world.world, scene, stage, &firsts)
}

/// The trajectories of episodes run in the evaluation loop, replayed from their start poses
/// and actions; a replay that does not end as the episode did is an error.
fn replayed(world: &Arc<World>, scene: usize, stage: u8, firsts: &[FirstEpisode]) -> Result<Vec<Trajectory>> {
    let mut out = Vec::with_capacity(firsts.len());
    for (e, f) in firsts.iter().enumerate() {
        let (pos, heading) = f.start;
        let t = replay(world, scene, pos, heading, stage, &f.actions)?;
        let want = &f.stats;
        if t.actions.len() != f.actions.len()
            || t.stats.length != want.length
            || t.stats.node_recall != want.node_recall
            || t.stats.stopped != want.stopped
        {
            bail!(
                "replaying episode {e} diverged from the evaluation loop's (length {} vs {}, node recall {} vs {})",
                t.stats.length,
                want.length,
                t.stats.node_recall,
                want.node_recall
            );
        }
        out.push(t);
    }
    Ok(out)
}
