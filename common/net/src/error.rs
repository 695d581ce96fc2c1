//! Typed errors of the network crate: what went wrong between the network, its inputs, its
//! weights and the rollout state, each message naming what disagrees with what.

use essg_sim::error::{CacheError, EnvError};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A libtorch call failed (a tensor conversion or an operation it refused).
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// Reading a cached pose (images, features) for an observation.
    #[error(transparent)]
    Cache(#[from] CacheError),
    /// Stepping or restoring an env.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The network's inputs are not what it reads (a cache without its images, egocentric
    /// inputs of another length, ...).
    #[error("{0}")]
    Inputs(String),
    /// Weights that do not fit this network (a missing, extra or misshapen tensor).
    #[error("{0}")]
    Weights(String),
    /// Rollout chunks that cannot form one block, or a block that cannot become a chunk.
    #[error("{0}")]
    Chunks(String),
    /// A checkpoint's actor state that does not fit this run.
    #[error("{0}")]
    ActorState(String),
    /// A file of a stored policy that cannot be read or written.
    #[error("{}: {message}", .file.display())]
    File { file: PathBuf, message: String },
    /// A checkpoint folder that does not match its manifest.
    #[error("{0}")]
    Damaged(String),
}

pub type Result<T, E = NetError> = std::result::Result<T, E>;
