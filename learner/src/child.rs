//! The learner's own child processes (the trials of `tune`, the runs of `sweep`): this
//! binary started again on a run folder, its output in a log file, and SIGTERM when its
//! parent dies, so that a killed study or sweep leaves no trainer running on (each one
//! checkpoints after its block and stops).

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// This essg-learner binary (also when it was replaced on disk while running).
pub fn learner_exe() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating essg-learner")?;
    if exe.exists() {
        return Ok(exe);
    }
    let s = exe.to_string_lossy();
    let p = PathBuf::from(s.strip_suffix(" (deleted)").unwrap_or(&s));
    if p.exists() {
        Ok(p)
    } else {
        bail!("{}: this essg-learner binary is gone", exe.display())
    }
}

/// A learner command: this binary, appending its output to `log`, SIGTERMed when this
/// process dies.
pub fn learner_command(log: &Path) -> Result<Command> {
    let mut c = Command::new(learner_exe()?);
    let f = std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("opening {}", log.display()))?;
    c.stdin(Stdio::null()).stdout(f.try_clone()?).stderr(f);
    // SAFETY: prctl in the forked child before exec; it only sets the parent-death signal.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut c, || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    Ok(c)
}

/// Sends SIGTERM to a child (it checkpoints after its block and exits).
pub fn terminate(c: &Child) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(c.id() as i32, libc::SIGTERM);
    }
}
