//! The secured deployment (deploy/zenoh/secure/, scripts/make-certs.sh): the router's QUIC (TLS 1.3)
//! endpoint, user/password authentication and access control, checked with Zenoh sessions
//! opened by the test itself, then a learner and an actor training through it.
//!
//! Every refusal is checked on a setup where the allowed path was seen working first (or
//! right after), so a check cannot pass because nothing worked at all. Loopback only.

use essg_tests::{bin, build_small_cache, free_udp_port, small_config, Proc};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The run id of the session checks (the rules cover any run: `essg/*/...`).
const RUN: &str = "sec";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root").to_path_buf()
}

fn key(rest: &str) -> String {
    format!("essg/{RUN}/{rest}")
}

/// Certificates, credentials and the rendered configs of scripts/make-certs.sh in `dir`.
fn make_certs(dir: &Path) {
    make_certs_with(dir, &[]);
}

fn make_certs_with(dir: &Path, args: &[&str]) {
    let o = Command::new("bash").arg(repo().join("scripts/make-certs.sh")).arg(dir).args(args).output().expect("bash runs");
    assert!(o.status.success(), "make-certs.sh failed:\n{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
}

/// The password of `user` in the credentials file.
fn password(certs: &Path, user: &str) -> String {
    let text = std::fs::read_to_string(certs.join("credentials.txt")).expect("credentials.txt");
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{user}:")))
        .unwrap_or_else(|| panic!("no user {user} in credentials.txt"))
        .to_string()
}

/// A secured router on a free loopback port: certificates made into a temporary folder,
/// `essg-router --config <certs>/router.json5 --listen quic/127.0.0.1:PORT`.
struct Secured {
    // Dropped first: the router is killed before its folder goes.
    router: Proc,
    certs: PathBuf,
    port: u16,
    dir: tempfile::TempDir,
}

impl Secured {
    fn start() -> Secured {
        Secured::start_with(&[])
    }

    /// With further make-certs.sh arguments (`--actor ID`).
    fn start_with(args: &[&str]) -> Secured {
        let dir = tempfile::tempdir().expect("tempdir");
        let certs = dir.path().join("certs");
        make_certs_with(&certs, args);
        let port = free_udp_port();
        let mut c = Command::new(bin("essg-router"));
        c.arg("--config").arg(certs.join("router.json5")).args(["--listen", &format!("quic/127.0.0.1:{port}")]);
        let mut router = Proc::spawn("router", c, dir.path());
        router.wait_for("essg-router: up", Duration::from_secs(30));
        Secured { router, certs, port, dir }
    }

    fn endpoint(&self) -> String {
        format!("quic/127.0.0.1:{}", self.port)
    }

    /// The rendered client config of `user` (learner, actor, monitor) with the router's
    /// test endpoint, connecting for at most 5 s, then `overrides` (key, JSON5 value).
    fn config(&self, user: &str, overrides: &[(&str, &str)]) -> zenoh::Config {
        let p = self.certs.join(format!("{user}.json5"));
        let mut c = zenoh::Config::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let ep = format!("[\"{}\"]", self.endpoint());
        let base = [("connect/endpoints", ep.as_str()), ("connect/timeout_ms", "5000"), ("connect/exit_on_failure", "true")];
        for (k, v) in base.iter().chain(overrides) {
            c.insert_json5(k, v).unwrap_or_else(|e| panic!("{k} = {v}: {e}"));
        }
        c
    }

    /// A session of `user` that must open.
    fn open(&self, user: &str) -> zenoh::Session {
        open_within(self.config(user, &[]), Duration::from_secs(30))
            .unwrap_or_else(|e| panic!("the {user} session did not open: {e}\nrouter:\n{}", self.router.output()))
    }
}

/// `zenoh::open`, given up after `limit` (a refused session must not hang the test).
fn open_within(c: zenoh::Config, limit: Duration) -> Result<zenoh::Session, String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(zenoh::open(c).wait().map_err(|e| e.to_string()));
    });
    rx.recv_timeout(limit).unwrap_or_else(|_| Err(format!("zenoh::open still running after {limit:?}")))
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

fn subscribe(s: &zenoh::Session, k: &str) -> Sub {
    s.declare_subscriber(k.to_string()).wait().expect("declare_subscriber")
}

