//! Checkpoints: weights, optimiser moments, curriculum, actor state (envs, RNGs, recurrent
//! state) and counters, written atomically into `RUN/checkpoints/ckpt-BLOCK/` (a temporary
//! folder renamed into place, then `RUN/checkpoints/LATEST` replaced by rename), so a crash
//! never leaves a half checkpoint behind the name a resume reads.
//!
//! Beside them, `policy.json` (`essg_net::stored::PolicyCard`) says what it takes to run
//! the network alone. Every checkpoint ends with `MANIFEST.json`, written last: the size and BLAKE3 of each of
//! its files. A resume verifies it; a damaged newest checkpoint (flipped bytes, a truncated
//! or missing file) is reported and the newest intact one is used instead, with a warning
//! naming both; `--resume-from NAME` picks one (and must verify). Rotation keeps the newest
//! `KEEP` checkpoints and never deletes the newest one that verifies.

use crate::error::TrainError;
use essg_net::stored::{self, PolicyCard};
use essg_sim::durable::{self, kill_point};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tch::Tensor;

/// The trainer's counters and controller states, `state.json` of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// The last block the checkpoint includes.
    pub block: u64,
    pub env_steps: u64,
    /// Block time so far (collection and updates), seconds.
    #[serde(default)]
    pub seconds: f64,
    /// Adam's step count (its moments are in `optim.safetensors`).
    pub adam_step: i64,
    /// The curriculum controller (`Curriculum::to_json`).
    pub curriculum: serde_json::Value,
    /// The imitation pretraining's summary once done.
    #[serde(default)]
    pub imitation: Option<serde_json::Value>,
    /// Remote actors: chunks dropped so far, by reason.
    #[serde(default)]
    pub dropped_chunks: BTreeMap<String, u64>,
    /// Env steps of the run's first block: the unit of a block budget when the budget
    /// counts env steps (synchronous remote actors with `below_min_actors = "continue"`).
    #[serde(default)]
    pub full_block_steps: Option<u64>,
}

const KEEP: usize = 2;

pub struct Checkpoint {
    pub state: TrainerState,
    /// The actor's envs, trackers and RNG (MessagePack).
    pub actor_state: Vec<u8>,
    pub weights: PathBuf,
    pub optim: Vec<(String, Tensor)>,
    pub actor: Vec<(String, Tensor)>,
}

fn io(p: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::file(p, e)
}

/// Writes a checkpoint for `block`; `write_weights` saves the network into the given file.
/// Every file is synced before the manifest is written, the manifest before the folder is
/// renamed into place, and the folder's rename before `LATEST` names it; each step is a
/// kill point of the fault-injection tests (`essg_sim::durable`).
pub fn save(
    run: &Path,
    block: u64,
    state: &TrainerState,
    card: &PolicyCard,
    write_weights: &dyn Fn(&Path) -> Result<(), TrainError>,
    optim: &[(String, Tensor)],
    actor: &[(String, Tensor)],
    actor_state: &[u8],
) -> Result<PathBuf, TrainError> {
    let dir = run.join("checkpoints");
    std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
    let name = format!("ckpt-{block:06}");
    let tmp = dir.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    kill_point("checkpoint/folder_created");
    write_weights(&tmp.join(stored::WEIGHTS))?;
    kill_point("checkpoint/weights_written");
    let named = |v: &[(String, Tensor)]| v.iter().map(|(k, t)| (k.clone(), t.shallow_clone())).collect::<Vec<_>>();
    if !optim.is_empty() {
        Tensor::write_safetensors(&named(optim), tmp.join("optim.safetensors")).map_err(|e| io(&tmp, e))?;
        kill_point("checkpoint/optim_written");
    }
    Tensor::write_safetensors(&named(actor), tmp.join("actor.safetensors")).map_err(|e| io(&tmp, e))?;
    kill_point("checkpoint/actor_written");
    let ap = tmp.join("actor.msgpack");
    durable::write_synced(&ap, actor_state).map_err(|e| io(&ap, e))?;
    kill_point("checkpoint/actor_state_written");
    let sp = tmp.join("state.json");
    durable::write_synced(&sp, &serde_json::to_vec_pretty(state).map_err(|e| io(&sp, e))?).map_err(|e| io(&sp, e))?;
    kill_point("checkpoint/state_written");
    stored::write_card(&tmp, card)?;
    kill_point("checkpoint/card_written");
    for f in [stored::WEIGHTS, "optim.safetensors", "actor.safetensors"] {
        let p = tmp.join(f);
        if p.exists() {
            durable::sync_file(&p).map_err(|e| io(&p, e))?;
        }
    }
    kill_point("checkpoint/files_synced");
    stored::write_manifest(&tmp)?;
    durable::sync_dir(&tmp).map_err(|e| io(&tmp, e))?;
    kill_point("checkpoint/manifest_written");
    let fin = dir.join(&name);
    if fin.exists() {
        // A checkpoint of the same block (the final or SIGTERM one after a periodic one): the
        // new one takes its place without an instant at which neither is there.
        replace_dir(&tmp, &fin)?;
    } else {
        std::fs::rename(&tmp, &fin).map_err(|e| io(&fin, e))?;
    }
    durable::sync_dir(&dir).map_err(|e| io(&dir, e))?;
    kill_point("checkpoint/renamed");
    let latest_tmp = dir.join(".LATEST.tmp");
    durable::write_synced(&latest_tmp, name.as_bytes()).map_err(|e| io(&latest_tmp, e))?;
    kill_point("checkpoint/latest_written");
    std::fs::rename(&latest_tmp, dir.join("LATEST")).map_err(|e| io(&dir, e))?;
    durable::sync_dir(&dir).map_err(|e| io(&dir, e))?;
    kill_point("checkpoint/latest_renamed");
    // Keep the newest few, and always the newest one that verifies.
    let all = stored::checkpoint_names(&dir)?;
    let intact = all.iter().rev().find(|n| stored::verify(&dir.join(n)).is_ok()).cloned();
    for old in all.iter().take(all.len().saturating_sub(KEEP)) {
        if Some(old) != intact.as_ref() {
            let _ = std::fs::remove_dir_all(dir.join(old));
            kill_point("checkpoint/rotated");
        }
    }
    Ok(fin)
}

