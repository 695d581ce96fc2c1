//! The essg-actor command: bad arguments are refused with the argument named, before any
//! connection is made; SIGTERM ends an actor that is still waiting for its learner; with
//! `--wait-timeout` an actor whose endpoint has no learner gives up, naming the endpoint and
//! the reason.

use std::process::Command;
use std::time::{Duration, Instant};

fn actor() -> Command {
    Command::new(env!("CARGO_BIN_EXE_essg-actor"))
}

#[test]
fn bad_arguments_are_refused_by_name() {
    for (args, needle) in [
        (vec!["--connect", "tcp/127.0.0.1:1", "--envs", "0"], "--envs"),
        (vec!["--connect", "not-an-endpoint"], "not a Zenoh endpoint"),
        (vec!["--connect", "tls/127.0.0.1:1"], "eclipse-zenoh/zenoh issue 2557"),
        (vec!["--connect", "tcp/127.0.0.1:1", "--run-id", "a/b"], "run id"),
        (vec!["--connect", "tcp/127.0.0.1:1", "--id", "x*y"], "actor id"),
        (vec!["--connect", "tcp/127.0.0.1:1", "--mode", "router"], "mode"),
        (vec!["--envs", "4"], "--connect"),
    ] {
        let o = actor().args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn sigterm_stops_an_actor_waiting_for_its_learner() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut c = actor()
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--id", "lonely"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // It prints this line once its signal handler is installed.
    let mut err = std::io::BufReader::new(c.stderr.take().unwrap());
    let mut line = String::new();
    while !line.contains("connecting to") {
        line.clear();
        assert!(std::io::BufRead::read_line(&mut err, &mut line).unwrap() > 0, "the actor ended early");
    }
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    std::thread::sleep(Duration::from_millis(500));
    assert!(c.try_wait().unwrap().is_none(), "the actor waits for the learner");
    // SAFETY: kill(2) on our own child.
    unsafe { libc_kill(c.id() as i32) };
    let t0 = Instant::now();
    let st = loop {
        if let Some(st) = c.try_wait().unwrap() {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "SIGTERM did not stop the actor");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(st.success(), "{st}");
}

#[test]
fn an_actor_without_a_learner_gives_up_after_its_wait_timeout() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let t0 = Instant::now();
    let o = actor().args(["--connect", &endpoint, "--run-id", "nobody", "--wait-timeout", "2"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(30), "gave up after {:?}", t0.elapsed());
    assert!(err.contains("no learner of run nobody") && err.contains(&endpoint), "{err}");
    assert!(err.contains("nothing is connected at the endpoint"), "{err}");
    assert!(!err.contains('\u{1b}'), "no ANSI colour codes in a redirected log: {err}");
}

extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

unsafe fn libc_kill(pid: i32) {
    kill(pid, 15);
}
