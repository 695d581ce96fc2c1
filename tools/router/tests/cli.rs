//! The essg-router command: it routes between two client sessions, refuses a bad config
//! with the file named, and stops on SIGTERM.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

#[test]
fn routes_between_clients_and_stops_on_sigterm() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut r = Command::new(env!("CARGO_BIN_EXE_essg-router")).args(["--listen", &ep]).stderr(Stdio::null()).spawn().unwrap();
    let client = || {
        let mut c = zenoh::Config::default();
        c.insert_json5("mode", "\"client\"").unwrap();
        c.insert_json5("connect/endpoints", &format!("[\"{ep}\"]")).unwrap();
        c.insert_json5("connect/timeout_ms", "10000").unwrap();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        zenoh::open(c).wait().unwrap()
    };
    let (a, b) = (client(), client());
    let sub = b.declare_subscriber("essg/t/x").wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    a.put("essg/t/x", vec![7u8; 1 << 20]).wait().unwrap();
    let s = sub.recv_timeout(Duration::from_secs(10)).unwrap().expect("a 1 MiB message through the router");
    assert_eq!(s.payload().len(), 1 << 20);
    // SAFETY: kill(2) on our own child.
    unsafe { kill(r.id() as i32, 15) };
    let t0 = Instant::now();
    while r.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(10), "SIGTERM did not stop the router");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_bad_config_is_refused_with_its_file() {
    let dir = std::env::temp_dir().join(format!("essg-router-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.json5");
    std::fs::write(&p, "{ mode: \"router\", listen: { endpoints: 3 } }").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_essg-router")).arg("--config").arg(&p).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.json5"), "{err}");
}
