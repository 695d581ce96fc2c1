//! Imitation-learning pretraining of the REINFORCE baseline (paper, IL pretraining and the
//! appendix on the IL dataset): expert SH16 tours on the training scenes (`essg_common::
//! expert`), behaviour cloning through the real network, then only the encoder weights go
//! on to RL.
//!
//! - Dataset: `trajectories_per_scene` accepted expert trajectories per training scene from
//!   seeded movable start poses (any heading, like the environment's resets), each replayed
//!   in an environment with an `max_steps` (80) budget to record the observations the
//!   policy sees (`obs::observe`: LSSG, GSSG, previous action, the cached pose standing for
//!   the images); every trajectory ends with Stop. Rejected starts (no Stop, no
//!   near-complete coverage) are replaced by new ones, up to `attempts` per trajectory.
//! - Stagnation inputs depend on the network's own GSSG embedding: they are recomputed with
//!   the current weights before every epoch (no gradient through them, as in RL, where the
//!   actor stores them with the observation).
//! - Behaviour cloning: non-overlapping `window`-step (8) windows of each trajectory, run
//!   through encoder, LSTM core and SH head from a zero recurrent state at each window's
//!   start; cross entropy on the SH16 logits, class-weighted by inverse action frequency
//!   (normalised to mean 1 over the actions present, capped at 10) when `class_weighting`;
//!   Adam (`lr` 1e-4) with gradient clipping, `batch` windows per step.
//! - What is kept: the BC network is a copy of the trainer's freshly initialised network;
//!   after training, only its encoder tensors (`rgb`, `depth`, `action`, `stagnation`,
//!   `lssg`, `gssg`: everything that builds the state vector) are copied back into the
//!   trainer's network. The core, post layer, heads, value and collision heads therefore
//!   stay exactly at the trainer's own initialisation (the same as a run without IL with
//!   the same seed), and the trainer's Adam moments stay zero, so RL starts with
//!   pretrained features and an untrained policy, as the paper's "only the encoder weights
//!   are kept".

use crate::adam::Adam;
use crate::config::RunConfig;
use essg_common::actions::{Action, ActionSpace};
use essg_common::cache::Cache;
use essg_common::env::{Env, World};
use essg_common::error::ConfigError;
use essg_common::expert::{sample_start, Ending, Expert, ExpertConfig};
use essg_common::net::{obs, ObsTensors, PolicyNet, StepObs, VisualNeeds};
use essg_common::stagnation::{embedding_change, Stagnation, StagnationParams};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind, Reduction, Tensor};

/// `[imitation]`: IL pretraining (the Baseline and S0 scenarios).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImitationConfig {
    pub enabled: bool,
    /// Accepted expert trajectories per training scene.
    pub trajectories_per_scene: usize,
    /// Step budget of an expert trajectory, the final Stop included.
    pub max_steps: u32,
    /// Steps of a behaviour-cloning window (recurrent over the window).
    pub window: usize,
    pub epochs: u32,
    pub lr: f64,
    /// Windows per gradient step.
    pub batch: usize,
    /// Inverse-frequency class weights in the cross entropy.
    pub class_weighting: bool,
    pub max_grad_norm: f64,
    /// Start poses tried per trajectory before a scene gives up.
    pub attempts: usize,
    /// The expert's beam search.
    pub beam_width: usize,
    pub horizon: usize,
}

impl Default for ImitationConfig {
    fn default() -> Self {
        ImitationConfig {
            enabled: false,
            trajectories_per_scene: 20,
            max_steps: 80,
            window: 8,
            epochs: 10,
            lr: 1e-4,
            batch: 32,
            class_weighting: true,
            max_grad_norm: 0.5,
            attempts: 4,
            beam_width: 4,
            horizon: 2,
        }
    }
}

impl ImitationConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let inv = |k: &str, r: &str| Err(ConfigError::invalid(&format!("imitation.{k}"), r));
        if self.trajectories_per_scene == 0 || self.trajectories_per_scene > 10_000 {
            return inv("trajectories_per_scene", "must be between 1 and 10000");
        }
        if self.max_steps < 2 || self.max_steps > 1000 {
            return inv("max_steps", "must be between 2 and 1000");
        }
        if self.window == 0 || self.window > 256 {
            return inv("window", "must be between 1 and 256");
        }
        if self.epochs == 0 || self.epochs > 10_000 {
            return inv("epochs", "must be between 1 and 10000");
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            return inv("lr", "must be in (0, 1]");
        }
        if self.batch == 0 || self.batch > 4096 {
            return inv("batch", "must be between 1 and 4096");
        }
        if !(self.max_grad_norm > 0.0 && self.max_grad_norm.is_finite()) {
            return inv("max_grad_norm", "must be a positive number");
        }
        if self.attempts == 0 || self.attempts > 100 {
            return inv("attempts", "must be between 1 and 100");
        }
        if self.beam_width == 0 || self.beam_width > 64 {
            return inv("beam_width", "must be between 1 and 64");
        }
        if self.horizon == 0 || self.horizon > 3 {
            return inv("horizon", "must be between 1 and 3");
        }
        Ok(())
    }

    pub fn expert(&self) -> ExpertConfig {
        ExpertConfig { max_steps: self.max_steps, beam_width: self.beam_width, horizon: self.horizon, ..ExpertConfig::default() }
    }
}

