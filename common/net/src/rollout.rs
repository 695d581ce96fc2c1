//! The local actor: a batch of envs stepped with the current policy, producing one block
//! (T steps of B envs, time-major) with everything the updates need: observations (compact:
//! cached poses stand for the images), actions, behaviour log-probs and values, rewards,
//! episode boundaries, collision labels, the value bootstraps at truncation and at the
//! rollout cut, and the recurrent state at the block's start. A block travels as one
//! rollout chunk of the wire (`Block::to_chunk`); the learner puts the chunks of several
//! actors side by side into one block (`Block::from_chunks`).

use crate::{NetError, ObsTensors, Outputs, PolicyNet};
use essg_proto::wire::{flag, Chunk, Encoding};
use essg_sim::actions::{Action, ActionSpace, StageMask, MH_LENGTHS};
use essg_sim::cache::Cache;
use essg_sim::env::{env_seed, EpisodeStats};
use essg_sim::netconfig::LengthHead;
use essg_sim::obs::{self, CarriedImages, PoseImages, StepObs, VisualNeeds, VisualSource};
use essg_sim::plan::coverage::ReachTables;
use essg_sim::plan::policy::{Oracle, StopRule};
use essg_sim::plan::{EgoEnv, EgoEnvSnapshot, EgoWorld};
use essg_sim::stagnation::{Stagnation, StagnationParams};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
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
    /// `V(s_{t+1})` at the rollout cut (the last step of each env whose episode goes on);
    /// 0 elsewhere (the end of an episode, Stop or the step budget, is terminal).
    pub bootstrap: Vec<f32>,
    pub h0: (Tensor, Tensor),
    pub stage: u8,
    /// Finished episodes with the index of their env.
    pub episodes: Vec<(usize, EpisodeStats)>,
    /// Images carried by full-encoding chunks; `None`: read them from the cache.
    pub images: Option<CarriedImages>,
    /// Use the behaviour log-probs in the PPO ratio (asynchronous mode, where the block was
    /// collected under older weights) instead of recomputing them.
    pub behaviour_logp: bool,
    /// The teacher's action in each state (`[teacher]`), empty without a teacher.
    pub teacher: Vec<Action>,
    /// The teacher's target distribution of each head in each state, the heads' classes
    /// side by side (`ActionSpace::head_sizes`), empty without a teacher.
    pub teacher_targets: Vec<f32>,
}

/// Identity of a chunk on the wire.
pub struct ChunkHeader<'a> {
    pub run: &'a str,
    pub actor: &'a essg_proto::keys::ActorId,
    pub seq: u64,
    pub learner_instance: u64,
    pub policy_version: u64,
}

fn tensor_f32(t: &Tensor) -> Result<Vec<f32>, NetError> {
    Ok(Vec::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?)
}

impl Block {
    /// Where the block's images come from.
    pub fn visual_source<'a>(&'a self, cache: &'a Cache) -> &'a dyn VisualSource {
        match &self.images {
            Some(c) => c,
            None => cache,
        }
    }

    /// The block as a rollout chunk; `Full` copies the stored inputs of every visited pose
    /// out of `cache`.
    pub fn to_chunk(
        &self,
        h: &ChunkHeader<'_>,
        encoding: Encoding,
        cache: &Cache,
        needs: VisualNeeds,
        steps_per_s: f32,
    ) -> Result<Chunk, NetError> {
        let n = self.t * self.b;
        let flags = (0..n)
            .map(|k| {
                (self.dones[k] as u8 * flag::DONE)
                    | (self.truncated[k] as u8 * flag::TRUNCATED)
                    | (self.starts[k] as u8 * flag::START)
                    | (self.translation[k] as u8 * flag::TRANSLATION)
                    | (self.collided[k] as u8 * flag::COLLIDED)
            })
            .collect();
        let shape = self.h0.0.size();
        let mut images = Vec::new();
        if encoding == Encoding::Full {
            let mut seen = std::collections::HashSet::new();
            for o in &self.obs {
                if seen.insert((o.scene, o.pose)) {
                    images.push(PoseImages::read(cache, o.scene as usize, o.pose, needs)?);
                }
            }
        }
        Ok(Chunk {
            run: h.run.to_string(),
            actor: h.actor.clone(),
            seq: h.seq,
            learner_instance: h.learner_instance,
            policy_version: h.policy_version,
            stage: self.stage,
            t: self.t as u32,
            b: self.b as u32,
            obs: self.obs.clone(),
            actions: self.actions.clone(),
            logp: self.logp.clone(),
            values: self.values.clone(),
            rewards: self.rewards.clone(),
            bootstrap: self.bootstrap.clone(),
            flags,
            state_shape: [shape[0] as u32, shape[1] as u32, shape[2] as u32],
            h0: tensor_f32(&self.h0.0)?,
            c0: tensor_f32(&self.h0.1)?,
            episodes: self.episodes.iter().map(|(e, s)| (*e as u32, s.clone())).collect(),
            encoding,
            images,
            steps_per_s,
        })
    }

