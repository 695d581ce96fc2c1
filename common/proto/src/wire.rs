//! Wire messages between actors and the learner, and their envelope.
//!
//! Every message is `ESSG | protocol u16 | kind u8 | flags u8 | body length u64 | checksum
//! u64 | body`, the body MessagePack (LZ4-compressed when flag 1 is set) and the checksum
//! the first 8 bytes of the body's BLAKE3 hash. Decoding checks the envelope (magic,
//! protocol version, kind, exact length, size limit, checksum) before it parses anything,
//! then each message checks its own contents (`validate`). Every refusal is a [`WireError`]
//! with a short reason label that the learner counts.

use crate::keys::ActorId;
use essg_sim::actions::{Action, ActionSpace};
use essg_sim::env::EpisodeStats;
use essg_sim::obs::{PoseImages, StepObs};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Version of the messages of this module; a peer speaking another one is refused.
/// 2: the actor's spec lost the env and network options removed as measured no gain
/// (`prior_scenes`, `sight_scenes`, `motion_norm`, `clone_blocks`, `eval_temperature`).
/// 3: the actor's spec gained `[env.ego] sensing` and `[env.ego.agent]` (the
/// observation-only agent).
pub const PROTOCOL_VERSION: u16 = 3;
const MAGIC: [u8; 4] = *b"ESSG";
const HEADER: usize = 4 + 2 + 1 + 1 + 8 + 8;
const FLAG_LZ4: u8 = 1;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum MsgKind {
    JoinRequest = 1,
    JoinReply = 2,
    Chunk = 3,
    Weights = 4,
}

impl MsgKind {
    fn from_u8(v: u8) -> Option<MsgKind> {
        Some(match v {
            1 => MsgKind::JoinRequest,
            2 => MsgKind::JoinReply,
            3 => MsgKind::Chunk,
            4 => MsgKind::Weights,
            _ => return None,
        })
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    #[error("truncated message: {got} bytes, the envelope needs {need}")]
    Truncated { need: usize, got: usize },
    #[error("not an essg message (bad magic)")]
    BadMagic,
    #[error("protocol version {found}, this build speaks {expected}")]
    Version { found: u16, expected: u16 },
    #[error("message kind {found}, expected {expected:?}")]
    Kind { found: u8, expected: MsgKind },
    #[error("message of {bytes} bytes exceeds the limit of {limit}")]
    Oversized { bytes: u64, limit: u64 },
    #[error("checksum mismatch: the body is corrupted")]
    Checksum,
    #[error("malformed body: {0}")]
    Malformed(String),
    #[error("message of run {found:?}, this is run {expected:?}")]
    ForeignRun { found: String, expected: String },
    #[error("invalid contents: {0}")]
    Invalid(String),
}

impl WireError {
    /// The label under which the learner counts a refusal of this kind.
    pub fn reason(&self) -> &'static str {
        match self {
            WireError::Truncated { .. } => "truncated",
            WireError::BadMagic => "foreign",
            WireError::Version { .. } => "protocol_version",
            WireError::Kind { .. } => "wrong_kind",
            WireError::Oversized { .. } => "oversized",
            WireError::Checksum => "corrupted",
            WireError::Malformed(_) => "malformed",
            WireError::ForeignRun { .. } => "foreign_run",
            WireError::Invalid(_) => "invalid",
        }
    }
}

