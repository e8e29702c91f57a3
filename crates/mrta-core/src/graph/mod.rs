//! Heterogeneous-graph features of a decision state, spec version 1 (docs/graph-features.md;
//! `training/mrta_train/features.py` is the reference the golden vectors come from).

mod features;

pub use features::{
    EDGE_FEATURES, GraphFeatures, GraphState, SPEC_VERSION, robot_feature_count, task_feature_count,
};
