//! essg-net's integration tests, one binary: layers against golden PyTorch tensors, the
//! network on real observations, the wire's rebuilt observations and refusals, and the
//! frozen backbone.

#[path = "../../sim/tests/support/mod.rs"]
mod support;

mod backbone;
mod golden;
mod network;
mod wire;