fn checksum(body: &[u8]) -> u64 {
    let h = blake3::hash(body);
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// Encodes a message; `compress` LZ4-compresses the body (chunks; weights are sent raw).
pub fn encode<T: Serialize>(kind: MsgKind, msg: &T, compress: bool) -> Vec<u8> {
    let raw = rmp_serde::to_vec_named(msg).expect("wire messages always serialise");
    let body = if compress { lz4_flex::block::compress_prepend_size(&raw) } else { raw };
    let mut out = Vec::with_capacity(HEADER + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.push(kind as u8);
    out.push(if compress { FLAG_LZ4 } else { 0 });
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&checksum(&body).to_le_bytes());
    out.extend_from_slice(&body);
    out
}

/// Decodes a message of `kind`, refusing anything over `limit` bytes (before and after
/// decompression).
pub fn decode<T: DeserializeOwned>(kind: MsgKind, bytes: &[u8], limit: u64) -> Result<T, WireError> {
    if bytes.len() < HEADER {
        return Err(WireError::Truncated { need: HEADER, got: bytes.len() });
    }
    if bytes[..4] != MAGIC {
        return Err(WireError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != PROTOCOL_VERSION {
        return Err(WireError::Version { found: version, expected: PROTOCOL_VERSION });
    }
    match MsgKind::from_u8(bytes[6]) {
        Some(k) if k == kind => {}
        _ => return Err(WireError::Kind { found: bytes[6], expected: kind }),
    }
    let flags = bytes[7];
    if flags & !FLAG_LZ4 != 0 {
        return Err(WireError::Malformed(format!("unknown flags {flags:#04x}")));
    }
    let len = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    if len > limit {
        return Err(WireError::Oversized { bytes: len, limit });
    }
    let body = &bytes[HEADER..];
    if (body.len() as u64) < len {
        return Err(WireError::Truncated { need: HEADER + len as usize, got: bytes.len() });
    }
    if body.len() as u64 != len {
        return Err(WireError::Malformed(format!("{} bytes after a {len}-byte body", body.len() as u64 - len)));
    }
    let sum = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes"));
    if checksum(body) != sum {
        return Err(WireError::Checksum);
    }
    let raw;
    let payload = if flags & FLAG_LZ4 != 0 {
        if body.len() < 4 {
            return Err(WireError::Malformed("compressed body without its size".into()));
        }
        let size = u32::from_le_bytes(body[..4].try_into().expect("4 bytes")) as u64;
        if size > limit {
            return Err(WireError::Oversized { bytes: size, limit });
        }
        raw = lz4_flex::block::decompress(&body[4..], size as usize).map_err(|e| WireError::Malformed(format!("LZ4: {e}")))?;
        &raw[..]
    } else {
        body
    };
    rmp_serde::from_slice(payload).map_err(|e| WireError::Malformed(e.to_string()))
}

/// How a chunk carries observations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// Cached poses stand for the images; actor and learner hold the same cache.
    Compact,
    /// The chunk carries each pose's stored images and features.
    Full,
}

/// An actor asks to join a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    /// Compared with the receiver's run (a foreign message is counted as foreign, so it is
    /// not parsed as a `RunId`).
    pub run: String,
    pub actor: ActorId,
    pub host: String,
    pub envs: u32,
    pub cache_hash: String,
}

/// What an actor needs of the run to step its envs exactly as the learner expects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActorSpec {
    pub env: essg_sim::env::EnvConfig,
    pub net: essg_sim::netconfig::NetConfig,
    pub train_scenes: String,
    pub rollout: u32,
    pub seed: u64,
    /// The learner's cache path, used when the actor is given none.
    pub cache: String,
    pub encoding: Encoding,
}

/// The learner's answer: the run's spec, or the reason of a refusal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinReply {
    pub run: String,
    /// Identifies one start of the learner; chunks made for another are stale.
    pub learner_instance: u64,
    pub accepted: Result<ActorSpec, String>,
}

/// Bit flags of one transition.
pub mod flag {
    pub const DONE: u8 = 1;
    pub const TRUNCATED: u8 = 2;
    pub const START: u8 = 4;
    pub const TRANSLATION: u8 = 8;
    pub const COLLIDED: u8 = 16;
    pub const ALL: u8 = 31;
}

