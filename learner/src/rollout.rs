//! The local actor: a batch of envs stepped with the current policy, producing one block
//! (T steps of B envs, time-major) with everything the updates need: observations (compact:
//! cached poses stand for the images), actions, behaviour log-probs and values, rewards,
//! episode boundaries, collision labels, the value bootstraps at truncation and at the
//! rollout cut, and the recurrent state at the block's start.

use essg_common::actions::{Action, ActionSpace, StageMask};
use essg_common::cache::Cache;
use essg_common::env::{env_seed, Env, EpisodeStats, World};
use essg_common::net::{obs, ObsTensors, PolicyNet, StepObs, VisualNeeds};
use essg_common::stagnation::{embedding_change, Stagnation, StagnationParams};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::sync::Arc;
use tch::{Device, Kind, Tensor};

/// Logit masks of a curriculum stage as tensors, one per head.
pub fn head_masks(space: ActionSpace, stage: u8, device: Device) -> Vec<Tensor> {
    let m = StageMask::new(space, stage);
    let t = |v: &[bool]| Tensor::from_slice(v).view([1, v.len() as i64]).to_device(device);
    match space {
        ActionSpace::Mh => vec![t(&m.rotation), t(&m.length), t(&[true, true])],
        _ => vec![t(&m.single)],
    }
}

/// Per-head indices of actions (`[n, heads]`).
pub fn action_indices(actions: &[Action]) -> Vec<i64> {
    actions
        .iter()
        .flat_map(|a| match *a {
            Action::Single(i) => vec![i as i64],
            Action::Multi { rotation, length, stop } => vec![rotation as i64, length as i64, stop as i64],
        })
        .collect()
}

/// One block of experience.
pub struct Block {
    pub t: usize,
    pub b: usize,
    pub obs: Vec<StepObs>,
    pub actions: Vec<Action>,
    pub logp: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
    pub truncated: Vec<bool>,
    /// The observation starts an episode (the recurrent state is zeroed before it).
    pub starts: Vec<bool>,
    pub translation: Vec<bool>,
    pub collided: Vec<bool>,
    /// `V(s_{t+1})` for truncated transitions and for the last step of each env.
    pub bootstrap: Vec<f32>,
    pub h0: (Tensor, Tensor),
    pub stage: u8,
    /// Finished episodes with the index of their env.
    pub episodes: Vec<(usize, EpisodeStats)>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ActorSnapshot {
    envs: Vec<essg_common::env::EnvSnapshot>,
    trackers: Vec<Stagnation>,
    fresh: Vec<bool>,
    rng: Pcg64Mcg,
}

pub struct Actor {
    pub envs: Vec<Env>,
    trackers: Vec<Stagnation>,
    /// Last GSSG embedding of each env (`b * graph_dim`, empty before the first step).
    prev_gssg: Vec<f32>,
    fresh: Vec<bool>,
    state: (Tensor, Tensor),
    rng: Pcg64Mcg,
    stag: StagnationParams,
    needs: VisualNeeds,
    device: Device,
    /// Take the most probable action instead of sampling (evaluation).
    pub greedy: bool,
}

impl Actor {
    pub fn new(world: &Arc<World>, pool: Vec<usize>, n: usize, seed: u64, net: &PolicyNet, needs: VisualNeeds) -> Actor {
        let envs = (0..n).map(|i| Env::new(Arc::clone(world), pool.clone(), env_seed(seed, i))).collect();
        Actor {
            envs,
            trackers: vec![Stagnation::default(); n],
            prev_gssg: Vec::new(),
            fresh: vec![true; n],
            state: net.zero_state(n as i64),
            rng: Pcg64Mcg::seed_from_u64(env_seed(seed, 1 << 20)),
            stag: world.cfg.stagnation.clone(),
            needs,
            device: net.device,
            greedy: false,
        }
    }

    pub fn set_stage(&mut self, stage: u8) {
        self.envs.iter_mut().for_each(|e| e.set_stage(stage));
    }

