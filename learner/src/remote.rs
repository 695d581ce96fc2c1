//! Remote actors over Zenoh: the learner's side of the transport.
//!
//! One event loop owns the transport's state (actors, pending chunks, drop counts, the
//! latest weights). The Zenoh callbacks only turn what they get into an `Event` (a join,
//! latest-weights or status query, an actor's liveliness, a chunk's bytes), the signal
//! handler sends `Stop`, and the trainer sends its own (weights published, the next block
//! wanted, a look at the counts); the loop handles them in one `match`, decodes and
//! validates the chunks, answers the queries, and assembles blocks when the trainer asks:
//! synchronously (one policy version, every live actor's chunk, stragglers cut off after a
//! timeout) or asynchronously (bounded policy lag). It sleeps until the next event or the
//! next deadline of the block being assembled, never polls. Every chunk that is refused or
//! dropped is counted under its reason and logged.

use crate::config::{BelowMinActors, DistConfig, RunConfig};
use anyhow::{bail, Context, Result};
use essg_net::params;
use essg_net::rollout::Block;
use essg_proto::keys::{ActorId, Keys, RunId};
use essg_proto::transport::{open_session, OpenWait};
use essg_proto::wire::{self, ActorSpec, Chunk, ChunkLimits, Encoding, JoinReply, JoinRequest, MsgKind, Weights};
use essg_sim::actions::ActionSpace;
use essg_sim::cache::Cache;
use essg_sim::env::MAX_ENVS;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tch::{nn::VarStore, Device};
use zenoh::query::Query;
use zenoh::Wait;

/// One actor as the learner knows it.
#[derive(Clone, Debug, Serialize)]
pub struct ActorStatus {
    pub id: String,
    pub host: String,
    pub envs: u32,
    pub alive: bool,
    pub joined: bool,
    pub chunks: u64,
    pub transitions: u64,
    pub steps_per_s: f32,
    pub last_policy_version: Option<u64>,
    /// Policy lag of its last accepted chunk.
    pub lag: u64,
    pub last_seen_s: f64,
    #[serde(skip)]
    last_seq: Option<u64>,
    #[serde(skip)]
    seen: Option<Instant>,
}

/// The run status the `status` queryable answers with (JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Status {
    pub run: String,
    pub learner_instance: String,
    pub synchronous: bool,
    pub encoding: Encoding,
    pub block: u64,
    pub policy_version: u64,
    pub stage: u8,
    pub env_steps: u64,
    pub actors_alive: usize,
    pub actors: Vec<ActorStatus>,
    /// Policy lag of the last block's chunks.
    pub lag_min: u64,
    pub lag_mean: f64,
    pub lag_max: u64,
    pub chunks_accepted: u64,
    pub chunks_pending: usize,
    /// Refused or dropped chunks by reason.
    pub dropped: BTreeMap<String, u64>,
}

struct State {
    actors: BTreeMap<String, ActorStatus>,
    pending: VecDeque<Chunk>,
    dropped: BTreeMap<String, u64>,
    /// The total of `dropped` when the previous block was assembled.
    dropped_at_block: u64,
    accepted: u64,
    version: u64,
    stage: u8,
    block: u64,
    env_steps: u64,
    lag: (u64, f64, u64),
    weights: Option<Arc<Vec<u8>>>,
}

/// What the transport's loop reacts to.
enum Event {
    /// A join request, answered by the loop.
    Join(Query),
    /// A query for the latest weights.
    LatestWeights(Query),
    /// A query for the run status.
    Status(Query),
    /// An actor's liveliness token appeared (`true`) or went away.
    Actor(ActorId, bool),
    /// A rollout chunk's bytes under their key (counted in `queued` until decoded).
    ChunkBytes(String, Vec<u8>),
    /// A chunk the subscriber refused because the queue was full.
    Overflow(String),
    /// The trainer published these weights (they answer the latest-weights query).
    Published { version: u64, stage: u8, block: u64, env_steps: u64, bytes: Arc<Vec<u8>> },
    /// The trainer wants the next block.
    NextBlock(BlockRequest),
    /// Runs on the loop's state: the counts for a checkpoint, the status for the summary.
    With(Box<dyn FnOnce(&mut State) + Send>),
    /// SIGTERM or SIGINT: a block being waited for fails.
    Stop,
    /// The learner is done with its transport: the loop ends.
    Shutdown,
}