    /// One block out of validated chunks of the same length, their envs side by side in
    /// the order given. The block's stage is the highest of the chunks'.
    pub fn from_chunks(chunks: &[Chunk], image_size: usize, device: Device) -> Result<Block, NetError> {
        let first = chunks.first().ok_or_else(|| NetError::Chunks("no chunks".into()))?;
        let t = first.t as usize;
        if chunks.iter().any(|c| c.t as usize != t) {
            return Err(NetError::Chunks("chunks of different lengths".into()));
        }
        let b: usize = chunks.iter().map(|c| c.b as usize).sum();
        let n = t * b;
        let mut blk = Block {
            t,
            b,
            obs: Vec::with_capacity(n),
            actions: Vec::with_capacity(n),
            logp: Vec::with_capacity(n),
            values: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            dones: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            starts: Vec::with_capacity(n),
            translation: Vec::with_capacity(n),
            collided: Vec::with_capacity(n),
            bootstrap: Vec::with_capacity(n),
            h0: (Tensor::new(), Tensor::new()),
            stage: chunks.iter().map(|c| c.stage).max().unwrap_or(0),
            episodes: Vec::new(),
            images: None,
            behaviour_logp: false,
            teacher: Vec::new(),
            teacher_targets: Vec::new(),
        };
        for s in 0..t {
            for c in chunks {
                let cb = c.b as usize;
                for k in s * cb..(s + 1) * cb {
                    blk.obs.push(c.obs[k].clone());
                    blk.actions.push(c.actions[k]);
                    blk.logp.push(c.logp[k]);
                    blk.values.push(c.values[k]);
                    blk.rewards.push(c.rewards[k]);
                    blk.bootstrap.push(c.bootstrap[k]);
                    let f = c.flags[k];
                    blk.dones.push(f & flag::DONE != 0);
                    blk.truncated.push(f & flag::TRUNCATED != 0);
                    blk.starts.push(f & flag::START != 0);
                    blk.translation.push(f & flag::TRANSLATION != 0);
                    blk.collided.push(f & flag::COLLIDED != 0);
                }
            }
        }
        let mut offset = 0usize;
        let (mut hs, mut cs) = (Vec::new(), Vec::new());
        for c in chunks {
            blk.episodes.extend(c.episodes.iter().map(|(e, st)| (*e as usize + offset, st.clone())));
            let shape = [c.state_shape[0] as i64, c.state_shape[1] as i64, c.state_shape[2] as i64];
            hs.push(Tensor::from_slice(&c.h0).view(shape));
            cs.push(Tensor::from_slice(&c.c0).view(shape));
            offset += c.b as usize;
        }
        blk.h0 = (Tensor::cat(&hs, 1).to_device(device), Tensor::cat(&cs, 1).to_device(device));
        if chunks.iter().any(|c| c.encoding == Encoding::Full) {
            let mut carried = CarriedImages { image_size, poses: Default::default() };
            for c in chunks {
                if c.encoding != Encoding::Full {
                    return Err(NetError::Chunks("a block cannot mix compact and full chunks".into()));
                }
                for p in &c.images {
                    carried.poses.insert((p.scene, p.pose), p.clone());
                }
            }
            blk.images = Some(carried);
        }
        Ok(blk)
    }
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ActorSnapshot {
    envs: Vec<EgoEnvSnapshot>,
    trackers: Vec<Stagnation>,
    fresh: Vec<bool>,
    rng: Pcg64Mcg,
}

pub struct Actor {
    /// The envs with their egocentric memories (`plan::EgoEnv`), stepped by the actor.
    pub envs: Vec<EgoEnv>,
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
    /// Labels every visited state with the oracle's action (`[teacher]`).
    pub teacher: Option<Teacher>,
}

/// The oracle planner as a teacher: one oracle per env (their kinematic tables shared),
/// labelling the states the policy visits, in parallel over the envs. Its targets are
/// per-head distributions: where the oracle chose greedily among scored motions, the
/// marginals over each head of `softmax(score / temperature)` over the motions (with
/// independent heads, the cross entropy with the joint soft target is the sum of the
/// heads' cross entropies with these marginals; a `per_rotation` length head gets the
/// joint over (rotation, length) instead of the length marginal, see [`soft_targets`]);
/// elsewhere (walking to a target, Stop) and with temperature 0, the one-hot of its action.
pub struct Teacher {
    space: ActionSpace,
    /// The world's kinematic tables the oracles read (`EgoWorld::reach_tables`), taken at the
    /// first `label` and again when the stage changes.
    tables: Option<Arc<ReachTables>>,
    oracles: Vec<Oracle>,
    pub temperature: f32,
    /// The explorer's frontier weight (`Oracle::explorer`), `None` for the oracle.
    pub frontier: Option<f32>,
    /// Whether the planner looks a second step ahead (`Oracle::with_lookahead`).
    pub lookahead: bool,
    /// The student's MH length head (`net.length_head`): the shape of the targets.
    pub length_head: LengthHead,
    /// Whether the MH Stop head's targets are kept (`[teacher] stop`); `false`: they are
    /// zero, so the imitation's cross entropy leaves that head to the reward.
    pub stop: bool,
    /// The explorer's own Stop (`Oracle::with_stop`, `[teacher] stop_below`, `stop_at`):
    /// where it stops it labels Stop; the default: it walks on.
    pub stop_rule: StopRule,
}

impl Teacher {
    /// `frontier`: the explorer's weight (`None`: the oracle); `lookahead`: whether it
    /// looks a second step ahead.
    pub fn new(space: ActionSpace, temperature: f32, frontier: Option<f32>, lookahead: bool, length_head: LengthHead) -> Teacher {
        Teacher {
            space,
            tables: None,
            oracles: Vec::new(),
            temperature,
            frontier,
            lookahead,
            length_head,
            stop: true,
            stop_rule: StopRule::default(),
        }
    }

