//! The problem: robots, tasks, validated instances and scenario presets.

mod instance;
mod scenario;

pub use instance::{
    Instance, InstanceError, InstanceSpec, Robot, Task, Warning, bounds, check_capacity, check_robot,
    check_task, load_instance, map_path, read_spec, validate,
};
pub use scenario::{
    BASIC_TYPES, Params, Preset, SPECIFIC_TYPES, ScenarioError, generate_instance, instance_seed,
};