type Assembled = Result<(Vec<Chunk>, BlockInfo), String>;

/// A block the trainer waits for.
struct BlockRequest {
    want_envs: usize,
    first: bool,
    reply: mpsc::Sender<Assembled>,
    since: Instant,
    logged: Instant,
}

fn count_drop(st: &mut State, reason: &str, actor: &str, detail: &str) {
    *st.dropped.entry(reason.to_string()).or_default() += 1;
    tracing::warn!("dropped a chunk from {actor:?}: {reason}: {detail}");
}

/// Drops (and counts as stale) the pending chunks whose policy version `stale` rejects.
fn drop_stale(st: &mut State, stale: impl Fn(u64) -> bool) {
    let version = st.version;
    let (old, keep): (Vec<Chunk>, Vec<Chunk>) = st.pending.drain(..).partition(|c| stale(c.policy_version));
    st.pending = keep.into();
    for c in old {
        count_drop(st, "stale", &c.actor, &format!("policy version {}, the learner is at {version}", c.policy_version));
    }
}

/// What chunks are checked against, owned by the loop.
struct Limits {
    run: RunId,
    t: u32,
    space: ActionSpace,
    layers: u32,
    hidden: u32,
    poses: Vec<usize>,
    max_bytes: u64,
    instance: u64,
}

/// Figures of one assembled block.
#[derive(Clone, Copy, Debug, Default)]
pub struct BlockInfo {
    pub actors: usize,
    pub lag_min: u64,
    pub lag_mean: f64,
    pub lag_max: u64,
    /// Chunks refused or dropped since the previous block (every reason).
    pub dropped: u64,
}

/// The learner's transport: session, queryables, subscribers, the event loop and any
/// actors it spawned itself.
pub struct Remote {
    pub instance: u64,
    cfg: DistConfig,
    keys: Keys,
    events: mpsc::Sender<Event>,
    session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
    event_loop: Option<std::thread::JoinHandle<()>>,
    children: Vec<Child>,
    image_size: usize,
    device: Device,
}

fn zerr(what: &'static str) -> impl Fn(zenoh::Error) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e}")
}

/// A callback that hands each query to the loop as `make(query)`.
fn forward(tx: &mpsc::Sender<Event>, make: fn(Query) -> Event) -> impl Fn(Query) + Send + Sync + 'static {
    let tx = tx.clone();
    move |q| {
        let _ = tx.send(make(q));
    }
}

