//! essg-proto: what the essg processes say to each other, and how each process starts.
//!
//! `wire` holds every message and its envelope, `keys` every Zenoh key expression and the
//! validated run and actor ids, `transport` the Zenoh sessions and the one set of connection
//! flags that actor, learner and router share (feature `zenoh`), `cli` the body of every
//! binary's `main` (tracing, error chain, exit code) and `signal` the SIGTERM / SIGINT flag.

pub mod cli;
pub mod keys;
pub mod signal;
#[cfg(feature = "zenoh")]
pub mod transport;
pub mod wire;
