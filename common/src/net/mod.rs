//! The policy network (shared by actor inference and learner training): config and presets,
//! observations and batching, the HGT graph encoder, and the model with its heads.

pub mod config;
pub mod graph;
pub mod model;
pub mod obs;
pub mod params;

pub use config::NetConfig;
pub use model::{masked_entropy, masked_log_softmax, Encoded, Outputs, PolicyNet};
pub use obs::{observe, CarriedImages, ObsTensors, PoseImages, StepObs, VisualNeeds, VisualSource};
