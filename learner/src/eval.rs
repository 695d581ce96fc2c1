//! Held-out evaluation of the policy: `episodes` episodes per scene from seeded start poses,
//! stochastic (sampled) actions by default or greedy ones, reported as the paper's
//! final-table columns.

use crate::rollout::{first_episodes, Acting};
use essg_net::{PolicyNet, VisualNeeds};
use essg_sim::cache::Cache;
use essg_sim::env::EpisodeStats;
use essg_sim::eval::FirstEpisode;
use essg_sim::plan::EgoWorld;
use std::sync::Arc;

/// Runs one episode in each of `episodes` envs per scene and returns all episodes
/// (`rollout::first_episodes`, seeded per scene as `essg-eval` seeds the reference
/// policies: the same start poses).
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    net: &PolicyNet,
    world: &Arc<EgoWorld>,
    cache: &Cache,
    needs: VisualNeeds,
    scenes: &[usize],
    episodes: usize,
    stage: u8,
    seed: u64,
    acting: Acting,
) -> Result<Vec<EpisodeStats>, essg_net::NetError> {
    Ok(evaluate_episodes(net, world, cache, needs, scenes, episodes, stage, seed, acting)?.into_iter().map(|e| e.stats).collect())
}

/// [`evaluate`], keeping each episode's start, actions and Node Recall after every step
/// (`essg_sim::plan::stopping`).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_episodes(
    net: &PolicyNet,
    world: &Arc<EgoWorld>,
    cache: &Cache,
    needs: VisualNeeds,
    scenes: &[usize],
    episodes: usize,
    stage: u8,
    seed: u64,
    acting: Acting,
) -> Result<Vec<FirstEpisode>, essg_net::NetError> {
    let mut out = Vec::new();
    for (k, &s) in scenes.iter().enumerate() {
        out.extend(first_episodes(world, cache, net, needs, s, episodes, stage, essg_sim::eval::scene_seed(seed, k), acting)?);
    }
    Ok(out)
}
