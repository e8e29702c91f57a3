//! The problem: robots, tasks, validated instances and scenario presets.

mod instance;
mod scenario;
#[cfg(test)]
pub(crate) mod testing;

pub use instance::{
    Instance, InstanceError, InstanceSpec, Robot, Task, Warning, bounds, check_allowed, check_capacity,
    check_robot, check_task, load_instance, map_path, read_spec, validate, within,
};
pub use scenario::{
    BASIC_TYPES, Constraints, Params, Preset, SPECIFIC_TYPES, ScenarioError, constrain, generate_instance,
    instance_seed,
};
