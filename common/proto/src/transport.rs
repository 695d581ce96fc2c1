//! Zenoh sessions of the essg processes: the transport section of the configs, and the
//! settings every session gets so that no message is lost silently (see
//! `../shared/docs/zenoh.md`): a receive limit above the largest weights or chunk, Block
//! congestion control that waits a minute before closing, no multicast scouting (there is
//! none in containers), explicit endpoints, and connecting that waits for the peer.
//! `ConnectArgs` is the one set of connection flags of every essg binary (as in Zenoh's own
//! examples), applied on top of a config's `[transport]`.
//!
//! Encrypted links are `quic/` (TLS 1.3 inside QUIC, the same `transport/link/tls` keys and
//! certificates). `tls/` endpoints are refused: zenoh-link-tls 1.10.2 reads and writes one
//! rustls connection from two tasks at once through an `UnsafeCell` (eclipse-zenoh/zenoh
//! issue 2557), a data race that corrupted the learner's memory in our CI ("memory
//! allocation of 140065594538088 bytes failed" inside `rustls::Error::clone`). The QUIC
//! link keeps its send and receive streams apart, so no state is shared between the tasks.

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
    /// The session did not open within the wait's timeout.
    #[error("{who}: gave up connecting after {seconds} s: {why}")]
    Unreachable { who: String, seconds: u64, why: String },
}
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// `[transport]` of a learner config, and the actor's command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Zenoh mode: `peer` (direct links) or `client` (through a router).
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/learner:7447` or `quic/router:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty for actors.
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config applied first (certificates, user/password, access control); the keys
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
    /// Endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447 or quic/router:7447.
    #[arg(short = 'e', long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(short = 'l', long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config applied first (certificates, user/password authentication, access control).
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
                return Err(ConfigError::invalid(key.to_string(), format!("{e:?} is not a Zenoh endpoint (e.g. tcp/127.0.0.1:7447)")));
            }
            if is_tls(e) {
                return Err(ConfigError::invalid(key.to_string(), format!("{e:?}: {TLS_REFUSED}")));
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
        if !self.zenoh_config.is_empty() {
            for k in ["connect/endpoints", "listen/endpoints"] {
                let v = c.get_json(k).unwrap_or_default();
                if v.contains("\"tls/") {
                    return Err(TransportError::Config(format!("{}: {k} {v}: {TLS_REFUSED}", self.zenoh_config)));
                }
            }
        }
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| TransportError::Config(format!("zenoh config {k} = {v}: {e}")))
        };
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

/// Why a `tls/` endpoint is refused (see the header).
pub const TLS_REFUSED: &str = "tls/ links are refused (zenoh-link-tls 1.10.2 shares one rustls connection between its reading and writing tasks, eclipse-zenoh/zenoh issue 2557, and corrupted memory here); use quic/ with the same certificates and transport/link/tls settings";

fn is_tls(endpoint: &str) -> bool {
    endpoint.trim_start().to_ascii_lowercase().starts_with("tls/")
}

fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).expect("plain values serialise")
}

/// How `open_session` waits while Zenoh has not opened the session (in client mode it
/// returns only once a router took the session, so a missing router, a wrong address or a
/// refused login would otherwise hang without a word): every `every` a line on standard
/// error names `who`, the endpoints and the likely causes, and after `timeout` the wait
/// ends with `TransportError::Unreachable` (`None`: wait until stopped).
#[derive(Clone, Debug)]
pub struct OpenWait {
    pub who: String,
    pub timeout: Option<Duration>,
    pub every: Duration,
}

impl OpenWait {
    /// Waits until stopped, saying so every 10 s.
    pub fn patient(who: &str) -> OpenWait {
        OpenWait { who: who.to_string(), timeout: None, every: Duration::from_secs(10) }
    }

    /// Gives up after `secs` seconds (0: never), saying every 10 s that it waits.
    pub fn within(who: &str, secs: u64) -> OpenWait {
        OpenWait { timeout: (secs > 0).then(|| Duration::from_secs(secs)), ..OpenWait::patient(who) }
    }
}

/// Why a session that has not opened yet may not open (the wait messages, the timeout).
fn not_open_yet(cfg: &TransportConfig) -> String {
    if cfg.mode == "client" {
        format!(
            "no router has taken the session at {:?}: nothing listens there, or the router refuses this session (a wrong user or password, a certificate it does not trust, another protocol)",
            cfg.connect
        )
    } else {
        format!("the session at {:?} has not opened", cfg.connect)
    }
}

/// Opens a session, waiting for the configured peers as `wait` says; returns `None` when
/// `stop` is raised first (SIGTERM while the learner or router is not up yet).
pub fn open_session(cfg: &TransportConfig, stop: &Arc<AtomicBool>, wait: &OpenWait) -> Result<Option<zenoh::Session>, TransportError> {
    use zenoh::Wait;
    let zc = cfg.zenoh()?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(zenoh::open(zc).wait().map_err(|e| e.to_string()));
        })
        .map_err(|e| TransportError::Open { described: describe(cfg), message: format!("starting its thread: {e}") })?;
    let t0 = Instant::now();
    let mut said = t0;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(r) => return r.map(Some).map_err(|message| TransportError::Open { described: describe(cfg), message }),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if stop.load(Ordering::SeqCst) => return Ok(None),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if wait.timeout.is_some_and(|t| t0.elapsed() >= t) {
                    // The opening thread is left behind; the process ends with the error.
                    return Err(TransportError::Unreachable {
                        who: wait.who.clone(),
                        seconds: t0.elapsed().as_secs(),
                        why: not_open_yet(cfg),
                    });
                }
                if said.elapsed() >= wait.every {
                    eprintln!("{}: still connecting after {} s: {}", wait.who, t0.elapsed().as_secs(), not_open_yet(cfg));
                    said = Instant::now();
                }
            }
            Err(e) => return Err(TransportError::Open { described: describe(cfg), message: e.to_string() }),
        }
    }
}

/// `connect [..] listen [..]` for messages.
pub fn describe(cfg: &TransportConfig) -> String {
    format!("mode {}, connect {:?}, listen {:?}", cfg.mode, cfg.connect, cfg.listen)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_endpoints_are_refused_with_the_reason_and_quic_is_accepted() {
        let mut t = TransportConfig { mode: "client".into(), connect: vec!["quic/127.0.0.1:7447".into()], ..TransportConfig::default() };
        t.validate("distributed.transport").expect("quic/ is accepted");
        t.connect = vec!["TLS/127.0.0.1:7447".into()];
        let e = t.validate("distributed.transport").expect_err("tls/ is refused").to_string();
        assert!(e.contains("distributed.transport") && e.contains("issue 2557") && e.contains("quic/"), "{e}");
        t.connect.clear();
        t.listen = vec!["tls/0.0.0.0:7447".into()];
        assert!(t.validate("router").is_err(), "a tls/ listener is refused too");
    }

    #[test]
    fn a_zenoh_config_file_with_a_tls_endpoint_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("z.json5");
        std::fs::write(&p, r#"{ mode: "client", connect: { endpoints: ["tls/router:7447"] } }"#).expect("write");
        let t = TransportConfig { zenoh_config: p.display().to_string(), ..TransportConfig::default() };
        let e = t.zenoh().expect_err("refused").to_string();
        assert!(e.contains("z.json5") && e.contains("connect/endpoints") && e.contains("quic/"), "{e}");
        std::fs::write(&p, r#"{ mode: "client", connect: { endpoints: ["quic/router:7447"] } }"#).expect("write");
        t.zenoh().expect("a quic/ endpoint is kept");
    }
}
