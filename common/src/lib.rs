//! essg-common: the library every essg process shares.
//!
//! Scenes (`scene`, `procgen`) become cached environments (`freespace`, `visibility`,
//! `relations`, `render`, `cache`); the environment (`kinematics`, `actions`, `graph`,
//! `reward`, `env`) steps batches of them; `policy` holds the reference policies,
//! `expert` the imitation-learning expert tours and `eval` the paper's metrics. `rollout`
//! is the batched actor shared by local and remote actors; `wire`, `keys` and `transport`
//! are what actors and the learner say over Zenoh.

pub mod backbone;
pub mod cache;
pub mod camera;
pub mod error;
pub mod freespace;
pub mod geom;
pub mod kinematics;
pub mod net;
pub mod labels;
pub mod relations;
pub mod render;
pub mod scene;
pub mod visibility;
pub mod vocab;
pub mod actions;
pub mod env;
pub mod graph;
pub mod reward;
pub mod stagnation;
pub mod policy;
pub mod expert;
pub mod eval;
pub mod sources;
pub mod procgen;
pub mod rollout;
pub mod wire;
pub mod keys;
pub mod transport;
