//! Held-out evaluation of the policy: `episodes` episodes per scene from seeded start poses,
//! stochastic (sampled) actions by default or greedy ones, reported as the paper's
//! final-table columns.

use crate::rollout::Actor;
use essg_sim::cache::Cache;
use essg_sim::env::{EpisodeStats, World};
use essg_net::{PolicyNet, VisualNeeds};
use std::sync::Arc;

/// Runs one episode in each of `episodes` envs per scene and returns all episodes.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(net: &PolicyNet, world: &Arc<World>, cache: &Cache, needs: VisualNeeds, scenes: &[usize], episodes: usize, stage: u8, seed: u64, greedy: bool) -> Result<Vec<EpisodeStats>, essg_net::NetError> {
    let mut out = Vec::new();
    let steps = world.cfg.max_steps as usize;
    for (k, &s) in scenes.iter().enumerate() {
        let mut actor = Actor::new(world, vec![s], episodes, seed.wrapping_add(k as u64 * 7919), net, needs);
        actor.greedy = greedy;
        let blk = actor.collect(net, cache, steps, stage)?;
        let mut first = vec![None; episodes];
        for (e, ep) in blk.episodes {
            if first[e].is_none() {
                first[e] = Some(ep);
            }
        }
        out.extend(first.into_iter().flatten());
    }
    Ok(out)
}
