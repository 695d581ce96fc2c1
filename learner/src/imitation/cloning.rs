//! Behaviour cloning through the real network: windows of demonstrations from a zero
//! recurrent state, class-weighted cross entropy, Adam; the stagnation inputs recomputed with
//! the current weights; and what is kept afterwards (the encoder tensors, or every tensor).

use super::Demo;
use crate::adam::Adam;
use crate::config::ImitationConfig;
use crate::error::TrainError;
use essg_net::{ObsTensors, PolicyNet, StepObs, VisualNeeds};
use essg_sim::cache::Cache;
use essg_sim::stagnation::{Stagnation, StagnationParams};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind, Reduction, Tensor};

/// Inverse-frequency class weights, mean 1 over the classes present, capped at 10.
pub fn class_weights(counts: &[usize]) -> Vec<f32> {
    let present = counts.iter().filter(|&&c| c > 0).count().max(1) as f32;
    let total: usize = counts.iter().sum();
    let raw: Vec<f32> = counts.iter().map(|&c| if c == 0 { 0.0 } else { total as f32 / (present * c as f32) }).collect();
    raw.iter().map(|w| w.min(10.0)).collect()
}

/// Recomputes every demonstration's stagnation inputs with the network's current GSSG
/// encoder (the rollout's rule: `Delta = 1` at the episode start).
pub fn refresh_stagnation(
    net: &PolicyNet,
    demos: &mut [Demo],
    cache: &Cache,
    needs: VisualNeeds,
    p: &StagnationParams,
) -> Result<(), TrainError> {
    tch::no_grad(|| {
        let mut i = 0;
        while i < demos.len() {
            // A group of whole demonstrations, about 512 steps.
            let mut j = i;
            let mut rows = 0;
            while j < demos.len() && (rows == 0 || rows + demos[j].obs.len() <= 512) {
                rows += demos[j].obs.len();
                j += 1;
            }
            let refs: Vec<&StepObs> = demos[i..j].iter().flat_map(|d| d.obs.iter()).collect();
            let ot = ObsTensors::build(&refs, cache, needs, net.device)?;
            let enc = net.encode(&ot)?;
            let dim = enc.gssg.size()[1] as usize;
            let g: Vec<f32> = Vec::try_from(enc.gssg.to_device(Device::Cpu).flatten(0, -1))?;
            let mut r = 0;
            for d in &mut demos[i..j] {
                let mut tr = Stagnation::default();
                for k in 0..d.obs.len() {
                    let prev = (k > 0).then(|| &g[(r + k - 1) * dim..(r + k) * dim]);
                    d.obs[k].stagnation = tr.observe(p, prev, &g[(r + k) * dim..(r + k + 1) * dim]);
                }
                r += d.obs.len();
            }
            i = j;
        }
        Ok(())
    })
}

/// Loss and accuracies over a set of windows.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BcStats {
    pub loss: f64,
    pub accuracy: f64,
    /// Mean per-class recall over the actions present (chance: 1 / classes present).
    pub balanced_accuracy: f64,
    pub samples: usize,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct EpochStats {
    pub epoch: u32,
    pub loss: f64,
    pub accuracy: f64,
    pub steps: usize,
    pub seconds: f64,
}

struct Batch {
    obs: ObsTensors,
    starts: Tensor,
    targets: Tensor,
    t: i64,
    b: i64,
}

fn windows(demos: &[Demo], w: usize) -> Vec<(usize, usize)> {
    demos.iter().enumerate().flat_map(|(d, demo)| (0..demo.actions.len()).step_by(w).map(move |s| (d, s))).collect()
}

fn batch(demos: &[Demo], win: &[(usize, usize)], w: usize, cache: &Cache, needs: VisualNeeds, device: Device) -> Result<Batch, TrainError> {
    let b = win.len();
    let mut refs = Vec::with_capacity(w * b);
    let mut targets = Vec::with_capacity(w * b);
    for k in 0..w {
        for &(d, s) in win {
            let demo = &demos[d];
            let i = s + k;
            if i < demo.actions.len() {
                refs.push(&demo.obs[i]);
                targets.push(demo.actions[i]);
            } else {
                refs.push(demo.obs.last().expect("demos are not empty"));
                targets.push(-100);
            }
        }
    }
    let obs = ObsTensors::build(&refs, cache, needs, device)?;
    let starts: Vec<i64> = (0..w * b).map(|r| (r < b) as i64).collect();
    Ok(Batch {
        obs,
        starts: Tensor::from_slice(&starts).to_device(device),
        targets: Tensor::from_slice(&targets).to_device(device),
        t: w as i64,
        b: b as i64,
    })
}

fn forward(net: &PolicyNet, bt: &Batch) -> Result<Tensor, TrainError> {
    let enc = net.encode(&bt.obs)?;
    let (out, _) = net.core(&enc, &bt.obs.stagnation, &bt.starts, bt.t, bt.b, &net.zero_state(bt.b));
    Ok(out.logits[0].shallow_clone())
}

fn ce(logits: &Tensor, targets: &Tensor, weights: Option<&Tensor>) -> Tensor {
    logits.cross_entropy_loss::<&Tensor>(targets, weights, Reduction::Mean, -100, 0.0)
}

