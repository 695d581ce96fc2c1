//! Parked runs: an unfinished sweep run's resumable state, copied into the sweep's
//! committed results (`OUT/parked/<run>/`), so that a sweep interrupted on one machine (a
//! preemption, the end of a session) goes on from the run's last checkpoint on another that
//! has only what was committed, instead of training the run again from block 0.
//!
//! A parked run is a run folder reduced to what a resume reads: `config.toml`,
//! `metrics.csv`, `eval.jsonl`, the sweep's wall-clock so far, and `checkpoints/` with the
//! newest intact checkpoint and a `LATEST` naming it (about 5.5 MB at `small`, mostly the
//! weights and the optimiser's moments). Rows of the metrics and evaluations past the
//! checkpoint's block are dropped by the resume, as after any kill. The TensorBoard events
//! are left out: `metrics.csv` holds the same scalars.
//!
//! A run is parked while it trains (reading only what the learner has finished: the
//! checkpoint `LATEST` names, verified against its manifest before and after the copy), so
//! a kill of everything at any moment leaves the last parked copy; each copy is assembled
//! in a temporary folder and renamed into place.

use anyhow::{bail, Context, Result};
use essg_net::stored;
use std::path::{Path, PathBuf};

/// The sweep's wall-clock of a run so far (seconds, summed over its segments).
pub const WALL_FILE: &str = "sweep-wall-seconds";

/// The files of a run folder a resume reads, beside its checkpoints (the sweep's wall-clock
/// last).
const RUN_FILES: [&str; 4] = ["config.toml", "metrics.csv", "eval.jsonl", WALL_FILE];

/// The checkpoint `LATEST` of a run folder or parked copy names, when it verifies. `None`
/// when there is none yet, or when it is being replaced (a parking retries later).
pub fn latest(run: &Path) -> Option<String> {
    let dir = run.join("checkpoints");
    let name = std::fs::read_to_string(dir.join("LATEST")).ok()?.trim().to_string();
    (stored::is_checkpoint_name(&name) && stored::verify(&dir.join(&name)).is_ok()).then_some(name)
}

/// Copies the resumable state of `run` (its newest intact checkpoint) into `parked`, with
/// `wall` as its wall-clock so far, replacing an older copy. Returns the checkpoint's
/// name, or `None` when `run` has no intact checkpoint to park (yet).
pub fn park(run: &Path, parked: &Path, wall: f64) -> Result<Option<String>> {
    let Some(ckpt) = latest(run) else { return Ok(None) };
    let parent = parked.parent().context("a parked run's folder has a parent")?;
    let name = parked.file_name().and_then(|n| n.to_str()).context("a parked run's folder has a name")?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    // The sweep's wall-clock is the caller's (`wall`): the run folder's counts the ended
    // segments only.
    copy_run(run, &tmp, &ckpt, &RUN_FILES[..3])?;
    let to_ck = tmp.join("checkpoints").join(&ckpt);
    // The learner may have rotated the checkpoint away during the copy: then this copy is
    // not whole, and the next parking takes the newer one.
    if let Err(e) = stored::verify(&to_ck) {
        let _ = std::fs::remove_dir_all(&tmp);
        if run.join("checkpoints").join(&ckpt).is_dir() {
            bail!("parking {}: the copy of {ckpt} does not verify ({e})", run.display());
        }
        return Ok(None);
    }
    essg_sim::durable::write_synced(&tmp.join("checkpoints/LATEST"), ckpt.as_bytes()).context("writing the parked LATEST")?;
    essg_sim::durable::write_synced(&tmp.join(WALL_FILE), format!("{wall}").as_bytes()).context("writing the parked wall-clock")?;
    let _ = std::fs::remove_dir_all(parked);
    std::fs::rename(&tmp, parked).with_context(|| format!("moving the parked run into {}", parked.display()))?;
    essg_sim::durable::sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(Some(ckpt))
}

/// Makes `run` (which holds no checkpoint) the parked copy's run folder again, so that the
/// learner resumes it. Returns the checkpoint it resumes from.
pub fn restore(parked: &Path, run: &Path) -> Result<String> {
    let Some(ckpt) = latest(parked) else {
        bail!(
            "{}: not a parked run (no intact checkpoint that checkpoints/LATEST names; delete the folder to train the run again)",
            parked.display()
        )
    };
    let tmp: PathBuf = run.with_file_name(format!(".{}.restoring", run.file_name().and_then(|n| n.to_str()).unwrap_or("run")));
    let _ = std::fs::remove_dir_all(&tmp);
    copy_run(parked, &tmp, &ckpt, &RUN_FILES)?;
    copy(&parked.join("checkpoints/LATEST"), &tmp.join("checkpoints/LATEST"))?;
    // A run folder without a checkpoint holds nothing a resume would read (a run killed
    // before its first checkpoint starts over): replaced whole.
    let _ = std::fs::remove_dir_all(run);
    std::fs::rename(&tmp, run).with_context(|| format!("moving the restored run into {}", run.display()))?;
    Ok(ckpt)
}

/// Copies `files` of the run folder `from` (those it has) and its checkpoint `ckpt` into `to`.
fn copy_run(from: &Path, to: &Path, ckpt: &str, files: &[&str]) -> Result<()> {
    let (from_ck, to_ck) = (from.join("checkpoints").join(ckpt), to.join("checkpoints").join(ckpt));
    std::fs::create_dir_all(&to_ck).with_context(|| format!("creating {}", to_ck.display()))?;
    for f in files.iter().filter(|f| from.join(f).is_file()) {
        copy(&from.join(f), &to.join(f))?;
    }
    for e in std::fs::read_dir(&from_ck).with_context(|| format!("reading {}", from_ck.display()))? {
        let e = e?;
        copy(&e.path(), &to_ck.join(e.file_name()))?;
    }
    Ok(())
}

fn copy(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    essg_sim::durable::sync_file(to).with_context(|| format!("syncing {}", to.display()))?;
    Ok(())
}
