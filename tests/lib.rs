//! Helpers of the end-to-end tests: the workspace's binaries, processes that log to files
//! and are killed when dropped, free loopback ports, small run configs, and network
//! namespaces standing in for separate hosts.
#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A binary of the workspace, built by `scripts/test.sh` before the tests run.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let p = exe.parent().and_then(Path::parent).expect("target folder").join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace first: cargo test --release --workspace --no-run (scripts/test.sh does)",
        p.display()
    );
    p
}

/// A TCP port on 127.0.0.1 that is free right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

/// A loopback UDP port free a moment ago (for `quic/` listeners).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

/// A child process whose stdout and stderr go to `log`; SIGKILLed when dropped.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn spawn(name: &str, mut cmd: Command, log_dir: &Path) -> Proc {
        let log = log_dir.join(format!("{name}.log"));
        let f = std::fs::OpenOptions::new().create(true).append(true).open(&log).expect("log file");
        cmd.stdout(Stdio::from(f.try_clone().expect("log"))).stderr(Stdio::from(f)).env("RUST_LOG", "warn");
        let child = cmd.spawn().unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc { name: name.to_string(), child, log }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn output(&self) -> String {
        let mut s = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut s);
        }
        s
    }

    /// Waits until the log contains `needle` (panics with the log after `timeout`).
    pub fn wait_for(&mut self, needle: &str, timeout: Duration) {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if self.output().contains(needle) {
                return;
            }
            if let Ok(Some(st)) = self.child.try_wait() {
                if self.output().contains(needle) {
                    return;
                }
                panic!("{} exited ({st}) before printing {needle:?}:\n{}", self.name, self.output());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("{} did not print {needle:?} within {timeout:?}:\n{}", self.name, self.output());
    }

    /// Counts the occurrences of `needle` in the log.
    pub fn count(&self, needle: &str) -> usize {
        self.output().matches(needle).count()
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe {
            libc::kill(self.pid(), sig);
        }
    }

    /// Waits for the process to end; its exit status, or panic after `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Ok(Some(st)) = self.child.try_wait() {
                return st;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("{} did not exit within {timeout:?}:\n{}", self.name, self.output());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A small SH16 run config on `scenes` procedural kitchens (cache built by the first
/// learner that needs it), for remote actors reaching the learner at `listen`.
pub fn small_config(dir: &Path, cache: &Path, listen: &str, extra: &str) -> PathBuf {
    let text = format!(
        r#"preset = "small"
[data]
cache = "{cache}"
kitchens = ""
procgen = 4
cache_preset = "small"
train_scenes = "Proc0000,Proc0001,Proc0002"
eval_scenes = "Proc0003"
[train]
envs = 8
rollout = 20
blocks = 6
eval_every = 0
eval_episodes = 2
checkpoint_every = 1
threads = 1
[env]
action_space = "sh16"
[distributed]
actors = "remote"
run_id = "e2e"
block_timeout_s = 60
[distributed.transport]
listen = ["{listen}"]
{extra}
"#,
        cache = cache.display()
    );
    let p = dir.join("config.toml");
    std::fs::write(&p, text).expect("config written");
    p
}

/// Builds the procedural cache of [`small_config`] with `essg-cache` unless it exists.
pub fn build_small_cache(path: &Path) {
    if path.exists() {
        return;
    }
    let st = Command::new(bin("essg-cache"))
        .args(["build", "--procgen", "4", "--preset", "small", "--out"])
        .arg(path)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .expect("essg-cache runs");
    assert!(st.status.success(), "essg-cache build failed: {}", String::from_utf8_lossy(&st.stderr));
}

/// Lines of `metrics.csv` of a run folder as column -> values.
pub fn metrics(run: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().expect("header").split(',').map(str::to_string).collect();
    let rows = lines.map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap_or(f64::NAN)).collect()).collect();
    (header, rows)
}

/// A network namespace with a veth link to the root namespace: `10.77.<n>.2` inside,
/// `10.77.<n>.1` outside. Removed when dropped.
pub struct NetNs {
    pub name: String,
    pub veth: String,
    pub inner: String,
    pub outer: String,
}

fn sh(args: &[&str]) -> Result<(), String> {
    let o = Command::new(args[0]).args(&args[1..]).output().map_err(|e| format!("{}: {e}", args.join(" ")))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!("{}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr)))
    }
}

impl NetNs {
    /// Creates the namespace; `Err` where namespaces cannot be made (not root).
    pub fn new(tag: &str, n: u8) -> Result<NetNs, String> {
        let name = format!("essg-{tag}-{}", std::process::id() % 100000);
        let veth = format!("ve{tag}{}", std::process::id() % 10000);
        let (inner, outer) = (format!("10.77.{n}.2"), format!("10.77.{n}.1"));
        let _ = sh(&["ip", "netns", "del", &name]);
        sh(&["ip", "netns", "add", &name])?;
        let ns = NetNs { name: name.clone(), veth: veth.clone(), inner: inner.clone(), outer: outer.clone() };
        let peer = format!("{veth}p");
        sh(&["ip", "link", "add", &veth, "type", "veth", "peer", "name", &peer])?;
        sh(&["ip", "link", "set", &peer, "netns", &name])?;
        sh(&["ip", "addr", "add", &format!("{outer}/24"), "dev", &veth])?;
        sh(&["ip", "link", "set", &veth, "up"])?;
        sh(&["ip", "netns", "exec", &name, "ip", "addr", "add", &format!("{inner}/24"), "dev", &peer])?;
        sh(&["ip", "netns", "exec", &name, "ip", "link", "set", &peer, "up"])?;
        sh(&["ip", "netns", "exec", &name, "ip", "link", "set", "lo", "up"])?;
        Ok(ns)
    }

    /// A command run inside the namespace.
    pub fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name]).arg(program);
        c
    }

    /// Cuts (`false`) or heals (`true`) the link.
    pub fn set_link(&self, up: bool) {
        sh(&["ip", "link", "set", &self.veth, if up { "up" } else { "down" }]).expect("ip link set");
    }
}

impl Drop for NetNs {
    fn drop(&mut self) {
        let _ = sh(&["ip", "link", "del", &self.veth]);
        let _ = sh(&["ip", "netns", "del", &self.name]);
    }
}
