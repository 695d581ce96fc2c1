//! essg-sim: everything of an ESSG environment that runs without a network or a transport,
//! in two layers.
//!
//! The env core: scenes (`scene`, `procgen`, `sources`) become cached environments
//! (`freespace`, `visibility`, `relations`, `render`, `cache`); the environment
//! (`kinematics`, `actions`, `graph`, `reward`, `stagnation`, `env`) steps batches of them and
//! `eval` runs and scores episodes (the paper's metrics); `ego_config` is the `[env.ego]`
//! table the env's config carries and `netconfig` the network's sizes (both carried by the
//! wire). The core holds the ground truth and never refers to the layer above it.
//!
//! On top of it (`plan`): the egocentric memory and maps (`plan::ego`), the frontier and its
//! priors (`plan::frontier`, `plan::prior`), coverage and the kinematic tables
//! (`plan::coverage`), the reference policies and planners (`plan::policy`), the per-motion
//! inputs (`plan::affordance`), the Stop rules and their analysis (`plan::rulestop`,
//! `plan::stopping`), the imitation expert's tours (`plan::expert`), and the world and env
//! with these layers (`plan::EgoWorld`, `plan::EgoEnv`). `obs`, what a step contributes to the
//! policy's input as plain data, is built from both. A test (`tests/layers.rs`) holds the
//! layers apart and the modules free of circles.
//!
//! No libtorch and no Zenoh: the frozen ResNet backbone of `essg-cache build --backbone`
//! lives in `essg-net` and reaches the cache builder through the `cache::FeatureExtractor`
//! trait.

pub mod actions;
pub mod cache;
pub mod camera;
pub mod durable;
pub mod ego_config;
pub mod env;
pub mod error;
pub mod eval;
pub mod freespace;
pub mod geom;
pub mod graph;
pub mod kinematics;
pub mod labels;
pub mod netconfig;
pub mod procgen;
pub mod relations;
pub mod render;
pub mod reward;
pub mod scene;
pub mod sensors;
pub mod sources;
pub mod stagnation;
pub mod stats;
pub mod visibility;
pub mod vocab;

pub mod plan;

pub mod obs;

#[cfg(test)]
mod test_world;
