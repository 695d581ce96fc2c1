//! essg-actor: a batch of cached environments stepped with the latest policy it holds,
//! publishing one rollout chunk per `rollout` steps over Zenoh.
//!
//! It announces itself with a liveliness token, joins the run (the learner checks its
//! cache's content hash and answers with the run's env and network settings), takes the
//! latest weights at once from the learner's queryable and then from every broadcast,
//! applying the curriculum stage that came with them. In synchronous mode it makes one
//! chunk per policy version and swaps weights between chunks; in asynchronous mode it keeps
//! stepping and swaps newer weights of the same stage in between steps. When the learner goes away it
//! keeps its envs and waits; when a learner comes back it joins again and carries on.
//! SIGTERM or SIGINT ends it cleanly between chunks.

use anyhow::{bail, Context, Result};
use clap::Parser;
use essg_sim::cache::Cache;
use essg_sim::env::{World, MAX_ENVS};
use essg_proto::keys::{check_id, Keys};
use essg_net::{visual_needs, params, PolicyNet};
use essg_net::rollout::{Actor, ChunkHeader};
use essg_proto::signal::stop_flag;
use essg_proto::transport::{open_session, ConnectArgs, TransportConfig};
use essg_proto::wire::{self, ActorSpec, JoinReply, JoinRequest, MsgKind, Weights};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use tch::{nn, Device};
use zenoh::Wait;

#[derive(Parser, Debug, Clone)]
#[command(name = "essg-actor", version, about = "Steps a batch of cached ESSG environments with the learner's latest policy and publishes rollout chunks over Zenoh")]
pub struct ActorArgs {
    /// Environments stepped in one batch.
    #[arg(long, default_value_t = 16)]
    pub envs: usize,
    /// Connection flags: --connect (required) names the learner or a router.
    #[command(flatten)]
    pub transport: ConnectArgs,
    /// Run id: the actor only talks to the learner of this run.
    #[arg(long, default_value = "essg")]
    pub run_id: String,
    /// Actor id (default: host name and process id).
    #[arg(long)]
    pub id: Option<String>,
    /// Cache file (default: the path the learner's config names).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// libtorch threads for inference (0: libtorch's default).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Stop after publishing this many chunks (0: run until SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub max_chunks: u64,
    /// Give up with an error when no learner of the run has answered for this many seconds
    /// (at the start, or after the learner went away); 0: wait until SIGTERM.
    #[arg(long, default_value_t = 0)]
    pub wait_timeout: u64,
}

/// Why no learner answers yet: nothing connected at the endpoints, or connected but no
/// learner of this run among the peers.
fn link_state(session: &zenoh::Session, run: &str) -> String {
    let peers = session.info().peers_zid().wait().count();
    let routers = session.info().routers_zid().wait().count();
    if peers + routers == 0 {
        "nothing is connected at the endpoint: no process listens there, or it refuses the connection".into()
    } else {
        format!("connected to {peers} peer(s) and {routers} router(s), but no learner of run {run} is alive there (check --run-id)")
    }
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").map(|s| s.trim().to_string()).unwrap_or_else(|_| "host".into())
}

/// Latest bytes a subscriber delivered, with a wake-up for the waiting loop.
#[derive(Default)]
struct Mailbox {
    latest: Mutex<Option<Vec<u8>>>,
    cv: Condvar,
}

impl Mailbox {
    fn put(&self, b: Vec<u8>) {
        *self.latest.lock().expect("mailbox lock") = Some(b);
        self.cv.notify_all();
    }
    /// Returns bytes taken too early, unless newer ones arrived meanwhile.
    fn put_back(&self, b: Vec<u8>) {
        let mut g = self.latest.lock().expect("mailbox lock");
        if g.is_none() {
            *g = Some(b);
        }
    }
    fn take(&self) -> Option<Vec<u8>> {
        self.latest.lock().expect("mailbox lock").take()
    }
    fn wait(&self, d: Duration) {
        let g = self.latest.lock().expect("mailbox lock");
        if g.is_none() {
            let _ = self.cv.wait_timeout(g, d);
        }
    }
}

