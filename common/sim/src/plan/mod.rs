//! The layer on top of the env core (`crate::env` and what it is built from): what reads the
//! env to plan or to build the policy's inputs, and never the reverse.
//!
//! - `world`: `EgoWorld` (a `World` with each scene's frontier grid, the kinds' near weights
//!   and the kinematic tables) and `EgoEnv` (an `Env` with its episode's egocentric memory,
//!   updated after each of its resets and steps); their snapshots;
//! - `ego`: the egocentric memory and maps; `frontier`: what a view shows and what each cell
//!   is worth to an explorer; `prior`: the kinds' near weights learnt from labels;
//! - `coverage`: what an episode can reach (the kinematic tables, the coverable set);
//! - `policy`: the reference policies (random, the oracle planner, the explorer) and their
//!   evaluation batch; `affordance`: the per-motion inputs, the explorer's terms per motion;
//! - `rulestop`: `[stop]`, the explorer's Stop rule on a policy's own episodes; `stopping`:
//!   what a Stop rule could make of a policy's walks;
//! - `expert`: the imitation expert's tours (privileged: it reads the cache).
//!
//! The modules refer to each other in one direction (world on frontier, prior, ego and
//! coverage; policy on world; affordance on policy; ...), checked by `tests/layers.rs`.

pub mod affordance;
pub mod coverage;
pub mod ego;
pub mod expert;
pub mod frontier;
pub mod policy;
pub mod prior;
pub mod rulestop;
pub mod stopping;
pub mod world;

pub use crate::plan::world::{EgoEnv, EgoEnvSnapshot, EgoWorld};