fn put(s: &zenoh::Session, k: &str, payload: &str) {
    s.put(k.to_string(), payload.to_string())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .expect("put returns Ok (the router drops what is denied)");
}

fn text(s: &zenoh::sample::Sample) -> String {
    s.payload().try_to_string().map(|t| t.to_string()).unwrap_or_default()
}

/// Publishes `payload` on `k` every 200 ms until `sub` delivers it (declarations take a
/// moment to reach the router and the publisher); panics after 15 s. Returns everything
/// `sub` delivered meanwhile. A declared publisher, as the learner and the actors use: it
/// only sends once the router has told it of a matching subscriber, so this also checks
/// that the access control passes that declaration on.
fn put_until_received(s: &zenoh::Session, k: &str, payload: &str, sub: &Sub, what: &str) -> Vec<String> {
    let publisher =
        s.declare_publisher(k.to_string()).congestion_control(zenoh::qos::CongestionControl::Block).wait().expect("declare_publisher");
    let t0 = Instant::now();
    let mut seen = Vec::new();
    while t0.elapsed() < Duration::from_secs(30) {
        publisher.put(payload.to_string()).wait().expect("put");
        while let Some(x) = sub.recv_timeout(Duration::from_millis(200)).expect("subscriber") {
            seen.push(text(&x));
        }
        if seen.iter().any(|t| t == payload) {
            return seen;
        }
    }
    panic!("positive control failed: {what}: {payload:?} on {k} never arrived (got {seen:?})");
}

/// Puts `payload` on `k` ten times over 2 s and returns what `sub` delivered up to 1 s later.
/// `Session::put` sends whether or not a subscriber is known: the stronger attempt.
fn put_for_a_while(s: &zenoh::Session, k: &str, payload: &str, sub: &Sub) -> Vec<String> {
    let mut seen = Vec::new();
    for _ in 0..10 {
        put(s, k, payload);
        while let Some(x) = sub.recv_timeout(Duration::from_millis(200)).expect("subscriber") {
            seen.push(text(&x));
        }
    }
    while let Some(x) = sub.recv_timeout(Duration::from_secs(1)).expect("subscriber") {
        seen.push(text(&x));
    }
    seen
}

/// `put_for_a_while` as a positive control beside a negative one: `payload` must arrive,
/// and when a loaded machine delivered none of the ten, the puts go on until one does
/// (`put_until_received`, which fails the test after 30 s).
fn put_for_a_while_received(s: &zenoh::Session, k: &str, payload: &str, sub: &Sub, what: &str) -> Vec<String> {
    let mut got = put_for_a_while(s, k, payload, sub);
    if !got.iter().any(|t| t == payload) {
        got.extend(put_until_received(s, k, payload, sub, what));
    }
    got
}

/// What `sub` holds now.
fn drain(sub: &Sub) -> Vec<String> {
    let mut out = Vec::new();
    while let Some(x) = sub.try_recv().expect("subscriber") {
        out.push(text(&x));
    }
    out
}

/// The payloads of all replies to a get on `k` (3 s timeout).
fn get(s: &zenoh::Session, k: &str) -> Vec<String> {
    // No consolidation: every reply counts, a forged one must not hide behind a genuine one.
    let replies =
        s.get(k.to_string()).consolidation(zenoh::query::ConsolidationMode::None).timeout(Duration::from_secs(3)).wait().expect("get");
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(sample) = r.result() {
            out.push(text(sample));
        }
    }
    out
}