/// What the actor builds once it has joined.
struct Joined {
    spec: ActorSpec,
    instance: u64,
    cache: Cache,
    _world: Arc<World>,
    vs: nn::VarStore,
    net: PolicyNet,
    actor: Actor,
}

fn seed_of(base: u64, id: &str) -> u64 {
    let h = blake3::hash(id.as_bytes());
    base ^ u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

fn build(spec: &ActorSpec, cache_path: &PathBuf, envs: usize, id: &str, instance: u64) -> Result<Joined> {
    let cache = Cache::open(cache_path)?;
    let world = World::new(&cache, spec.env.clone())?;
    let names = essg_sim::sources::parse_scene_list(&spec.train_scenes).map_err(anyhow::Error::msg)?;
    let pool = names.iter().map(|n| world.scene_index(n).with_context(|| format!("train scene {n} is not in {}", cache_path.display()))).collect::<Result<Vec<_>>>()?;
    let vs = nn::VarStore::new(Device::Cpu);
    let net = PolicyNet::new(&vs.root(), &spec.net, spec.env.action_space, cache.meta.feature_dim as i64);
    let needs = visual_needs(&spec.net, &cache);
    let actor = Actor::new(&world, pool, envs, seed_of(spec.seed, id), &net, needs);
    Ok(Joined { spec: spec.clone(), instance, cache, _world: world, vs, net, actor })
}

/// A weights message, decoded and checked against the run.
fn decode_weights(bytes: &[u8], limit: u64, run: &str) -> Result<Weights, wire::WireError> {
    let w: Weights = wire::decode(MsgKind::Weights, bytes, limit)?;
    w.validate(run)?;
    Ok(w)
}

/// Asks the learner to admit this actor; `Ok(None)` when no learner answered in time.
fn join(session: &zenoh::Session, keys: &Keys, req: &JoinRequest, limit: u64) -> Result<Option<JoinReply>> {
    let payload = wire::encode(MsgKind::JoinRequest, req, false);
    let replies = session.get(keys.join()).payload(payload).timeout(Duration::from_secs(3)).wait().map_err(|e| anyhow::anyhow!("join query: {e}"))?;
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => {
                let r: JoinReply = wire::decode(MsgKind::JoinReply, &sample.payload().to_bytes(), limit).map_err(|e| anyhow::anyhow!("join reply: {e}"))?;
                if r.run != req.run {
                    continue;
                }
                return Ok(Some(r));
            }
            Err(e) => tracing::warn!("join query answered with an error: {:?}", e.payload().try_to_string()),
        }
    }
    Ok(None)
}

