//! Cached environments: everything an actor needs per pose, computed once from a layout and
//! stored in one memory-mapped LMDB file (see `format` for the layout of the records).

pub mod build;
pub mod format;
mod lmdb;
pub mod reader;

pub use build::{build_cache, build_cache_with, scene_views, FeatureExtractor, Progress};
pub use format::{CacheMeta, CacheParams, SceneRecord, SceneSummary, FORMAT_VERSION};
pub use lmdb::check_file;
pub use reader::{Cache, CachedScene, DepthReader, VerifyReport};