/// A rollout chunk: `t` steps of an actor's `b` envs (time-major), made under one policy
/// version, with the recurrent state at its start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Chunk {
    pub run: String,
    pub actor: ActorId,
    pub seq: u64,
    pub learner_instance: u64,
    pub policy_version: u64,
    pub stage: u8,
    pub t: u32,
    pub b: u32,
    pub obs: Vec<StepObs>,
    pub actions: Vec<Action>,
    pub logp: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub bootstrap: Vec<f32>,
    #[serde(with = "serde_bytes")]
    pub flags: Vec<u8>,
    /// `[layers, b, hidden]` of the LSTM state at the chunk's start.
    pub state_shape: [u32; 3],
    pub h0: Vec<f32>,
    pub c0: Vec<f32>,
    pub episodes: Vec<(u32, EpisodeStats)>,
    pub encoding: Encoding,
    /// Full encoding: the stored inputs of every pose the chunk visits.
    pub images: Vec<PoseImages>,
    /// The actor's env steps per second over this chunk.
    pub steps_per_s: f32,
}

/// What a receiver knows that a chunk must agree with.
pub struct ChunkLimits<'a> {
    pub run: &'a str,
    pub t: u32,
    pub space: ActionSpace,
    pub state_layers: u32,
    pub state_hidden: u32,
    /// Poses per scene of the receiver's cache.
    pub poses: &'a [usize],
    pub max_envs: u32,
}

fn finite(name: &str, v: &[f32]) -> Result<(), WireError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(WireError::Invalid(format!("{name}[{i}] is not finite"))),
        None => Ok(()),
    }
}

fn check_graph(name: &str, g: &essg_sim::obs::GraphObs) -> Result<(), WireError> {
    let n = g.nodes.len();
    if let Some((t, _)) =
        g.nodes.iter().find(|(t, f)| *t as usize >= essg_sim::vocab::OBJECT_TYPES.len() || f.iter().any(|x| !x.is_finite()))
    {
        return Err(WireError::Invalid(format!("{name} node of type {t} is outside the vocabulary or not finite")));
    }
    if let Some(e) = g.edges.iter().find(|e| e.0 as usize >= n || e.1 as usize >= n || e.2 as usize >= essg_sim::vocab::Relation::COUNT) {
        return Err(WireError::Invalid(format!("{name} edge {e:?} refers to a node or relation that does not exist ({n} nodes)")));
    }
    Ok(())
}

impl Chunk {
    pub fn transitions(&self) -> usize {
        self.t as usize * self.b as usize
    }

