//! Zenoh sessions of the essg processes: the transport section of the configs, and the
//! settings every session gets so that no message is lost silently (see
//! `../shared/docs/zenoh.md`): a receive limit above the largest weights or chunk, Block
//! congestion control that waits a minute before closing, no multicast scouting (there is
//! none in containers), explicit endpoints, and connecting that waits for the peer.
//! `ConnectArgs` is the one set of connection flags of every essg binary (as in Zenoh's own
//! examples), applied on top of a config's `[transport]`.

use essg_sim::error::ConfigError;
use serde::{Deserialize, Serialize};

/// A session that cannot be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The Zenoh config (a `--zenoh-config` file, or a setting Zenoh refuses).
    #[error("{0}")]
    Config(String),
    /// Zenoh could not open the session.
    #[error("opening the Zenoh session ({described}): {message}")]
    Open { described: String, message: String },
}
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// `[transport]` of a learner config, and the actor's command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Zenoh mode: `peer` (direct links) or `client` (through a router).
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/learner:7447` or `tls/router:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty for actors.
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config applied first (TLS, user/password, access control); the keys
    /// above and the safety settings are set on top of it. Empty for none.
    pub zenoh_config: String,
    /// Largest message accepted, MiB (weights of the paper preset are about 100 MiB).
    pub max_message_mib: u64,
}

/// The connection flags that `essg-actor`, `essg-learner` and `essg-router` share
/// (`#[command(flatten)]`); each one given replaces the config's value.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct ConnectArgs {
    /// Zenoh mode: peer (direct links) or client (through a router).
    #[arg(long)]
    pub mode: Option<String>,
    /// Endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447 or tls/router:7447.
    #[arg(short = 'e', long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(short = 'l', long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config applied first (TLS, user/password authentication, access control).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
}

impl ConnectArgs {
    /// Replaces the values of `t` that these flags give.
    pub fn apply(&self, t: &mut TransportConfig) {
        if let Some(m) = &self.mode {
            t.mode = m.clone();
        }
        if !self.connect.is_empty() {
            t.connect = self.connect.clone();
        }
        if !self.listen.is_empty() {
            t.listen = self.listen.clone();
        }
        if let Some(z) = &self.zenoh_config {
            t.zenoh_config = z.display().to_string();
        }
    }
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig { mode: "peer".into(), connect: Vec::new(), listen: Vec::new(), zenoh_config: String::new(), max_message_mib: 1024 }
    }
}

impl TransportConfig {
    pub fn validate(&self, key: &str) -> Result<(), ConfigError> {
        if self.mode != "peer" && self.mode != "client" {
            return Err(ConfigError::invalid(format!("{key}.mode"), format!("{:?}: use peer or client", self.mode)));
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err(ConfigError::invalid(format!("{key}.connect"), "client mode needs an endpoint to connect to"));
        }
        for e in self.connect.iter().chain(&self.listen) {
            if e.parse::<zenoh::config::EndPoint>().is_err() {
                return Err(ConfigError::invalid(format!("{key}"), format!("{e:?} is not a Zenoh endpoint (e.g. tcp/127.0.0.1:7447)")));
            }
        }
        if !(1..=4096).contains(&self.max_message_mib) {
            return Err(ConfigError::invalid(format!("{key}.max_message_mib"), format!("{} is not in 1..=4096", self.max_message_mib)));
        }
        Ok(())
    }

    pub fn max_message_bytes(&self) -> u64 {
        self.max_message_mib << 20
    }

    /// The Zenoh config of a session.
    pub fn zenoh(&self) -> Result<zenoh::Config, TransportError> {
        let mut c = if self.zenoh_config.is_empty() {
            zenoh::Config::default()
        } else {
            let p = PathBuf::from(&self.zenoh_config);
            zenoh::Config::from_file(&p).map_err(|e| TransportError::Config(format!("{}: not a usable Zenoh config: {e}", p.display())))?
        };
        let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).map_err(|e| TransportError::Config(format!("zenoh config {k} = {v}: {e}")));
        set(&mut c, "mode", json(&self.mode[..]))?;
        if !self.connect.is_empty() || self.zenoh_config.is_empty() {
            set(&mut c, "connect/endpoints", json(&self.connect))?;
        }
        if !self.listen.is_empty() || self.zenoh_config.is_empty() {
            set(&mut c, "listen/endpoints", json(&self.listen))?;
        }
        // Wait for the peer instead of failing when it is not up yet.
        set(&mut c, "connect/timeout_ms", "-1".into())?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        set(&mut c, "connect/retry", r#"{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}"#.into())?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "transport/link/rx/max_message_size", self.max_message_bytes().to_string())?;
        set(&mut c, "transport/link/tx/queue/congestion_control/block/wait_before_close", "60000000".into())?;
        Ok(c)
    }
}

fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).expect("plain values serialise")
}

/// Opens a session, waiting for the configured peers; returns `None` when `stop` is raised
/// first (SIGTERM while the learner is not up yet).
pub fn open_session(cfg: &TransportConfig, stop: &Arc<AtomicBool>) -> Result<Option<zenoh::Session>, TransportError> {
    use zenoh::Wait;
    let zc = cfg.zenoh()?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(zenoh::open(zc).wait().map_err(|e| e.to_string()));
        })
        .map_err(|e| TransportError::Open { described: describe(cfg), message: format!("starting its thread: {e}") })?;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(r) => return r.map(Some).map_err(|message| TransportError::Open { described: describe(cfg), message }),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if stop.load(Ordering::SeqCst) => return Ok(None),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(e) => return Err(TransportError::Open { described: describe(cfg), message: e.to_string() }),
        }
    }
}

/// `connect [..] listen [..]` for messages.
pub fn describe(cfg: &TransportConfig) -> String {
    format!("mode {}, connect {:?}, listen {:?}", cfg.mode, cfg.connect, cfg.listen)
}
