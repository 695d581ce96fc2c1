//! Checkpoints: weights, optimiser moments, curriculum, actor state (envs, RNGs, recurrent
//! state) and counters, written atomically into `RUN/checkpoints/ckpt-BLOCK/` (a temporary
//! folder renamed into place, then `RUN/checkpoints/LATEST` replaced by rename), so a crash
//! never leaves a half checkpoint behind the name a resume reads.

use std::path::{Path, PathBuf};
use tch::Tensor;

const KEEP: usize = 2;

pub struct Checkpoint {
    pub state: serde_json::Value,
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
    state: &serde_json::Value,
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
    let fin = dir.join(&name);
    let _ = std::fs::remove_dir_all(&fin);
    std::fs::rename(&tmp, &fin).map_err(|e| io(&fin, e))?;
    let latest_tmp = dir.join(".LATEST.tmp");
    std::fs::write(&latest_tmp, &name).map_err(|e| io(&latest_tmp, e))?;
    std::fs::rename(&latest_tmp, dir.join("LATEST")).map_err(|e| io(&dir, e))?;
    // Keep the newest few.
    let mut all: Vec<String> = std::fs::read_dir(&dir).map_err(|e| io(&dir, e))?.filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n.starts_with("ckpt-")).collect();
    all.sort();
    for old in all.iter().take(all.len().saturating_sub(KEEP)) {
        let _ = std::fs::remove_dir_all(dir.join(old));
    }
    Ok(fin)
}

/// Reads the latest checkpoint of a run.
pub fn load_latest(run: &Path) -> Result<Checkpoint, String> {
    let dir = run.join("checkpoints");
    let lp = dir.join("LATEST");
    let name = std::fs::read_to_string(&lp).map_err(|e| format!("{}: no checkpoint to resume from ({e})", lp.display()))?;
    let name = name.trim();
    if !name.starts_with("ckpt-") || name.contains('/') {
        return Err(format!("{}: names {name:?}, not a checkpoint folder", lp.display()));
    }
    let d = dir.join(name);
    let sp = d.join("state.json");
    let state: serde_json::Value = serde_json::from_slice(&std::fs::read(&sp).map_err(|e| io(&sp, e))?).map_err(|e| io(&sp, e))?;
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
