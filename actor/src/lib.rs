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
use essg_net::rollout::{Actor, ChunkHeader};
use essg_net::{params, visual_needs, PolicyNet};
use essg_proto::keys::{ActorId, Keys, RunId};
use essg_proto::signal::{on_stop, stop_flag};
use essg_proto::transport::{open_session, ConnectArgs, OpenWait, TransportConfig};
use essg_proto::wire::{self, ActorSpec, JoinReply, JoinRequest, MsgKind, Weights};
use essg_sim::cache::Cache;
use essg_sim::env::{World, MAX_ENVS};
use essg_sim::plan::EgoWorld;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};
use tch::{nn, Device};
use zenoh::Wait;

#[derive(Parser, Debug, Clone)]
#[command(
    name = "essg-actor",
    version,
    about = "Steps a batch of cached ESSG environments with the learner's latest policy and publishes rollout chunks over Zenoh"
)]
pub struct ActorArgs {
    /// Environments stepped in one batch.
    #[arg(long, default_value_t = 16)]
    pub envs: usize,
    /// Connection flags: --connect (required) names the learner or a router.
    #[command(flatten)]
    pub transport: ConnectArgs,
    /// Run id: the actor only talks to the learner of this run.
    #[arg(long, default_value = "essg")]
    pub run_id: RunId,
    /// Actor id (default: host name and process id).
    #[arg(long)]
    pub id: Option<ActorId>,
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
    /// (at the start, counting a client's wait for its router, or after the learner went
    /// away); 0: wait until SIGTERM.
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

/// What the actor builds once it has joined.
struct Joined {
    spec: ActorSpec,
    instance: u64,
    cache: Cache,
    _world: Arc<EgoWorld>,
    vs: nn::VarStore,
    net: PolicyNet,
    actor: Actor,
}

fn seed_of(base: u64, id: &str) -> u64 {
    let h = blake3::hash(id.as_bytes());
    base ^ u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

fn build(spec: &ActorSpec, cache_path: &Path, envs: usize, id: &ActorId, instance: u64) -> Result<Joined> {
    let cache = Cache::open(cache_path)?;
    let world = EgoWorld::new(World::new(&cache, spec.env.clone())?)?;
    let names = essg_sim::sources::parse_scene_list(&spec.train_scenes).map_err(anyhow::Error::msg)?;
    let pool = names
        .iter()
        .map(|n| world.scene_index(n).with_context(|| format!("train scene {n} is not in {}", cache_path.display())))
        .collect::<Result<Vec<_>>>()?;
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

/// What the actor's loop reacts to: everything the Zenoh callbacks and the signal handler
/// hand over, and nothing else (timers are the loop's own deadlines). The join reply is the
/// large variant; it comes once per join, so it is not boxed.
#[allow(clippy::large_enum_variant)]
enum Event {
    /// The learner's liveliness token appeared (`true`, every appearance means a join) or
    /// went away (`false`).
    Learner(bool),
    /// A weights broadcast: the newest replaces any that was not applied yet.
    Weights(Vec<u8>),
    /// The latest-weights queryable's answer after a join: kept only when no broadcast came.
    LatestWeights(Vec<u8>),
    /// An answer to join attempt `n` (decoded, or why it could not be).
    JoinReply(u64, Result<JoinReply, String>),
    /// Join attempt `n` is over (every answer delivered, or its timeout passed).
    JoinDone(u64),
    /// SIGTERM or SIGINT.
    Stop,
}

/// Sends `JoinDone(n)` when the query's callback is dropped, which Zenoh does once the
/// query is finished.
struct OnDrop(mpsc::Sender<Event>, u64);

impl Drop for OnDrop {
    fn drop(&mut self) {
        let _ = self.0.send(Event::JoinDone(self.1));
    }
}

/// A join attempt in flight: its number, and whether it carries the cache hash after a
/// first attempt without it (the actor was given no `--cache` and learnt the path then).
struct Joining {
    n: u64,
    built: Option<Joined>,
}

/// The actor's state between events.
struct Loop<'a> {
    a: &'a ActorArgs,
    id: ActorId,
    keys: Keys,
    session: &'a zenoh::Session,
    tx: mpsc::Sender<Event>,
    limit: u64,
    connect: Vec<String>,
    learner_up: bool,
    /// A learner appeared and has not been joined yet.
    must_join: bool,
    joining: Option<Joining>,
    attempts: u64,
    retry_at: Instant,
    joined: Option<Joined>,
    weights: Option<Vec<u8>>,
    version: Option<u64>,
    stage: u8,
    synchronous: bool,
    last_chunk_version: Option<u64>,
    seq: u64,
    published: u64,
    waiting_since: Instant,
    logged_wait: Option<Instant>,
    stop: bool,
}

impl Loop<'_> {
    fn handle(&mut self, ev: Event) -> Result<()> {
        match ev {
            Event::Learner(true) => {
                self.learner_up = true;
                self.must_join = true;
                self.joining = None;
                self.retry_at = Instant::now();
            }
            Event::Learner(false) => {
                self.learner_up = false;
                self.waiting_since = Instant::now();
            }
            Event::Weights(b) => self.weights = Some(b),
            Event::LatestWeights(b) => {
                if self.weights.is_none() {
                    self.weights = Some(b);
                }
            }
            Event::JoinReply(n, r) if self.joining.as_ref().is_some_and(|j| j.n == n) => match r {
                Ok(reply) if reply.run == self.a.run_id.as_str() => self.on_join_reply(reply)?,
                Ok(_) => {}
                Err(e) => tracing::warn!("join query: {e}"),
            },
            Event::JoinDone(n) if self.joining.as_ref().is_some_and(|j| j.n == n) => {
                // No learner answered attempt n: ask again shortly.
                self.joining = None;
                self.retry_at = Instant::now() + Duration::from_millis(200);
            }
            Event::JoinReply(..) | Event::JoinDone(_) => {}
            Event::Stop => self.stop = true,
        }
        Ok(())
    }

    /// Sends join attempt `n`; its answers and its end come back as events.
    fn send_join(&mut self, hash: String, built: Option<Joined>) -> Result<()> {
        self.attempts += 1;
        let n = self.attempts;
        let req = JoinRequest {
            run: self.a.run_id.to_string(),
            actor: self.id.clone(),
            host: host_name(),
            envs: self.a.envs as u32,
            cache_hash: hash,
        };
        let (tx, done, limit) = (self.tx.clone(), OnDrop(self.tx.clone(), n), self.limit);
        self.session
            .get(self.keys.join())
            .payload(wire::encode(MsgKind::JoinRequest, &req, false))
            .timeout(Duration::from_secs(3))
            .callback(move |reply| {
                let _keep = &done;
                let r = match reply.result() {
                    Ok(sample) => wire::decode::<JoinReply>(MsgKind::JoinReply, &sample.payload().to_bytes(), limit)
                        .map_err(|e| format!("join reply: {e}")),
                    Err(e) => Err(format!("answered with an error: {:?}", e.payload().try_to_string())),
                };
                let _ = tx.send(Event::JoinReply(n, r));
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("join query: {e}"))?;
        self.joining = Some(Joining { n, built });
        Ok(())
    }

    fn on_join_reply(&mut self, reply: JoinReply) -> Result<()> {
        let run = &self.a.run_id;
        let spec = reply.accepted.map_err(|r| anyhow::anyhow!("the learner of run {run} refused this actor: {r}"))?;
        let built = self.joining.take().and_then(|j| j.built);
        match (built, &mut self.joined) {
            // The second answer, now with the hash: the envs built from the first are used.
            (Some(j), _) => self.joined = Some(j),
            (None, Some(j)) if j.spec == spec => {}
            (None, _) => {
                let path = self.a.cache.clone().unwrap_or_else(|| PathBuf::from(&spec.cache));
                let j = build(&spec, &path, self.a.envs, &self.id, reply.learner_instance)?;
                if self.a.cache.is_none() && spec.encoding == wire::Encoding::Compact {
                    // The hash was not known when asking: ask again with it.
                    let hash = j.cache.meta.content_hash.clone();
                    return self.send_join(hash, Some(j));
                }
                self.joined = Some(j);
            }
        }
        let j = self.joined.as_mut().expect("joined above");
        j.instance = reply.learner_instance;
        self.must_join = false;
        self.version = None;
        self.last_chunk_version = None;
        eprintln!("essg-actor {}: joined run {run} ({} envs, learner instance {:x})", self.id, self.a.envs, reply.learner_instance);
        // The latest weights at once, without waiting for the next broadcast.
        let tx = self.tx.clone();
        self.session
            .get(self.keys.weights_latest())
            .timeout(Duration::from_secs(10))
            .callback(move |r| {
                if let Ok(s) = r.result() {
                    let _ = tx.send(Event::LatestWeights(s.payload().to_bytes().into_owned()));
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("latest-weights query: {e}"))?;
        Ok(())
    }

    /// Timers: the wait timeout, the waiting message, a join (re)try. Returns how long the
    /// loop may sleep before the next one is due.
    fn timers(&mut self) -> Result<Duration> {
        let now = Instant::now();
        if self.learner_up {
            self.waiting_since = now;
        } else {
            let run = &self.a.run_id;
            if self.a.wait_timeout > 0 && now.duration_since(self.waiting_since) > Duration::from_secs(self.a.wait_timeout) {
                bail!(
                    "no learner of run {run} answered within --wait-timeout {} s at {:?}: {}",
                    self.a.wait_timeout,
                    self.connect,
                    link_state(self.session, run)
                );
            }
            if self.logged_wait.is_none_or(|t| now.duration_since(t) > Duration::from_secs(10)) {
                eprintln!(
                    "essg-actor {}: waiting for the learner of run {run} at {:?}: {}",
                    self.id,
                    self.connect,
                    link_state(self.session, run)
                );
                self.logged_wait = Some(now);
            }
        }
        if self.learner_up && self.must_join && self.joining.is_none() && now >= self.retry_at {
            let hash = match (&self.joined, &self.a.cache) {
                (Some(j), _) => j.cache.meta.content_hash.clone(),
                (None, Some(p)) => Cache::open(p)?.meta.content_hash.clone(),
                (None, None) => String::new(),
            };
            self.send_join(hash, None)?;
        }
        let mut next = Duration::from_secs(1);
        if !self.learner_up {
            next = next.min(Duration::from_secs(10).saturating_sub(self.logged_wait.map(|t| t.elapsed()).unwrap_or_default()));
            if self.a.wait_timeout > 0 {
                next = next
                    .min(Duration::from_secs(self.a.wait_timeout).saturating_sub(self.waiting_since.elapsed()) + Duration::from_millis(10));
            }
        } else if self.must_join && self.joining.is_none() {
            next = next.min(self.retry_at.saturating_duration_since(now));
        }
        Ok(next.max(Duration::from_millis(1)))
    }

    /// Applies the newest weights it holds, between chunks, with their stage and mode.
    fn apply_weights(&mut self) -> Result<()> {
        let (Some(j), Some(bytes)) = (self.joined.as_mut(), self.weights.take()) else { return Ok(()) };
        match decode_weights(&bytes, self.limit, &self.a.run_id) {
            Ok(w) if w.learner_instance != j.instance => tracing::debug!("weights of another learner instance ignored"),
            Ok(w) if self.version.is_some_and(|v| w.version <= v) => {}
            Ok(w) => {
                params::import(&j.vs, &w.tensors).map_err(|e| anyhow::anyhow!("weights version {}: {e}", w.version))?;
                self.version = Some(w.version);
                self.stage = w.stage;
                self.synchronous = w.synchronous;
            }
            Err(e) => eprintln!("essg-actor {}: refused a weights message: {e}", self.id),
        }
        Ok(())
    }

    /// Whether a chunk is due: joined, holding weights, and (synchronous mode) a version
    /// that has no chunk yet.
    fn chunk_due(&self) -> Option<u64> {
        let v = self.version?;
        (self.joined.is_some() && !self.must_join && !(self.synchronous && self.last_chunk_version == Some(v))).then_some(v)
    }

    /// Steps one chunk and publishes it. Events that arrive meanwhile go to `deferred`,
    /// except (asynchronous mode) newer weights of the same stage, swapped in between steps
    /// (the chunk carries its oldest version, so its lag is never understated).
    fn make_chunk(
        &mut self,
        v: u64,
        rx: &mpsc::Receiver<Event>,
        deferred: &mut VecDeque<Event>,
        publisher: &zenoh::pubsub::Publisher<'_>,
    ) -> Result<()> {
        let t0 = Instant::now();
        let (synchronous, stage, limit) = (self.synchronous, self.stage, self.limit);
        let (run, id) = (&self.a.run_id, &self.id);
        let (mut swapped, mut swap_err) = (Some(v), None);
        let mut held = self.weights.take();
        let Joined { actor, net, cache, vs, spec, instance, .. } = self.joined.as_mut().expect("a chunk is due only when joined");
        let mut between = || {
            while let Ok(ev) = rx.try_recv() {
                match ev {
                    Event::Weights(b) => held = Some(b),
                    other => deferred.push_back(other),
                }
            }
            if synchronous || swap_err.is_some() {
                return;
            }
            let Some(bytes) = held.take() else { return };
            match decode_weights(&bytes, limit, run) {
                Ok(w) if w.learner_instance == *instance && w.stage == stage && swapped.is_some_and(|s| w.version > s) => {
                    match params::import(vs, &w.tensors) {
                        Ok(()) => swapped = Some(w.version),
                        Err(e) => swap_err = Some(format!("weights version {}: {e}", w.version)),
                    }
                }
                // Another stage or learner: left for the chunk boundary.
                Ok(_) => held = Some(bytes),
                Err(e) => eprintln!("essg-actor {id}: refused a weights message: {e}"),
            }
        };
        let blk = actor.collect_with(net, cache, spec.rollout as usize, stage, &mut between).map_err(anyhow::Error::msg)?;
        if let Some(e) = swap_err {
            bail!(e);
        }
        // Weights that came in but were not swapped in wait for the boundary.
        if self.weights.is_none() {
            self.weights = held;
        }
        self.version = swapped;
        let j = self.joined.as_ref().expect("joined");
        let rate = (blk.t * blk.b) as f32 / t0.elapsed().as_secs_f32().max(1e-6);
        let header = ChunkHeader { run, actor: id, seq: self.seq, learner_instance: j.instance, policy_version: v };
        let chunk = blk.to_chunk(&header, j.spec.encoding, &j.cache, j.actor.needs(), rate).map_err(anyhow::Error::msg)?;
        let bytes = wire::encode(MsgKind::Chunk, &chunk, true);
        if bytes.len() as u64 > limit {
            bail!("a chunk of {} bytes exceeds the message limit of {limit} bytes: use fewer --envs", bytes.len());
        }
        publisher.put(bytes).wait().map_err(|e| anyhow::anyhow!("publishing a chunk: {e}"))?;
        self.seq += 1;
        self.published += 1;
        self.last_chunk_version = Some(v);
        tracing::info!(target: "essg_actor", "chunk {} of policy {v}: {} transitions, {rate:.0} steps/s", self.seq, blk.t * blk.b);
        Ok(())
    }
}

pub fn run(a: ActorArgs) -> Result<()> {
    let id = a.id.clone().map(Ok).unwrap_or_else(|| ActorId::new(format!("{}-{}", host_name(), std::process::id())))?;
    let keys = Keys::new(&a.run_id);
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
    tcfg.validate("--connect")?;
    let limit = tcfg.max_message_bytes();
    let stop = stop_flag();
    eprintln!("essg-actor {id}: connecting to {:?} (run {})", tcfg.connect, a.run_id);
    // --wait-timeout counts from here: the session's opening (a client waits in it for its
    // router) and then the learner's answer share it.
    let started = Instant::now();
    let Some(session) =
        open_session(&tcfg, &stop, &OpenWait::within(&format!("essg-actor {id}"), a.wait_timeout)).map_err(anyhow::Error::msg)?
    else {
        eprintln!("essg-actor {id}: stopped before connecting");
        return Ok(());
    };
    let zerr = |what: &str| {
        let w = what.to_string();
        move |e: zenoh::Error| anyhow::anyhow!("{w}: {e}")
    };
    let (tx, rx) = mpsc::channel::<Event>();
    let t = tx.clone();
    on_stop(move || {
        let _ = t.send(Event::Stop);
    });
    let _token = session.liveliness().declare_token(keys.actor_alive(&id)).wait().map_err(zerr("liveliness token"))?;
    let t = tx.clone();
    let _learner_sub = session
        .liveliness()
        .declare_subscriber(keys.learner_alive())
        .history(true)
        .callback(move |s| {
            let _ = t.send(Event::Learner(s.kind() == zenoh::sample::SampleKind::Put));
        })
        .wait()
        .map_err(zerr("learner liveliness subscriber"))?;
    let t = tx.clone();
    let _weights_sub = session
        .declare_subscriber(keys.weights())
        .callback(move |s| {
            let _ = t.send(Event::Weights(s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(zerr("weights subscriber"))?;
    let publisher = session
        .declare_publisher(keys.rollout(&id))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(zerr("rollout publisher"))?;

    let now = Instant::now();
    let mut l = Loop {
        a: &a,
        id: id.clone(),
        keys,
        session: &session,
        tx,
        limit,
        connect: tcfg.connect.clone(),
        learner_up: false,
        must_join: false,
        joining: None,
        attempts: 0,
        retry_at: now,
        joined: None,
        weights: None,
        version: None,
        stage: 0,
        synchronous: true,
        last_chunk_version: None,
        seq: 0,
        published: 0,
        waiting_since: started,
        logged_wait: None,
        // A signal that came already reaches the loop as `Stop` too (`on_stop` calls at once).
        stop: false,
    };
    let mut deferred: VecDeque<Event> = VecDeque::new();
    while !l.stop {
        // Every event that is there, then the timers, then a chunk if one is due; the loop
        // sleeps only when there is nothing to do, until the next event or deadline.
        while let Some(ev) = deferred.pop_front().or_else(|| rx.try_recv().ok()) {
            l.handle(ev)?;
        }
        if l.stop {
            break;
        }
        let sleep = l.timers()?;
        l.apply_weights()?;
        if let Some(v) = l.chunk_due() {
            l.make_chunk(v, &rx, &mut deferred, &publisher)?;
            if a.max_chunks > 0 && l.published >= a.max_chunks {
                break;
            }
            continue;
        }
        match rx.recv_timeout(sleep) {
            Ok(ev) => l.handle(ev)?,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("the actor's event channel closed"),
        }
    }
    eprintln!("essg-actor {id}: stopping after {} chunks", l.published);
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