impl Remote {
    /// Opens the session, declares everything, announces the learner and starts the actors
    /// of `distributed.spawn_actors`.
    pub fn start(
        cfg: &RunConfig,
        cache: &Cache,
        layers: i64,
        hidden: i64,
        run_dir: &Path,
        device: Device,
        stop: &Arc<AtomicBool>,
    ) -> Result<Remote> {
        let d = cfg.distributed.clone();
        let keys = Keys::new(&d.run_id);
        let instance = {
            let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|t| t.as_nanos()).unwrap_or(0);
            let h = blake3::hash(format!("{t}-{}", std::process::id()).as_bytes());
            u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
        };
        let session = open_session(&d.transport, stop, &OpenWait::patient("essg-learner"))
            .map_err(anyhow::Error::msg)?
            .context("stopped before the Zenoh session opened")?;
        let limit = d.transport.max_message_bytes();
        let spec = ActorSpec {
            env: cfg.env.clone(),
            net: cfg.net(),
            train_scenes: cfg.data.train_scenes.clone(),
            rollout: cfg.train.rollout as u32,
            seed: cfg.train.seed,
            cache: cfg.data.cache.display().to_string(),
            encoding: d.encoding,
        };
        let (tx, rx) = mpsc::channel::<Event>();
        let queued = Arc::new(AtomicUsize::new(0));
        let queryables = vec![
            session.declare_queryable(keys.join()).callback(forward(&tx, Event::Join)).wait().map_err(zerr("join queryable"))?,
            session
                .declare_queryable(keys.weights_latest())
                .callback(forward(&tx, Event::LatestWeights))
                .wait()
                .map_err(zerr("weights queryable"))?,
            session.declare_queryable(keys.status()).callback(forward(&tx, Event::Status)).wait().map_err(zerr("status queryable"))?,
        ];
        let mut subscribers = Vec::new();
        // Membership.
        let (t, k2) = (tx.clone(), keys.clone());
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(keys.actors_alive())
                .history(true)
                .callback(move |s| {
                    if let Some(id) = k2.actor_of(s.key_expr().as_str()) {
                        let _ = t.send(Event::Actor(id, s.kind() == zenoh::sample::SampleKind::Put));
                    }
                })
                .wait()
                .map_err(zerr("actor liveliness subscriber"))?,
        );
        // Rollouts: the callback only queues (or refuses when the queue is full).
        let (t, q, max_pending) = (tx.clone(), queued.clone(), (d.max_pending_mib as usize) << 20);
        subscribers.push(
            session
                .declare_subscriber(keys.rollouts())
                .callback(move |s| {
                    let key = s.key_expr().as_str().to_string();
                    let bytes = s.payload().to_bytes().into_owned();
                    if q.load(Ordering::SeqCst) + bytes.len() > max_pending {
                        let _ = t.send(Event::Overflow(key));
                        return;
                    }
                    q.fetch_add(bytes.len(), Ordering::SeqCst);
                    let _ = t.send(Event::ChunkBytes(key, bytes));
                })
                .wait()
                .map_err(zerr("rollout subscriber"))?,
        );
        let t = tx.clone();
        essg_proto::signal::on_stop(move || {
            let _ = t.send(Event::Stop);
        });
        let lim = Limits {
            run: d.run_id.clone(),
            t: cfg.train.rollout as u32,
            space: cfg.env.action_space,
            layers: layers as u32,
            hidden: hidden as u32,
            poses: cache.scenes.iter().map(|s| s.num_poses()).collect(),
            max_bytes: limit,
            instance,
        };
        let lp = Loop {
            st: State {
                actors: BTreeMap::new(),
                pending: VecDeque::new(),
                dropped: BTreeMap::new(),
                dropped_at_block: 0,
                accepted: 0,
                version: 0,
                stage: 0,
                block: 0,
                env_steps: 0,
                lag: (0, 0.0, 0),
                weights: None,
            },
            d: d.clone(),
            lim,
            spec,
            my_hash: cache.meta.content_hash.clone(),
            queued,
            stopped: false,
            request: None,
        };
        let event_loop = std::thread::Builder::new()
            .name("transport-loop".into())
            .spawn(move || lp.run(rx))
            .context("starting the transport's event loop")?;
        let publisher = session
            .declare_publisher(keys.weights())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(zerr("weights publisher"))?;
        // Announced last: an actor that sees the token finds the queryables declared.
        let token = session.liveliness().declare_token(keys.learner_alive()).wait().map_err(zerr("learner liveliness token"))?;
        let mut r = Remote {
            instance,
            cfg: d.clone(),
            keys,
            events: tx,
            session,
            publisher,
            _queryables: queryables,
            _subscribers: subscribers,
            _token: token,
            event_loop: Some(event_loop),
            children: Vec::new(),
            image_size: cache.meta.params.image_size as usize,
            device,
        };
        r.spawn_actors(cfg, run_dir)?;
        Ok(r)
    }

    fn spawn_actors(&mut self, cfg: &RunConfig, run_dir: &Path) -> Result<()> {
        let d = &self.cfg;
        if d.spawn_actors == 0 {
            return Ok(());
        }
        let exe = std::env::current_exe().context("locating essg-learner")?.with_file_name("essg-actor");
        if !exe.exists() {
            bail!("distributed.spawn_actors: {} does not exist (build the workspace)", exe.display());
        }
        let ep = d
            .transport
            .listen
            .first()
            .or(d.transport.connect.first())
            .context("distributed.spawn_actors needs a listen endpoint")?
            .replace("0.0.0.0", "127.0.0.1");
        let logs = run_dir.join("actors");
        std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
        for i in 0..d.spawn_actors {
            let id = format!("local-{i}");
            let log = std::fs::File::create(logs.join(format!("{id}.log"))).with_context(|| format!("creating the log of {id}"))?;
            let mut c = Command::new(&exe);
            c.args([
                "--connect",
                &ep,
                "--mode",
                &d.transport.mode,
                "--run-id",
                d.run_id.as_str(),
                "--id",
                &id,
                "--envs",
                &d.spawn_envs.to_string(),
            ]);
            c.arg("--cache").arg(&cfg.data.cache);
            if !d.transport.zenoh_config.is_empty() {
                c.args(["--zenoh-config", &d.transport.zenoh_config]);
            }
            c.stdout(Stdio::from(log.try_clone()?)).stderr(Stdio::from(log));
            self.children.push(c.spawn().with_context(|| format!("starting {}", exe.display()))?);
        }
        eprintln!("essg-learner: started {} local actors of {} envs (logs in {})", d.spawn_actors, d.spawn_envs, logs.display());
        Ok(())
    }

    fn send(&self, ev: Event) -> Result<()> {
        self.events.send(ev).map_err(|_| anyhow::anyhow!("the transport's event loop has ended"))
    }

    /// Runs `f` on the loop's state and returns its result.
    fn with<R: Send + 'static>(&self, f: impl FnOnce(&mut State) -> R + Send + 'static) -> Result<R> {
        let (tx, rx) = mpsc::channel();
        self.send(Event::With(Box::new(move |st| {
            let _ = tx.send(f(st));
        })))?;
        rx.recv().map_err(|_| anyhow::anyhow!("the transport's event loop has ended"))
    }

    /// Broadcasts the weights of `version` with the stage actors must apply, and keeps them
    /// for the latest-weights queryable.
    pub fn publish_weights(&self, vs: &VarStore, version: u64, stage: u8, block: u64, env_steps: u64) -> Result<usize> {
        let w = Weights {
            run: self.cfg.run_id.to_string(),
            learner_instance: self.instance,
            version,
            stage,
            synchronous: self.cfg.synchronous,
            tensors: params::export(vs),
        };
        let bytes = wire::encode(MsgKind::Weights, &w, false);
        if bytes.len() as u64 > self.cfg.transport.max_message_bytes() {
            bail!("weights of {} bytes exceed distributed.transport.max_message_mib", bytes.len());
        }
        let n = bytes.len();
        let arc = Arc::new(bytes);
        // Before the broadcast: the loop knows the version before any chunk made under it.
        self.send(Event::Published { version, stage, block, env_steps, bytes: arc.clone() })?;
        self.publisher.put(arc.as_slice()).wait().map_err(zerr("publishing weights"))?;
        Ok(n)
    }

    /// The next block of experience, `want_envs` envs in asynchronous mode; fails once a
    /// stop signal has come (the loop's `Stop` event).
    pub fn next_block(&self, want_envs: usize, first: bool) -> Result<(Block, BlockInfo)> {
        let (tx, rx) = mpsc::channel();
        let now = Instant::now();
        self.send(Event::NextBlock(BlockRequest { want_envs, first, reply: tx, since: now, logged: now }))?;
        let chunks_info = rx.recv().map_err(|_| anyhow::anyhow!("the transport's event loop ended while a block was assembled"))?;
        let (chunks, info) = chunks_info.map_err(anyhow::Error::msg)?;
        let mut blk = Block::from_chunks(&chunks, self.image_size, self.device).map_err(anyhow::Error::msg)?;
        blk.behaviour_logp = !self.cfg.synchronous;
        Ok((blk, info))
    }

    /// The drop counts by reason over the run (every learner instance of it).
    pub fn dropped(&self) -> BTreeMap<String, u64> {
        self.with(|st| st.dropped.clone()).unwrap_or_default()
    }

    /// Restores the counts of earlier instances of the run (from a checkpoint).
    pub fn restore_dropped(&self, earlier: &BTreeMap<String, u64>) -> Result<()> {
        let earlier = earlier.clone();
        self.with(move |st| {
            for (k, v) in earlier {
                *st.dropped.entry(k).or_default() += v;
            }
            st.dropped_at_block = st.dropped.values().sum();
        })
    }

    pub fn status(&self) -> Result<Status> {
        let (d, instance) = (self.cfg.clone(), self.instance);
        self.with(move |st| status_of(st, &d, instance))
    }

    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// Stops spawned actors (SIGTERM, then a wait) and closes the session.
    pub fn shutdown(mut self) -> Result<()> {
        self.stop_children();
        let s = self.session.clone();
        drop(self);
        s.close().wait().map_err(zerr("closing the session"))
    }

    fn stop_children(&mut self) {
        for c in &mut self.children {
            // SAFETY: kill(2) on a child's pid.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
        }
        for c in &mut self.children {
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(10) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }
}