/// One demonstration: the observations the policy sees and the expert's SH16 actions.
#[derive(Clone, Debug)]
pub struct Demo {
    pub scene: usize,
    pub start: (u32, u16),
    pub obs: Vec<StepObs>,
    pub actions: Vec<i64>,
    pub coverage: f32,
    pub ending: Ending,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct GenerationStats {
    pub scenes: usize,
    pub trajectories: usize,
    pub attempts: usize,
    pub rejected: usize,
    pub samples: usize,
    pub mean_length: f64,
    pub mean_coverage: f64,
    pub min_coverage: f64,
    pub mean_coverable: f64,
    /// Trajectories per ending (tour_done, coverage, budget).
    pub endings: std::collections::BTreeMap<String, usize>,
    pub class_counts: Vec<usize>,
    pub seconds: f64,
}

pub struct Dataset {
    pub demos: Vec<Demo>,
    pub stats: GenerationStats,
}

/// Expert demonstrations on the scenes of `pool` (indices of the cache's scenes).
pub fn generate(cache: &Cache, cfg: &RunConfig, pool: &[usize], seed: u64) -> Result<Dataset, String> {
    let il = &cfg.imitation;
    if cfg.env.action_space != ActionSpace::Sh16 {
        return Err("imitation: the expert produces SH16 trajectories; set env.action_space = \"sh16\"".into());
    }
    let t0 = Instant::now();
    let env_cfg = essg_common::env::EnvConfig { max_steps: il.max_steps.max(cfg.env.max_steps), ..cfg.env.clone() };
    let world = World::new(cache, env_cfg).map_err(|e| e.to_string())?;
    let mut expert = Expert::new(Arc::clone(&world), il.expert())?;
    let mut env = Env::new(Arc::clone(&world), pool.to_vec(), seed);
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut st = GenerationStats { scenes: pool.len(), class_counts: vec![0; 16], min_coverage: f64::NAN, ..Default::default() };
    let mut demos = Vec::new();
    let mut cov_sum = 0.0;
    let mut coverable = 0.0;
    for &scene in pool {
        let mut kept = 0;
        let mut tries = 0;
        while kept < il.trajectories_per_scene && tries < il.trajectories_per_scene * il.attempts {
            tries += 1;
            st.attempts += 1;
            let Some((p, h)) = sample_start(&world, scene, &mut rng) else { break };
            let t = expert.run(&mut env, scene, p, h);
            if !t.accepted() {
                st.rejected += 1;
                continue;
            }
            // Replay for the observations before each action.
            env.reset_to(scene, p, h);
            let mut o = Vec::with_capacity(t.actions.len());
            let mut acts = Vec::with_capacity(t.actions.len());
            for &a in &t.actions {
                o.push(obs::observe(&env));
                let Action::Single(i) = a else { return Err("the expert produced a non-SH16 action".into()) };
                acts.push(i as i64);
                st.class_counts[i as usize] += 1;
                env.step(a)?;
            }
            *st.endings.entry(format!("{:?}", t.ending).to_lowercase()).or_default() += 1;
            cov_sum += t.coverage as f64;
            coverable += t.coverable as f64;
            st.min_coverage = if st.min_coverage.is_nan() { t.coverage as f64 } else { st.min_coverage.min(t.coverage as f64) };
            st.samples += acts.len();
            demos.push(Demo { scene, start: (p, h), obs: o, actions: acts, coverage: t.coverage, ending: t.ending });
            kept += 1;
        }
    }
    st.trajectories = demos.len();
    if demos.is_empty() {
        return Err(format!("imitation: the expert produced no accepted trajectory in {} attempts", st.attempts));
    }
    let n = demos.len() as f64;
    st.mean_length = st.samples as f64 / n;
    st.mean_coverage = cov_sum / n;
    st.mean_coverable = coverable / n;
    st.seconds = t0.elapsed().as_secs_f64();
    Ok(Dataset { demos, stats: st })
}

/// Inverse-frequency class weights, mean 1 over the classes present, capped at 10.
pub fn class_weights(counts: &[usize]) -> Vec<f32> {
    let present = counts.iter().filter(|&&c| c > 0).count().max(1) as f32;
    let total: usize = counts.iter().sum();
    let raw: Vec<f32> = counts.iter().map(|&c| if c == 0 { 0.0 } else { total as f32 / (present * c as f32) }).collect();
    raw.iter().map(|w| w.min(10.0)).collect()
}

/// Recomputes every demonstration's stagnation inputs with the network's current GSSG
/// encoder (the rollout's rule: `Delta = 1` at the episode start).
pub fn refresh_stagnation(net: &PolicyNet, demos: &mut [Demo], cache: &Cache, needs: VisualNeeds, p: &StagnationParams) -> Result<(), String> {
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
            let ot = ObsTensors::build(&refs, cache, needs, net.device).map_err(|e| e.to_string())?;
            let enc = net.encode(&ot)?;
            let dim = enc.gssg.size()[1] as usize;
            let g: Vec<f32> = Vec::try_from(enc.gssg.to_device(Device::Cpu).flatten(0, -1)).map_err(|e: tch::TchError| e.to_string())?;
            let mut r = 0;
            for d in &mut demos[i..j] {
                let mut tr = Stagnation::default();
                for k in 0..d.obs.len() {
                    let delta = (k > 0).then(|| embedding_change(&g[(r + k - 1) * dim..(r + k) * dim], &g[(r + k) * dim..(r + k + 1) * dim]));
                    d.obs[k].stagnation = tr.update(p, delta);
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

fn batch(demos: &[Demo], win: &[(usize, usize)], w: usize, cache: &Cache, needs: VisualNeeds, device: Device) -> Result<Batch, String> {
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
    let obs = ObsTensors::build(&refs, cache, needs, device).map_err(|e| e.to_string())?;
    let starts: Vec<i64> = (0..w * b).map(|r| (r < b) as i64).collect();
    Ok(Batch { obs, starts: Tensor::from_slice(&starts).to_device(device), targets: Tensor::from_slice(&targets).to_device(device), t: w as i64, b: b as i64 })
}

fn forward(net: &PolicyNet, bt: &Batch) -> Result<Tensor, String> {
    let enc = net.encode(&bt.obs)?;
    let (out, _) = net.core(&enc, &bt.obs.stagnation, &bt.starts, bt.t, bt.b, &net.zero_state(bt.b));
    Ok(out.logits[0].shallow_clone())
}

fn ce(logits: &Tensor, targets: &Tensor, weights: Option<&Tensor>) -> Tensor {
    logits.cross_entropy_loss::<&Tensor>(targets, weights, Reduction::Mean, -100, 0.0)
}

/// Loss and accuracies of the network on all windows (no gradient).
pub fn evaluate(net: &PolicyNet, demos: &[Demo], cache: &Cache, needs: VisualNeeds, w: usize, bsz: usize, weights: Option<&Tensor>) -> Result<BcStats, String> {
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
            let pred: Vec<i64> = Vec::try_from(logits.argmax(-1, false).to_device(Device::Cpu)).map_err(|e: tch::TchError| e.to_string())?;
            let tg: Vec<i64> = Vec::try_from(bt.targets.to_device(Device::Cpu)).map_err(|e: tch::TchError| e.to_string())?;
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
) -> Result<Vec<EpochStats>, String> {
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
            hit += (logits.argmax(-1, false).eq_tensor(&bt.targets).logical_and(&valid)).to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]);
            n += v;
            steps += 1;
        }
        let e = EpochStats { epoch, loss: loss_sum / n.max(1) as f64, accuracy: hit as f64 / n.max(1) as f64, steps, seconds: t0.elapsed().as_secs_f64() };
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

/// Copies the encoder tensors of `src` into `dst` (same network config); returns the names
/// copied. The other variables of `dst` are left as they are.
pub fn keep_encoder(dst: &VarStore, src: &VarStore) -> Result<Vec<String>, String> {
    let from = src.variables();
    let mut names = Vec::new();
    tch::no_grad(|| -> Result<(), String> {
        for (name, mut t) in dst.variables() {
            if !is_encoder_variable(&name) {
                continue;
            }
            let s = from.get(&name).ok_or_else(|| format!("the pretrained network lacks {name}"))?;
            if s.size() != t.size() {
                return Err(format!("{name}: pretrained shape {:?}, the network's {:?}", s.size(), t.size()));
            }
            t.copy_(&s.to_device(t.device()));
            names.push(name);
        }
        Ok(())
    })?;
    names.sort();
    Ok(names)
}

/// What the pretraining did (written to `imitation.json`, summarised in checkpoints).
#[derive(Clone, Debug, Serialize)]
pub struct ImitationReport {
    pub generation: GenerationStats,
    pub class_weights: Vec<f32>,
    /// Before training, on the whole dataset.
    pub initial: BcStats,
    pub epochs: Vec<EpochStats>,
    /// After training, on the whole dataset.
    pub r#final: BcStats,
    /// Share of the most frequent expert action (plain accuracy of a constant guess).
    pub majority_share: f64,
    pub encoder_tensors_kept: usize,
    pub other_tensors_reset: usize,
    pub seconds: f64,
}

impl ImitationReport {
    /// The compact record a checkpoint keeps.
    pub fn summary(&self) -> serde_json::Value {
        serde_json::json!({
            "done": true,
            "trajectories": self.generation.trajectories,
            "samples": self.generation.samples,
            "mean_coverage": self.generation.mean_coverage,
            "final_loss": self.r#final.loss,
            "final_accuracy": self.r#final.accuracy,
            "final_balanced_accuracy": self.r#final.balanced_accuracy,
            "epochs": self.epochs.len(),
        })
    }
}

/// The whole pretraining: dataset on `pool`, behaviour cloning of a copy of the network in
/// `target` (a fresh copy of its current weights), then the encoder tensors copied back into
/// `target`. Returns the report and the behaviour-cloned variables.
#[allow(clippy::too_many_arguments)]
pub fn pretrain(cfg: &RunConfig, cache: &Cache, pool: &[usize], target: &VarStore, feature_dim: i64, needs: VisualNeeds, device: Device, log: &mut dyn FnMut(&str)) -> Result<(ImitationReport, VarStore), String> {
    let t0 = Instant::now();
    let il = &cfg.imitation;
    let seed = cfg.train.seed ^ 0x1a1a_5eed;
    let mut data = generate(cache, cfg, pool, seed)?;
    let g = &data.stats;
    log(&format!(
        "imitation: {} expert trajectories on {} scenes ({} attempts, {} rejected), {} samples, length {:.1}, node recall {:.3} (min {:.3}, coverable {:.3}), {:.1} s",
        g.trajectories, g.scenes, g.attempts, g.rejected, g.samples, g.mean_length, g.mean_coverage, g.min_coverage, g.mean_coverable, g.seconds
    ));
    let mut bc_vs = VarStore::new(device);
    let net = PolicyNet::new(&bc_vs.root(), &cfg.net(), cfg.env.action_space, feature_dim);
    bc_vs.copy(target).map_err(|e| format!("imitation: copying the initial weights: {e}"))?;
    let cw = class_weights(&data.stats.class_counts);
    let wt = il.class_weighting.then(|| Tensor::from_slice(&cw).to_device(device));
    refresh_stagnation(&net, &mut data.demos, cache, needs, &cfg.env.stagnation)?;
    let initial = evaluate(&net, &data.demos, cache, needs, il.window, il.batch, wt.as_ref())?;
    log(&format!("imitation: before training loss {:.4}, accuracy {:.3}, balanced accuracy {:.3}", initial.loss, initial.accuracy, initial.balanced_accuracy));
    let epochs = behaviour_cloning(&net, &bc_vs, &mut data.demos, cache, needs, il, &cfg.env.stagnation, wt.as_ref(), seed ^ 0xbc, &mut |e| {
        log(&format!("imitation: epoch {:>3} | loss {:.4} | accuracy {:.3} | {} steps | {:.1} s", e.epoch, e.loss, e.accuracy, e.steps, e.seconds))
    })?;
    let fin = evaluate(&net, &data.demos, cache, needs, il.window, il.batch, wt.as_ref())?;
    let total: usize = data.stats.class_counts.iter().sum();
    let majority_share = *data.stats.class_counts.iter().max().unwrap_or(&0) as f64 / total.max(1) as f64;
    log(&format!(
        "imitation: after {} epochs loss {:.4}, accuracy {:.3} (majority action {:.3}), balanced accuracy {:.3} (chance {:.3})",
        epochs.len(),
        fin.loss,
        fin.accuracy,
        majority_share,
        fin.balanced_accuracy,
        1.0 / data.stats.class_counts.iter().filter(|&&c| c > 0).count().max(1) as f64
    ));
    let kept = keep_encoder(target, &bc_vs)?;
    let others = target.variables().len() - kept.len();
    log(&format!("imitation: kept {} encoder tensors; core, heads, value and collision ({} tensors) stay at their initialisation", kept.len(), others));
    let report = ImitationReport {
        generation: data.stats,
        class_weights: cw,
        initial,
        epochs,
        r#final: fin,
        majority_share,
        encoder_tensors_kept: kept.len(),
        other_tensors_reset: others,
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok((report, bc_vs))
}
