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

use anyhow::{anyhow, bail, Context, Result};
use essg_net::stored;
use std::path::Path;

/// The sweep's wall-clock of a run so far (seconds, summed over its segments).
pub const WALL_FILE: &str = "sweep-wall-seconds";

/// The files of a run folder a resume reads, beside its checkpoints.
const RUN_FILES: [&str; 3] = ["config.toml", "metrics.csv", "eval.jsonl"];

/// Copies the resumable state of `run` (its newest intact checkpoint) into `parked`, with
/// `wall` as its wall-clock so far, replacing an older copy. Returns the checkpoint's
/// name, or `None` when `run` has no intact checkpoint to park (yet). A copy the learner
/// rotated the checkpoint away from is refused (the next parking takes the newer one).
pub fn park(run: &Path, parked: &Path, wall: f64) -> Result<Option<String>> {
    let Some(ckpt) = stored::latest_verified(run) else { return Ok(None) };
    let parent = parked.parent().context("a parked run's folder has a parent")?;
    let name = parked.file_name().and_then(|n| n.to_str()).context("a parked run's folder has a name")?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    let copied = copy_run(run, &tmp, &ckpt).and_then(|()| {
        stored::verify(&tmp.join("checkpoints").join(&ckpt)).map_err(|e| anyhow!("the copy of {ckpt} does not verify ({e})"))
    });
    if let Err(e) = copied {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.context(format!("parking {}", run.display())));
    }
    // The sweep's wall-clock is the caller's: the run folder's counts the ended segments only.
    essg_sim::durable::write_synced(&tmp.join(WALL_FILE), format!("{wall}").as_bytes()).context("writing the parked wall-clock")?;
    let _ = std::fs::remove_dir_all(parked);
    std::fs::rename(&tmp, parked).with_context(|| format!("moving the parked run into {}", parked.display()))?;
    essg_sim::durable::sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(Some(ckpt))
}

/// The checkpoint a parked copy resumes from, or why it cannot be resumed.
pub fn parked_checkpoint(parked: &Path) -> Result<String> {
    stored::latest_verified(parked).ok_or_else(|| {
        anyhow!(
            "{}: not a parked run (no intact checkpoint that checkpoints/LATEST names; delete the folder to train the run again)",
            parked.display()
        )
    })
}

/// Makes `run` (which holds no checkpoint) the parked copy's run folder again, so that the
/// learner resumes it. Returns the checkpoint it resumes from.
pub fn restore(parked: &Path, run: &Path) -> Result<String> {
    let ckpt = parked_checkpoint(parked)?;
    let Some(name) = run.file_name().and_then(|n| n.to_str()) else { bail!("{}: not a run folder's name", run.display()) };
    let tmp = run.with_file_name(format!(".{name}.restoring"));
    let _ = std::fs::remove_dir_all(&tmp);
    copy_run(parked, &tmp, &ckpt)?;
    copy(&parked.join(WALL_FILE), &tmp.join(WALL_FILE))?;
    // A run folder without a checkpoint holds nothing a resume would read (a run killed
    // before its first checkpoint starts over): replaced whole.
    let _ = std::fs::remove_dir_all(run);
    std::fs::rename(&tmp, run).with_context(|| format!("moving the restored run into {}", run.display()))?;
    Ok(ckpt)
}

/// Copies the [`RUN_FILES`] the run folder `from` has and its checkpoint `ckpt` into `to`,
/// with a `LATEST` naming it.
fn copy_run(from: &Path, to: &Path, ckpt: &str) -> Result<()> {
    let (from_ck, to_ck) = (from.join("checkpoints").join(ckpt), to.join("checkpoints").join(ckpt));
    std::fs::create_dir_all(&to_ck).with_context(|| format!("creating {}", to_ck.display()))?;
    for f in RUN_FILES.iter().filter(|f| from.join(f).is_file()) {
        copy(&from.join(f), &to.join(f))?;
    }
    for e in std::fs::read_dir(&from_ck).with_context(|| format!("reading {}", from_ck.display()))? {
        let e = e?;
        copy(&e.path(), &to_ck.join(e.file_name()))?;
    }
    essg_sim::durable::write_synced(&to.join("checkpoints/LATEST"), ckpt.as_bytes()).context("writing LATEST")?;
    Ok(())
}

fn copy(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    essg_sim::durable::sync_file(to).with_context(|| format!("syncing {}", to.display()))?;
    Ok(())
}
