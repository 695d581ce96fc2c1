//! The learner and its actors as separate processes over Zenoh: training with two actors
//! on loopback with the status query and foreign messages counted; a refused cache; and the
//! faults on separate hosts (network namespaces made here): an actor SIGKILLed mid-block, a
//! cut and healed link, and a learner restarted from its checkpoint while the actors live.

use essg_tests::*;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn cache_path() -> std::path::PathBuf {
    // One cache for the tests of this binary, built by the real tool.
    let dir = std::env::temp_dir().join(format!("essg-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("cache.lmdb");
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _g = ONCE.lock().unwrap();
    build_small_cache(&p);
    p
}

/// A run folder, the shared cache and a config for remote actors on a free loopback port.
struct Loopback {
    dir: tempfile::TempDir,
    cache: std::path::PathBuf,
    ep: String,
    cfg: std::path::PathBuf,
    run: std::path::PathBuf,
}

fn loopback(min_actors: usize) -> Loopback {
    let dir = tempfile::tempdir().unwrap();
    let cache = cache_path();
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let cfg = small_config(dir.path(), &cache, &ep, "");
    with_min_actors(&cfg, min_actors);
    let run = dir.path().join("run");
    Loopback { dir, cache, ep, cfg, run }
}

/// Sets `distributed.min_actors` in a config written by `small_config`.
fn with_min_actors(cfg: &Path, n: usize) {
    let text = std::fs::read_to_string(cfg).unwrap().replace("block_timeout_s = 60", &format!("block_timeout_s = 60\nmin_actors = {n}"));
    std::fs::write(cfg, text).unwrap();
}

fn learner(dir: &Path, cfg: &Path, run: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("essg-learner"));
    c.arg("--config").arg(cfg).arg("--run-dir").arg(run).args(extra).current_dir(dir);
    c
}

fn actor_args(c: &mut Command, id: &str, connect: &str, cache: &Path) {
    c.args(["--connect", connect, "--run-id", "e2e", "--id", id, "--envs", "4", "--threads", "1"]).arg("--cache").arg(cache);
}

fn actor(id: &str, connect: &str, cache: &Path) -> Command {
    let mut c = Command::new(bin("essg-actor"));
    actor_args(&mut c, id, connect, cache);
    c
}

fn status(connect: &str) -> serde_json::Value {
    let o = Command::new(bin("essg-learner")).args(["--status", "--connect", connect, "--run-id", "e2e"]).output().unwrap();
    assert!(o.status.success(), "status query failed: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("status is not JSON ({e}): {}", String::from_utf8_lossy(&o.stdout)))
}

fn col(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("metrics.csv has no {name}"))
}

/// Number of "block N |" console lines the learner printed.
fn blocks_done(p: &Proc) -> usize {
    p.output().lines().filter(|l| l.starts_with("block ")).count()
}

fn wait_blocks(p: &mut Proc, n: usize, timeout: Duration) {
    let t0 = Instant::now();
    while blocks_done(p) < n {
        assert!(t0.elapsed() < timeout, "{} did not reach {n} blocks within {timeout:?}:\n{}", p.name, p.output());
        if let Ok(Some(st)) = p.child.try_wait() {
            panic!("{} exited ({st}) after {} blocks:\n{}", p.name, blocks_done(p), p.output());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn two_actors_feed_the_learner_and_foreign_messages_are_counted() {
    let Loopback { dir, cache, ep, cfg, run } = loopback(2);
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &run, &["--blocks", "5"]), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let mut a1 = Proc::spawn("a1", actor("a1", &ep, &cache), dir.path());
    let mut a2 = Proc::spawn("a2", actor("a2", &ep, &cache), dir.path());
    wait_blocks(&mut l, 1, Duration::from_secs(120));

    // Someone else's bytes on the rollout key: each is refused and counted under its reason.
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"client\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("[\"{ep}\"]")).unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    let z = zenoh::open(zc).wait().unwrap();
    let mut bad_version = essg_proto::wire::encode(essg_proto::wire::MsgKind::Chunk, &1u8, true);
    bad_version[4] = 99;
    for msg in [b"hello".to_vec(), vec![b'x'; 64], bad_version] {
        z.put("essg/e2e/rollout/intruder", msg).wait().unwrap();
    }
    let t0 = Instant::now();
    let st = loop {
        let st = status(&ep);
        let d = &st["dropped"];
        if d["truncated"] == 1 && d["foreign"] == 1 && d["protocol_version"] == 1 {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "the foreign messages were not counted: {st}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = z.close().wait();
    assert_eq!(st["run"], "e2e");
    let alive: Vec<&str> =
        st["actors"].as_array().unwrap().iter().filter(|a| a["alive"] == true).map(|a| a["id"].as_str().unwrap()).collect();
    assert_eq!(alive, vec!["a1", "a2"], "{st}");
    assert!(st["actors"][0]["steps_per_s"].as_f64().unwrap() > 0.0);

    let code = l.wait_exit(Duration::from_secs(180));
    assert!(code.success(), "learner failed:\n{}", l.output());
    let (h, rows) = metrics(&run);
    assert_eq!(rows.len(), 5);
    for r in &rows {
        assert_eq!(r[col(&h, "Dist/actors")], 2.0, "every synchronous block holds both actors' chunks");
        assert_eq!(r[col(&h, "Dist/policy_lag_max")], 0.0);
        assert!(r[col(&h, "Rollout/score")].is_finite() || r[col(&h, "Rollout/episodes")] == 0.0);
    }
    // Dist/dropped_chunks counts per block: over the run, exactly the three foreign messages.
    assert_eq!(rows.iter().map(|r| r[col(&h, "Dist/dropped_chunks")]).sum::<f64>(), 3.0, "exactly the three foreign messages were dropped");
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("distributed.json")).unwrap()).unwrap();
    assert!(summary["chunks_accepted"].as_u64().unwrap() >= 10);
    // The actors outlive the learner and stop cleanly on SIGTERM.
    for a in [&mut a1, &mut a2] {
        a.signal(libc::SIGTERM);
        assert!(a.wait_exit(Duration::from_secs(20)).success(), "{}", a.output());
        assert!(a.output().contains("stopping after"));
    }
}

/// With `below_min_actors = "wait"` a block after the first still needs `min_actors`
/// actors: one of two actors SIGKILLed, the learner trains no block with one actor and,
/// after `min_actors_timeout_s`, fails naming the setting; the checkpoints stay.
#[test]
fn min_actors_is_held_after_the_first_block_when_told_to_wait() {
    let Loopback { dir, cache, ep, cfg, run } = loopback(2);
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("min_actors = 2", "min_actors = 2\nbelow_min_actors = \"wait\"\nmin_actors_timeout_s = 8");
    std::fs::write(&cfg, text).unwrap();
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &run, &["--blocks", "30"]), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let mut a1 = Proc::spawn("a1", actor("a1", &ep, &cache), dir.path());
    let mut a2 = Proc::spawn("a2", actor("a2", &ep, &cache), dir.path());
    wait_blocks(&mut l, 2, Duration::from_secs(120));
    a2.signal(libc::SIGKILL);
    a2.wait_exit(Duration::from_secs(10));
    let code = l.wait_exit(Duration::from_secs(90));
    assert!(!code.success(), "the learner went on with one actor:\n{}", l.output());
    assert!(l.output().contains("distributed.min_actors_timeout_s"), "{}", l.output());
    let (h, rows) = metrics(&run);
    assert!(rows.len() >= 2 && rows.len() < 30);
    assert!(rows.iter().all(|r| r[col(&h, "Dist/actors")] == 2.0), "a block ran with fewer than min_actors actors");
    a1.signal(libc::SIGTERM);
    a1.wait_exit(Duration::from_secs(30));
}

#[test]
fn asynchronous_blocks_keep_the_policy_lag_bounded() {
    let Loopback { dir, cache, ep, cfg, run } = loopback(2);
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &run, &["--blocks", "8", "--sync-mode", "async"]), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let _a1 = Proc::spawn("a1", actor("a1", &ep, &cache), dir.path());
    let _a2 = Proc::spawn("a2", actor("a2", &ep, &cache), dir.path());
    assert!(l.wait_exit(Duration::from_secs(180)).success(), "learner failed:\n{}", l.output());
    let (h, rows) = metrics(&run);
    assert_eq!(rows.len(), 8);
    let lags: Vec<f64> = rows.iter().map(|r| r[col(&h, "Dist/policy_lag_max")]).collect();
    // The config's max_policy_lag is the default, 2.
    assert!(lags.iter().all(|&l| l <= 2.0), "{lags:?}");
    assert!(lags.iter().any(|&l| l >= 1.0), "actors kept stepping during updates, so some chunks lag: {lags:?}");
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("distributed.json")).unwrap()).unwrap();
    assert_eq!(summary["synchronous"], false);
}

