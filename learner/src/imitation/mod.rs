//! Imitation-learning pretraining of the REINFORCE baseline (paper, IL pretraining and the
//! appendix on the IL dataset): expert SH16 tours on the training scenes (`essg_sim::
//! expert`), behaviour cloning through the real network, then only the encoder weights go
//! on to RL.
//!
//! - Dataset: `trajectories_per_scene` accepted expert trajectories per training scene from
//!   seeded movable start poses (any heading, like the environment's resets), each replayed
//!   in an environment with an `max_steps` (80) budget to record the observations the
//!   policy sees (`obs::observe`: LSSG, GSSG, previous action, the cached pose standing for
//!   the images); every trajectory ends with Stop. Rejected starts (no Stop, no
//!   near-complete coverage) are replaced by new ones, up to `attempts` per trajectory.
//! - Stored dataset: `pretrain` writes the dataset to `imitation.dataset` (default
//!   `<run-dir>/il-dataset.bin`) atomically (temporary file, sync, rename) and loads that
//!   file instead of generating when it exists. One file: a 52-byte header (magic
//!   `ESSG-ILD`, format version `DATASET_VERSION` as u32, body length as u64, BLAKE3 of the
//!   body; little endian), then a MessagePack body: the env cache's `content_hash`, the
//!   generation parameters (`GenerationParams`: seed, training scenes, trajectories per
//!   scene, attempts, the expert config, the environment settings the expert and the
//!   observations depend on), the `GenerationStats`, and per trajectory its scene name,
//!   start pose (position id, heading), ending, coverage and samples (step index, SH16
//!   action). Observations are not stored: the loader replays the actions from the start
//!   pose in an `Env` of the same world (`reset_to`, `obs::observe` before each `step`),
//!   which gives the same `Demo`s as `generate`. A file of another format or version, a
//!   truncated or corrupted one (length or checksum), one made on another cache or with
//!   other parameters is refused with an error naming the file and the reason (the
//!   differing keys for parameters); delete it, or point `imitation.dataset` elsewhere, to
//!   regenerate.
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

//!
//! Modules: `dataset` (the expert's demonstrations, their generation and the stored file),
//! `cloning` (behaviour cloning through the network, what is kept); this module runs the
//! pretraining and reports it.

mod cloning;
mod dataset;

pub use cloning::*;
pub use dataset::*;

use crate::config::RunConfig;
use crate::error::TrainError;
use essg_net::{PolicyNet, VisualNeeds};
use essg_sim::cache::Cache;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;
use tch::{nn::VarStore, Device, Tensor};

