//! A policy stored in a run folder: the files of `RUN/checkpoints/ckpt-BLOCK/` that hold a
//! network, and the manifest that verifies them. The learner writes the checkpoints (with
//! its optimiser, actor and trainer state beside); anything that only runs the policy
//! (`essg-eval plot trajectories --run`) reads it from here, without the learner.
//!
//! - `policy.json`, the policy's card: the env and network configs it was trained with, its
//!   curriculum stage, block, cache and held-out scenes;
//! - `weights.safetensors`, the network's variables;
//! - `MANIFEST.json`, written last: the size and BLAKE3 of every other file. A folder that
//!   does not match its manifest is damaged; the newest intact one is used instead.

use crate::error::NetError;
use crate::PolicyNet;
use essg_sim::cache::Cache;
use essg_sim::env::{EnvConfig, World};
use essg_sim::netconfig::NetConfig;
use essg_sim::plan::EgoWorld;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::{nn, Device};

pub const MANIFEST: &str = "MANIFEST.json";
pub const CARD: &str = "policy.json";
pub const WEIGHTS: &str = "weights.safetensors";

/// What it takes to run a stored network again: the configs it was trained with and where
/// it stood.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyCard {
    pub env: EnvConfig,
    pub net: NetConfig,
    /// The curriculum stage of the checkpoint (its admissible actions).
    pub stage: u8,
    /// The last block the checkpoint includes.
    pub block: u64,
    /// The run's cache (relative paths are read from the current folder).
    pub cache: PathBuf,
    /// The run's held-out scenes (`data.eval_scenes`).
    pub eval_scenes: String,
}

fn file_err(file: &Path, message: impl std::fmt::Display) -> NetError {
    NetError::File { file: file.to_path_buf(), message: message.to_string() }
}

/// Whether `name` is a checkpoint folder's name (`ckpt-BLOCK`, no path).
pub fn is_checkpoint_name(name: &str) -> bool {
    name.starts_with("ckpt-") && !name.contains('/')
}

/// The checkpoint folders of `dir`, oldest first.
pub fn checkpoint_names(dir: &Path) -> Result<Vec<String>, NetError> {
    let mut all: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| file_err(dir, e))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| is_checkpoint_name(n))
        .collect();
    all.sort();
    Ok(all)
}

fn digest(p: &Path) -> Result<(u64, String), NetError> {
    let bytes = std::fs::read(p).map_err(|e| file_err(p, e))?;
    Ok((bytes.len() as u64, blake3::hash(&bytes).to_hex().to_string()))
}

/// Writes `MANIFEST.json` over every file of the folder `d`.
pub fn write_manifest(d: &Path) -> Result<(), NetError> {
    let mut files = serde_json::Map::new();
    let mut entries: Vec<String> = std::fs::read_dir(d)
        .map_err(|e| file_err(d, e))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n != MANIFEST)
        .collect();
    entries.sort();
    for n in entries {
        let (size, hash) = digest(&d.join(&n))?;
        files.insert(n, serde_json::json!({"size": size, "blake3": hash}));
    }
    let p = d.join(MANIFEST);
    let bytes = serde_json::to_vec_pretty(&serde_json::json!({ "files": files })).map_err(|e| file_err(&p, e))?;
    essg_sim::durable::write_synced(&p, &bytes).map_err(|e| file_err(&p, e))
}

/// Checks a folder against its manifest; the error names the file and the fault.
pub fn verify(d: &Path) -> Result<(), NetError> {
    let mp = d.join(MANIFEST);
    let bytes = std::fs::read(&mp).map_err(|e| file_err(&mp, format!("no manifest ({e})")))?;
    let m: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| file_err(&mp, format!("not a manifest ({e})")))?;
    let files = m["files"].as_object().ok_or_else(|| file_err(&mp, "not a manifest (no files)"))?;
    // Every file of the folder is listed (a damaged manifest cannot leave one unchecked).
    for e in std::fs::read_dir(d).map_err(|e| file_err(d, e))? {
        let n = e.map_err(|e| file_err(d, e))?.file_name().to_string_lossy().to_string();
        if n != MANIFEST && !files.contains_key(&n) {
            return Err(NetError::Damaged(format!("{}: {n} is not listed in the manifest (the manifest is damaged)", d.display())));
        }
    }
    for (n, want) in files {
        let p = d.join(n);
        let (size, hash) = digest(&p).map_err(|e| NetError::Damaged(format!("{e} (listed in the manifest)")))?;
        if Some(size) != want["size"].as_u64() {
            return Err(NetError::Damaged(format!(
                "{}: {size} bytes, the manifest says {} (truncated or replaced)",
                p.display(),
                want["size"]
            )));
        }
        if Some(hash.as_str()) != want["blake3"].as_str() {
            return Err(NetError::Damaged(format!("{}: checksum differs from the manifest (the file is corrupted)", p.display())));
        }
    }
    Ok(())
}

