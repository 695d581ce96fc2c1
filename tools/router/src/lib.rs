//! essg-router: a Zenoh router for deployments where actors and the learner reach each other
//! through one well-known endpoint (containers, several hosts behind one address). It takes
//! the shared connection flags of every essg binary (`--zenoh-config` for QUIC certificates, user/password
//! authentication and access control, see deploy/zenoh/; `--listen`), gets the same transport
//! safety settings as the actors and the learner, and runs until SIGTERM or SIGINT.

use anyhow::{Context, Result};
use clap::Parser;
use essg_proto::signal::stop_flag;
use essg_proto::transport::{ConnectArgs, TransportConfig};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use zenoh::Wait;

/// The endpoint a router listens on when neither the flags nor its Zenoh config name one.
pub const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7447";

#[derive(Parser, Debug)]
#[command(name = "essg-router", version, about = "Zenoh router for essg actors and learners")]
pub struct RouterArgs {
    #[command(flatten)]
    pub transport: ConnectArgs,
    /// Same as --zenoh-config (the router's Zenoh JSON5 config; its mode is forced to router).
    #[arg(long, conflicts_with = "zenoh_config")]
    pub config: Option<PathBuf>,
    /// Largest message routed, MiB (weights of the paper preset are about 100 MiB).
    #[arg(long, default_value_t = 1024)]
    pub max_message_mib: u64,
}

impl RouterArgs {
    /// The router's transport settings: the flags over the defaults, mode `router`.
    pub fn transport(&self) -> Result<TransportConfig> {
        let mut t = TransportConfig { max_message_mib: self.max_message_mib, ..TransportConfig::default() };
        self.transport.apply(&mut t);
        if let Some(c) = &self.config {
            t.zenoh_config = c.display().to_string();
        }
        if t.mode != "peer" && t.mode != "router" {
            anyhow::bail!("--mode {:?}: a router runs in mode router", t.mode);
        }
        t.validate("router")?;
        t.mode = "router".into();
        if t.listen.is_empty() && t.zenoh_config.is_empty() {
            t.listen = vec![DEFAULT_LISTEN.into()];
        }
        Ok(t)
    }
}

pub fn run(a: RouterArgs) -> Result<()> {
    let t = a.transport()?;
    let stop = stop_flag();
    let c = t.zenoh().map_err(anyhow::Error::msg)?;
    let session = zenoh::open(c).wait().map_err(|e| anyhow::anyhow!("starting the router: {e}"))?;
    eprintln!("essg-router: up (zid {})", session.zid());
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    eprintln!("essg-router: stopping");
    session.close().wait().map_err(|e| anyhow::anyhow!("closing: {e}")).context("router shutdown")
}