#[test]
fn an_actor_with_another_cache_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let cache = cache_path();
    let other = dir.path().join("other.lmdb");
    let st = Command::new(bin("essg-cache"))
        .args(["build", "--procgen", "4", "--seed", "9", "--preset", "small", "--out"])
        .arg(&other)
        .output()
        .unwrap();
    assert!(st.status.success());
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let cfg = small_config(dir.path(), &cache, &ep, "");
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &dir.path().join("run"), &["--blocks", "1"]), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let mut a = Proc::spawn("stranger", actor("stranger", &ep, &other), dir.path());
    let code = a.wait_exit(Duration::from_secs(60));
    assert!(!code.success());
    let out = a.output();
    assert!(out.contains("refused this actor") && out.contains("cache content hash"), "{out}");
    l.wait_for("refused a join request", Duration::from_secs(5));
}

#[test]
fn faults_on_separate_hosts_kill_cut_and_learner_restart() {
    let (h1, h2) = match (NetNs::new("a", 61), NetNs::new("b", 62)) {
        (Ok(a), Ok(b)) => (a, b),
        (a, b) => panic!("network namespaces are needed for this test (run as root): {:?} {:?}", a.err(), b.err()),
    };
    let dir = tempfile::tempdir().unwrap();
    let cache = cache_path();
    let port = free_port();
    let (ep1, ep2) = (format!("tcp/{}:{port}", h1.outer), format!("tcp/{}:{port}", h2.outer));
    let cfg = small_config(dir.path(), &cache, &ep1, "");
    with_min_actors(&cfg, 2);
    // The learner listens on both hosts' links; each actor reaches it over its own.
    let listen = ["--listen", &ep1, "--listen", &ep2];
    let run = dir.path().join("run");
    let mut blocks_arg = vec!["--blocks", "40"];
    blocks_arg.extend(listen);
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &run, &blocks_arg), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let spawn_in = |ns: &NetNs, id: &str, ep: &str| {
        let mut c = ns.command(&bin("essg-actor"));
        actor_args(&mut c, id, ep, &cache);
        Proc::spawn(id, c, dir.path())
    };
    let mut a = spawn_in(&h1, "host-a", &ep1);
    let mut b = spawn_in(&h2, "host-b", &ep2);
    wait_blocks(&mut l, 3, Duration::from_secs(120));

    // 1. SIGKILL actor a mid-block: the learner sees it leave and carries on with b.
    std::thread::sleep(Duration::from_millis(300));
    a.signal(libc::SIGKILL);
    a.wait_exit(Duration::from_secs(10));
    l.wait_for("actor host-a left", Duration::from_secs(30));
    let n = blocks_done(&l);
    wait_blocks(&mut l, n + 2, Duration::from_secs(120));
    // The default `below_min_actors = "continue"` says so for each such block.
    assert!(l.output().contains("below distributed.min_actors = 2"), "no warning for the blocks with one actor:\n{}", l.output());
    let mut a = spawn_in(&h1, "host-a", &ep1);
    a.wait_for("joined run e2e", Duration::from_secs(60));

    // 2. Cut b's link (its veth goes down, so both ends see the transport fail), then heal
    // it: b is seen leaving, blocks go on with a, b reconnects and rejoins.
    let n = blocks_done(&l);
    wait_blocks(&mut l, n + 1, Duration::from_secs(120));
    h2.set_link(false);
    // A cut link sends no FIN: the learner sees b leave when the lease (10 s) runs out, but
    // a weights put blocked on that link (congestion control Block) can hold the close up to
    // `wait_before_close` (60 s); 40 s was once too short in a full CI run on 2 cores.
    l.wait_for("actor host-b left", Duration::from_secs(90));
    let n = blocks_done(&l);
    wait_blocks(&mut l, n + 1, Duration::from_secs(120));
    h2.set_link(true);
    let t0 = Instant::now();
    while b.count("joined run e2e") < 2 {
        assert!(t0.elapsed() < Duration::from_secs(60), "host-b did not rejoin after the link healed:\n{}", b.output());
        assert!(b.child.try_wait().unwrap().is_none(), "host-b died:\n{}", b.output());
        std::thread::sleep(Duration::from_millis(100));
    }
    let n = blocks_done(&l);
    wait_blocks(&mut l, n + 2, Duration::from_secs(120));

    // 3. Restart the learner: SIGTERM (it checkpoints), then --resume in the same folder;
    // the actors wait, reconnect and join the new learner.
    l.signal(libc::SIGTERM);
    assert!(l.wait_exit(Duration::from_secs(60)).success(), "{}", l.output());
    let done_before = blocks_done(&l);
    let (hdr, rows) = metrics(&run);
    assert!(rows.len() >= done_before - 1);
    let mut resume = vec!["--resume", "--blocks"];
    let target = (done_before + 3).to_string();
    resume.push(&target);
    resume.extend(listen);
    let mut l2 = Proc::spawn("learner2", learner(dir.path(), &cfg, &run, &resume), dir.path());
    l2.wait_for("resuming", Duration::from_secs(60));
    let code = l2.wait_exit(Duration::from_secs(240));
    assert!(code.success(), "resumed learner failed:\n{}", l2.output());
    for p in [&mut a, &mut b] {
        assert!(p.count("joined run e2e") >= 2, "{} did not rejoin the restarted learner:\n{}", p.name, p.output());
        assert!(p.child.try_wait().unwrap().is_none(), "{} died:\n{}", p.name, p.output());
    }
    let (h, rows) = metrics(&run);
    assert_eq!(h, hdr);
    // The budget counts env steps (synchronous, below_min_actors = "continue"): the blocks
    // with one actor were half blocks, so the run takes more blocks than --blocks to reach
    // (done_before + 3) full blocks of env steps, and stops at the first block that does.
    let blocks: Vec<f64> = rows.iter().map(|r| r[col(&h, "block")]).collect();
    let steps: Vec<u64> = rows.iter().map(|r| r[col(&h, "env_steps")] as u64).collect();
    let budget = (done_before as u64 + 3) * steps[0];
    let n = steps.len();
    assert!(steps[n - 1] >= budget && steps[n - 2] < budget, "the resumed run ends at its budget of {budget} env steps: {steps:?}");
    assert!(*blocks.last().unwrap() as usize + 1 > done_before + 3, "short blocks made the run longer than --blocks: {blocks:?}");
    assert!(l2.output().contains("counts env steps"), "the learner did not say how its budget counts:\n{}", l2.output());
    // After the restart both actors feed the blocks again.
    assert_eq!(rows.last().unwrap()[col(&h, "Dist/actors")], 2.0);
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("distributed.json")).unwrap()).unwrap();
    eprintln!("after the restart: {summary}");
    eprintln!("learner before the restart:\n{}\nhost-b:\n{}", l.output(), b.output());
    for p in [&mut a, &mut b] {
        p.signal(libc::SIGTERM);
        assert!(p.wait_exit(Duration::from_secs(30)).success(), "{}", p.output());
    }
}