impl Drop for Remote {
    fn drop(&mut self) {
        self.stop_children();
        let _ = self.events.send(Event::Shutdown);
        if let Some(h) = self.event_loop.take() {
            let _ = h.join();
        }
    }
}

fn new_actor(id: &str) -> ActorStatus {
    ActorStatus {
        id: id.to_string(),
        host: String::new(),
        envs: 0,
        alive: false,
        joined: false,
        chunks: 0,
        transitions: 0,
        steps_per_s: 0.0,
        last_policy_version: None,
        lag: 0,
        last_seen_s: 0.0,
        last_seq: None,
        seen: None,
    }
}

fn status_of(st: &State, d: &DistConfig, instance: u64) -> Status {
    let actors: Vec<ActorStatus> = st
        .actors
        .values()
        .map(|a| ActorStatus { last_seen_s: a.seen.map(|s| s.elapsed().as_secs_f64()).unwrap_or(f64::NAN), ..a.clone() })
        .collect();
    Status {
        run: d.run_id.to_string(),
        learner_instance: format!("{instance:x}"),
        synchronous: d.synchronous,
        encoding: d.encoding,
        block: st.block,
        policy_version: st.version,
        stage: st.stage,
        env_steps: st.env_steps,
        actors_alive: actors.iter().filter(|a| a.alive).count(),
        actors,
        lag_min: st.lag.0,
        lag_mean: st.lag.1,
        lag_max: st.lag.2,
        chunks_accepted: st.accepted,
        chunks_pending: st.pending.len(),
        dropped: st.dropped.clone(),
    }
}

