//! Checkpoints: weights, optimiser moments, curriculum, actor state (envs, RNGs, recurrent
//! state) and counters, written atomically into `RUN/checkpoints/ckpt-BLOCK/` (a temporary
//! folder renamed into place, then `RUN/checkpoints/LATEST` replaced by rename), so a crash
//! never leaves a half checkpoint behind the name a resume reads.
//!
//! Every checkpoint ends with `MANIFEST.json`, written last: the size and BLAKE3 of each of
//! its files. A resume verifies it; a damaged newest checkpoint (flipped bytes, a truncated
//! or missing file) is reported and the newest intact one is used instead, with a warning
//! naming both; `--resume-from NAME` picks one (and must verify). Rotation keeps the newest
//! `KEEP` checkpoints and never deletes the newest one that verifies.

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
const MANIFEST: &str = "MANIFEST.json";

pub struct Checkpoint {
    pub state: TrainerState,
    /// The actor's envs, trackers and RNG (MessagePack).
    pub actor_state: Vec<u8>,
    pub weights: PathBuf,
    pub optim: Vec<(String, Tensor)>,
    pub actor: Vec<(String, Tensor)>,
}

fn io(p: &Path, e: impl std::fmt::Display) -> String {
    format!("{}: {e}", p.display())
}

/// Writes a checkpoint for `block`; `write_weights` saves the network into the given file.
pub fn save(
    run: &Path,
    block: u64,
    state: &TrainerState,
    write_weights: &dyn Fn(&Path) -> Result<(), String>,
    optim: &[(String, Tensor)],
    actor: &[(String, Tensor)],
    actor_state: &[u8],
) -> Result<PathBuf, String> {
    let dir = run.join("checkpoints");
    std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
    let name = format!("ckpt-{block:06}");
    let tmp = dir.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
    write_weights(&tmp.join("weights.safetensors"))?;
    let named = |v: &[(String, Tensor)]| v.iter().map(|(k, t)| (k.clone(), t.shallow_clone())).collect::<Vec<_>>();
    if !optim.is_empty() {
        Tensor::write_safetensors(&named(optim), tmp.join("optim.safetensors")).map_err(|e| io(&tmp, e))?;
    }
    Tensor::write_safetensors(&named(actor), tmp.join("actor.safetensors")).map_err(|e| io(&tmp, e))?;
    let ap = tmp.join("actor.msgpack");
    std::fs::write(&ap, actor_state).map_err(|e| io(&ap, e))?;
    let sp = tmp.join("state.json");
    std::fs::write(&sp, serde_json::to_vec_pretty(state).map_err(|e| io(&sp, e))?).map_err(|e| io(&sp, e))?;
    write_manifest(&tmp)?;
    let fin = dir.join(&name);
    let _ = std::fs::remove_dir_all(&fin);
    std::fs::rename(&tmp, &fin).map_err(|e| io(&fin, e))?;
    let latest_tmp = dir.join(".LATEST.tmp");
    std::fs::write(&latest_tmp, &name).map_err(|e| io(&latest_tmp, e))?;
    std::fs::rename(&latest_tmp, dir.join("LATEST")).map_err(|e| io(&dir, e))?;
    // Keep the newest few, and always the newest one that verifies.
    let all = names(&dir)?;
    let intact = all.iter().rev().find(|n| verify(&dir.join(n)).is_ok()).cloned();
    for old in all.iter().take(all.len().saturating_sub(KEEP)) {
        if Some(old) != intact.as_ref() {
            let _ = std::fs::remove_dir_all(dir.join(old));
        }
    }
    Ok(fin)
}

/// The checkpoint folders of `dir`, oldest first.
fn names(dir: &Path) -> Result<Vec<String>, String> {
    let mut all: Vec<String> = std::fs::read_dir(dir).map_err(|e| io(dir, e))?.filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n.starts_with("ckpt-")).collect();
    all.sort();
    Ok(all)
}

fn digest(p: &Path) -> Result<(u64, String), String> {
    let bytes = std::fs::read(p).map_err(|e| io(p, e))?;
    Ok((bytes.len() as u64, blake3::hash(&bytes).to_hex().to_string()))
}

