//! The updates: PPO (clipped surrogate, GAE, value clipping, entropy over the admissible
//! actions, approximate-KL early stop, gradient clipping, K epochs of full-batch or
//! minibatch recurrent replay from the state stored at each sequence's start, old
//! log-probs and values recomputed before the first epoch) and REINFORCE with entropy and
//! the collision loss (one step per block).
//!
//! The value is bootstrapped at the rollout cut (the episode goes on in the next block), as
//! the authors' code did not; the episode's step budget (40) ends the task, and neither the
//! policy nor the critic sees the step count, so the cap is terminal for the value target
//! (bootstrapping it as if the episode went on taught the critic returns that never come).
//! On an MH Stop step only the Stop head acted: the rotation and length heads' log-probs and
//! entropies enter neither the PPO ratio, nor REINFORCE's gradient, nor the entropy bonus.

use crate::adam::Adam;
use crate::config::{PpoConfig, ReinforceConfig};
use crate::error::TrainError;
use essg_net::rollout::{action_indices, head_masks, Block};
use essg_net::{masked_entropy, masked_log_softmax, ObsTensors, Outputs, PolicyNet, StepObs, VisualNeeds, VisualSource};
use essg_sim::cache::Cache;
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
    /// Negative log-probability of the teacher's actions (`[teacher]`; NaN without one).
    pub imitation_loss: f64,
    /// Fraction of the block's actions equal to the teacher's (NaN without one).
    pub teacher_agreement: f64,
    /// Mean entropy of the teacher's targets over the heads that acted: the least the
    /// imitation loss can be (NaN without a teacher).
    pub teacher_entropy: f64,
}

/// Generalised advantage estimation per env sequence. `values` are V(s_t); the next value
/// is `bootstrap` at the rollout cut, 0 at the end of an episode (Stop or the step budget),
/// else V(s_{t+1}).
pub fn gae(blk: &Block, values: &[f32], gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    gae_steps(blk.t, blk.b, &blk.rewards, &blk.dones, &blk.bootstrap, values, gamma, lambda)
}