    /// With `false`, leaves the MH Stop head out of the targets (`[teacher] stop`).
    pub fn teaching_stop(mut self, stop: bool) -> Teacher {
        self.stop = stop;
        self
    }

    /// The explorer labels Stop where `rule` stops it (`StopRule`, `[teacher] stop_below`,
    /// `stop_at`).
    pub fn stopping(mut self, rule: StopRule) -> Teacher {
        self.stop_rule = rule;
        self
    }

    /// The oracle's action in each env's current state at curriculum `stage`, and the target
    /// distributions (`head_sizes` summed per env). The oracles read the world's kinematic
    /// tables (`EgoWorld::reach_tables`), shared with the per-motion inputs. `worth` holds, per
    /// env, the frontier's worth of each motion's end view that the per-motion inputs of
    /// these states counted (`obs::observe_with_worth`; empty: none), which the explorer reads
    /// instead of counting it again (`Oracle::act_given`).
    pub fn label(&mut self, envs: &[EgoEnv], worth: &[Vec<f32>], stage: u8) -> (Vec<Action>, Vec<f32>) {
        let shared = envs.first().map(|e| e.ego().reach_tables(self.space, stage));
        if let Some(tables) =
            shared.filter(|t| !self.tables.as_ref().is_some_and(|o| Arc::ptr_eq(t, o)) || self.oracles.len() != envs.len())
        {
            self.oracles = (0..envs.len())
                .map(|_| Oracle::planner(Arc::clone(&tables), self.frontier).with_lookahead(self.lookahead).with_stop(self.stop_rule))
                .collect();
            self.tables = Some(tables);
        }
        let space = self.space;
        let (temp, length_head) = (self.temperature, self.length_head);
        // Without `[teacher] stop`: the width of the MH Stop head's block, the last of each
        // row (heads: rotation, length, stop), whose targets are zeroed.
        let unstop = (!self.stop && space == ActionSpace::Mh).then(|| length_head.head_widths(space)[2]);
        let rows: Vec<(Action, Vec<f32>)> = envs
            .par_iter()
            .zip(self.oracles.par_iter_mut())
            .enumerate()
            .map(|(i, (e, o))| {
                let a = o.act_given(e, worth.get(i).filter(|w| !w.is_empty()).map(|w| &w[..]));
                let mut t = soft_targets(space, a, &o.last_scores, temp, length_head);
                if let Some(w) = unstop {
                    let n = t.len();
                    t[n - w..].fill(0.0);
                }
                (a, t)
            })
            .collect();
        let mut acts = Vec::with_capacity(rows.len());
        let mut targets = Vec::new();
        for (a, t) in rows {
            acts.push(a);
            targets.extend(t);
        }
        (acts, targets)
    }
}

/// Per-head target distributions of a teacher's action (see [`Teacher`]); colliding motions
/// get no weight when a motion that does not collide was scored. The blocks have the
/// heads' widths (`LengthHead::head_widths`): with a `per_rotation` MH length head its block
/// is the joint over (rotation, length), rotation-major (`24 x 21`), so its cross entropy
/// with `p(length | rotation)` completes the joint's.
pub fn soft_targets(
    space: ActionSpace,
    action: Action,
    scores: &[(Action, f32, bool)],
    temperature: f32,
    length_head: LengthHead,
) -> Vec<f32> {
    let sizes = length_head.head_widths(space);
    let joint = sizes != space.head_sizes();
    let offsets: Vec<usize> = sizes
        .iter()
        .scan(0, |o, &n| {
            let v = *o;
            *o += n;
            Some(v)
        })
        .collect();
    let mut out = vec![0f32; sizes.iter().sum()];
    let one_hot = |out: &mut [f32], a: Action, w: f32| {
        let idx = action_indices(&[a]);
        for (h, &i) in idx.iter().enumerate() {
            let i = if joint && h == 1 { idx[0] * MH_LENGTHS as i64 + i } else { i };
            out[offsets[h] + i as usize] += w;
        }
    };
    let is_stop = space.decode(action).is_some_and(|c| c.stop);
    if is_stop || temperature <= 0.0 || scores.is_empty() {
        one_hot(&mut out, action, 1.0);
        return out;
    }
    let free = scores.iter().any(|x| !x.2);
    let kept = |x: &(Action, f32, bool)| !(free && x.2);
    let best = scores.iter().filter(|x| kept(x)).map(|x| x.1).fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f32> = scores.iter().map(|x| if kept(x) { ((x.1 - best) / temperature).exp() } else { 0.0 }).collect();
    let z: f32 = w.iter().sum();
    for (&(a, _, _), &wi) in scores.iter().zip(&w) {
        if wi > 0.0 {
            one_hot(&mut out, a, wi / z);
        }
    }
    out
}

/// What the actor decided for every env at one step.
struct Decision {
    obs: Vec<StepObs>,
    /// Per env, the frontier's worth of each motion's end view (the explorer teacher's).
    worth: Vec<Vec<f32>>,
    /// Which envs began an episode with this observation.
    starts: Vec<bool>,
    actions: Vec<Action>,
    logp: Vec<f32>,
    values: Vec<f32>,
}

impl Actor {
    pub fn new(world: &Arc<EgoWorld>, pool: Vec<usize>, n: usize, seed: u64, net: &PolicyNet, needs: VisualNeeds) -> Actor {
        let envs = (0..n).map(|i| EgoEnv::new(world, pool.clone(), env_seed(seed, i))).collect();
        Actor::with_envs(world, envs, seed, net, needs)
    }