/// The transport's event loop: its state, and what it checks events against.
struct Loop {
    st: State,
    d: DistConfig,
    lim: Limits,
    spec: ActorSpec,
    my_hash: String,
    queued: Arc<AtomicUsize>,
    /// A `Stop` event came (SIGTERM or SIGINT): every block request fails from now on.
    stopped: bool,
    request: Option<BlockRequest>,
}

impl Loop {
    fn run(mut self, rx: mpsc::Receiver<Event>) {
        loop {
            let ev = match self.next_deadline() {
                None => rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected),
                Some(d) => rx.recv_timeout(d.saturating_duration_since(Instant::now())),
            };
            match ev {
                Ok(Event::Shutdown) | Err(mpsc::RecvTimeoutError::Disconnected) => return,
                Ok(ev) => self.handle(ev),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
            self.try_assemble();
        }
    }

    fn handle(&mut self, ev: Event) {
        match ev {
            Event::Join(q) => self.on_join(q),
            Event::LatestWeights(q) => {
                if let Some(w) = &self.st.weights {
                    let _ = q.reply(q.key_expr().clone(), w.as_slice()).wait();
                }
            }
            Event::Status(q) => {
                let s = status_of(&self.st, &self.d, self.lim.instance);
                let _ = q.reply(q.key_expr().clone(), serde_json::to_vec(&s).unwrap_or_default()).wait();
            }
            Event::Actor(id, alive) => {
                let e = self.st.actors.entry(id.to_string()).or_insert_with(|| new_actor(&id));
                let was = std::mem::replace(&mut e.alive, alive);
                if !alive {
                    e.joined = false;
                    eprintln!("essg-learner: actor {id} left");
                } else if !was && e.joined {
                    eprintln!("essg-learner: actor {id} is alive");
                }
            }
            Event::ChunkBytes(key, bytes) => {
                self.queued.fetch_sub(bytes.len(), Ordering::SeqCst);
                self.on_chunk(&key, &bytes);
            }
            Event::Overflow(key) => count_drop(&mut self.st, "overflow", &key, "the learner's queue is full"),
            Event::Published { version, stage, block, env_steps, bytes } => {
                let st = &mut self.st;
                st.weights = Some(bytes);
                st.version = version;
                st.stage = stage;
                st.block = block;
                st.env_steps = env_steps;
                // Synchronous mode: what was made under older weights can no longer be used.
                if self.d.synchronous {
                    drop_stale(st, |v| v != version);
                }
            }
            Event::NextBlock(r) => self.request = Some(r),
            Event::With(f) => f(&mut self.st),
            Event::Stop => self.stopped = true,
            Event::Shutdown => {}
        }
    }