/// [`gae`] over time-major arrays (row `s * b + e`): `dones` ends an episode (Stop or the
/// step budget), `bootstrap` is V of the state after the last row.
#[allow(clippy::too_many_arguments)]
pub fn gae_steps(
    t: usize,
    b: usize,
    rewards: &[f32],
    dones: &[bool],
    bootstrap: &[f32],
    values: &[f32],
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let mut adv = vec![0f32; t * b];
    for e in 0..b {
        let mut next_adv = 0.0f64;
        for s in (0..t).rev() {
            let k = s * b + e;
            let done = dones[k];
            let next_v = if s == t - 1 && !done {
                bootstrap[k] as f64
            } else if done {
                0.0
            } else {
                values[k + b] as f64
            };
            let delta = rewards[k] as f64 + gamma * next_v - values[k] as f64;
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
    fn new(blk: &Block, envs: &[usize], cache: &dyn VisualSource, needs: VisualNeeds, device: tch::Device) -> Result<Replay, TrainError> {
        let rows: Vec<usize> = (0..blk.t).flat_map(|s| envs.iter().map(move |&e| s * blk.b + e)).collect();
        let refs: Vec<&StepObs> = rows.iter().map(|&k| &blk.obs[k]).collect();
        let obs = ObsTensors::build(&refs, cache, needs, device)?;
        let starts = Tensor::from_slice(&rows.iter().map(|&k| blk.starts[k] as i64).collect::<Vec<_>>()).to_device(device);
        let idx = Tensor::from_slice(&envs.iter().map(|&e| e as i64).collect::<Vec<_>>()).to_device(device);
        let h0 = (blk.h0.0.index_select(1, &idx), blk.h0.1.index_select(1, &idx));
        Ok(Replay { rows, obs, starts, h0, t: blk.t as i64, b: envs.len() as i64 })
    }

    fn forward(&self, net: &PolicyNet) -> Result<Outputs, TrainError> {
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

/// Per row and head, whether the head acted: every head of a single-head space; for MH the
/// Stop head always, rotation and length only when the action was not Stop.
pub fn acting_heads(actions: &Tensor, heads: usize) -> Vec<Option<Tensor>> {
    if heads == 3 {
        let moved = actions.select(1, 2).eq(0).to_kind(Kind::Float);
        vec![Some(moved.shallow_clone()), Some(moved), None]
    } else {
        (0..heads).map(|_| None).collect()
    }
}

/// Log-prob of the taken actions and entropy over the admissible actions, summed over the
/// heads that acted (a per-rotation length head's given the taken rotation: its entropy
/// term is then a one-sample estimate of the conditional entropy).
fn logp_entropy(out: &Outputs, actions: &Tensor, masks: &[Tensor]) -> (Tensor, Tensor) {
    logp_weighted_entropy(out, actions, masks, 1.0)
}

/// As [`logp_entropy`], the MH Stop head's entropy weighed `stop` (`ppo.stop_entropy`; 1:
/// the plain sum over the heads).
fn logp_weighted_entropy(out: &Outputs, actions: &Tensor, masks: &[Tensor], stop: f64) -> (Tensor, Tensor) {
    let mut logp = Tensor::zeros([actions.size()[0]], (Kind::Float, actions.device()));
    let mut ent = Tensor::zeros([actions.size()[0]], (Kind::Float, actions.device()));
    let acted = acting_heads(actions, out.logits.len());
    let rotation = actions.select(1, 0);
    for (h, m) in masks.iter().enumerate().take(out.logits.len()) {
        // A per-rotation length head: its distribution given the taken rotation.
        let l = out.head_logits(h, &rotation);
        let m = m.expand_as(&l);
        let lp = masked_log_softmax(&l, &m);
        let mut lp_a = lp.gather(1, &actions.select(1, h as i64).unsqueeze(1), false).squeeze_dim(1);
        let mut e = masked_entropy(&lp, &m);
        if let Some(w) = &acted[h] {
            lp_a *= w;
            e *= w;
        }
        if stop != 1.0 && acted.len() == 3 && h == 2 {
            e *= stop;
        }
        logp += lp_a;
        ent += e;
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
fn block_inputs(net: &PolicyNet, blk: &Block, cache: &Cache, needs: VisualNeeds) -> Result<(Vec<Tensor>, Replay, Tensor), TrainError> {
    let dev = net.device;
    let heads = net.space.head_sizes().len() as i64;
    let all: Vec<usize> = (0..blk.b).collect();
    let replay = Replay::new(blk, &all, blk.visual_source(cache), needs, dev)?;
    let acts = Tensor::from_slice(&action_indices(&blk.actions)).view([-1, heads]).to_device(dev);
    Ok((head_masks(net.space, blk.stage, dev), replay, acts))
}

/// One PPO phase over the block; with teacher labels in the block and `teacher_coef` > 0
/// the loss adds `teacher_coef` times their negative log-probability.
#[allow(clippy::too_many_arguments)]
pub fn ppo_update(
    net: &PolicyNet,
    vs: &VarStore,
    adam: &mut Adam,
    blk: &Block,
    cache: &Cache,
    needs: VisualNeeds,
    cfg: &PpoConfig,
    entropy_coef: f64,
    teacher_coef: f64,
) -> Result<UpdateStats, TrainError> {
    let dev = net.device;
    let heads = net.space.head_sizes().len() as i64;
    let all: Vec<usize> = (0..blk.b).collect();
    let (masks, full, acts_all) = block_inputs(net, blk, cache, needs)?;
    // Old log-probs and values under the current weights, before the first epoch. With
    // `behaviour_logp` (asynchronous mode) the ratio is taken against the behaviour policy.
    // With one minibatch the first epoch's forward pass is that pass (the same weights, the
    // same rows): it is run once, its outputs read detached here and reused by the epoch.
    let old_pass = |out: &Outputs| -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        let values = Vec::try_from(&out.value.detach())?;
        if blk.behaviour_logp {
            return Ok((blk.logp.clone(), values));
        }
        let (lp, _) = tch::no_grad(|| logp_entropy(out, &acts_all, &masks));
        Ok((Vec::try_from(&lp)?, values))
    };
    let mut first_pass = None;
    let (old_logp, old_values) = if cfg.minibatches == 1 {
        let out = full.forward(net)?;
        let old = old_pass(&out)?;
        first_pass = Some(out);
        old
    } else {
        tch::no_grad(|| old_pass(&full.forward(net)?))?
    };
    let (adv, ret) = gae(blk, &old_values, cfg.gamma, cfg.gae_lambda);
    let mut stats =
        UpdateStats { imitation_loss: f64::NAN, teacher_agreement: f64::NAN, teacher_entropy: f64::NAN, ..UpdateStats::default() };
    let widths = net.cfg.head_widths(net.space);
    let width: usize = widths.iter().sum();
    let taught =
        blk.teacher.len() == blk.actions.len() && !blk.teacher.is_empty() && blk.teacher_targets.len() == blk.teacher.len() * width;
    if taught {
        stats.teacher_agreement =
            blk.actions.iter().zip(&blk.teacher).filter(|(a, t)| same_action(**a, **t)).count() as f64 / blk.actions.len() as f64;
        stats.teacher_entropy = target_entropy(&blk.teacher, &blk.teacher_targets, &widths, net.per_rotation());
    }
    let groups: Vec<Vec<usize>> =
        (0..cfg.minibatches).map(|g| all.iter().copied().filter(|e| e % cfg.minibatches == g).collect()).collect();
    let replays: Vec<Replay> = if cfg.minibatches == 1 {
        vec![full]
    } else {
        groups.iter().map(|g| Replay::new(blk, g, blk.visual_source(cache), needs, dev)).collect::<Result<_, _>>()?
    };
    let ret_all = Tensor::from_slice(&ret);
    let var_ret = ret_all.var(false).double_value(&[]);
    'epochs: for epoch in 0..cfg.epochs {
        for rp in &replays {
            let acts = Tensor::from_slice(&action_indices(&rp.rows.iter().map(|&k| blk.actions[k]).collect::<Vec<_>>()))
                .view([-1, heads])
                .to_device(dev);
            let out = match first_pass.take() {
                Some(out) => out,
                None => rp.forward(net)?,
            };
            let (logp, ent) = logp_weighted_entropy(&out, &acts, &masks, cfg.stop_entropy);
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
            let mut loss: Tensor = &policy_loss + &value_loss * cfg.value_coef - &entropy * entropy_coef + &coll * cfg.collision_coef;
            if taught && teacher_coef > 0.0 {
                let t_acts = Tensor::from_slice(&action_indices(&rp.rows.iter().map(|&k| blk.teacher[k]).collect::<Vec<_>>()))
                    .view([-1, heads])
                    .to_device(dev);
                let targets: Vec<f32> =
                    rp.rows.iter().flat_map(|&k| blk.teacher_targets[k * width..(k + 1) * width].iter().copied()).collect();
                let targets = Tensor::from_slice(&targets).view([-1, width as i64]).to_device(dev);
                let imitation = soft_cross_entropy(&out, &t_acts, &targets, &masks).mean(Kind::Float);
                stats.imitation_loss = imitation.double_value(&[]);
                loss += imitation * teacher_coef;
            }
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

/// Per row: the cross entropy of the heads that acted in the teacher's action with the
/// teacher's per-head target distributions (`targets`: the heads' classes side by side,
/// `NetConfig::head_widths`). A per-rotation length head's target is the joint over
/// (rotation, length): `-sum q(r, l) log p(l | r)`, which with the rotation head's
/// `-sum q(r) log p(r)` is the cross entropy of the joint.
fn soft_cross_entropy(out: &Outputs, teacher_actions: &Tensor, targets: &Tensor, masks: &[Tensor]) -> Tensor {
    let acted = acting_heads(teacher_actions, out.logits.len());
    let mut ce = Tensor::zeros([teacher_actions.size()[0]], (Kind::Float, teacher_actions.device()));
    let mut off = 0i64;
    for (h, (l, m)) in out.logits.iter().zip(masks).enumerate() {
        let n = l.size()[1];
        let q = targets.narrow(1, off, n);
        let mut c = if h == 1 && out.per_rotation {
            let lp = out.length_log_probs_per_rotation(m).flatten(1, -1);
            -(q * lp).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
        } else {
            let m = m.expand_as(l);
            let lp = masked_log_softmax(l, &m).masked_fill(&m.logical_not(), 0.0);
            -(q * lp).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
        };
        if let Some(w) = &acted[h] {
            c *= w;
        }
        ce += c;
        off += n;
    }
    ce
}

/// Mean over rows of the entropy of the teacher's targets over the heads that acted in its
/// action (`widths`: the blocks of each row; with `per_rotation` the length block is the
/// joint over (rotation, length), whose conditional entropy is `H(r, l) - H(r)`).
fn target_entropy(actions: &[essg_sim::actions::Action], targets: &[f32], widths: &[usize], per_rotation: bool) -> f64 {
    let h = |q: &[f32]| -> f64 { q.iter().filter(|&&x| x > 0.0).map(|&x| -(x as f64) * (x as f64).ln()).sum() };
    let width: usize = widths.iter().sum();
    let mut total = 0.0;
    for (a, row) in actions.iter().zip(targets.chunks(width)) {
        let mut off = 0;
        let blocks: Vec<f64> = widths
            .iter()
            .map(|&w| {
                let v = h(&row[off..off + w]);
                off += w;
                v
            })
            .collect();
        let stop = matches!(a, essg_sim::actions::Action::Multi { stop: true, .. });
        total += match blocks.len() {
            3 if stop => blocks[2],
            3 if per_rotation => blocks[1] + blocks[2],
            _ => blocks.iter().sum(),
        };
    }
    total / actions.len().max(1) as f64
}

/// Whether two actions are the same decision (for MH, any two Stops are).
fn same_action(a: essg_sim::actions::Action, b: essg_sim::actions::Action) -> bool {
    use essg_sim::actions::Action::Multi;
    match (a, b) {
        (Multi { stop: true, .. }, Multi { stop: true, .. }) => true,
        _ => a == b,
    }
}

/// One REINFORCE step over the block.
pub fn reinforce_update(
    net: &PolicyNet,
    vs: &VarStore,
    adam: &mut Adam,
    blk: &Block,
    cache: &Cache,
    needs: VisualNeeds,
    cfg: &ReinforceConfig,
    entropy_coef: f64,
) -> Result<UpdateStats, TrainError> {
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
        imitation_loss: f64::NAN,
        teacher_agreement: f64::NAN,
        teacher_entropy: f64::NAN,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use essg_sim::actions::ActionSpace;
    use tch::Device;

    #[test]
    fn the_step_budget_is_terminal_and_the_rollout_cut_bootstraps() {
        // One env, 3 steps; the episode ends at row 1 (Stop or the 40-step cap alike), a new
        // one starts at row 2 and is cut by the block's end.
        let (rewards, values, boot) = ([1.0f32, 2.0, 3.0], [0.5f32, 0.25, 0.75], [9.0f32; 3]);
        let (adv, ret) = gae_steps(3, 1, &rewards, &[false, true, false], &boot, &values, 0.5, 1.0);
        // Row 2: r + gamma * bootstrap - V.
        assert!((adv[2] - (3.0 + 0.5 * 9.0 - 0.75)).abs() < 1e-6);
        // Row 1 ends the episode: nothing after it, however the episode ended.
        assert!((adv[1] - (2.0 - 0.25)).abs() < 1e-6);
        // Row 0 carries row 1 (lambda 1: the Monte-Carlo return minus V).
        assert!((ret[0] - (1.0 + 0.5 * 2.0)).abs() < 1e-6);
    }

    #[test]
    fn on_a_stop_only_the_stop_head_counts() {
        // MH heads: rotation (24), length (21), stop (2); rows: a Stop, then a move.
        let dev = Device::Cpu;
        let logits: Vec<Tensor> = ActionSpace::Mh.head_sizes().iter().map(|&n| Tensor::randn([2, n as i64], (Kind::Float, dev))).collect();
        let out = Outputs { logits, value: Tensor::zeros([2], (Kind::Float, dev)), collision: None, per_rotation: false };
        let masks: Vec<Tensor> = ActionSpace::Mh.head_sizes().iter().map(|&n| Tensor::ones([1, n as i64], (Kind::Bool, dev))).collect();
        let acts = Tensor::from_slice(&[3i64, 5, 1, 7, 2, 0]).view([2, 3]);
        let (logp, ent) = logp_entropy(&out, &acts, &masks);
        let lp: Vec<Tensor> = out.logits.iter().map(|l| l.log_softmax(-1, Kind::Float)).collect();
        let h = |t: &Tensor| -(t.exp() * t).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float);
        let stop_row = lp[2].double_value(&[0, 1]);
        let move_row = lp[0].double_value(&[1, 7]) + lp[1].double_value(&[1, 2]) + lp[2].double_value(&[1, 0]);
        assert!((logp.double_value(&[0]) - stop_row).abs() < 1e-5, "a Stop's log-prob is the Stop head's alone");
        assert!((logp.double_value(&[1]) - move_row).abs() < 1e-5, "a move's log-prob sums the three heads");
        let (h0, h1, h2) = (h(&lp[0]), h(&lp[1]), h(&lp[2]));
        assert!((ent.double_value(&[0]) - h2.double_value(&[0])).abs() < 1e-5);
        assert!((ent.double_value(&[1]) - (h0.double_value(&[1]) + h1.double_value(&[1]) + h2.double_value(&[1]))).abs() < 1e-4);
        // `ppo.stop_entropy`: the Stop head's entropy weighed, the log-probs as they were.
        let (logp_w, ent_w) = logp_weighted_entropy(&out, &acts, &masks, 0.25);
        assert!(logp_w.equal(&logp), "the weight leaves the log-probs alone");
        assert!((ent_w.double_value(&[0]) - 0.25 * h2.double_value(&[0])).abs() < 1e-5);
        assert!((ent_w.double_value(&[1]) - (h0.double_value(&[1]) + h1.double_value(&[1]) + 0.25 * h2.double_value(&[1]))).abs() < 1e-4);
        let (_, ent_1) = logp_weighted_entropy(&out, &acts, &masks, 1.0);
        assert!(ent_1.equal(&ent), "weight 1 is the plain sum to the last bit");
    }

    /// MH outputs of `m` rows with a length head per rotation (`[m, 24 * 21]`).
    fn per_rotation_outputs(m: i64) -> Outputs {
        let dev = Device::Cpu;
        let logits = vec![
            Tensor::randn([m, 24], (Kind::Float, dev)),
            Tensor::randn([m, 24 * 21], (Kind::Float, dev)) * 2.0,
            Tensor::randn([m, 2], (Kind::Float, dev)),
        ];
        Outputs { logits, value: Tensor::zeros([m], (Kind::Float, dev)), collision: None, per_rotation: true }
    }

    fn all_admissible() -> Vec<Tensor> {
        ActionSpace::Mh.head_sizes().iter().map(|&n| Tensor::ones([1, n as i64], (Kind::Bool, Device::Cpu))).collect()
    }

    #[test]
    fn a_per_rotation_length_head_is_read_given_the_taken_rotation() {
        tch::manual_seed(3);
        let out = per_rotation_outputs(2);
        // Two moves with the same length and different rotations.
        let acts = Tensor::from_slice(&[4i64, 9, 0, 17, 9, 0]).view([2, 3]);
        let (logp, ent) = logp_entropy(&out, &acts, &all_admissible());
        let rows = out.logits[1].view([2, 24, 21]).log_softmax(-1, Kind::Float);
        let lp0 = out.logits[0].log_softmax(-1, Kind::Float);
        let lp2 = out.logits[2].log_softmax(-1, Kind::Float);
        for (row, r) in [(0i64, 4i64), (1, 17)] {
            let want = lp0.double_value(&[row, r]) + rows.double_value(&[row, r, 9]) + lp2.double_value(&[row, 0]);
            assert!((logp.double_value(&[row]) - want).abs() < 1e-5, "row {row}: log p(r) + log p(l | r) + log p(no stop)");
            let cond = rows.get(row).get(r);
            let h_len = -(cond.exp() * &cond).sum(Kind::Float).double_value(&[]);
            let h_rot = -(lp0.get(row).exp() * lp0.get(row)).sum(Kind::Float).double_value(&[]);
            let h_stop = -(lp2.get(row).exp() * lp2.get(row)).sum(Kind::Float).double_value(&[]);
            assert!(
                (ent.double_value(&[row]) - (h_rot + h_len + h_stop)).abs() < 1e-4,
                "row {row}: the length entropy given the taken rotation"
            );
        }
        // The same length under two rotations has two probabilities: the heads are not independent.
        assert!((rows.double_value(&[0, 4, 9]) - rows.double_value(&[0, 17, 9])).abs() > 1e-6);
    }

    #[test]
    fn the_per_rotation_cross_entropy_is_the_joints() {
        tch::manual_seed(4);
        let m = 3;
        let out = per_rotation_outputs(m);
        // A random joint target over (rotation, length) and its rotation marginal; no Stop.
        let q = Tensor::rand([m, 24 * 21], (Kind::Float, Device::Cpu)).pow_tensor_scalar(4);
        let q = &q / q.sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
        let q_rot = q.view([m, 24, 21]).sum_dim_intlist([2i64].as_slice(), false, Kind::Float);
        let q_stop = Tensor::from_slice(&[1.0f32, 0.0]).view([1, 2]).expand([m, 2], false);
        let targets = Tensor::cat(&[q_rot, q.shallow_clone(), q_stop], 1);
        let teacher = Tensor::from_slice(&[0i64, 0, 0]).view([1, 3]).expand([m, 3], false).contiguous();
        let ce = soft_cross_entropy(&out, &teacher, &targets, &all_admissible());
        // Directly: -sum q(r, l) log(p(r) p(l | r)) - log p(no stop).
        let joint = out.logits[0].log_softmax(-1, Kind::Float).unsqueeze(2) + out.logits[1].view([m, 24, 21]).log_softmax(-1, Kind::Float);
        let want = -(q.view([m, 24, 21]) * joint).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float)
            - out.logits[2].log_softmax(-1, Kind::Float).select(1, 0);
        for k in 0..m {
            assert!(
                (ce.double_value(&[k]) - want.double_value(&[k])).abs() < 1e-4,
                "row {k}: {} against {}",
                ce.double_value(&[k]),
                want.double_value(&[k])
            );
        }
    }
}
