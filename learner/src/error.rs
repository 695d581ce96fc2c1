//! Typed errors of the learner library: updates, imitation, checkpoints, the optimiser and
//! the curriculum's stored state. Each names what is wrong and with what (the file, the
//! tensor, the key), so a user can fix the input; the binaries add the context of the run.

use essg_net::NetError;
use essg_sim::error::{CacheError, ConfigError, EnvError};
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The network, its inputs or its weights.
    #[error(transparent)]
    Net(#[from] NetError),
    #[error(transparent)]
    Cache(#[from] CacheError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A libtorch call failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A file the learner reads or writes (a checkpoint's, a dataset).
    #[error("{}: {message}", .file.display())]
    File { file: PathBuf, message: String },
    /// Stored state (a checkpoint, a dataset, an optimiser's moments) or a block that does
    /// not fit this run.
    #[error("{0}")]
    Mismatch(String),
}

impl TrainError {
    pub fn file(file: impl Into<PathBuf>, message: impl std::fmt::Display) -> TrainError {
        TrainError::File { file: file.into(), message: message.to_string() }
    }

    pub fn mismatch(message: impl Into<String>) -> TrainError {
        TrainError::Mismatch(message.into())
    }
}

/// A message of the learner's own checks (what does not fit, and with what).
impl From<String> for TrainError {
    fn from(m: String) -> TrainError {
        TrainError::Mismatch(m)
    }
}

impl From<&str> for TrainError {
    fn from(m: &str) -> TrainError {
        TrainError::Mismatch(m.to_string())
    }
}

pub type Result<T, E = TrainError> = std::result::Result<T, E>;
