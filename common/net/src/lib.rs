//! essg-net: the policy network in libtorch (tch), shared by actor inference and learner
//! training. `model` is the network with its heads, `graph` the HGT encoder of the LSSG and
//! GSSG, `obs` the batching of plain observations (`essg_sim::obs`) into tensors, `params`
//! the weights as named tensors for the wire, `error` the crate's typed errors, `backbone` the frozen ResNet18 whose features
//! `essg-cache build --backbone` stores, and `stored` a policy
//! stored in a run folder (checkpoint files, their manifest, the policy's card), `rollout`
//! the batched actor that the
//! in-process and remote actors share (it steps `essg_sim` envs with the network and cuts
//! rollout chunks for the wire), `memory` how the C allocator keeps the tensors libtorch frees.

pub mod backbone;
pub mod error;
pub mod graph;
pub mod memory;
pub mod model;
pub mod obs;
pub mod params;
pub mod rollout;
pub mod stored;

pub use error::NetError;
pub use essg_sim::netconfig::NetConfig;
pub use essg_sim::obs::{observe, visual_needs, CarriedImages, PoseImages, StepObs, VisualNeeds, VisualSource};
pub use model::{masked_entropy, masked_log_softmax, Encoded, Outputs, PolicyNet};
pub use obs::ObsTensors;