    /// Checks every field against the run, the network and the receiver's cache.
    pub fn validate(&self, lim: &ChunkLimits<'_>) -> Result<(), WireError> {
        let bad = |m: String| Err(WireError::Invalid(m));
        if self.run != lim.run {
            return Err(WireError::ForeignRun { found: self.run.clone(), expected: lim.run.to_string() });
        }
        if self.t != lim.t {
            return bad(format!("{} steps per chunk, the run uses {}", self.t, lim.t));
        }
        if self.b == 0 || self.b > lim.max_envs {
            return bad(format!("{} envs (at most {})", self.b, lim.max_envs));
        }
        if !(1..=essg_sim::actions::NUM_STAGES).contains(&self.stage) {
            return bad(format!("curriculum stage {}", self.stage));
        }
        let n = self.transitions();
        for (name, len) in [
            ("obs", self.obs.len()),
            ("actions", self.actions.len()),
            ("logp", self.logp.len()),
            ("values", self.values.len()),
            ("rewards", self.rewards.len()),
            ("bootstrap", self.bootstrap.len()),
            ("flags", self.flags.len()),
        ] {
            if len != n {
                return bad(format!("{name} has {len} entries for {} x {} transitions", self.t, self.b));
            }
        }
        let [l, b, h] = self.state_shape;
        if l != lim.state_layers || b != self.b || h != lim.state_hidden {
            return bad(format!(
                "recurrent state of shape {:?}, the network needs [{}, {}, {}]",
                self.state_shape, lim.state_layers, self.b, lim.state_hidden
            ));
        }
        let sn = (l * b * h) as usize;
        if self.h0.len() != sn || self.c0.len() != sn {
            return bad(format!("recurrent state of {} / {} values for shape {:?}", self.h0.len(), self.c0.len(), self.state_shape));
        }
        for (name, v) in [
            ("logp", &self.logp),
            ("values", &self.values),
            ("rewards", &self.rewards),
            ("bootstrap", &self.bootstrap),
            ("h0", &self.h0),
            ("c0", &self.c0),
        ] {
            finite(name, v)?;
        }
        if !self.steps_per_s.is_finite() {
            return bad("steps_per_s is not finite".into());
        }
        if let Some(f) = self.flags.iter().find(|f| **f & !flag::ALL != 0) {
            return bad(format!("unknown transition flags {f:#04x}"));
        }
        let sizes = lim.space.head_sizes();
        for a in &self.actions {
            let ok = match (*a, lim.space) {
                (Action::Multi { rotation, length, .. }, ActionSpace::Mh) => (rotation as usize) < sizes[0] && (length as usize) < sizes[1],
                (Action::Single(i), ActionSpace::Sh16 | ActionSpace::Sh504) => (i as usize) < sizes[0],
                _ => false,
            };
            if !ok {
                return bad(format!("action {a:?} is not in the {} action space", lim.space.name()));
            }
        }
        for o in &self.obs {
            match lim.poses.get(o.scene as usize) {
                Some(&np) if (o.pose as usize) < np => {}
                _ => return bad(format!("observation at pose {}/{} that the cache does not hold", o.scene, o.pose)),
            }
            if o.prev_action.iter().any(|&x| !(0..=1024).contains(&x)) || o.stagnation.iter().any(|x| !x.is_finite()) {
                return bad("previous action or stagnation inputs out of range".into());
            }
            check_graph("LSSG", &o.lssg)?;
            check_graph("GSSG", &o.gssg)?;
            if o.ego.len() != self.obs[0].ego.len() || o.ego.iter().any(|x| !x.is_finite()) {
                return bad("egocentric inputs of uneven length or not finite".into());
            }
        }
        if let Some((e, _)) = self.episodes.iter().find(|(e, _)| *e >= self.b) {
            return bad(format!("episode of env {e} in a chunk of {} envs", self.b));
        }
        match self.encoding {
            Encoding::Compact if !self.images.is_empty() => return bad("compact chunk carrying images".into()),
            Encoding::Full => {
                let have: std::collections::HashSet<(u16, u32)> = self.images.iter().map(|p| (p.scene, p.pose)).collect();
                if let Some(o) = self.obs.iter().find(|o| !have.contains(&(o.scene, o.pose))) {
                    return bad(format!("full chunk without the images of pose {}/{}", o.scene, o.pose));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// One named parameter tensor: shape and little-endian f32 data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<i64>,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// The policy's weights after an update, with what actors must apply with them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    pub run: String,
    pub learner_instance: u64,
    pub version: u64,
    pub stage: u8,
    /// Synchronous mode: an actor makes one chunk per version and then waits for the next.
    pub synchronous: bool,
    pub tensors: Vec<NamedTensor>,
}

impl Weights {
    /// Checks the run and that every tensor's data matches its shape.
    pub fn validate(&self, run: &str) -> Result<(), WireError> {
        if self.run != run {
            return Err(WireError::ForeignRun { found: self.run.clone(), expected: run.to_string() });
        }
        if !(1..=essg_sim::actions::NUM_STAGES).contains(&self.stage) {
            return Err(WireError::Invalid(format!("curriculum stage {}", self.stage)));
        }
        for t in &self.tensors {
            let n = t.shape.iter().try_fold(1i64, |a, &d| if d < 0 { None } else { a.checked_mul(d) });
            if n.map(|n| n as u128 * 4) != Some(t.data.len() as u128) {
                return Err(WireError::Invalid(format!("tensor {} of shape {:?} with {} bytes", t.name, t.shape, t.data.len())));
            }
        }
        Ok(())
    }
}