/// Loss and accuracies of the network on all windows (no gradient).
pub fn evaluate(
    net: &PolicyNet,
    demos: &[Demo],
    cache: &Cache,
    needs: VisualNeeds,
    w: usize,
    bsz: usize,
    weights: Option<&Tensor>,
) -> Result<BcStats, TrainError> {
    tch::no_grad(|| {
        let win = windows(demos, w);
        let mut hit = [0usize; 16];
        let mut count = [0usize; 16];
        let (mut loss, mut n) = (0.0, 0usize);
        for chunk in win.chunks(bsz.max(1)) {
            let bt = batch(demos, chunk, w, cache, needs, net.device)?;
            let logits = forward(net, &bt)?;
            let valid = bt.targets.ge(0).to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]) as usize;
            loss += ce(&logits, &bt.targets, weights).double_value(&[]) * valid as f64;
            n += valid;
            let pred: Vec<i64> = Vec::try_from(logits.argmax(-1, false).to_device(Device::Cpu))?;
            let tg: Vec<i64> = Vec::try_from(bt.targets.to_device(Device::Cpu))?;
            for (p, t) in pred.iter().zip(&tg) {
                if *t >= 0 {
                    count[*t as usize] += 1;
                    hit[*t as usize] += (p == t) as usize;
                }
            }
        }
        let present: Vec<usize> = (0..16).filter(|&c| count[c] > 0).collect();
        Ok(BcStats {
            loss: loss / n.max(1) as f64,
            accuracy: hit.iter().sum::<usize>() as f64 / n.max(1) as f64,
            balanced_accuracy: present.iter().map(|&c| hit[c] as f64 / count[c] as f64).sum::<f64>() / present.len().max(1) as f64,
            samples: n,
        })
    })
}

/// Behaviour cloning of `net` (variables `vs`) on the demonstrations; `log` gets a line per epoch.
#[allow(clippy::too_many_arguments)]
pub fn behaviour_cloning(
    net: &PolicyNet,
    vs: &VarStore,
    demos: &mut [Demo],
    cache: &Cache,
    needs: VisualNeeds,
    cfg: &ImitationConfig,
    stag: &StagnationParams,
    weights: Option<&Tensor>,
    seed: u64,
    log: &mut dyn FnMut(&EpochStats),
) -> Result<Vec<EpochStats>, TrainError> {
    let mut adam = Adam::new(vs, cfg.lr);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut out = Vec::new();
    for epoch in 0..cfg.epochs {
        let t0 = Instant::now();
        refresh_stagnation(net, demos, cache, needs, stag)?;
        let mut win = windows(demos, cfg.window);
        win.shuffle(&mut rng);
        let (mut loss_sum, mut hit, mut n, mut steps) = (0.0, 0i64, 0i64, 0usize);
        for chunk in win.chunks(cfg.batch) {
            let bt = batch(demos, chunk, cfg.window, cache, needs, net.device)?;
            let logits = forward(net, &bt)?;
            let loss = ce(&logits, &bt.targets, weights);
            Adam::zero_grad(vs);
            loss.backward();
            adam.step(vs, cfg.max_grad_norm);
            let valid = bt.targets.ge(0);
            let v = valid.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
            loss_sum += loss.double_value(&[]) * v as f64;
            hit += (logits.argmax(-1, false).eq_tensor(&bt.targets).logical_and(&valid))
                .to_kind(Kind::Int64)
                .sum(Kind::Int64)
                .int64_value(&[]);
            n += v;
            steps += 1;
        }
        let e = EpochStats {
            epoch,
            loss: loss_sum / n.max(1) as f64,
            accuracy: hit as f64 / n.max(1) as f64,
            steps,
            seconds: t0.elapsed().as_secs_f64(),
        };
        log(&e);
        out.push(e);
    }
    refresh_stagnation(net, demos, cache, needs, stag)?;
    Ok(out)
}

/// Whether a variable belongs to the encoders (everything that builds the state vector).
pub fn is_encoder_variable(name: &str) -> bool {
    const PREFIXES: [&str; 6] = ["rgb.", "depth.", "action.", "stagnation.", "lssg.", "gssg."];
    PREFIXES.iter().any(|p| name.starts_with(p))
}

/// Copies the tensors of `src` into `dst` (same network config): every one with `all`,
/// else the encoders' (`is_encoder_variable`). Returns the names copied, sorted; the other
/// variables of `dst` are left as they are.
pub fn keep_tensors(dst: &VarStore, src: &VarStore, all: bool) -> Result<Vec<String>, TrainError> {
    let from = src.variables();
    let mut names = Vec::new();
    tch::no_grad(|| -> Result<(), TrainError> {
        for (name, mut t) in dst.variables() {
            if !all && !is_encoder_variable(&name) {
                continue;
            }
            let s = from.get(&name).ok_or_else(|| format!("the pretrained network lacks {name}"))?;
            if s.size() != t.size() {
                return Err(TrainError::mismatch(format!("{name}: pretrained shape {:?}, the network's {:?}", s.size(), t.size())));
            }
            t.copy_(&s.to_device(t.device()));
            names.push(name);
        }
        Ok(())
    })?;
    names.sort();
    Ok(names)
}