/// Puts the complete folder `new` in the place of the folder `old`. Linux swaps the two
/// atomically (renameat2 with RENAME_EXCHANGE), then the old one is removed; where the
/// filesystem cannot, the old one is moved aside first, and a kill before `new` is renamed
/// leaves `new` complete under its temporary name, which `stored::latest_intact` recovers.
fn replace_dir(new: &Path, old: &Path) -> Result<(), TrainError> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::ffi::OsStrExt;
        let c = |p: &Path| std::ffi::CString::new(p.as_os_str().as_bytes()).map_err(|e| io(p, e));
        let (a, b) = (c(new)?, c(old)?);
        // SAFETY: two NUL-terminated paths that outlive the call.
        let r = unsafe { libc::renameat2(libc::AT_FDCWD, a.as_ptr(), libc::AT_FDCWD, b.as_ptr(), libc::RENAME_EXCHANGE) };
        if r == 0 {
            kill_point("checkpoint/exchanged");
            let _ = std::fs::remove_dir_all(new);
            return Ok(());
        }
    }
    let aside = old.with_file_name(format!(".{}.old", old.file_name().and_then(|n| n.to_str()).unwrap_or("checkpoint")));
    let _ = std::fs::remove_dir_all(&aside);
    std::fs::rename(old, &aside).map_err(|e| io(old, e))?;
    kill_point("checkpoint/moved_aside");
    std::fs::rename(new, old).map_err(|e| io(old, e))?;
    let _ = std::fs::remove_dir_all(&aside);
    Ok(())
}

/// Reads the latest checkpoint of a run that verifies (see the module header); `warn` is
/// told when a newer one is damaged and skipped.
pub fn load_latest(run: &Path, warn: &mut dyn FnMut(&str)) -> Result<Checkpoint, TrainError> {
    load_dir(&stored::latest_intact(run, warn)?)
}

/// Reads the checkpoint `name` (a folder of `RUN/checkpoints/`), which must verify.
pub fn load_named(run: &Path, name: &str) -> Result<Checkpoint, TrainError> {
    if !stored::is_checkpoint_name(name) {
        return Err(TrainError::mismatch(format!("--resume-from {name:?}: name a checkpoint folder such as ckpt-000010")));
    }
    let d = run.join("checkpoints").join(name);
    if !d.is_dir() {
        let have = stored::checkpoint_names(&run.join("checkpoints")).unwrap_or_default();
        return Err(TrainError::mismatch(format!(
            "{}: no such checkpoint (the run has {})",
            d.display(),
            if have.is_empty() { "none".into() } else { have.join(", ") }
        )));
    }
    stored::verify(&d)?;
    load_dir(&d)
}

fn load_dir(d: &Path) -> Result<Checkpoint, TrainError> {
    let sp = d.join("state.json");
    let state: TrainerState =
        serde_json::from_slice(&std::fs::read(&sp).map_err(|e| io(&sp, e))?).map_err(|e| io(&sp, format!("not a trainer state: {e}")))?;
    let read = |f: &str| -> Result<Vec<(String, Tensor)>, TrainError> {
        let p = d.join(f);
        if p.exists() {
            Tensor::read_safetensors(&p).map_err(|e| io(&p, e))
        } else {
            Ok(Vec::new())
        }
    };
    let ap = d.join("actor.msgpack");
    let actor_state = std::fs::read(&ap).map_err(|e| io(&ap, e))?;
    Ok(Checkpoint {
        state,
        actor_state,
        weights: d.join(stored::WEIGHTS),
        optim: read("optim.safetensors")?,
        actor: read("actor.safetensors")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trainer_state_round_trips_and_names_a_missing_field() {
        let s = TrainerState {
            block: 7,
            env_steps: 640,
            seconds: 12.5,
            adam_step: 32,
            curriculum: serde_json::json!({"stage": 2}),
            imitation: None,
            dropped_chunks: BTreeMap::from([("stale".to_string(), 3)]),
            full_block_steps: Some(120),
        };
        let text = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<TrainerState>(&text).unwrap(), s);
        // The state of an earlier version (no block time, no drop counts) still loads.
        let old: TrainerState = serde_json::from_str(r#"{"block": 1, "env_steps": 2, "adam_step": 3, "curriculum": {}}"#).unwrap();
        assert_eq!((old.seconds, old.dropped_chunks.len(), old.full_block_steps), (0.0, 0, None));
        let e = serde_json::from_str::<TrainerState>(r#"{"block": 1, "adam_step": 3, "curriculum": {}}"#).unwrap_err();
        assert!(e.to_string().contains("env_steps"), "{e}");
    }
}
