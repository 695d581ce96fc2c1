//! essg-sim's integration tests, one binary: cache files and their refusals, configs, the
//! environment core, the expert, kinematics properties on the real kitchens, the scene
//! graph (visibility, relations, aggregation, the simulator's labels), and the modules'
//! layers (the env core below the planners, no circles).

mod support;

mod cache_files;
mod configs;
mod counterfactual;
mod env_core;
mod expert;
mod kinematics_props;
mod layers;
mod scene_graph;