    /// An actor over given envs (env `i` seeded `env_seed(seed, i)` by the caller, as
    /// `new` does), its sampling seeded from `seed`.
    pub fn with_envs(world: &Arc<EgoWorld>, envs: Vec<EgoEnv>, seed: u64, net: &PolicyNet, needs: VisualNeeds) -> Actor {
        let n = envs.len();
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
            teacher: None,
        }
    }

    /// The network's visual inputs this actor reads from its cache.
    pub fn needs(&self) -> VisualNeeds {
        self.needs
    }

    pub fn set_stage(&mut self, stage: u8) {
        self.envs.iter_mut().for_each(|e| e.set_stage(stage));
    }

    /// Observations of `rows` with their stagnation inputs, and the encoded batch.
    /// `commit` updates the trackers and the stored GSSG embeddings (false for look-ahead).
    /// With them, each row's frontier worth of its motions' end views (`obs::observe_with_worth`).
    #[allow(clippy::type_complexity)]
    fn observe_rows(
        &mut self,
        net: &PolicyNet,
        cache: &Cache,
        rows: &[usize],
        commit: bool,
    ) -> Result<(Vec<StepObs>, Vec<Vec<f32>>, ObsTensors, crate::Encoded), NetError> {
        // In parallel over the envs: the per-motion inputs (`[env.ego] motions`) cost a
        // few hundred view cones per env.
        let envs = &self.envs;
        let (mut o, worth): (Vec<StepObs>, Vec<Vec<f32>>) = rows.par_iter().map(|&e| obs::observe_with_worth(&envs[e])).unzip();
        let refs: Vec<&StepObs> = o.iter().collect();
        let mut ot = ObsTensors::build(&refs, cache, self.needs, self.device)?;
        let enc = net.encode(&ot)?;
        let dim = enc.gssg.size()[1] as usize;
        let cur: Vec<f32> = Vec::try_from(enc.gssg.flatten(0, -1))?;
        if commit && self.prev_gssg.len() != self.envs.len() * dim {
            self.prev_gssg = vec![0.0; self.envs.len() * dim];
        }
        for (k, &e) in rows.iter().enumerate() {
            let now = &cur[k * dim..(k + 1) * dim];
            let prev = self.prev_gssg.get(e * dim..(e + 1) * dim).filter(|_| !self.fresh[e]);
            let mut tr = self.trackers[e];
            o[k].stagnation = tr.observe(&self.stag, prev, now);
            if commit {
                self.trackers[e] = tr;
                self.prev_gssg[e * dim..(e + 1) * dim].copy_from_slice(now);
            }
        }
        let stag: Vec<f32> = o.iter().flat_map(|s| s.stagnation).collect();
        ot.stagnation = Tensor::from_slice(&stag).view([rows.len() as i64, 3]).to_device(self.device);
        Ok((o, worth, ot, enc))
    }