/// Writes `MANIFEST.json` over every file of the checkpoint folder `d`.
fn write_manifest(d: &Path) -> Result<(), String> {
    let mut files = serde_json::Map::new();
    let mut entries: Vec<String> = std::fs::read_dir(d).map_err(|e| io(d, e))?.filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n != MANIFEST).collect();
    entries.sort();
    for n in entries {
        let (size, hash) = digest(&d.join(&n))?;
        files.insert(n, serde_json::json!({"size": size, "blake3": hash}));
    }
    let p = d.join(MANIFEST);
    std::fs::write(&p, serde_json::to_vec_pretty(&serde_json::json!({"files": files})).map_err(|e| io(&p, e))?).map_err(|e| io(&p, e))
}

/// Checks a checkpoint folder against its manifest; the error names the file and the fault.
pub fn verify(d: &Path) -> Result<(), String> {
    let mp = d.join(MANIFEST);
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mp).map_err(|e| format!("{}: no manifest ({e})", mp.display()))?).map_err(|e| format!("{}: not a manifest ({e})", mp.display()))?;
    let files = m["files"].as_object().ok_or_else(|| format!("{}: not a manifest (no files)", mp.display()))?;
    for (n, want) in files {
        let p = d.join(n);
        let (size, hash) = digest(&p).map_err(|e| format!("{e} (listed in the manifest)"))?;
        if Some(size) != want["size"].as_u64() {
            return Err(format!("{}: {size} bytes, the manifest says {} (truncated or replaced)", p.display(), want["size"]));
        }
        if Some(hash.as_str()) != want["blake3"].as_str() {
            return Err(format!("{}: checksum differs from the manifest (the file is corrupted)", p.display()));
        }
    }
    Ok(())
}

/// Reads the latest checkpoint of a run that verifies (see the module header); `warn` is
/// told when a newer one is damaged and skipped.
pub fn load_latest(run: &Path, warn: &mut dyn FnMut(&str)) -> Result<Checkpoint, String> {
    let dir = run.join("checkpoints");
    let lp = dir.join("LATEST");
    let name = std::fs::read_to_string(&lp).map_err(|e| format!("{}: no checkpoint to resume from ({e})", lp.display()))?;
    let name = name.trim().to_string();
    if !name.starts_with("ckpt-") || name.contains('/') {
        return Err(format!("{}: names {name:?}, not a checkpoint folder", lp.display()));
    }
    let first = match verify(&dir.join(&name)) {
        Ok(()) => return load_dir(&dir.join(&name)),
        Err(e) => e,
    };
    for older in names(&dir)?.into_iter().rev().filter(|n| *n < name) {
        if verify(&dir.join(&older)).is_ok() {
            warn(&format!("checkpoint {name} is damaged ({first}); resuming from {older}, the newest intact one"));
            return load_dir(&dir.join(&older));
        }
    }
    Err(format!("checkpoint {name} is damaged ({first}) and no older checkpoint verifies"))
}

/// Reads the checkpoint `name` (a folder of `RUN/checkpoints/`), which must verify.
pub fn load_named(run: &Path, name: &str) -> Result<Checkpoint, String> {
    if !name.starts_with("ckpt-") || name.contains('/') {
        return Err(format!("--resume-from {name:?}: name a checkpoint folder such as ckpt-000010"));
    }
    let d = run.join("checkpoints").join(name);
    if !d.is_dir() {
        let have = names(&run.join("checkpoints")).unwrap_or_default();
        return Err(format!("{}: no such checkpoint (the run has {})", d.display(), if have.is_empty() { "none".into() } else { have.join(", ") }));
    }
    verify(&d)?;
    load_dir(&d)
}

fn load_dir(d: &Path) -> Result<Checkpoint, String> {
    let sp = d.join("state.json");
    let state: TrainerState = serde_json::from_slice(&std::fs::read(&sp).map_err(|e| io(&sp, e))?).map_err(|e| io(&sp, format!("not a trainer state: {e}")))?;
    let read = |f: &str| -> Result<Vec<(String, Tensor)>, String> {
        let p = d.join(f);
        if p.exists() {
            Tensor::read_safetensors(&p).map_err(|e| io(&p, e))
        } else {
            Ok(Vec::new())
        }
    };
    let ap = d.join("actor.msgpack");
    let actor_state = std::fs::read(&ap).map_err(|e| io(&ap, e))?;
    Ok(Checkpoint { state, actor_state, weights: d.join("weights.safetensors"), optim: read("optim.safetensors")?, actor: read("actor.safetensors")? })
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
