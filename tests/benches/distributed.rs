//! Benchmarks of the distributed mode on loopback. Prints `name: value unit` lines:
//! - wire bytes per transition of real chunks, compact and full encodings, at 32 px (the
//!   `small` cache) and 224 px (the paper's image size);
//! - rollout ingest at the learner (transitions/s accepted: received, decoded, validated,
//!   queued) with 1, 2 and 4 publisher processes sending real pre-encoded chunks;
//! - weights broadcast latency (learner put to a subscriber process holding the decoded
//!   weights in its own network) for the `small` and `paper` presets, median of 15;
//! - end-to-end env steps/s of training with one distributed actor (synchronous and
//!   asynchronous) against the in-process actor on the same config, as ratios (medians
//!   over the blocks after the first; the quickstart config, 16 envs).
//!
//! This bench re-runs itself as the publisher and subscriber processes (ESSG_BENCH_CHILD).
//! Run: `cargo bench -p essg-tests --bench distributed` (after building the workspace).

use essg_learner::config::{ActorsMode, RunConfig};
use essg_learner::remote::Remote;
use essg_net::rollout::{Actor, ChunkHeader};
use essg_net::{params, visual_needs, NetConfig, PolicyNet};
use essg_proto::keys::{ActorId, Keys};
use essg_proto::transport::TransportConfig;
use essg_proto::wire::{self, Chunk, Encoding, JoinRequest, MsgKind, Weights};
use essg_sim::actions::ActionSpace;
use essg_sim::cache::{build_cache, Cache, CacheParams};
use essg_sim::env::{EnvConfig, World};
use essg_sim::plan::EgoWorld;
use essg_tests::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tch::{nn, Device};
use zenoh::Wait;

const RUN: &str = "bench";

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn work_dir() -> PathBuf {
    let d = std::env::var("CARGO_TARGET_TMPDIR").map(PathBuf::from).unwrap_or_else(|_| std::env::temp_dir()).join("essg-bench-distributed");
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cache_at(size: u32, scenes: usize) -> PathBuf {
    let p = work_dir().join(format!("cache-{size}px.lmdb"));
    if !p.exists() {
        let mut params = CacheParams::small();
        params.image_size = size;
        build_cache(&p, &essg_sim::sources::procedural(&Default::default(), scenes, 0), &params, &|_| {}).unwrap();
    }
    p
}

/// The 32 px cache, opened once (LMDB refuses a second open in one process).
fn cache32() -> &'static Cache {
    static C: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    C.get_or_init(|| Cache::open(&cache_at(32, 2)).unwrap())
}

/// A real chunk: 16 envs x 60 steps of the `small` network on `cache`.
fn real_chunk(cache: &Cache, enc: Encoding) -> Chunk {
    let world = EgoWorld::new(World::new(cache, EnvConfig { action_space: ActionSpace::Sh16, ..EnvConfig::default() }).unwrap()).unwrap();
    let cfg = NetConfig::small();
    let vs = nn::VarStore::new(Device::Cpu);
    let net = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Sh16, 0);
    let needs = visual_needs(&cfg, cache);
    let pool: Vec<usize> = (0..cache.scenes.len()).collect();
    let mut actor = Actor::new(&world, pool, 16, 1, &net, needs);
    let blk = actor.collect(&net, cache, 60, 4).unwrap();
    let x: ActorId = "x".parse().unwrap();
    let h = ChunkHeader { run: RUN, actor: &x, seq: 0, learner_instance: 0, policy_version: 0 };
    blk.to_chunk(&h, enc, cache, needs, 0.0).unwrap()
}

fn client(ep: &str) -> zenoh::Session {
    let tc = TransportConfig { mode: "client".into(), connect: vec![ep.into()], ..Default::default() };
    essg_proto::transport::open_session(&tc, &Arc::new(AtomicBool::new(false)), &essg_proto::transport::OpenWait::patient("bench client"))
        .unwrap()
        .unwrap()
}

/// Child: joins, then publishes `n` copies of the chunk in `file` with its own id and seq.
fn flood_child(ep: &str, id: &str, file: &Path, n: u64) {
    let id: ActorId = id.parse().unwrap();
    let template: Chunk = wire::decode(MsgKind::Chunk, &std::fs::read(file).unwrap(), 1 << 30).unwrap();
    let cache = cache32();
    let s = client(ep);
    let keys = Keys::new(&RUN.parse::<essg_proto::keys::RunId>().unwrap());
    let _tok = s.liveliness().declare_token(keys.actor_alive(&id)).wait().unwrap();
    let req = JoinRequest {
        run: RUN.into(),
        actor: id.clone(),
        host: "bench".into(),
        envs: template.b,
        cache_hash: cache.meta.content_hash.clone(),
    };
    let instance = loop {
        let r = s.get(keys.join()).payload(wire::encode(MsgKind::JoinRequest, &req, false)).timeout(Duration::from_secs(2)).wait().unwrap();
        if let Ok(reply) = r.recv() {
            let jr: wire::JoinReply = wire::decode(MsgKind::JoinReply, &reply.result().unwrap().payload().to_bytes(), 1 << 20).unwrap();
            jr.accepted.unwrap();
            break jr.learner_instance;
        }
    };
    let msgs: Vec<Vec<u8>> = (0..n)
        .map(|seq| {
            let c = Chunk { actor: id.clone(), seq, learner_instance: instance, ..template.clone() };
            wire::encode(MsgKind::Chunk, &c, true)
        })
        .collect();
    let p = s.declare_publisher(keys.rollout(&id)).congestion_control(zenoh::qos::CongestionControl::Block).wait().unwrap();
    for m in msgs {
        p.put(m).wait().unwrap();
    }
    std::thread::sleep(Duration::from_secs(2));
}

