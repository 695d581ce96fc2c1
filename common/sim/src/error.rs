//! Typed errors of the library. Every error names the file (or the item) it is about and
//! what is wrong with it, so a user can fix the input without reading code.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum LayoutError {
    #[error("{file}: cannot read the layout: {source}")]
    Io { file: PathBuf, source: std::io::Error },
    #[error("{file}: layout JSON is truncated (ended at line {line}, column {column})")]
    Truncated { file: PathBuf, line: usize, column: usize },
    #[error("{file}: layout is not valid JSON or misses a field: {message}")]
    Malformed { file: PathBuf, message: String },
    #[error("{file}: object {object_id:?} has unknown object type {object_type:?}")]
    UnknownObjectType { file: PathBuf, object_id: String, object_type: String },
    #[error("{file}: object {object_id:?}: {problem}")]
    BadObject { file: PathBuf, object_id: String, problem: String },
    #[error("{file}: the reachable set is empty{detail}")]
    EmptyReachable { file: PathBuf, detail: String },
    #[error("{file}: the reachable set is disconnected: components of {sizes:?} cells (only stray components of at most {max_stray} cells are dropped)")]
    DisconnectedReachable { file: PathBuf, sizes: Vec<usize>, max_stray: usize },
    #[error("{file}: {problem}")]
    Invalid { file: PathBuf, problem: String },
}

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("{file}: cannot open the cache: {message}")]
    Open { file: PathBuf, message: String },
    #[error("{file}: not an essg cache (no metadata record)")]
    NotACache { file: PathBuf },
    #[error("{file}: cache format version {found}, this build reads version {expected}: rebuild it with `essg-cache build`")]
    Version { file: PathBuf, found: u32, expected: u32 },
    #[error("{file}: corrupted cache: {problem}")]
    Corrupt { file: PathBuf, problem: String },
    #[error("{file}: content hash mismatch: metadata says {stored}, records hash to {computed}")]
    HashMismatch { file: PathBuf, stored: String, computed: String },
    #[error("{file}: no scene named {scene:?} in the cache (it holds {available})")]
    UnknownScene { file: PathBuf, scene: String, available: String },
    #[error("{file}: LMDB error: {message}")]
    Lmdb { file: PathBuf, message: String },
    #[error("cache build: {0}")]
    Build(String),
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read the config: {message}")]
    Io { file: PathBuf, message: String },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    /// A value that is out of range or inconsistent: `key` is the dotted config key
    /// (`ppo.clip`, `env.graph.tau`) or a command-line flag (`--connect`).
    #[error("{}", invalid_text(.key, .reason))]
    Invalid { key: String, reason: String },
}

fn invalid_text(key: &str, reason: &str) -> String {
    if key.starts_with('-') {
        format!("{key}: {reason}")
    } else {
        format!("config key `{key}`: {reason}")
    }
}

impl ConfigError {
    pub fn invalid(key: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigError::Invalid { key: key.into(), reason: reason.into() }
    }

    /// The key an `Invalid` error is about ("" for the others).
    pub fn key(&self) -> &str {
        match self {
            ConfigError::Invalid { key, .. } => key,
            _ => "",
        }
    }

    /// The same error with its key under `prefix` (`graph.tau` under `env`: `env.graph.tau`).
    pub fn under(self, prefix: &str) -> Self {
        match self {
            ConfigError::Invalid { key, reason } => ConfigError::Invalid { key: format!("{prefix}.{key}"), reason },
            other => other,
        }
    }
}

/// Refusals of the environment: a policy's action that the env cannot take (a caller bug,
/// refused rather than guessed at), a batch of the wrong size, or a snapshot that does not
/// fit the world it is restored into.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("{action} is not an action of {space}")]
    ForeignAction { action: String, space: &'static str },
    #[error("{action} is not admissible at curriculum stage {stage}")]
    NotAdmissible { action: String, stage: u8 },
    #[error("{actions} actions for {envs} envs")]
    BatchSize { actions: usize, envs: usize },
    #[error("env {index}: {source}")]
    InBatch { index: usize, source: Box<EnvError> },
    #[error("env snapshot: {0}")]
    Snapshot(String),
    /// A percept that could not be read (the agent's depth frame from a damaged record).
    #[error("the agent's sensors: {0}")]
    Sensor(String),
    /// An episode that went past the step budget (the env truncates at `max_steps`).
    #[error("env {index} did not end its first episode within max_steps ({max_steps})")]
    Unended { index: usize, max_steps: u32 },
}

/// A stored record that does not decode or is inconsistent (a pose record, a free space
/// read back, a buffer of the wrong size); the reader adds the file as `CacheError::Corrupt`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct RecordError(pub String);

impl From<String> for RecordError {
    fn from(m: String) -> RecordError {
        RecordError(m)
    }
}

impl From<&str> for RecordError {
    fn from(m: &str) -> RecordError {
        RecordError(m.to_string())
    }
}

/// A scene list (`data.train_scenes`, `--scenes`) that cannot be read, or names a scene the
/// cache does not hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SceneListError(pub String);

impl From<String> for SceneListError {
    fn from(m: String) -> SceneListError {
        SceneListError(m)
    }
}