/// What the pretraining did (written to `imitation.json`, summarised in checkpoints).
#[derive(Clone, Debug, Serialize)]
pub struct ImitationReport {
    pub generation: GenerationStats,
    /// The stored dataset file, if any.
    pub dataset: Option<String>,
    /// Whether the dataset was loaded from that file rather than generated.
    pub dataset_loaded: bool,
    pub class_weights: Vec<f32>,
    /// Before training, on the whole dataset.
    pub initial: BcStats,
    pub epochs: Vec<EpochStats>,
    /// After training, on the whole dataset.
    pub r#final: BcStats,
    /// Share of the most frequent expert action (plain accuracy of a constant guess).
    pub majority_share: f64,
    /// Tensors copied into the trainer's network (the encoders', or all with `keep = "all"`).
    pub tensors_kept: usize,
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

/// The seed of the dataset's start poses.
pub fn dataset_seed(cfg: &RunConfig) -> u64 {
    cfg.train.seed ^ 0x1a1a_5eed
}

/// The dataset of the pretraining: loaded from `path` when that file exists (it must match
/// the cache and the generation parameters), else generated and, with a `path`, written
/// there. Returns the dataset and whether it was loaded.
pub fn obtain_dataset(
    cfg: &RunConfig,
    cache: &Cache,
    pool: &[usize],
    path: Option<&Path>,
    log: &mut dyn FnMut(&str),
) -> Result<(Dataset, bool), TrainError> {
    let seed = dataset_seed(cfg);
    if let Some(p) = path.filter(|p| p.exists()) {
        let t0 = Instant::now();
        let data = load_dataset(p, cache, cfg, pool, seed)?;
        let bytes = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        log(&format!(
            "imitation: loaded the stored dataset {} ({} bytes): {} trajectories, {} samples, observations replayed in {:.3} s (not regenerated)",
            p.display(),
            bytes,
            data.stats.trajectories,
            data.stats.samples,
            t0.elapsed().as_secs_f64()
        ));
        return Ok((data, true));
    }
    let data = generate(cache, cfg, pool, seed)?;
    let g = &data.stats;
    log(&format!(
        "imitation: generated {} expert trajectories on {} scenes ({} attempts, {} rejected), {} samples, length {:.1}, node recall {:.3} (min {:.3}, coverable {:.3}), {:.1} s",
        g.trajectories, g.scenes, g.attempts, g.rejected, g.samples, g.mean_length, g.mean_coverage, g.min_coverage, g.mean_coverable, g.seconds
    ));
    if let Some(p) = path {
        let bytes = write_dataset(p, &data, cache, cfg, pool, seed)?;
        log(&format!("imitation: wrote the dataset to {} ({bytes} bytes)", p.display()));
    }
    Ok((data, false))
}

/// The whole pretraining: dataset on `pool` (`obtain_dataset` with the file `dataset`),
/// behaviour cloning of a copy of the network in `target` (a fresh copy of its current
/// weights), then the encoder tensors copied back into `target`. Returns the report and the
/// behaviour-cloned variables.
#[allow(clippy::too_many_arguments)]
pub fn pretrain(
    cfg: &RunConfig,
    cache: &Cache,
    pool: &[usize],
    dataset: Option<&Path>,
    target: &VarStore,
    feature_dim: i64,
    needs: VisualNeeds,
    device: Device,
    log: &mut dyn FnMut(&str),
) -> Result<(ImitationReport, VarStore), TrainError> {
    let t0 = Instant::now();
    let il = &cfg.imitation;
    let seed = dataset_seed(cfg);
    let (mut data, loaded) = obtain_dataset(cfg, cache, pool, dataset, log)?;
    let mut bc_vs = VarStore::new(device);
    let net = PolicyNet::new(&bc_vs.root(), &cfg.net(), cfg.env.action_space, feature_dim);
    bc_vs.copy(target).map_err(|e| format!("imitation: copying the initial weights: {e}"))?;
    let cw = class_weights(&data.stats.class_counts);
    let wt = il.class_weighting.then(|| Tensor::from_slice(&cw).to_device(device));
    refresh_stagnation(&net, &mut data.demos, cache, needs, &cfg.env.stagnation)?;
    let initial = evaluate(&net, &data.demos, cache, needs, il.window, il.batch, wt.as_ref())?;
    log(&format!(
        "imitation: before training loss {:.4}, accuracy {:.3}, balanced accuracy {:.3}",
        initial.loss, initial.accuracy, initial.balanced_accuracy
    ));
    let epochs =
        behaviour_cloning(&net, &bc_vs, &mut data.demos, cache, needs, il, &cfg.env.stagnation, wt.as_ref(), seed ^ 0xbc, &mut |e| {
            log(&format!(
                "imitation: epoch {:>3} | loss {:.4} | accuracy {:.3} | {} steps | {:.1} s",
                e.epoch, e.loss, e.accuracy, e.steps, e.seconds
            ))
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
    let kept = keep_tensors(target, &bc_vs, il.keeps_all())?;
    let others = target.variables().len() - kept.len();
    if il.keeps_all() {
        log(&format!("imitation: kept the whole cloned policy ({} tensors, imitation.keep = \"all\")", kept.len()));
    } else {
        log(&format!(
            "imitation: kept {} encoder tensors; core, heads, value and collision ({} tensors) stay at their initialisation",
            kept.len(),
            others
        ));
    }
    let report = ImitationReport {
        generation: data.stats,
        dataset: dataset.map(|p| p.display().to_string()),
        dataset_loaded: loaded,
        class_weights: cw,
        initial,
        epochs,
        r#final: fin,
        majority_share,
        tensors_kept: kept.len(),
        other_tensors_reset: others,
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok((report, bc_vs))
}