    /// Join: checks the request and the cache, answers with the run's spec.
    fn on_join(&mut self, q: Query) {
        let (run, enc) = (&self.lim.run, self.d.encoding);
        let answer: Result<ActorSpec, String> = (|| {
            let bytes = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
            let req: JoinRequest = wire::decode(MsgKind::JoinRequest, &bytes, 1 << 20).map_err(|e| format!("join request: {e}"))?;
            if req.run != run.as_str() {
                return Err(format!("this learner runs {:?}, not {:?}", run.as_str(), req.run));
            }
            if req.envs == 0 || req.envs as usize > MAX_ENVS {
                return Err(format!("{} envs: use 1 to {MAX_ENVS}", req.envs));
            }
            if enc == Encoding::Compact && !req.cache_hash.is_empty() && req.cache_hash != self.my_hash {
                return Err(format!(
                    "cache content hash {} differs from the learner's {}: build the same cache on the actor's host, or run the learner with distributed.encoding = \"full\"",
                    req.cache_hash, self.my_hash
                ));
            }
            let e = self.st.actors.entry(req.actor.to_string()).or_insert_with(|| new_actor(&req.actor));
            e.host = req.host.clone();
            e.envs = req.envs;
            // Joined once the hash is known (an actor may ask first without it). A member is
            // joined *and* alive, and only its liveliness token makes it alive: a join query
            // names any id, but the router's access control lets an identity declare the
            // token (and publish rollouts) of its own id only, so an actor joining under
            // another's id never becomes a member the blocks wait for.
            e.joined = enc == Encoding::Full || !req.cache_hash.is_empty();
            e.last_seq = None;
            let pending = if e.alive {
                ""
            } else {
                "; it counts once its liveliness token arrives (if it never does, the router's access control refuses this id to its login)"
            };
            eprintln!("essg-learner: actor {} on {} joined with {} envs{pending}", req.actor, req.host, req.envs);
            Ok(self.spec.clone())
        })();
        if let Err(r) = &answer {
            eprintln!("essg-learner: refused a join request: {r}");
        }
        let reply = JoinReply { run: run.to_string(), learner_instance: self.lim.instance, accepted: answer };
        let _ = q.reply(q.key_expr().clone(), wire::encode(MsgKind::JoinReply, &reply, false)).wait();
    }