pub fn run(a: ActorArgs) -> Result<()> {
    let id = a.id.clone().unwrap_or_else(|| format!("{}-{}", host_name(), std::process::id()));
    check_id("actor id", &id).map_err(anyhow::Error::msg)?;
    let keys = Keys::new(&a.run_id).map_err(anyhow::Error::msg)?;
    if a.envs == 0 || a.envs > MAX_ENVS {
        bail!("--envs {}: use 1 to {MAX_ENVS}", a.envs);
    }
    if a.threads > 0 {
        tch::set_num_threads(a.threads as i32);
    }
    if a.transport.connect.is_empty() {
        bail!("--connect: name the learner's or a router's endpoint, e.g. --connect tcp/10.0.0.2:7447");
    }
    if !a.transport.listen.is_empty() {
        bail!("--listen: an actor only connects (to the learner or a router)");
    }
    let mut tcfg = TransportConfig::default();
    a.transport.apply(&mut tcfg);
    tcfg.validate("--connect").map_err(|(k, r)| anyhow::anyhow!("{k}: {r}"))?;
    let limit = tcfg.max_message_bytes();
    let stop = stop_flag();
    eprintln!("essg-actor {id}: connecting to {:?} (run {})", tcfg.connect, a.run_id);
    let Some(session) = open_session(&tcfg, &stop).map_err(anyhow::Error::msg)? else {
        eprintln!("essg-actor {id}: stopped before connecting");
        return Ok(());
    };
    let zerr = |what: &str| { let w = what.to_string(); move |e: zenoh::Error| anyhow::anyhow!("{w}: {e}") };
    let _token = session.liveliness().declare_token(keys.actor_alive(&id)).wait().map_err(zerr("liveliness token"))?;

    // The learner's presence: every appearance bumps the epoch, so the actor joins again.
    let learner_up = Arc::new(AtomicBool::new(false));
    let learner_epoch = Arc::new(AtomicU64::new(0));
    let (up, ep) = (learner_up.clone(), learner_epoch.clone());
    let _learner_sub = session
        .liveliness()
        .declare_subscriber(keys.learner_alive())
        .history(true)
        .callback(move |s| match s.kind() {
            zenoh::sample::SampleKind::Put => {
                up.store(true, Ordering::SeqCst);
                ep.fetch_add(1, Ordering::SeqCst);
            }
            zenoh::sample::SampleKind::Delete => up.store(false, Ordering::SeqCst),
        })
        .wait()
        .map_err(zerr("learner liveliness subscriber"))?;
    let weights_box = Arc::new(Mailbox::default());
    let wb = weights_box.clone();
    let _weights_sub = session.declare_subscriber(keys.weights()).callback(move |s| wb.put(s.payload().to_bytes().into_owned())).wait().map_err(zerr("weights subscriber"))?;
    let publisher = session
        .declare_publisher(keys.rollout(&id))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(zerr("rollout publisher"))?;

    let cache_hint = a.cache.clone();
    let mut joined: Option<Joined> = None;
    let mut seen_epoch = 0u64;
    let (mut version, mut stage, mut synchronous) = (None::<u64>, 0u8, true);
    let mut last_chunk_version = None::<u64>;
    let (mut seq, mut published) = (0u64, 0u64);
    let mut logged_wait = Instant::now() - Duration::from_secs(60);
    let mut waiting_since = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        // No learner alive (not yet, or not any more) for longer than --wait-timeout: give up.
        if learner_up.load(Ordering::SeqCst) {
            waiting_since = Instant::now();
        } else if a.wait_timeout > 0 && waiting_since.elapsed() > Duration::from_secs(a.wait_timeout) {
            bail!("no learner of run {} answered within --wait-timeout {} s at {:?}: {}", a.run_id, a.wait_timeout, tcfg.connect, link_state(&session, &a.run_id));
        }
        // (Re)join after every appearance of a learner.
        let epoch = learner_epoch.load(Ordering::SeqCst);
        if epoch != seen_epoch || joined.is_none() {
            if !learner_up.load(Ordering::SeqCst) {
                if logged_wait.elapsed() > Duration::from_secs(10) {
                    eprintln!("essg-actor {id}: waiting for the learner of run {} at {:?}: {}", a.run_id, tcfg.connect, link_state(&session, &a.run_id));
                    logged_wait = Instant::now();
                }
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            let hash = match (&joined, &cache_hint) {
                (Some(j), _) => j.cache.meta.content_hash.clone(),
                (None, Some(p)) => Cache::open(p)?.meta.content_hash.clone(),
                (None, None) => String::new(),
            };
            let req = JoinRequest { run: a.run_id.clone(), actor: id.clone(), host: host_name(), envs: a.envs as u32, cache_hash: hash };
            let Some(reply) = join(&session, &keys, &req, limit)? else {
                std::thread::sleep(Duration::from_millis(200));
                continue;
            };
            let spec = reply.accepted.map_err(|r| anyhow::anyhow!("the learner of run {} refused this actor: {r}", a.run_id))?;
            let same = joined.as_ref().is_some_and(|j| j.spec == spec);
            if same {
                joined.as_mut().expect("joined").instance = reply.learner_instance;
            } else {
                let path = cache_hint.clone().unwrap_or_else(|| PathBuf::from(&spec.cache));
                let j = build(&spec, &path, a.envs, &id, reply.learner_instance)?;
                if cache_hint.is_none() && spec.encoding == wire::Encoding::Compact {
                    // The hash was not known when asking: ask again with it.
                    let req = JoinRequest { cache_hash: j.cache.meta.content_hash.clone(), ..req };
                    let Some(r2) = join(&session, &keys, &req, limit)? else { continue };
                    r2.accepted.map_err(|r| anyhow::anyhow!("the learner of run {} refused this actor: {r}", a.run_id))?;
                }
                joined = Some(j);
            }
            seen_epoch = epoch;
            version = None;
            last_chunk_version = None;
            eprintln!("essg-actor {id}: joined run {} ({} envs, learner instance {:x})", a.run_id, a.envs, reply.learner_instance);
            // The latest weights at once, without waiting for the next broadcast.
            if let Ok(replies) = session.get(keys.weights_latest()).timeout(Duration::from_secs(10)).wait() {
                while let Ok(r) = replies.recv() {
                    if let Ok(s) = r.result() {
                        if weights_box.latest.lock().expect("mailbox lock").is_none() {
                            weights_box.put(s.payload().to_bytes().into_owned());
                        }
                    }
                }
            }
        }
        let j = joined.as_mut().expect("joined above");
        // Swap in the newest weights (between chunks), with their stage and mode.
        if let Some(bytes) = weights_box.take() {
            match decode_weights(&bytes, limit, &a.run_id) {
                Ok(w) if w.learner_instance != j.instance => tracing::debug!("weights of another learner instance ignored"),
                Ok(w) if version.is_some_and(|v| w.version <= v) => {}
                Ok(w) => {
                    params::import(&j.vs, &w.tensors).map_err(|e| anyhow::anyhow!("weights version {}: {e}", w.version))?;
                    version = Some(w.version);
                    stage = w.stage;
                    synchronous = w.synchronous;
                }
                Err(e) => eprintln!("essg-actor {id}: refused a weights message: {e}"),
            }
        }
        let Some(v) = version else {
            weights_box.wait(Duration::from_millis(100));
            continue;
        };
        if synchronous && last_chunk_version == Some(v) {
            weights_box.wait(Duration::from_millis(100));
            continue;
        }
        let t0 = Instant::now();
        // Asynchronous mode: newer weights of the same stage are swapped in between steps
        // (the chunk carries its oldest version, so its lag is never understated).
        let (mut swapped, mut swap_err) = (version, None);
        let Joined { actor, net, cache, vs, spec, instance, .. } = j;
        let mut between = || {
            if synchronous || swap_err.is_some() {
                return;
            }
            let Some(bytes) = weights_box.take() else { return };
            match decode_weights(&bytes, limit, &a.run_id) {
                Ok(w) if w.learner_instance == *instance && w.stage == stage && swapped.is_some_and(|v| w.version > v) => {
                    match params::import(vs, &w.tensors) {
                        Ok(()) => swapped = Some(w.version),
                        Err(e) => swap_err = Some(format!("weights version {}: {e}", w.version)),
                    }
                }
                // Another stage or learner: left for the chunk boundary.
                Ok(_) => weights_box.put_back(bytes),
                Err(e) => eprintln!("essg-actor {id}: refused a weights message: {e}"),
            }
        };
        let blk = actor.collect_with(net, cache, spec.rollout as usize, stage, &mut between).map_err(anyhow::Error::msg)?;
        if let Some(e) = swap_err {
            bail!(e);
        }
        version = swapped;
        let rate = (blk.t * blk.b) as f32 / t0.elapsed().as_secs_f32().max(1e-6);
        let header = ChunkHeader { run: &a.run_id, actor: &id, seq, learner_instance: j.instance, policy_version: v };
        let chunk = blk.to_chunk(&header, j.spec.encoding, &j.cache, j.actor.needs(), rate).map_err(anyhow::Error::msg)?;
        let bytes = wire::encode(MsgKind::Chunk, &chunk, true);
        if bytes.len() as u64 > limit {
            bail!("a chunk of {} bytes exceeds the message limit of {limit} bytes: use fewer --envs", bytes.len());
        }
        publisher.put(bytes).wait().map_err(zerr("publishing a chunk"))?;
        seq += 1;
        published += 1;
        last_chunk_version = Some(v);
        tracing::info!(target: "essg_actor", "chunk {seq} of policy {v}: {} transitions, {rate:.0} steps/s", blk.t * blk.b);
        if a.max_chunks > 0 && published >= a.max_chunks {
            break;
        }
    }
    eprintln!("essg-actor {id}: stopping after {published} chunks");
    drop(publisher);
    session.close().wait().map_err(zerr("closing the session"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn cli_is_consistent() {
        use clap::CommandFactory;
        super::ActorArgs::command().debug_assert();
    }
}