/// Child: receives weights, loads them into its own network, acknowledges the version.
fn weights_child(ep: &str, preset: &str) {
    let s = client(ep);
    let keys = Keys::new(&RUN.parse::<essg_proto::keys::RunId>().unwrap());
    let cfg = NetConfig::preset(preset).unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = PolicyNet::new(&vs.root(), &cfg, ActionSpace::Mh, 0);
    let ack = s.declare_publisher("bench/ack").wait().unwrap();
    let sub = s.declare_subscriber(keys.weights()).wait().unwrap();
    let _ = ack.put(u64::MAX.to_le_bytes().to_vec()).wait();
    while let Ok(sample) = sub.recv() {
        let w: Weights = wire::decode(MsgKind::Weights, &sample.payload().to_bytes(), 1 << 31).unwrap();
        w.validate(RUN).unwrap();
        params::import(&vs, &w.tensors).unwrap();
        ack.put(w.version.to_le_bytes().to_vec()).wait().unwrap();
        if w.version == u64::MAX - 1 {
            break;
        }
    }
}

fn self_cmd(args: &[&str]) -> Command {
    let mut c = Command::new(std::env::current_exe().unwrap());
    c.env("ESSG_BENCH_CHILD", args.join("\u{1f}"));
    c
}

fn remote_config(cache: &Path, port: u16, preset: &str, space: ActionSpace) -> RunConfig {
    let mut cfg = RunConfig { preset: preset.into(), ..Default::default() };
    cfg.data.cache = cache.to_path_buf();
    cfg.data.train_scenes = "Proc0000,Proc0001".into();
    cfg.data.eval_scenes = "Proc0001".into();
    cfg.env.action_space = space;
    cfg.train.rollout = 60;
    cfg.distributed.actors = ActorsMode::Remote;
    cfg.distributed.run_id = RUN.parse().unwrap();
    cfg.distributed.synchronous = false;
    cfg.distributed.max_policy_lag = u64::MAX;
    cfg.distributed.transport.listen = vec![format!("tcp/127.0.0.1:{port}")];
    cfg
}