/// Issue 38, item 3: the first block holds `min_actors` also with the default
/// `below_min_actors = "continue"`: with one of two actors it does not complete when
/// `block_timeout_s` passes (it used to, and set the budget's unit from one actor's envs); it
/// completes once the second actor joins, with both actors' envs.
#[test]
fn the_first_block_waits_for_min_actors_past_the_block_timeout() {
    let Loopback { dir, cache, ep, cfg, run } = loopback(2);
    let text = std::fs::read_to_string(&cfg).unwrap().replace("block_timeout_s = 60", "block_timeout_s = 2");
    std::fs::write(&cfg, text).unwrap();
    let mut l = Proc::spawn("learner", learner(dir.path(), &cfg, &run, &["--blocks", "2"]), dir.path());
    l.wait_for("published as version 0", Duration::from_secs(60));
    let mut a1 = Proc::spawn("a1", actor("a1", &ep, &cache), dir.path());
    // Well past the block timeout with one actor: no block.
    std::thread::sleep(Duration::from_secs(12));
    assert_eq!(blocks_done(&l), 0, "the first block completed with one of two actors:\n{}", l.output());
    let mut a2 = Proc::spawn("a2", actor("a2", &ep, &cache), dir.path());
    assert!(l.wait_exit(Duration::from_secs(120)).success(), "{}", l.output());
    let (h, rows) = metrics(&run);
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0][col(&h, "Dist/actors")], 2.0, "the first block had both actors");
    for a in [&mut a1, &mut a2] {
        a.signal(libc::SIGTERM);
        a.wait_exit(Duration::from_secs(30));
    }
}