/// The folder of the latest checkpoint of `run` that verifies: the one `LATEST` names, or,
/// when it is damaged, the newest older one that is intact (`warn` is told which, and why).
pub fn latest_intact(run: &Path, warn: &mut dyn FnMut(&str)) -> Result<PathBuf, NetError> {
    let dir = run.join("checkpoints");
    if !dir.is_dir() {
        return Err(file_err(&dir, "no checkpoint to resume from (no checkpoints folder)"));
    }
    recover_interrupted(&dir, warn)?;
    let names = checkpoint_names(&dir)?;
    let lp = dir.join("LATEST");
    // Without a LATEST that names a checkpoint (killed before the first one was written, or
    // the file damaged), the newest checkpoint that verifies is the run's last complete one.
    let mut newest_intact = |why: String| match names.iter().rev().find(|n| verify(&dir.join(n)).is_ok()) {
        Some(n) => {
            warn(&format!("{} {why}; resuming from {n}, the newest intact checkpoint", lp.display()));
            Ok(dir.join(n))
        }
        None => Err(file_err(&lp, format!("{why}, and no checkpoint to resume from verifies"))),
    };
    let name = match std::fs::read(&lp) {
        Ok(n) => String::from_utf8_lossy(&n).trim().to_string(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return newest_intact(format!("is missing ({e})")),
        Err(e) => return Err(file_err(&lp, format!("cannot be read ({e})"))),
    };
    if !is_checkpoint_name(&name) {
        return newest_intact(format!("names {name:?}, not a checkpoint folder (the file is damaged)"));
    }
    // Killed between a checkpoint's rename into place and LATEST's: the newer one is complete
    // (a checkpoint folder gets its name only once its manifest is written).
    if let Some(newer) = names.iter().rev().take_while(|n| **n > name).find(|n| verify(&dir.join(n)).is_ok()) {
        warn(&format!("LATEST names {name} but {newer} is complete and newer; resuming from {newer}"));
        return Ok(dir.join(newer));
    }
    let first = match verify(&dir.join(&name)) {
        Ok(()) => return Ok(dir.join(&name)),
        Err(e) => e,
    };
    for older in names.into_iter().rev().filter(|n| *n < name) {
        if verify(&dir.join(&older)).is_ok() {
            warn(&format!("checkpoint {name} is damaged ({first}); resuming from {older}, the newest intact one"));
            return Ok(dir.join(&older));
        }
    }
    Err(NetError::Damaged(format!("checkpoint {name} is damaged ({first}) and no older checkpoint verifies")))
}

/// The checkpoint `RUN/checkpoints/LATEST` names, when it verifies; `None` when there is
/// none, or it is damaged, or being replaced. Unlike [`latest_intact`] it neither recovers
/// nor falls back, so it only reads: safe beside a learner that is writing the run.
pub fn latest_verified(run: &Path) -> Option<String> {
    let dir = run.join("checkpoints");
    let name = std::fs::read_to_string(dir.join("LATEST")).ok()?.trim().to_string();
    (is_checkpoint_name(&name) && verify(&dir.join(&name)).is_ok()).then_some(name)
}

/// Whether the run folder holds any checkpoint to resume from (a checkpoint folder, or a
/// complete one whose rename into place was interrupted; a partial one without its manifest
/// is not): what `--resume-or-start` asks.
pub fn has_checkpoint(run: &Path) -> bool {
    let dir = run.join("checkpoints");
    let Ok(entries) = std::fs::read_dir(&dir) else { return false };
    entries
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .any(|n| is_checkpoint_name(&n) || (interrupted_name(&n).is_some() && verify(&dir.join(&n)).is_ok()))
}

/// `ckpt-BLOCK` of a `.ckpt-BLOCK.tmp` folder (a checkpoint being written).
fn interrupted_name(n: &str) -> Option<&str> {
    n.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")).filter(|n| is_checkpoint_name(n))
}

/// A checkpoint written completely (its manifest verifies) whose rename into place a kill
/// interrupted, with no folder of its name: renamed into place, so that it is not lost.
fn recover_interrupted(dir: &Path, warn: &mut dyn FnMut(&str)) -> Result<(), NetError> {
    let entries: Vec<String> =
        std::fs::read_dir(dir).map_err(|e| file_err(dir, e))?.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
    for n in entries {
        let Some(name) = interrupted_name(&n) else { continue };
        let (tmp, fin) = (dir.join(&n), dir.join(name));
        if !fin.exists() && verify(&tmp).is_ok() {
            std::fs::rename(&tmp, &fin).map_err(|e| file_err(&fin, format!("recovering the complete checkpoint {n}: {e}")))?;
            warn(&format!("recovered {name}: it was written completely but not renamed into place"));
        }
    }
    Ok(())
}

/// Writes the card into a checkpoint folder (before its manifest).
pub fn write_card(d: &Path, card: &PolicyCard) -> Result<(), NetError> {
    let p = d.join(CARD);
    let bytes = serde_json::to_vec_pretty(card).map_err(|e| file_err(&p, e))?;
    essg_sim::durable::write_synced(&p, &bytes).map_err(|e| file_err(&p, e))
}

/// A stored policy, ready to act: its card, the world of its cache and env config, and the
/// network with the checkpoint's weights.
pub struct StoredPolicy {
    pub card: PolicyCard,
    /// The checkpoint folder it was read from.
    pub dir: PathBuf,
    pub cache: Cache,
    /// The card's environment over the cache, with the planners' and the observations' view
    /// of it (`essg_sim::plan::EgoWorld`).
    pub world: Arc<EgoWorld>,
    pub vs: nn::VarStore,
    pub net: PolicyNet,
}

impl StoredPolicy {
    /// The latest intact checkpoint of `run` (see [`latest_intact`]).
    pub fn load_latest(run: &Path, device: Device, warn: &mut dyn FnMut(&str)) -> Result<StoredPolicy, NetError> {
        let dir = latest_intact(run, warn)?;
        let cp = dir.join(CARD);
        let bytes = std::fs::read(&cp).map_err(|e| {
            file_err(&cp, format!("{e} (a checkpoint written before policy cards: resume the run for one block to write one)"))
        })?;
        let card: PolicyCard = serde_json::from_slice(&bytes).map_err(|e| file_err(&cp, format!("not a policy card: {e}")))?;
        if !card.cache.exists() {
            return Err(file_err(
                &cp,
                format!("the run's cache {} does not exist (a relative path is read from the current folder)", card.cache.display()),
            ));
        }
        let cache = Cache::open(&card.cache)?;
        let world = World::new(&cache, card.env.clone()).and_then(EgoWorld::new).map_err(|e| file_err(&cp, e))?;
        let mut vs = nn::VarStore::new(device);
        let net = PolicyNet::new(&vs.root(), &card.net, card.env.action_space, cache.meta.feature_dim as i64);
        let wp = dir.join(WEIGHTS);
        vs.load(&wp).map_err(|e| file_err(&wp, e))?;
        Ok(StoredPolicy { card, dir, cache, world, vs, net })
    }

    /// The card's held-out scenes, as indices of the world.
    pub fn eval_scenes(&self) -> Result<Vec<usize>, NetError> {
        let names = essg_sim::sources::parse_scene_list(&self.card.eval_scenes).map_err(|e| NetError::Inputs(e.to_string()))?;
        names
            .iter()
            .map(|n| {
                self.world
                    .scene_index(n)
                    .ok_or_else(|| NetError::Inputs(format!("held-out scene {n} is not in the cache {}", self.card.cache.display())))
            })
            .collect()
    }
}