    /// Draws each env's action head by head (a `per_rotation` length head given the drawn
    /// rotation), with the log-probability of the heads that acted.
    fn sample(&mut self, space: ActionSpace, out: &Outputs, masks: &[Tensor]) -> Result<(Vec<Action>, Vec<f32>), NetError> {
        let n = out.logits[0].size()[0] as usize;
        let mut idx = vec![vec![0usize; out.logits.len()]; n];
        let mut logp = vec![0f32; n];
        let mut stop_logp = vec![0f32; n];
        for (h, m) in masks.iter().enumerate().take(out.logits.len()) {
            let l = if h == 1 && out.per_rotation {
                let rotation = Tensor::from_slice(&idx.iter().map(|i| i[0] as i64).collect::<Vec<_>>()).to_device(out.logits[0].device());
                out.head_logits(h, &rotation)
            } else {
                out.logits[h].shallow_clone()
            };
            let lp = crate::masked_log_softmax(&l, &m.expand_as(&l));
            let k = lp.size()[1] as usize;
            let v: Vec<f32> = Vec::try_from(lp.flatten(0, -1))?;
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
                if h == 2 {
                    stop_logp[r] = row[pick];
                }
            }
        }
        if space == ActionSpace::Mh {
            // On a Stop only the Stop head acted (heads: rotation, length, stop), as in the
            // learner's log-probs (`updates::acting_heads`).
            for r in 0..n {
                if idx[r][2] == 1 {
                    logp[r] = stop_logp[r];
                }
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

    /// One step's decision for every env: observations, the recurrent core (whose state
    /// it advances), the sampled actions. Every env's next observation continues its
    /// episode (the caller marks an env it resets as fresh).
    /// `all` is `0..envs`.
    fn decide(&mut self, net: &PolicyNet, cache: &Cache, masks: &[Tensor], all: &[usize]) -> Result<Decision, NetError> {
        let b = self.envs.len();
        let (obs, worth, ot, enc) = self.observe_rows(net, cache, all, true)?;
        let fresh: Vec<i64> = self.fresh.iter().map(|&f| f as i64).collect();
        let st = Tensor::from_slice(&fresh).to_device(self.device);
        let (out, state) = net.core(&enc, &ot.stagnation, &st, 1, b as i64, &self.state);
        let (actions, logp) = self.sample(net.space, &out, masks)?;
        let values: Vec<f32> = Vec::try_from(&out.value)?;
        self.state = state;
        let starts = std::mem::replace(&mut self.fresh, vec![false; b]);
        Ok(Decision { obs, worth, starts, actions, logp, values })
    }

    /// Collects `t` steps from every env with `net` at curriculum `stage`.
    pub fn collect(&mut self, net: &PolicyNet, cache: &Cache, t: usize, stage: u8) -> Result<Block, NetError> {
        tch::no_grad(|| self.collect_inner(net, cache, t, stage, &mut || {}))
    }

    /// As [`Actor::collect`], calling `between_steps` after every step but the last: a
    /// remote actor swaps newer weights into `net`'s variables there (asynchronous mode).
    pub fn collect_with(
        &mut self,
        net: &PolicyNet,
        cache: &Cache,
        t: usize,
        stage: u8,
        between_steps: &mut dyn FnMut(),
    ) -> Result<Block, NetError> {
        tch::no_grad(|| self.collect_inner(net, cache, t, stage, between_steps))
    }

    fn collect_inner(
        &mut self,
        net: &PolicyNet,
        cache: &Cache,
        t: usize,
        stage: u8,
        between_steps: &mut dyn FnMut(),
    ) -> Result<Block, NetError> {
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
            images: None,
            behaviour_logp: false,
            teacher: Vec::new(),
            teacher_targets: Vec::new(),
        };
        let all: Vec<usize> = (0..b).collect();
        for step in 0..t {
            let Decision { obs: o, worth, starts, actions, logp, values } = self.decide(net, cache, &masks, &all)?;
            blk.starts.extend(starts);
            if let Some(teacher) = &mut self.teacher {
                let (acts, targets) = teacher.label(&self.envs, &worth, stage);
                blk.teacher.extend(acts);
                blk.teacher_targets.extend(targets);
            }
            for (e, &a) in actions.iter().enumerate() {
                let info = self.envs[e].step(a)?;
                blk.rewards.push(info.reward);
                blk.dones.push(info.done);
                blk.truncated.push(info.truncated);
                blk.translation.push(info.translation);
                blk.collided.push(info.collided);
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
            if step + 1 < t {
                between_steps();
            }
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
    pub fn restore(&mut self, world: &Arc<EgoWorld>, bytes: &[u8], tensors: &[(String, Tensor)]) -> Result<(), NetError> {
        let snap: ActorSnapshot = rmp_serde::from_slice(bytes).map_err(|e| NetError::ActorState(format!("actor state: {e}")))?;
        if snap.envs.len() != self.envs.len() {
            return Err(NetError::ActorState(format!("checkpoint has {} envs, this run has {}", snap.envs.len(), self.envs.len())));
        }
        self.envs = snap.envs.into_iter().map(|s| EgoEnv::restore(world, s)).collect::<Result<_, _>>()?;
        self.trackers = snap.trackers;
        self.fresh = snap.fresh;
        self.rng = snap.rng;
        let find = |k: &str| tensors.iter().find(|(n, _)| n == k).map(|(_, t)| t.to_device(self.device));
        let lacks = |k: &str| NetError::ActorState(format!("checkpoint lacks the recurrent state {k}"));
        let (h, c) = (find("h").ok_or_else(|| lacks("h"))?, find("c").ok_or_else(|| lacks("c"))?);
        if h.size() != self.state.0.size() {
            return Err(NetError::ActorState(format!(
                "recurrent state of shape {:?}, the network needs {:?}",
                h.size(),
                self.state.0.size()
            )));
        }
        self.state = (h, c);
        self.prev_gssg = match find("prev_gssg") {
            Some(p) => Vec::try_from(p.flatten(0, -1)).map_err(|e| NetError::ActorState(format!("checkpoint prev_gssg: {e}")))?,
            None => Vec::new(),
        };
        if self.trackers.len() != self.envs.len() || self.fresh.len() != self.envs.len() {
            return Err(NetError::ActorState("actor state sizes disagree".into()));
        }
        Ok(())
    }

    /// Values of the current observations of `rows` from their current recurrent state,
    /// without changing any actor state.
    fn values_of(&mut self, net: &PolicyNet, cache: &Cache, rows: &[usize]) -> Result<Vec<f32>, NetError> {
        let (_, _, ot, enc) = self.observe_rows(net, cache, rows, false)?;
        let idx = Tensor::from_slice(&rows.iter().map(|&r| r as i64).collect::<Vec<_>>()).to_device(self.device);
        let st = (self.state.0.index_select(1, &idx), self.state.1.index_select(1, &idx));
        let zeros = Tensor::zeros([rows.len() as i64], (Kind::Int64, self.device));
        let (out, _) = net.core(&enc, &ot.stagnation, &zeros, 1, rows.len() as i64, &st);
        Ok(Vec::try_from(&out.value)?)
    }
}

pub use essg_sim::eval::FirstEpisode;

/// How a learned policy acts in evaluation: argmax actions or sampled ones, and whether
/// the explorer's Stop rule ends its episodes beside its own Stop head.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Acting {
    pub greedy: bool,
    pub stop: Option<RuleStop>,
}

impl Acting {
    pub const SAMPLED: Acting = Acting { greedy: false, stop: None };
}

/// The explorer's Stop rule on a policy's own episode (`essg_sim::plan::rulestop`).
pub use essg_sim::plan::rulestop::RuleStop;

/// A learned policy in the evaluation loop (`essg_sim::eval::first_episodes`): the rollout
/// actor's envs, observations, recurrent state and sampling, without recording a block.
pub struct LearnedBatch<'a> {
    actor: Actor,
    net: &'a PolicyNet,
    cache: &'a Cache,
    masks: Vec<Tensor>,
    all: Vec<usize>,
    /// Per env, the explorer whose Stop rule ends its episode (`Acting::stop`).
    stoppers: Vec<essg_sim::plan::policy::Oracle>,
}

impl<'a> LearnedBatch<'a> {
    /// `n` envs on `scene` at curriculum `stage`, seeded with `seed` as every evaluated
    /// policy's envs are (`essg_sim::plan::policy::ReferenceBatch`), sampling seeded from it
    /// too.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        world: &Arc<EgoWorld>,
        cache: &'a Cache,
        net: &'a PolicyNet,
        needs: VisualNeeds,
        scene: usize,
        n: usize,
        stage: u8,
        seed: u64,
        acting: Acting,
    ) -> LearnedBatch<'a> {
        let mut actor = Actor::with_envs(world, essg_sim::plan::world::batch_envs(world, scene, n, stage, seed), seed, net, needs);
        actor.greedy = acting.greedy;
        let stoppers = match acting.stop {
            Some(r) => {
                let tables = world.reach_tables(world.cfg.action_space, stage);
                (0..n)
                    .map(|_| {
                        essg_sim::plan::policy::Oracle::explorer(Arc::clone(&tables), r.frontier)
                            .with_lookahead(r.lookahead)
                            .with_stop(r.rule)
                    })
                    .collect()
            }
            None => Vec::new(),
        };
        LearnedBatch { actor, net, cache, masks: head_masks(net.space, stage, net.device), all: (0..n).collect(), stoppers }
    }
}