fn ingest(chunk_file: &Path, chunk: &Chunk, procs: usize) -> f64 {
    let cache_p = cache_at(32, 2);
    let cache = cache32();
    let port = free_port();
    let cfg = remote_config(&cache_p, port, "small", ActionSpace::Sh16);
    let nc = cfg.net();
    let r =
        Remote::start(&cfg, cache, nc.core_layers, nc.core_hidden, &work_dir(), Device::Cpu, &Arc::new(AtomicBool::new(false))).unwrap();
    let per = 150u64;
    let ep = format!("tcp/127.0.0.1:{port}");
    let dir = work_dir();
    let kids: Vec<Proc> = (0..procs)
        .map(|i| {
            let id = format!("flood{i}");
            Proc::spawn(&id, self_cmd(&["flood", &ep, &id, chunk_file.to_str().unwrap(), &per.to_string()]), &dir)
        })
        .collect();
    let total = per * procs as u64;
    let mut t0 = None;
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let st = r.status().unwrap();
        if t0.is_none() && st.chunks_accepted > 0 {
            t0 = Some((Instant::now(), st.chunks_accepted));
        }
        if st.chunks_accepted >= total {
            break;
        }
        assert!(Instant::now() < deadline, "ingest stalled: {st:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
    let (start, first) = t0.unwrap();
    let secs = start.elapsed().as_secs_f64();
    let st = r.status().unwrap();
    assert!(st.dropped.is_empty(), "chunks dropped: {:?}", st.dropped);
    drop(kids);
    r.shutdown().unwrap();
    (total - first) as f64 * chunk.transitions() as f64 / secs
}

fn broadcast(preset: &str) -> (f64, f64) {
    let cache_p = cache_at(32, 2);
    let cache = cache32();
    let port = free_port();
    let cfg = remote_config(&cache_p, port, preset, ActionSpace::Mh);
    let nc = cfg.net();
    let r =
        Remote::start(&cfg, cache, nc.core_layers, nc.core_hidden, &work_dir(), Device::Cpu, &Arc::new(AtomicBool::new(false))).unwrap();
    let ep = format!("tcp/127.0.0.1:{port}");
    let acks = client(&ep);
    let sub = acks.declare_subscriber("bench/ack").wait().unwrap();
    let _kid = Proc::spawn(&format!("weights-{preset}"), self_cmd(&["weights", &ep, preset]), &work_dir());
    // The child says it is subscribed.
    loop {
        let s = sub.recv_timeout(Duration::from_secs(120)).unwrap().expect("the subscriber process starts");
        if u64::from_le_bytes(s.payload().to_bytes()[..8].try_into().unwrap()) == u64::MAX {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = PolicyNet::new(&vs.root(), &nc, ActionSpace::Mh, 0);
    let mut lat = Vec::new();
    let mut bytes = 0;
    for v in 0..15u64 {
        let t0 = Instant::now();
        bytes = r.publish_weights(&vs, v, 4, v, 0).unwrap();
        loop {
            let s = sub.recv_timeout(Duration::from_secs(60)).unwrap().expect("an acknowledgement");
            if u64::from_le_bytes(s.payload().to_bytes()[..8].try_into().unwrap()) == v {
                break;
            }
        }
        lat.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    r.publish_weights(&vs, u64::MAX - 1, 4, 0, 0).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    r.shutdown().unwrap();
    (median(lat), bytes as f64 / 1048576.0)
}

/// Median Block/steps_per_s of a quickstart-sized training run after its first block.
fn e2e(extra: &[&str]) -> f64 {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let run = work_dir().join(format!("e2e-{}", extra.join("_").replace(['/', ':', '.'], "-")));
    let _ = std::fs::remove_dir_all(&run);
    let port = free_port();
    let st = Command::new(bin("essg-learner"))
        .current_dir(&root)
        .args(["--config", "configs/small/sh16-procgen.toml", "--blocks", "6", "--listen", &format!("tcp/127.0.0.1:{port}")])
        .arg("--run-dir")
        .arg(&run)
        .args(extra)
        .output()
        .unwrap();
    assert!(st.status.success(), "learner failed: {}", String::from_utf8_lossy(&st.stderr));
    let (h, rows) = metrics(&run);
    let c = h.iter().position(|x| x == "Block/steps_per_s").unwrap();
    median(rows[1..].iter().map(|r| r[c]).collect())
}

fn main() {
    if let Ok(child) = std::env::var("ESSG_BENCH_CHILD") {
        tch::set_num_threads(1);
        let a: Vec<&str> = child.split('\u{1f}').collect();
        match a[0] {
            "flood" => flood_child(a[1], a[2], Path::new(a[3]), a[4].parse().unwrap()),
            "weights" => weights_child(a[1], a[2]),
            other => panic!("unknown child {other}"),
        }
        return;
    }
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    tch::set_num_threads(1);
    let big = Cache::open(&cache_at(224, 1)).unwrap();
    for (size, cache) in [(32u32, cache32()), (224, &big)] {
        for enc in [Encoding::Compact, Encoding::Full] {
            let c = real_chunk(cache, enc);
            let b = wire::encode(MsgKind::Chunk, &c, true).len() as f64 / c.transitions() as f64;
            let name = if enc == Encoding::Compact { "compact" } else { "full" };
            println!("wire_bytes_per_transition_{name}_{size}px: {b:.0} B");
        }
    }
    let chunk = real_chunk(cache32(), Encoding::Compact);
    let file = work_dir().join("chunk.bin");
    std::fs::write(&file, wire::encode(MsgKind::Chunk, &chunk, true)).unwrap();
    for procs in [1, 2, 4] {
        let rates: Vec<f64> = (0..3).map(|_| ingest(&file, &chunk, procs)).collect();
        println!("ingest_transitions_per_s_{procs}_actors: {:.0} transitions/s", median(rates));
    }
    for preset in ["small", "paper"] {
        let (ms, mib) = broadcast(preset);
        println!("weights_bytes_{preset}: {mib:.1} MiB");
        println!("weights_broadcast_latency_{preset}: {ms:.1} ms");
    }
    let local = e2e(&["--actors", "local"]);
    let one = e2e(&["--spawn-actors", "1"]);
    // Asynchronous: the actor steps while the learner updates, so the learner gets one
    // core (with two libtorch threads on a core the actor also uses, OpenMP spins).
    let one_async = e2e(&["--spawn-actors", "1", "--sync-mode", "async", "--threads", "1"]);
    println!("e2e_env_steps_per_s_single_process: {local:.0} steps/s");
    println!("e2e_env_steps_per_s_distributed_1_actor_sync: {one:.0} steps/s");
    println!("e2e_env_steps_per_s_distributed_1_actor_async_learner_1_thread: {one_async:.0} steps/s");
    println!("e2e_distributed_sync_over_single_process: {:.2} ratio", one / local);
    println!("e2e_distributed_async_over_single_process: {:.2} ratio", one_async / local);
}