/// Gets `k` until a reply is `want` (the queryable's declaration takes a moment); 15 s.
fn get_until(s: &zenoh::Session, k: &str, want: &str, what: &str) -> Vec<String> {
    let t0 = Instant::now();
    let mut all = Vec::new();
    while t0.elapsed() < Duration::from_secs(30) {
        let r = get(s, k);
        let hit = r.iter().any(|t| t == want);
        all.extend(r);
        if hit {
            return all;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    panic!("positive control failed: {what}: no reply {want:?} to a get on {k} (got {all:?})");
}

fn queryable(s: &zenoh::Session, k: &str, answer: &'static str) -> zenoh::query::Queryable<()> {
    s.declare_queryable(k.to_string())
        .callback(move |q| {
            let _ = q.reply(q.key_expr().clone(), answer).wait();
        })
        .wait()
        .expect("declare_queryable")
}

#[test]
fn deploy_configs_load_and_make_certs_is_idempotent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let certs = dir.path().join("certs");
    make_certs(&certs);
    let snapshot = |d: &Path| {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(d)
            .expect("certs")
            .map(|e| e.expect("entry").path())
            .map(|p| (p.file_name().unwrap().to_string_lossy().to_string(), std::fs::read(&p).expect("read")))
            .collect();
        v.sort();
        v
    };
    let first = snapshot(&certs);
    make_certs(&certs);
    assert_eq!(first, snapshot(&certs), "a second make-certs.sh run changed files");
    for f in ["ca.pem", "router.pem", "router-key.pem", "credentials.txt", "router.json5", "learner.json5", "actor.json5", "monitor.json5"]
    {
        assert!(certs.join(f).exists(), "make-certs.sh did not make {f}");
    }
    for u in ["learner", "actor", "monitor"] {
        assert!(password(&certs, u).len() >= 16, "weak or missing password for {u}");
        let cfg = std::fs::read_to_string(certs.join(format!("{u}.json5"))).expect("config");
        assert!(
            cfg.contains(&format!("password: \"{}\"", password(&certs, u))) && !cfg.contains("\"@"),
            "{u}.json5 was not rendered:\n{cfg}"
        );
    }
    // The server certificate names the router as clients reach it.
    let o = Command::new("openssl")
        .args(["x509", "-noout", "-ext", "subjectAltName", "-in"])
        .arg(certs.join("router.pem"))
        .output()
        .expect("openssl");
    let san = String::from_utf8_lossy(&o.stdout);
    for n in ["DNS:router", "DNS:localhost", "IP Address:127.0.0.1"] {
        assert!(san.contains(n), "router.pem lacks {n}: {san}");
    }
    // Every config of deploy/zenoh (templates included) and every rendered one is a valid
    // Zenoh config.
    let deploy = repo().join("deploy/zenoh");
    let mut files: Vec<PathBuf> = ["router", "learner", "actor"].iter().map(|n| deploy.join(format!("{n}.json5"))).collect();
    files.extend(["router", "learner", "actor", "monitor"].iter().map(|n| deploy.join(format!("secure/{n}.json5"))));
    files.extend(["router", "learner", "actor", "monitor"].iter().map(|n| certs.join(format!("{n}.json5"))));
    for f in &files {
        zenoh::Config::from_file(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
    }
}

/// (a) an authenticated actor reaches the learner's subscriber; (b) without credentials, with
/// a wrong password, without the CA or without encryption no session opens, and a session that
/// never got through (peer mode, retrying in the background) neither reaches the learner
/// nor reads the weights.
#[test]
fn only_authenticated_users_get_through_the_secured_router() {
    let r = Secured::start();
    let learner = r.open("learner");
    let actor = r.open("actor");
    let rollouts = subscribe(&learner, &key("rollout/*"));
    // (a) The allowed path.
    put_until_received(&actor, &key("rollout/a1"), "chunk-a1", &rollouts, "an actor's rollout to the learner");
    let weights_of_actor = subscribe(&actor, &key("weights"));
    put_until_received(&learner, &key("weights"), "weights-v1", &weights_of_actor, "the learner's weights to an actor");
    let _latest = queryable(&learner, &key("weights/latest"), "weights-latest");
    get_until(&actor, &key("weights/latest"), "weights-latest", "an actor's get of the latest weights");

    // (b) Refused handshakes.
    let refused = |what: &str, mut c: zenoh::Config| {
        c.insert_json5("connect/timeout_ms", "2000").expect("timeout");
        match open_within(c, Duration::from_secs(30)) {
            Ok(_) => panic!("{what}: the session opened"),
            Err(e) => eprintln!("{what}: refused as expected: {e}"),
        }
    };
    // Control: the unchanged config opens under the same 2 s limit.
    let mut ok = r.config("actor", &[]);
    ok.insert_json5("connect/timeout_ms", "2000").expect("timeout");
    open_within(ok, Duration::from_secs(30)).expect("the actor's config opens within 2 s").close().wait().expect("close");
    refused("no credentials", r.config("actor", &[("transport/auth/usrpwd/user", "null"), ("transport/auth/usrpwd/password", "null")]));
    refused("wrong password", r.config("actor", &[("transport/auth/usrpwd/password", "\"not-the-password\"")]));
    refused("unknown user", r.config("actor", &[("transport/auth/usrpwd/user", "\"mallory\"")]));
    refused("a CA that is not the router's", r.config("actor", &[("transport/link/tls/root_ca_certificate", "null")]));
    let tcp = format!("[\"tcp/127.0.0.1:{}\"]", r.port);
    refused("plain TCP to the QUIC port", r.config("actor", &[("connect/endpoints", tcp.as_str())]));

    // A stranger that keeps trying in the background: its session exists locally but
    // nothing crosses the router.
    let stranger = open_within(
        r.config(
            "actor",
            &[
                ("mode", "\"peer\""),
                ("listen/endpoints", "[]"),
                ("connect/timeout_ms", "0"),
                ("connect/exit_on_failure", "false"),
                ("transport/auth/usrpwd/user", "null"),
                ("transport/auth/usrpwd/password", "null"),
            ],
        ),
        Duration::from_secs(30),
    )
    .expect("a peer session opens locally without any connection");
    let got = put_for_a_while(&stranger, &key("rollout/intruder"), "forged-chunk", &rollouts);
    assert!(!got.iter().any(|t| t == "forged-chunk"), "an unauthenticated session reached the learner: {got:?}");
    let stranger_weights = subscribe(&stranger, &key("weights"));
    // The learner's broadcast reaches the actor (control) but not the stranger.
    let got = put_for_a_while_received(&learner, &key("weights"), "weights-v2", &weights_of_actor, "the actor lost weights");
    assert!(got.iter().any(|t| t == "weights-v2"), "the actor lost weights: {got:?}");
    let leaked = drain(&stranger_weights);
    assert!(leaked.is_empty(), "an unauthenticated session received the weights: {leaked:?}");
    assert!(get(&stranger, &key("weights/latest")).is_empty(), "an unauthenticated session read weights/latest");
    get_until(&actor, &key("weights/latest"), "weights-latest", "the actor's get next to a stranger");
    let out = r.router.output();
    assert!(!out.contains("panicked"), "router:\n{out}");
}

/// (c) The access control: an actor can neither publish weights, nor answer for the
/// learner, nor read other actors' rollouts; the monitor only reads the status.
#[test]
fn access_control_keeps_each_user_to_its_role() {
    let r = Secured::start();
    let learner = r.open("learner");
    let actor = r.open("actor");
    let other_actor = r.open("actor");
    let monitor = r.open("monitor");

    // Weights: an actor subscribes (allowed), the learner publishes (allowed: the control),
    // another actor publishes (denied). The learner itself may not subscribe to weights at
    // all, so an actor's subscriber is the receiver that would see a forged broadcast.
    let weights = subscribe(&actor, &key("weights"));
    put_until_received(&learner, &key("weights"), "genuine-v1", &weights, "the learner's weights");
    let got = put_for_a_while(&other_actor, &key("weights"), "forged-weights", &weights);
    assert!(!got.iter().any(|t| t == "forged-weights"), "an actor published weights: {got:?}");
    let got = put_until_received(&learner, &key("weights"), "genuine-v2", &weights, "the learner's weights after the forgery");
    assert!(!got.iter().any(|t| t == "forged-weights"), "an actor published weights: {got:?}");
    // The same for a learner-side subscriber of that key, which the ACL refuses outright.
    let learner_weights = subscribe(&learner, &key("weights"));
    put_for_a_while(&other_actor, &key("weights"), "forged-weights", &weights);
    let leaked = drain(&learner_weights);
    assert!(leaked.is_empty(), "the learner received weights from an actor: {leaked:?}");

    // Queryables: an actor answering weights/latest is not heard; the learner is.
    let _forged = queryable(&other_actor, &key("weights/latest"), "forged-latest");
    let _forged_join = queryable(&other_actor, &key("join"), "forged-join");
    std::thread::sleep(Duration::from_secs(1));
    let got = get(&actor, &key("weights/latest"));
    assert!(got.is_empty(), "an actor answered weights/latest: {got:?}");
    let _latest = queryable(&learner, &key("weights/latest"), "genuine-latest");
    let _join = queryable(&learner, &key("join"), "genuine-join");
    let got = get_until(&actor, &key("weights/latest"), "genuine-latest", "the learner's weights/latest");
    assert!(!got.iter().any(|t| t.starts_with("forged")), "an actor answered weights/latest: {got:?}");
    let got = get_until(&actor, &key("join"), "genuine-join", "the learner's join");
    assert!(!got.iter().any(|t| t.starts_with("forged")), "an actor answered join: {got:?}");

    // Rollouts: the learner receives them (control), another actor does not.
    let learner_rollouts = subscribe(&learner, &key("rollout/*"));
    let spy = subscribe(&other_actor, &key("rollout/*"));
    put_until_received(&actor, &key("rollout/a1"), "chunk-1", &learner_rollouts, "an actor's rollout");
    // Seconds more of rollouts, so that the spy's subscription had time to reach the router.
    let got = put_for_a_while_received(&actor, &key("rollout/a1"), "chunk-2", &learner_rollouts, "the learner lost rollouts");
    assert!(got.iter().any(|t| t == "chunk-2"), "the learner lost rollouts: {got:?}");
    let leaked = drain(&spy);
    assert!(leaked.is_empty(), "an actor read another actor's rollouts: {leaked:?}");

    // Monitor: status yes; weights, join and publishing no.
    let _status = queryable(&learner, &key("status"), "{\"status\":\"ok\"}");
    get_until(&monitor, &key("status"), "{\"status\":\"ok\"}", "the monitor's status query");
    assert!(get(&monitor, &key("weights/latest")).is_empty(), "the monitor read weights/latest");
    assert!(get(&monitor, &key("join")).is_empty(), "the monitor queried join");
    let got = put_for_a_while(&monitor, &key("rollout/m"), "monitor-chunk", &learner_rollouts);
    assert!(!got.iter().any(|t| t == "monitor-chunk"), "the monitor published a rollout: {got:?}");
    let monitor_weights = subscribe(&monitor, &key("weights"));
    let got = put_for_a_while_received(&learner, &key("weights"), "genuine-v3", &weights, "the actor lost weights");
    assert!(got.iter().any(|t| t == "genuine-v3"), "the actor lost weights: {got:?}");
    let leaked = drain(&monitor_weights);
    assert!(leaked.is_empty(), "the monitor received the weights: {leaked:?}");
    // An actor cannot read the status.
    assert!(get(&actor, &key("status")).is_empty(), "an actor read the status");

    // `essg-learner --status` with the monitor's config (a peer session) reads it too.
    let o = Command::new(bin("essg-learner"))
        .args(["--status", "--run-id", RUN, "--connect", &r.endpoint(), "--zenoh-config"])
        .arg(r.certs.join("monitor.json5"))
        .output()
        .expect("essg-learner --status runs");
    assert!(o.status.success(), "essg-learner --status failed: {}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "{\"status\":\"ok\"}");
}

/// Per-actor identities (make-certs.sh --actor a1 --actor a2): actor a1 publishes rollouts
/// and its liveliness token under its own id, and nothing it sends under a2's id reaches
/// the learner; a2 publishes under its own.
#[test]
fn an_actor_identity_cannot_publish_as_another_actor() {
    let r = Secured::start_with(&["--actor", "a1", "--actor", "a2"]);
    let learner = r.open("learner");
    let a1 = r.open("actor-a1");
    let a2 = r.open("actor-a2");
    let rollouts = subscribe(&learner, &key("rollout/*"));
    put_until_received(&a1, &key("rollout/a1"), "a1-own", &rollouts, "a1's rollout under its own id");
    let got = put_for_a_while(&a1, &key("rollout/a2"), "a1-as-a2", &rollouts);
    assert!(!got.iter().any(|t| t == "a1-as-a2"), "a1 published as a2: {got:?}");
    let got = put_until_received(&a2, &key("rollout/a2"), "a2-own", &rollouts, "a2's rollout under its own id");
    assert!(!got.iter().any(|t| t == "a1-as-a2"), "a1 published as a2: {got:?}");
    // Liveliness: the learner sees a1's own token, not the one it declares for a2. The
    // subscriber asks for history, as the learner's own does: without it a token that
    // reaches the router before the subscriber's interest is never delivered (a race
    // that a loaded CI machine lost). Wait for the positive control (up to 60 s), then
    // listen 3 s more for the forged one.
    let alive = learner.liveliness().declare_subscriber(key("alive/actor/*")).history(true).wait().expect("liveliness subscriber");
    let _own = a1.liveliness().declare_token(key("alive/actor/a1")).wait().expect("token");
    let _forged = a1.liveliness().declare_token(key("alive/actor/a2")).wait().expect("token");
    let own = key("alive/actor/a1");
    let t0 = Instant::now();
    let mut seen: Vec<String> = Vec::new();
    let mut seen_own_at: Option<Instant> = None;
    while t0.elapsed() < Duration::from_secs(60) && seen_own_at.is_none_or(|t| t.elapsed() < Duration::from_secs(3)) {
        while let Some(s) = alive.recv_timeout(Duration::from_millis(200)).expect("liveliness") {
            seen.push(s.key_expr().as_str().to_string());
        }
        if seen_own_at.is_none() && seen.contains(&own) {
            seen_own_at = Some(Instant::now());
        }
    }
    assert!(seen.contains(&key("alive/actor/a1")), "positive control: a1's own token never arrived ({seen:?})");
    assert!(!seen.contains(&key("alive/actor/a2")), "a1 announced itself as a2: {seen:?}");
}

/// (d) essg-learner (client, learner config) and one essg-actor (client, actor config)
/// complete two blocks through the secured router.
#[test]
fn learner_and_actor_train_through_the_secured_router() {
    let r = Secured::start();
    let cache = r.dir.path().join("small.lmdb");
    build_small_cache(&cache);
    let extra =
        format!("mode = \"client\"\nconnect = [\"{}\"]\nzenoh_config = \"{}\"", r.endpoint(), r.certs.join("learner.json5").display());
    let cfg = small_config(r.dir.path(), &cache, "", &extra);
    // Clients listen on nothing.
    let text = std::fs::read_to_string(&cfg).expect("config").replace("listen = [\"\"]", "listen = []");
    std::fs::write(&cfg, text).expect("config");
    let run = r.dir.path().join("run");
    let mut lc = Command::new(bin("essg-learner"));
    lc.arg("--config").arg(&cfg).arg("--run-dir").arg(&run).args(["--blocks", "2"]);
    let mut learner = Proc::spawn("learner", lc, r.dir.path());
    let mut ac = Command::new(bin("essg-actor"));
    ac.args(["--mode", "client", "--connect", &r.endpoint(), "--run-id", "e2e", "--id", "sec-a1", "--envs", "8", "--zenoh-config"])
        .arg(r.certs.join("actor.json5"))
        .arg("--cache")
        .arg(&cache);
    let mut actor = Proc::spawn("actor", ac, r.dir.path());
    let st = learner.wait_exit(Duration::from_secs(180));
    assert!(st.success(), "the learner failed ({st}):\n{}\nactor:\n{}\nrouter:\n{}", learner.output(), actor.output(), r.router.output());
    let out = learner.output();
    assert!(out.contains("actor sec-a1 on") && out.contains("joined"), "the actor never joined:\n{out}");
    assert!(out.contains("held-out evaluation after 2 blocks"), "the learner did not finish 2 blocks:\n{out}");
    let (_, rows) = essg_tests::metrics(&run);
    assert_eq!(rows.len(), 2, "metrics.csv rows");
    let dist: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("distributed.json")).expect("distributed.json")).expect("json");
    assert!(dist["chunks_accepted"].as_u64().unwrap_or(0) >= 2, "chunks accepted: {dist}");
    assert!(actor.output().contains("joined run e2e"), "actor:\n{}", actor.output());
    actor.signal(libc::SIGTERM);
    actor.wait_exit(Duration::from_secs(30));
}

/// Issue 38 item 5: actor a1's login with `--id a2` got its join through (a query, which the
/// access control lets every actor ask) while the router dropped its liveliness token and
/// rollouts; the learner counted a2 as a member, so every block waited `block_timeout_s`
/// for it ("block completed without [\"a2\"]"). Membership now follows the liveliness
/// token: the forged a2 joins and is never waited for, while a1 trains.
#[test]
fn an_actor_joining_under_another_id_never_becomes_a_member() {
    let r = Secured::start_with(&["--actor", "a1", "--actor", "a2"]);
    let cache = r.dir.path().join("small.lmdb");
    build_small_cache(&cache);
    let extra =
        format!("mode = \"client\"\nconnect = [\"{}\"]\nzenoh_config = \"{}\"", r.endpoint(), r.certs.join("learner.json5").display());
    let cfg = small_config(r.dir.path(), &cache, "", &extra);
    // Blocks that wait for a member would each take block_timeout_s (60 s, above the test's
    // patience for three blocks).
    let text = std::fs::read_to_string(&cfg).expect("config").replace("listen = [\"\"]", "listen = []").replace("blocks = 6", "blocks = 3");
    std::fs::write(&cfg, text).expect("config");
    let run = r.dir.path().join("run");
    let mut lc = Command::new(bin("essg-learner"));
    lc.arg("--config").arg(&cfg).arg("--run-dir").arg(&run);
    let mut learner = Proc::spawn("learner", lc, r.dir.path());
    let actor = |id: &str, login: &str, name: &str| {
        let mut c = Command::new(bin("essg-actor"));
        c.args(["--mode", "client", "--connect", &r.endpoint(), "--run-id", "e2e", "--id", id, "--envs", "8", "--zenoh-config"])
            .arg(r.certs.join(format!("{login}.json5")))
            .arg("--cache")
            .arg(&cache);
        Proc::spawn(name, c, r.dir.path())
    };
    // The forged one first: it joins before the real member exists.
    let mut forged = actor("a2", "actor-a1", "forged");
    learner.wait_for("actor a2 on", Duration::from_secs(60));
    let mut own = actor("a1", "actor-a1", "own");
    let st = learner.wait_exit(Duration::from_secs(150));
    let out = learner.output();
    assert!(st.success(), "the learner failed ({st}):\n{out}\nforged:\n{}\nown:\n{}", forged.output(), own.output());
    assert!(out.contains("it counts once its liveliness token arrives"), "the forged join was not reported:\n{out}");
    assert!(!out.contains("block completed without"), "a block waited for the forged member:\n{out}");
    assert!(!out.contains("actor a2 is alive"), "the forged member became alive:\n{out}");
    let (_, rows) = essg_tests::metrics(&run);
    assert_eq!(rows.len(), 3, "metrics.csv rows:\n{out}");
    for p in [&mut forged, &mut own] {
        p.signal(libc::SIGTERM);
        p.wait_exit(Duration::from_secs(30));
    }
}

/// Issue 38 item 4: in client mode the actor printed "connecting to ..." and nothing else,
/// with no router at all and with a wrong password at the secured router; `--wait-timeout`
/// applied only once the session was open. Now the wait says what it waits for and gives up
/// at `--wait-timeout`.
#[test]
fn a_client_actor_that_no_router_takes_says_so_and_gives_up_at_its_wait_timeout() {
    let r = Secured::start();
    let dir = tempfile::tempdir().expect("tempdir");
    let cache = dir.path().join("small.lmdb");
    build_small_cache(&cache);
    // A wrong password for the actor's user: the router refuses the session.
    let good = std::fs::read_to_string(r.certs.join("actor.json5")).expect("actor config");
    let pw = password(&r.certs, "actor");
    assert!(good.contains(&pw), "the rendered actor config holds its password");
    let wrong = dir.path().join("wrong.json5");
    std::fs::write(&wrong, good.replace(&pw, "not-the-password")).expect("config");
    let nobody = format!("tcp/127.0.0.1:{}", essg_tests::free_port());
    for (name, endpoint, zcfg) in [("no-router", nobody, None), ("wrong-password", r.endpoint(), Some(wrong))] {
        let mut c = Command::new(bin("essg-actor"));
        c.args(["--mode", "client", "--connect", &endpoint, "--run-id", "e2e", "--id", "w1", "--envs", "2", "--wait-timeout", "12"])
            .arg("--cache")
            .arg(&cache);
        if let Some(z) = &zcfg {
            c.arg("--zenoh-config").arg(z);
        }
        let t0 = Instant::now();
        let mut p = Proc::spawn(name, c, dir.path());
        let st = p.wait_exit(Duration::from_secs(60));
        let out = p.output();
        assert!(!st.success(), "{name}: the actor should give up:\n{out}");
        assert!(t0.elapsed() < Duration::from_secs(40), "{name}: gave up after {:?}:\n{out}", t0.elapsed());
        assert!(
            out.contains("still connecting after") && out.contains("no router has taken the session"),
            "{name}: no wait message:\n{out}"
        );
        assert!(out.contains("gave up connecting after") && out.contains("wrong user or password"), "{name}: no timeout error:\n{out}");
    }
}
