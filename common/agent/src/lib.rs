//! essg-agent: the agent's side of the sensor boundary (`docs/architecture.md`).
//!
//! Each step the environment hands the agent a [`Percept`]: its own pose (odometry), the
//! step count and budget, the last move's bump flag and distance, the current view's depth
//! image and RGB, and the detections of this view (class, 3-D box, soft visibility, and the
//! relations among them). Everything a policy reads at evaluation is built here from the
//! stream of percepts alone:
//! - [`map::Grid`]: an occupancy map (free / occupied / unknown) projected from depth with
//!   the camera's intrinsics, the cells the agent stood in and bumped into, and how well
//!   each occupied cell has been shown (the distance bands of `sight`);
//! - [`memory::SceneMemory`]: the GSSG of the objects detected so far, aggregated as the
//!   paper aggregates local visibilities, with the positions each was seen from;
//! - [`features::Agent`]: the egocentric maps, scalars, clock and per-motion inputs (the
//!   same layout as the privileged egocentric inputs of `essg-sim`, so that the network reads
//!   either), the per-motion inputs computed by marching each motion through the observed
//!   map and counting what its end view would show of it.
//!
//! This crate does not depend on `essg-sim`: the cache, the floor plan, the move tables and
//! the ground truth of unseen objects are out of its reach by construction
//! (`cargo tree -p essg-agent`).

pub mod features;
pub mod map;
pub mod memory;
pub mod percept;
pub mod walk;

pub use features::{Agent, AgentConfig, Layout};
pub use percept::{CameraModel, DepthImage, Detection, Percept, Pose, Relation, SightModel};