    /// Observations of `rows` with their stagnation inputs, and the encoded batch.
    /// `commit` updates the trackers and the stored GSSG embeddings (false for look-ahead).
    fn observe_rows(&mut self, net: &PolicyNet, cache: &Cache, rows: &[usize], commit: bool) -> Result<(Vec<StepObs>, ObsTensors, essg_common::net::Encoded), String> {
        let mut o: Vec<StepObs> = rows.iter().map(|&e| obs::observe(&self.envs[e])).collect();
        let refs: Vec<&StepObs> = o.iter().collect();
        let mut ot = ObsTensors::build(&refs, cache, self.needs, self.device).map_err(|e| e.to_string())?;
        let enc = net.encode(&ot)?;
        let dim = enc.gssg.size()[1] as usize;
        let cur: Vec<f32> = Vec::try_from(enc.gssg.flatten(0, -1)).map_err(|e: tch::TchError| e.to_string())?;
        if commit && self.prev_gssg.len() != self.envs.len() * dim {
            self.prev_gssg = vec![0.0; self.envs.len() * dim];
        }
        for (k, &e) in rows.iter().enumerate() {
            let now = &cur[k * dim..(k + 1) * dim];
            let delta = match self.prev_gssg.get(e * dim..(e + 1) * dim) {
                Some(p) if !self.fresh[e] => Some(embedding_change(p, now)),
                _ => None,
            };
            let mut tr = self.trackers[e];
            o[k].stagnation = tr.update(&self.stag, delta);
            if commit {
                self.trackers[e] = tr;
                self.prev_gssg[e * dim..(e + 1) * dim].copy_from_slice(now);
            }
        }
        let stag: Vec<f32> = o.iter().flat_map(|s| s.stagnation).collect();
        ot.stagnation = Tensor::from_slice(&stag).view([rows.len() as i64, 3]).to_device(self.device);
        Ok((o, ot, enc))
    }

    fn sample(&mut self, space: ActionSpace, logits: &[Tensor], masks: &[Tensor]) -> Result<(Vec<Action>, Vec<f32>), String> {
        let n = logits[0].size()[0] as usize;
        let mut idx = vec![vec![0usize; logits.len()]; n];
        let mut logp = vec![0f32; n];
        for (h, (l, m)) in logits.iter().zip(masks).enumerate() {
            let lp = essg_common::net::masked_log_softmax(l, &m.expand_as(l));
            let k = lp.size()[1] as usize;
            let v: Vec<f32> = Vec::try_from(lp.flatten(0, -1)).map_err(|e: tch::TchError| e.to_string())?;
            for r in 0..n {
                let row = &v[r * k..(r + 1) * k];
                let mut pick = row.iter().rposition(|x| x.is_finite()).unwrap_or(0);
                if self.greedy {
                    pick = (0..k).filter(|&j| row[j].is_finite()).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap_or(pick);
                } else {
                    let u: f32 = self.rng.gen();
                    let mut acc = 0.0;
                    for (j, x) in row.iter().enumerate() {
                        acc += x.exp();
                        if u < acc && x.is_finite() {
                            pick = j;
                            break;
                        }
                    }
                }
                idx[r][h] = pick;
                logp[r] += row[pick];
            }
        }
        let actions = idx
            .iter()
            .map(|i| match space {
                ActionSpace::Mh => Action::Multi { rotation: i[0] as u8, length: i[1] as u8, stop: i[2] == 1 },
                _ => Action::Single(i[0] as u16),
            })
            .collect();
        Ok((actions, logp))
    }

    /// Collects `t` steps from every env with `net` at curriculum `stage`.
    pub fn collect(&mut self, net: &PolicyNet, cache: &Cache, t: usize, stage: u8) -> Result<Block, String> {
        tch::no_grad(|| self.collect_inner(net, cache, t, stage))
    }

    fn collect_inner(&mut self, net: &PolicyNet, cache: &Cache, t: usize, stage: u8) -> Result<Block, String> {
        let b = self.envs.len();
        let space = net.space;
        let masks = head_masks(space, stage, self.device);
        self.set_stage(stage);
        let mut blk = Block {
            t,
            b,
            obs: Vec::with_capacity(t * b),
            actions: Vec::with_capacity(t * b),
            logp: Vec::with_capacity(t * b),
            values: Vec::with_capacity(t * b),
            rewards: Vec::with_capacity(t * b),
            dones: Vec::with_capacity(t * b),
            truncated: Vec::with_capacity(t * b),
            starts: Vec::with_capacity(t * b),
            translation: Vec::with_capacity(t * b),
            collided: Vec::with_capacity(t * b),
            bootstrap: vec![0.0; t * b],
            h0: (self.state.0.copy(), self.state.1.copy()),
            stage,
            episodes: Vec::new(),
        };
        let all: Vec<usize> = (0..b).collect();
        for step in 0..t {
            let (o, ot, enc) = self.observe_rows(net, cache, &all, true)?;
            let starts: Vec<i64> = self.fresh.iter().map(|&f| f as i64).collect();
            let st = Tensor::from_slice(&starts).to_device(self.device);
            let (out, state) = net.core(&enc, &ot.stagnation, &st, 1, b as i64, &self.state);
            let (actions, logp) = self.sample(space, &out.logits, &masks)?;
            let values: Vec<f32> = Vec::try_from(&out.value).map_err(|e: tch::TchError| e.to_string())?;
            blk.starts.extend(self.fresh.iter().copied());
            self.state = state;
            let mut truncated_rows = Vec::new();
            for (e, &a) in actions.iter().enumerate() {
                let info = self.envs[e].step(a)?;
                blk.rewards.push(info.reward);
                blk.dones.push(info.done);
                blk.truncated.push(info.truncated);
                blk.translation.push(info.translation);
                blk.collided.push(info.collided);
                self.fresh[e] = false;
                if info.truncated {
                    truncated_rows.push(e);
                }
            }
            // Value of the final observation of truncated episodes (from the post-step state).
            if !truncated_rows.is_empty() {
                let v = self.values_of(net, cache, &truncated_rows)?;
                for (k, &e) in truncated_rows.iter().enumerate() {
                    blk.bootstrap[step * b + e] = v[k];
                }
            }
            for e in 0..b {
                if blk.dones[step * b + e] {
                    blk.episodes.push((e, self.envs[e].episode_stats()));
                    self.envs[e].reset();
                    self.trackers[e].reset();
                    self.fresh[e] = true;
                }
            }
            blk.obs.extend(o);
            blk.actions.extend(actions);
            blk.logp.extend(logp);
            blk.values.extend(values);
        }
        // Bootstrap at the rollout cut: the value of each env's next observation.
        let live: Vec<usize> = (0..b).filter(|&e| !blk.dones[(t - 1) * b + e]).collect();
        if !live.is_empty() {
            let v = self.values_of(net, cache, &live)?;
            for (k, &e) in live.iter().enumerate() {
                blk.bootstrap[(t - 1) * b + e] = v[k];
            }
        }
        Ok(blk)
    }