    /// Decodes and validates one chunk and queues it, or counts why not.
    fn on_chunk(&mut self, key: &str, bytes: &[u8]) {
        let (lim, st) = (&self.lim, &mut self.st);
        let chunk = match wire::decode::<Chunk>(MsgKind::Chunk, bytes, lim.max_bytes) {
            Ok(c) => c,
            Err(e) => return count_drop(st, e.reason(), key, &e.to_string()),
        };
        let checked = chunk.validate(&ChunkLimits {
            run: &lim.run,
            t: lim.t,
            space: lim.space,
            state_layers: lim.layers,
            state_hidden: lim.hidden,
            poses: &lim.poses,
            max_envs: MAX_ENVS as u32,
        });
        if let Err(e) = checked {
            return count_drop(st, e.reason(), key, &e.to_string());
        }
        if !key.ends_with(&format!("/{}", chunk.actor)) {
            return count_drop(
                st,
                "invalid",
                key,
                &format!("chunk of actor {:?} published under another actor's key", chunk.actor.as_str()),
            );
        }
        if chunk.learner_instance != lim.instance {
            return count_drop(st, "stale", &chunk.actor, "made for an earlier start of the learner");
        }
        let version = st.version;
        let lagging = if self.d.synchronous {
            chunk.policy_version != version
        } else {
            chunk.policy_version > version || version - chunk.policy_version > self.d.max_policy_lag
        };
        let Some(a) = st.actors.get_mut(chunk.actor.as_str()).filter(|a| a.joined) else {
            return count_drop(st, "not_joined", &chunk.actor, "the actor has not joined this run");
        };
        let gap = a.last_seq.map(|s| chunk.seq.saturating_sub(s + 1)).unwrap_or(0);
        let duplicate = a.last_seq.is_some_and(|s| chunk.seq <= s);
        if !duplicate {
            a.last_seq = Some(chunk.seq);
        }
        a.seen = Some(Instant::now());
        a.steps_per_s = chunk.steps_per_s;
        if gap > 0 {
            *st.dropped.entry("lost_in_transit".into()).or_default() += gap;
            tracing::warn!("actor {}: {gap} chunks missing before sequence number {}", chunk.actor, chunk.seq);
        }
        if duplicate {
            return count_drop(st, "duplicate", &chunk.actor, &format!("sequence number {} seen before", chunk.seq));
        }
        if lagging {
            return count_drop(st, "stale", &chunk.actor, &format!("policy version {}, the learner is at {version}", chunk.policy_version));
        }
        if self.d.synchronous && st.pending.iter().any(|c| c.actor == chunk.actor) {
            return count_drop(st, "duplicate", &chunk.actor, "a second chunk for the same policy version");
        }
        let a = st.actors.get_mut(chunk.actor.as_str()).expect("checked above");
        a.chunks += 1;
        a.transitions += chunk.transitions() as u64;
        a.last_policy_version = Some(chunk.policy_version);
        a.lag = version - chunk.policy_version.min(version);
        st.accepted += 1;
        st.pending.push_back(chunk);
    }

    /// When the loop must wake without an event: the block's straggler and `min_actors`
    /// timeouts, and its waiting message.
    fn next_deadline(&self) -> Option<Instant> {
        let r = self.request.as_ref()?;
        let mut d = r.logged + Duration::from_secs(15);
        if self.d.synchronous {
            d = d.min(r.since + Duration::from_secs_f64(self.d.block_timeout_s));
        }
        if self.d.below_min_actors == BelowMinActors::Wait && !r.first {
            d = d.min(r.since + Duration::from_secs_f64(self.d.min_actors_timeout_s));
        }
        // Just past the deadline, so that the check after waking sees it passed.
        Some(d + Duration::from_millis(5))
    }

    /// Answers the waiting block request when its block is complete (or failed).
    fn try_assemble(&mut self) {
        let Some(mut r) = self.request.take() else { return };
        match self.assemble(&mut r) {
            None => self.request = Some(r),
            Some(answer) => {
                let _ = r.reply.send(answer);
            }
        }
    }

