//! essg-router: a Zenoh router for deployments where actors and the learner reach each other
//! through one well-known endpoint (containers, several hosts behind one address). It takes
//! a Zenoh JSON5 config (TLS, user/password authentication, access control: see
//! deploy/zenoh/) and/or listen endpoints, and runs until SIGTERM or SIGINT.

use anyhow::{Context, Result};
use clap::Parser;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use zenoh::Wait;

#[derive(Parser, Debug)]
#[command(name = "essg-router", version, about = "Zenoh router for essg actors and learners")]
struct Args {
    /// Zenoh JSON5 config file (its mode is forced to router).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Endpoints to listen on (repeatable); default tcp/0.0.0.0:7447 when the config gives none.
    #[arg(long)]
    listen: Vec<String>,
    /// Largest message routed, MiB (weights of the paper preset are about 100 MiB).
    #[arg(long, default_value_t = 1024)]
    max_message_mib: u64,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn run(a: Args) -> Result<()> {
    let mut c = match &a.config {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| anyhow::anyhow!("{}: not a usable Zenoh config: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"));
    set(&mut c, "mode", "\"router\"")?;
    if !a.listen.is_empty() {
        set(&mut c, "listen/endpoints", &serde_json::to_string(&a.listen)?)?;
    } else if a.config.is_none() {
        set(&mut c, "listen/endpoints", "[\"tcp/0.0.0.0:7447\"]")?;
    }
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "transport/link/rx/max_message_size", &(a.max_message_mib << 20).to_string())?;
    set(&mut c, "transport/link/tx/queue/congestion_control/block/wait_before_close", "60000000")?;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
    let session = zenoh::open(c).wait().map_err(|e| anyhow::anyhow!("starting the router: {e}"))?;
    eprintln!("essg-router: up (zid {})", session.zid());
    while !STOP.load(Ordering::SeqCst) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    eprintln!("essg-router: stopping");
    session.close().wait().map_err(|e| anyhow::anyhow!("closing: {e}")).context("router shutdown")
}

fn main() -> std::process::ExitCode {
    match run(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("essg-router: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}