impl essg_sim::eval::BatchPolicy for LearnedBatch<'_> {
    type Env = EgoEnv;
    type Error = NetError;

    fn envs(&mut self) -> &mut [EgoEnv] {
        &mut self.actor.envs
    }

    /// Acts for every row, finished envs included, so that the sampling of an env does
    /// not depend on when the others end; with the explorer's Stop rule, a live env whose
    /// explorer stops takes Stop instead.
    fn act(&mut self, live: &[bool]) -> Result<Vec<Action>, NetError> {
        let (net, cache, masks, all) = (self.net, self.cache, &self.masks, &self.all);
        let mut actions = tch::no_grad(|| self.actor.decide(net, cache, masks, all)).map(|d| d.actions)?;
        let stop = self.net.space.stop();
        for (k, explorer) in self.stoppers.iter_mut().enumerate() {
            if live[k] && explorer.act(&self.actor.envs[k]) == stop {
                actions[k] = stop;
            }
        }
        Ok(actions)
    }
}

/// The first episode of each of `episodes` envs on `scene` at curriculum `stage` under
/// `net` (`LearnedBatch` in the one evaluation loop), as the held-out evaluation and the
/// trajectory maps run it.
#[allow(clippy::too_many_arguments)]
pub fn first_episodes(
    world: &Arc<EgoWorld>,
    cache: &Cache,
    net: &PolicyNet,
    needs: VisualNeeds,
    scene: usize,
    episodes: usize,
    stage: u8,
    seed: u64,
    acting: Acting,
) -> Result<Vec<FirstEpisode>, NetError> {
    essg_sim::eval::first_episodes(&mut LearnedBatch::new(world, cache, net, needs, scene, episodes, stage, seed, acting))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_rotation_targets_hold_the_joint_whose_marginals_are_the_independent_targets() {
        let mv = |rotation: u8, length: u8| Action::Multi { rotation, length, stop: false };
        // Scored motions: two free ones sharing a length, one free sharing a rotation, one
        // colliding (no weight while a free one was scored).
        let scores = [(mv(3, 5), 1.0f32, false), (mv(7, 5), 0.9, false), (mv(3, 2), 0.8, false), (mv(9, 20), 5.0, true)];
        let indep = soft_targets(ActionSpace::Mh, mv(3, 5), &scores, 0.1, LengthHead::Independent);
        let joint = soft_targets(ActionSpace::Mh, mv(3, 5), &scores, 0.1, LengthHead::PerRotation);
        assert_eq!(indep.len(), 24 + 21 + 2);
        assert_eq!(joint.len(), 24 + 24 * 21 + 2);
        assert_eq!(indep[..24], joint[..24], "the same rotation marginal");
        let block = &joint[24..24 + 24 * 21];
        assert!((block.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        for l in 0..21 {
            let marginal: f32 = (0..24).map(|r| block[r * 21 + l]).sum();
            assert!((marginal - indep[24 + l]).abs() < 1e-6, "length {l}: the joint's marginal is the independent target");
        }
        for r in 0..24 {
            let marginal: f32 = block[r * 21..(r + 1) * 21].iter().sum();
            assert!((marginal - joint[r]).abs() < 1e-6, "rotation {r}");
        }
        // Only scored free pairs carry weight: (3, 5) most, never (7, 2), never the collision.
        assert!(block[3 * 21 + 5] > block[7 * 21 + 5] && block[7 * 21 + 5] > 0.0 && block[3 * 21 + 2] > 0.0);
        assert_eq!(block[7 * 21 + 2], 0.0);
        assert_eq!(block[9 * 21 + 20], 0.0);
        // Temperature 0: the one-hot of the action, in the joint block too.
        let hard = soft_targets(ActionSpace::Mh, mv(7, 5), &scores, 0.0, LengthHead::PerRotation);
        assert_eq!(hard[24 + 7 * 21 + 5], 1.0);
        assert_eq!(hard.iter().sum::<f32>(), 3.0);
    }
}