    /// The block `r` asks for, an error, or `None` while it is not complete.
    fn assemble(&mut self, r: &mut BlockRequest) -> Option<Assembled> {
        if self.stopped {
            return Some(Err("stopped while waiting for rollout chunks".into()));
        }
        let st = &mut self.st;
        let d = &self.d;
        // `min_actors` holds for the first block, and for every block with `below_min_actors = "wait"`.
        let wait = d.below_min_actors == BelowMinActors::Wait;
        let hold_min = r.first || wait;
        let min = d.min_actors;
        let waited = r.since.elapsed();
        let live: Vec<String> = st.actors.values().filter(|a| a.alive && a.joined).map(|a| a.id.clone()).collect();
        if wait && !r.first && waited.as_secs_f64() > d.min_actors_timeout_s {
            return Some(Err(format!(
                "the block waited {:.0} s (distributed.min_actors_timeout_s) for distributed.min_actors = {min} actors with below_min_actors = \"wait\"; alive and joined: {} {live:?}",
                waited.as_secs_f64(),
                live.len()
            )));
        }
        let chunks: Option<Vec<Chunk>> = if d.synchronous {
            let have: Vec<&str> = st.pending.iter().map(|c| c.actor.as_str()).collect();
            let enough = !hold_min || have.len() >= min;
            let all_in = !live.is_empty() && live.iter().all(|a| have.contains(&a.as_str()));
            // Past `block_timeout_s` a block completes without the late actors, but never
            // below `min_actors` where they hold (the first block sets the budget's unit).
            if (all_in && enough) || (!have.is_empty() && waited.as_secs_f64() > d.block_timeout_s && enough) {
                if !all_in {
                    eprintln!(
                        "essg-learner: block completed without {:?} after {:.0} s",
                        live.iter().filter(|a| !have.contains(&a.as_str())).collect::<Vec<_>>(),
                        waited.as_secs_f64()
                    );
                }
                let mut v: Vec<Chunk> = st.pending.drain(..).collect();
                v.sort_by(|a, b| a.actor.cmp(&b.actor));
                Some(v)
            } else {
                None
            }
        } else {
            // Chunks that fell more than max_policy_lag behind while waiting are dropped.
            let (version, max_lag) = (st.version, d.max_policy_lag);
            drop_stale(st, |v| version.saturating_sub(v) > max_lag);
            let envs: usize = st.pending.iter().map(|c| c.b as usize).sum();
            if envs >= r.want_envs && (!hold_min || live.len() >= min) {
                let mut v = Vec::new();
                let mut got = 0;
                while got < r.want_envs {
                    let c = st.pending.pop_front().expect("enough envs pending");
                    got += c.b as usize;
                    v.push(c);
                }
                Some(v)
            } else {
                None
            }
        };
        let Some(chunks) = chunks else {
            if r.logged.elapsed() > Duration::from_secs(15) {
                eprintln!(
                    "essg-learner: waiting for rollout chunks ({} actors alive and joined, {} chunks pending, min_actors {min})",
                    live.len(),
                    st.pending.len()
                );
                r.logged = Instant::now();
            }
            return None;
        };
        let version = st.version;
        let lags: Vec<u64> = chunks.iter().map(|c| version.saturating_sub(c.policy_version)).collect();
        let info = BlockInfo {
            actors: chunks.iter().map(|c| &c.actor).collect::<std::collections::BTreeSet<_>>().len(),
            lag_min: lags.iter().copied().min().unwrap_or(0),
            lag_max: lags.iter().copied().max().unwrap_or(0),
            lag_mean: lags.iter().sum::<u64>() as f64 / lags.len().max(1) as f64,
            dropped: st.dropped.values().sum::<u64>() - st.dropped_at_block,
        };
        st.dropped_at_block = st.dropped.values().sum();
        if info.actors < min {
            let steps: u64 = chunks.iter().map(|c| c.b as u64 * c.t as u64).sum();
            eprintln!("essg-learner: warning: this block has {} actor(s), below distributed.min_actors = {min} (below_min_actors = \"continue\"): {steps} env steps, and a block budget counts env steps", info.actors);
        }
        st.lag = (info.lag_min, info.lag_mean, info.lag_max);
        Some(Ok((chunks, info)))
    }
}

/// `essg-learner --status`: asks the learner of `run` for its status and returns the JSON.
pub fn query_status(transport: &essg_proto::transport::TransportConfig, run: &RunId, timeout: Duration) -> Result<String> {
    let keys = Keys::new(run);
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    std::thread::spawn(move || {
        std::thread::sleep(timeout);
        s2.store(true, Ordering::SeqCst);
    });
    let session = open_session(transport, &stop, &OpenWait::patient("essg-learner --status"))
        .map_err(anyhow::Error::msg)?
        .with_context(|| format!("could not connect to {:?} within {timeout:?}", transport.connect))?;
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        let replies = session.get(keys.status()).timeout(Duration::from_secs(2)).wait().map_err(zerr("status query"))?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                let text = s.payload().try_to_string().map_err(|e| anyhow::anyhow!("status reply is not text: {e}"))?.to_string();
                let _ = session.close().wait();
                return Ok(text);
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    bail!("no learner of run {:?} answered the status query within {timeout:?}", run.as_str())
}
