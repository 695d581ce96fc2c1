//! essg-sim: everything of an ESSG environment that runs without a network or a transport.
//!
//! Scenes (`scene`, `procgen`, `sources`) become cached environments (`freespace`,
//! `visibility`, `relations`, `render`, `cache`); the environment (`kinematics`, `actions`,
//! `graph`, `reward`, `stagnation`, `env`) steps batches of them; `obs` is what a step
//! contributes to the policy's input as plain data (with the options `ego`, the egocentric
//! maps, and `affordance`, the per-motion inputs) and `netconfig` the network's sizes (both
//! carried by the wire); `policy` holds the reference policies, `expert` the imitation
//! expert's tours and `eval` the paper's metrics. No libtorch and no Zenoh: the frozen
//! ResNet backbone of `essg-cache build --backbone` lives in `essg-net` and reaches the
//! cache builder through the `cache::FeatureExtractor` trait.

pub mod actions;
pub mod affordance;
pub mod cache;
pub mod camera;
pub mod coverage;
pub mod ego;
pub mod env;
pub mod error;
pub mod eval;
pub mod expert;
pub mod freespace;
pub mod frontier;
pub mod geom;
pub mod graph;
pub mod kinematics;
pub mod labels;
pub mod netconfig;
pub mod obs;
pub mod policy;
pub mod prior;
pub mod procgen;
pub mod relations;
pub mod render;
pub mod reward;
pub mod rulestop;
pub mod scene;
pub mod sources;
pub mod stagnation;
pub mod stats;
pub mod stopping;
pub mod visibility;
pub mod vocab;

#[cfg(test)]
mod test_world;