    /// The actor's state for a checkpoint: envs, trackers and RNG as JSON, recurrent state
    /// and the last GSSG embeddings as tensors.
    pub fn snapshot(&self) -> (Vec<u8>, Vec<(String, Tensor)>) {
        let snap = ActorSnapshot {
            envs: self.envs.iter().map(|e| e.snapshot()).collect(),
            trackers: self.trackers.clone(),
            fresh: self.fresh.clone(),
            rng: self.rng.clone(),
        };
        // MessagePack: the RNG states are 128-bit integers, which JSON cannot hold.
        let bytes = rmp_serde::to_vec_named(&snap).expect("actor snapshot encodes");
        let mut t = vec![("h".to_string(), self.state.0.shallow_clone()), ("c".to_string(), self.state.1.shallow_clone())];
        if !self.prev_gssg.is_empty() {
            let b = self.envs.len() as i64;
            t.push(("prev_gssg".to_string(), Tensor::from_slice(&self.prev_gssg).view([b, -1])));
        }
        (bytes, t)
    }

    /// Restores a snapshot taken by [`Actor::snapshot`] over the same world and network.
    pub fn restore(&mut self, world: &Arc<World>, bytes: &[u8], tensors: &[(String, Tensor)]) -> Result<(), String> {
        let snap: ActorSnapshot = rmp_serde::from_slice(bytes).map_err(|e| format!("actor state: {e}"))?;
        if snap.envs.len() != self.envs.len() {
            return Err(format!("checkpoint has {} envs, this run has {}", snap.envs.len(), self.envs.len()));
        }
        self.envs = snap.envs.into_iter().map(|s| Env::restore(Arc::clone(world), s)).collect::<Result<_, _>>()?;
        self.trackers = snap.trackers;
        self.fresh = snap.fresh;
        self.rng = snap.rng;
        let find = |k: &str| tensors.iter().find(|(n, _)| n == k).map(|(_, t)| t.to_device(self.device));
        let (h, c) = (find("h").ok_or("checkpoint lacks the recurrent state h")?, find("c").ok_or("checkpoint lacks the recurrent state c")?);
        if h.size() != self.state.0.size() {
            return Err(format!("recurrent state of shape {:?}, the network needs {:?}", h.size(), self.state.0.size()));
        }
        self.state = (h, c);
        self.prev_gssg = match find("prev_gssg") {
            Some(p) => Vec::try_from(p.flatten(0, -1)).map_err(|e| format!("checkpoint prev_gssg: {e}"))?,
            None => Vec::new(),
        };
        if self.trackers.len() != self.envs.len() || self.fresh.len() != self.envs.len() {
            return Err("actor state sizes disagree".into());
        }
        Ok(())
    }

    /// Values of the current observations of `rows` from their current recurrent state,
    /// without changing any actor state.
    fn values_of(&mut self, net: &PolicyNet, cache: &Cache, rows: &[usize]) -> Result<Vec<f32>, String> {
        let (_, ot, enc) = self.observe_rows(net, cache, rows, false)?;
        let idx = Tensor::from_slice(&rows.iter().map(|&r| r as i64).collect::<Vec<_>>()).to_device(self.device);
        let st = (self.state.0.index_select(1, &idx), self.state.1.index_select(1, &idx));
        let zeros = Tensor::zeros([rows.len() as i64], (Kind::Int64, self.device));
        let (out, _) = net.core(&enc, &ot.stagnation, &zeros, 1, rows.len() as i64, &st);
        Vec::try_from(&out.value).map_err(|e: tch::TchError| e.to_string())
    }
}
