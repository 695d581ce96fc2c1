//! The updates: PPO (clipped surrogate, GAE, value clipping, entropy over the admissible
//! actions, approximate-KL early stop, gradient clipping, K epochs of full-batch or
//! minibatch recurrent replay from the state stored at each sequence's start, old
//! log-probs and values recomputed before the first epoch) and REINFORCE with entropy and
//! the collision loss (one step per block).
//!
//! Fixed against the authors' code: the value is bootstrapped at the rollout cut and at
//! truncation instead of treating them as terminal.

use crate::adam::Adam;
use crate::config::{PpoConfig, ReinforceConfig};
use essg_common::rollout::{action_indices, head_masks, Block};
use essg_common::cache::Cache;
use essg_common::net::{masked_entropy, masked_log_softmax, ObsTensors, Outputs, PolicyNet, StepObs, VisualNeeds, VisualSource};
use serde::Serialize;
use tch::{nn::VarStore, Kind, Reduction, Tensor};

/// Scalars of one update, for the metrics.
#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    pub collision_loss: f64,
    pub collision_acc: f64,
    pub grad_norm: f64,
    pub epochs: u32,
    pub explained_variance: f64,
}

/// Generalised advantage estimation per env sequence. `values` are V(s_t); the next value
/// is `bootstrap` at truncation and at the rollout cut, 0 at a Stop, else V(s_{t+1}).
pub fn gae(blk: &Block, values: &[f32], gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let (t, b) = (blk.t, blk.b);
    let mut adv = vec![0f32; t * b];
    for e in 0..b {
        let mut next_adv = 0.0f64;
        for s in (0..t).rev() {
            let k = s * b + e;
            let done = blk.dones[k];
            let next_v = if blk.truncated[k] || (s == t - 1 && !done) {
                blk.bootstrap[k] as f64
            } else if done {
                0.0
            } else {
                values[k + b] as f64
            };
            let delta = blk.rewards[k] as f64 + gamma * next_v - values[k] as f64;
            let carry = if done || s == t - 1 { 0.0 } else { next_adv };
            next_adv = delta + gamma * lambda * carry;
            adv[k] = next_adv as f32;
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Discounted Monte-Carlo returns within episodes (no bootstrap: REINFORCE).
pub fn mc_returns(blk: &Block, gamma: f64) -> Vec<f32> {
    let (t, b) = (blk.t, blk.b);
    let mut r = vec![0f32; t * b];
    for e in 0..b {
        let mut g = 0.0f64;
        for s in (0..t).rev() {
            let k = s * b + e;
            if blk.dones[k] {
                g = 0.0;
            }
            g = blk.rewards[k] as f64 + gamma * g;
            r[k] = g as f32;
        }
    }
    r
}

fn normalise(v: &Tensor) -> Tensor {
    let std = v.std(true);
    (v - v.mean(Kind::Float)) / (std + 1e-8)
}

/// Replays the sequences of `envs` (indices into the block's envs) through the network.
struct Replay {
    rows: Vec<usize>,
    obs: ObsTensors,
    starts: Tensor,
    h0: (Tensor, Tensor),
    t: i64,
    b: i64,
}

impl Replay {
    fn new(blk: &Block, envs: &[usize], cache: &dyn VisualSource, needs: VisualNeeds, device: tch::Device) -> Result<Replay, String> {
        let rows: Vec<usize> = (0..blk.t).flat_map(|s| envs.iter().map(move |&e| s * blk.b + e)).collect();
        let refs: Vec<&StepObs> = rows.iter().map(|&k| &blk.obs[k]).collect();
        let obs = ObsTensors::build(&refs, cache, needs, device).map_err(|e| e.to_string())?;
        let starts = Tensor::from_slice(&rows.iter().map(|&k| blk.starts[k] as i64).collect::<Vec<_>>()).to_device(device);
        let idx = Tensor::from_slice(&envs.iter().map(|&e| e as i64).collect::<Vec<_>>()).to_device(device);
        let h0 = (blk.h0.0.index_select(1, &idx), blk.h0.1.index_select(1, &idx));
        Ok(Replay { rows, obs, starts, h0, t: blk.t as i64, b: envs.len() as i64 })
    }

    fn forward(&self, net: &PolicyNet) -> Result<Outputs, String> {
        let enc = net.encode(&self.obs)?;
        Ok(net.core(&enc, &self.obs.stagnation, &self.starts, self.t, self.b, &self.h0).0)
    }

    fn gather(&self, v: &[f32], device: tch::Device) -> Tensor {
        Tensor::from_slice(&self.rows.iter().map(|&k| v[k]).collect::<Vec<_>>()).to_device(device)
    }

    fn gather_bool(&self, v: &[bool], device: tch::Device) -> Tensor {
        Tensor::from_slice(&self.rows.iter().map(|&k| v[k]).collect::<Vec<_>>()).to_device(device)
    }
}

/// Log-prob of the taken actions and entropy over the admissible actions, summed over heads.
fn logp_entropy(out: &Outputs, actions: &Tensor, masks: &[Tensor]) -> (Tensor, Tensor) {
    let mut logp = Tensor::zeros([actions.size()[0]], (Kind::Float, actions.device()));
    let mut ent = Tensor::zeros([actions.size()[0]], (Kind::Float, actions.device()));
    for (h, (l, m)) in out.logits.iter().zip(masks).enumerate() {
        let m = m.expand_as(l);
        let lp = masked_log_softmax(l, &m);
        logp = logp + lp.gather(1, &actions.select(1, h as i64).unsqueeze(1), false).squeeze_dim(1);
        ent = ent + masked_entropy(&lp, &m);
    }
    (logp, ent)
}

/// Collision loss (BCE on translation steps only; 0 without any) and accuracy.
fn collision_terms(out: &Outputs, translation: &Tensor, collided: &Tensor) -> (Tensor, f64) {
    match &out.collision {
        Some(z) if translation.sum(Kind::Int64).int64_value(&[]) > 0 => {
            let m = translation.to_kind(Kind::Float);
            let y = collided.to_kind(Kind::Float);
            let bce = z.binary_cross_entropy_with_logits::<Tensor>(&y, None, None, Reduction::None);
            let loss = (bce * &m).sum(Kind::Float) / m.sum(Kind::Float);
            let correct = (z.gt(0.0).to_kind(Kind::Float) - &y).abs().lt(0.5).to_kind(Kind::Float);
            let acc = ((correct * &m).sum(Kind::Float) / m.sum(Kind::Float)).double_value(&[]);
            (loss, acc)
        }
        _ => (Tensor::zeros([], (Kind::Float, translation.device())), f64::NAN),
    }
}

/// The stage masks, the whole block as one replay, and the taken actions as head indices.
fn block_inputs(net: &PolicyNet, blk: &Block, cache: &Cache, needs: VisualNeeds) -> Result<(Vec<Tensor>, Replay, Tensor), String> {
    let dev = net.device;
    let heads = net.space.head_sizes().len() as i64;
    let all: Vec<usize> = (0..blk.b).collect();
    let replay = Replay::new(blk, &all, blk.visual_source(cache), needs, dev)?;
    let acts = Tensor::from_slice(&action_indices(&blk.actions)).view([-1, heads]).to_device(dev);
    Ok((head_masks(net.space, blk.stage, dev), replay, acts))
}

/// One PPO phase over the block.
pub fn ppo_update(net: &PolicyNet, vs: &VarStore, adam: &mut Adam, blk: &Block, cache: &Cache, needs: VisualNeeds, cfg: &PpoConfig, entropy_coef: f64) -> Result<UpdateStats, String> {
    let dev = net.device;
    let heads = net.space.head_sizes().len() as i64;
    let all: Vec<usize> = (0..blk.b).collect();
    let (masks, full, acts_all) = block_inputs(net, blk, cache, needs)?;
    // Old log-probs and values under the current weights, before the first epoch. With
    // `behaviour_logp` (asynchronous mode) the ratio is taken against the behaviour policy.
    let (old_logp, old_values) = tch::no_grad(|| -> Result<(Vec<f32>, Vec<f32>), String> {
        let out = full.forward(net)?;
        let values = Vec::try_from(&out.value).map_err(|e: tch::TchError| e.to_string())?;
        if blk.behaviour_logp {
            return Ok((blk.logp.clone(), values));
        }
        let (lp, _) = logp_entropy(&out, &acts_all, &masks);
        Ok((Vec::try_from(&lp).map_err(|e: tch::TchError| e.to_string())?, values))
    })?;
    let (adv, ret) = gae(blk, &old_values, cfg.gamma, cfg.gae_lambda);
    let mut stats = UpdateStats::default();
    let groups: Vec<Vec<usize>> = (0..cfg.minibatches).map(|g| all.iter().copied().filter(|e| e % cfg.minibatches == g).collect()).collect();
    let replays: Vec<Replay> = if cfg.minibatches == 1 { vec![full] } else { groups.iter().map(|g| Replay::new(blk, g, blk.visual_source(cache), needs, dev)).collect::<Result<_, _>>()? };
    let ret_all = Tensor::from_slice(&ret);
    let var_ret = ret_all.var(false).double_value(&[]);
    'epochs: for epoch in 0..cfg.epochs {
        for rp in &replays {
            let acts = Tensor::from_slice(&action_indices(&rp.rows.iter().map(|&k| blk.actions[k]).collect::<Vec<_>>())).view([-1, heads]).to_device(dev);
            let out = rp.forward(net)?;
            let (logp, ent) = logp_entropy(&out, &acts, &masks);
            let old_lp = rp.gather(&old_logp, dev);
            let old_v = rp.gather(&old_values, dev);
            let a = normalise(&rp.gather(&adv, dev));
            let r = rp.gather(&ret, dev);
            let log_ratio = &logp - &old_lp;
            let ratio = log_ratio.exp();
            let approx_kl = ((&ratio - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[]);
            if epoch > 0 && approx_kl > cfg.kl_stop_factor * cfg.target_kl {
                stats.approx_kl = approx_kl;
                break 'epochs;
            }
            let s1 = &ratio * &a;
            let s2 = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * &a;
            let policy_loss = -s1.minimum(&s2).mean(Kind::Float);
            let v = &out.value;
            let v_clipped = &old_v + (v - &old_v).clamp(-cfg.value_clip, cfg.value_clip);
            let value_loss = (v - &r).pow_tensor_scalar(2).maximum(&(v_clipped - &r).pow_tensor_scalar(2)).mean(Kind::Float) * 0.5;
            let entropy = ent.mean(Kind::Float);
            let (coll, acc) = collision_terms(&out, &rp.gather_bool(&blk.translation, dev), &rp.gather_bool(&blk.collided, dev));
            let loss: Tensor = &policy_loss + &value_loss * cfg.value_coef - &entropy * entropy_coef + &coll * cfg.collision_coef;
            Adam::zero_grad(vs);
            loss.backward();
            stats.grad_norm = adam.step(vs, cfg.max_grad_norm);
            stats.policy_loss = policy_loss.double_value(&[]);
            stats.value_loss = value_loss.double_value(&[]);
            stats.entropy = entropy.double_value(&[]);
            stats.approx_kl = approx_kl;
            stats.clip_fraction = (&ratio - 1.0).abs().gt(cfg.clip).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
            stats.collision_loss = coll.double_value(&[]);
            stats.collision_acc = acc;
        }
        stats.epochs = epoch + 1;
    }
    let resid = (Tensor::from_slice(&ret) - Tensor::from_slice(&old_values)).var(false).double_value(&[]);
    stats.explained_variance = if var_ret > 0.0 { 1.0 - resid / var_ret } else { f64::NAN };
    Ok(stats)
}

/// One REINFORCE step over the block.
pub fn reinforce_update(net: &PolicyNet, vs: &VarStore, adam: &mut Adam, blk: &Block, cache: &Cache, needs: VisualNeeds, cfg: &ReinforceConfig, entropy_coef: f64) -> Result<UpdateStats, String> {
    let dev = net.device;
    let (masks, rp, acts) = block_inputs(net, blk, cache, needs)?;
    let out = rp.forward(net)?;
    let (logp, ent) = logp_entropy(&out, &acts, &masks);
    let r = normalise(&rp.gather(&mc_returns(blk, cfg.gamma), dev));
    let policy_loss = -(&logp * r).mean(Kind::Float);
    let entropy = ent.mean(Kind::Float);
    let (coll, acc) = collision_terms(&out, &rp.gather_bool(&blk.translation, dev), &rp.gather_bool(&blk.collided, dev));
    let loss: Tensor = &policy_loss - &entropy * entropy_coef + &coll * cfg.collision_coef;
    Adam::zero_grad(vs);
    loss.backward();
    let grad_norm = adam.step(vs, cfg.max_grad_norm);
    Ok(UpdateStats {
        policy_loss: policy_loss.double_value(&[]),
        entropy: entropy.double_value(&[]),
        collision_loss: coll.double_value(&[]),
        collision_acc: acc,
        grad_norm,
        epochs: 1,
        value_loss: f64::NAN,
        approx_kl: f64::NAN,
        clip_fraction: f64::NAN,
        explained_variance: f64::NAN,
    })
}
