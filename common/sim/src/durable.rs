//! Writing files so that a crash loses nothing, and the kill points that the fault-injection
//! tests crash the program at.
//!
//! `write_synced` and `sync_dir` are the two halves of a durable replace: the new file's
//! bytes reach the disk before a rename publishes it, and the rename reaches the disk
//! before anything relies on it (a process kill needs neither, a power cut needs both).
//!
//! `kill_point("checkpoint/renamed")` marks a place in a write sequence (a file written,
//! synced or renamed) where a crash must lose nothing already saved. Builds with the
//! `failpoints` feature (the workspace's test build turns it on; `cargo build --release`
//! leaves it off, and then every kill point is an empty inline function) read two variables:
//! - `ESSG_FAILPOINTS="NAME=ACTIONS;..."` configures points with the `fail` crate's action
//!   syntax (as TiKV uses it); the action `return` kills the process at that point with
//!   SIGKILL, so nothing after it runs, not even destructors: `NAME=return` at the first
//!   pass, `NAME=2*off->return` at the third;
//! - `ESSG_KILL_TRACE=FILE` appends the name of every point passed to FILE, one per line,
//!   which is how the harness (`tests/tests/faults.rs`) finds the points a run passes and
//!   how many times.
//!
//! A build without the feature refuses `ESSG_FAILPOINTS` (`check_env`) instead of ignoring
//! it, so a fault test cannot pass against a binary that injects nothing.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` (created or truncated) and syncs them to the disk.
pub fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// Syncs a file written by someone else (libtorch's safetensors writer) to the disk.
pub fn sync_file(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(path)?.sync_all()
}

/// Syncs the entries of the folder `dir` (a rename or a new file in it) to the disk.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

/// The variable that configures the kill points.
pub const FAILPOINTS_VAR: &str = "ESSG_FAILPOINTS";
/// The variable naming the trace file of the points passed.
pub const TRACE_VAR: &str = "ESSG_KILL_TRACE";

/// Marks a kill point (see the module header).
#[inline]
pub fn kill_point(name: &'static str) {
    #[cfg(feature = "failpoints")]
    imp::pass(name);
    #[cfg(not(feature = "failpoints"))]
    let _ = name;
}

/// Sets the kill points up from `ESSG_FAILPOINTS` (a program calls this first thing); an
/// error names the bad entry, or says that this build has no kill points.
pub fn check_env() -> Result<(), String> {
    let Ok(spec) = std::env::var(FAILPOINTS_VAR) else { return Ok(()) };
    if spec.trim().is_empty() {
        return Ok(());
    }
    #[cfg(feature = "failpoints")]
    return imp::configure(&spec);
    #[cfg(not(feature = "failpoints"))]
    Err(format!(
        "{FAILPOINTS_VAR} is set ({spec:?}), but this build has no kill points: build with the `failpoints` feature (cargo test --workspace does)"
    ))
}

#[cfg(feature = "failpoints")]
mod imp {
    use std::io::Write;

    pub fn configure(spec: &str) -> Result<(), String> {
        for entry in spec.split(';').map(str::trim).filter(|e| !e.is_empty()) {
            let (name, actions) =
                entry.split_once('=').ok_or_else(|| format!("{}: {entry:?} is not NAME=ACTIONS", super::FAILPOINTS_VAR))?;
            fail::cfg(name.trim(), actions.trim()).map_err(|e| format!("{}: {entry:?}: {e}", super::FAILPOINTS_VAR))?;
        }
        Ok(())
    }

    pub fn pass(name: &'static str) {
        if let Some(path) = std::env::var_os(super::TRACE_VAR) {
            if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(path) {
                let _ = writeln!(f, "{name}");
            }
        }
        // The action `return` runs the closure: the process ends there.
        fail::fail_point!(name, |_| kill_now());
    }

    fn kill_now() -> ! {
        // SAFETY: kill(2) on this process; SIGKILL cannot be caught, nothing runs after it.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
        loop {
            std::thread::park();
        }
    }
}
