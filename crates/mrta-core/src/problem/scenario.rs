//! Scenario presets with the paper's parameters, seeded.

use rand::seq::index;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::instance::{InstanceSpec, Robot, Task};
use crate::map::{Cell, Components, Connectivity, Grid};

/// A named family of instances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// One payload type: 7 robots, 100 tasks by default.
    Basic,
    /// Two basic payload types every robot carries, four specific types of which each robot
    /// carries one: 15 robots in 4 types, 100 tasks (25 basic, 75 specific) by default.
    Payload,
}

/// The paper's parameters (deadline, capacity and workload are uniform ranges).
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub robots: usize,
    pub tasks: usize,
    pub speed: f64,
    pub deadline: (f64, f64),
    pub capacity: (f64, f64),
    pub workload: (f64, f64),
}

impl Preset {
    pub const ALL: [Preset; 2] = [Preset::Basic, Preset::Payload];

    pub fn as_str(self) -> &'static str {
        match self {
            Preset::Basic => "basic",
            Preset::Payload => "payload",
        }
    }

    pub fn params(self) -> Params {
        let (robots, tasks) = match self {
            Preset::Basic => (7, 100),
            Preset::Payload => (15, 100),
        };
        Params {
            robots,
            tasks,
            speed: 4.0,
            deadline: (36.0, 540.0),
            capacity: (1.0, 2.0),
            workload: (10.0, 15.0),
        }
    }

    pub fn payload_types(self) -> usize {
        match self {
            Preset::Basic => 1,
            Preset::Payload => BASIC_TYPES + SPECIFIC_TYPES,
        }
    }
}

/// The payload preset's types every robot carries, and those each robot carries one of.
pub const BASIC_TYPES: usize = 2;
pub const SPECIFIC_TYPES: usize = 4;

/// Why a scenario cannot be generated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScenarioError {
    #[error(
        "the map's largest component has {free} free cells, fewer than the {needed} robots and tasks to place"
    )]
    TooFewCells { free: usize, needed: usize },
    #[error("the payload preset needs at least {SPECIFIC_TYPES} robots (one per specific type), got {0}")]
    TooFewRobots(usize),
}

/// Robot counts per specific type for the payload preset: each in [lo, hi] where the paper's
/// [2, 6] for 15 robots scales with the fleet, summing to `robots`.
fn type_counts(robots: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let lo = ((2 * robots) as f64 / 15.0).round().max(1.0) as usize;
    let hi = ((6 * robots) as f64 / 15.0).round().max(lo as f64) as usize;
    let (lo, hi) =
        if lo * SPECIFIC_TYPES <= robots && hi * SPECIFIC_TYPES >= robots { (lo, hi) } else { (1, robots) };
    loop {
        let mut counts: Vec<usize> = (0..SPECIFIC_TYPES - 1).map(|_| rng.random_range(lo..=hi)).collect();
        let used: usize = counts.iter().sum();
        if used < robots && (lo..=hi).contains(&(robots - used)) {
            counts.push(robots - used);
            return counts;
        }
    }
}

/// One instance of `preset` on `grid`, robots and tasks on distinct free cells of its largest
/// component. Same inputs, same instance.
///
/// ```
/// use mrta_core::map::{Grid};
/// use mrta_core::problem::{generate_instance, Preset};
/// let grid = Grid::from_fn(20, 20, |_| true);
/// let mut p = Preset::Basic.params();
/// p.robots = 3;
/// p.tasks = 10;
/// let a = generate_instance(Preset::Basic, &p, &grid, "map.map", 42).unwrap();
/// assert_eq!((a.robots.len(), a.tasks.len()), (3, 10));
/// assert!(a.tasks.iter().all(|t| (36.0..=540.0).contains(&t.deadline)));
/// ```
pub fn generate_instance(
    preset: Preset,
    p: &Params,
    grid: &Grid,
    map: &str,
    seed: u64,
) -> Result<InstanceSpec, ScenarioError> {
    let cells = Components::of(grid).largest_cells(grid);
    let needed = p.robots + p.tasks;
    if cells.len() < needed {
        return Err(ScenarioError::TooFewCells { free: cells.len(), needed });
    }
    if preset == Preset::Payload && p.robots < SPECIFIC_TYPES {
        return Err(ScenarioError::TooFewRobots(p.robots));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let picked: Vec<Cell> =
        index::sample(&mut rng, cells.len(), needed).into_iter().map(|i| cells[i]).collect();
    let (robot_cells, task_cells) = picked.split_at(p.robots);
    let types = preset.payload_types();
    let uniform = |rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)| rng.random_range(lo..=hi);

    // Which specific type each robot carries (payload preset only).
    let robot_types: Vec<usize> = match preset {
        Preset::Basic => vec![0; p.robots],
        Preset::Payload => type_counts(p.robots, &mut rng)
            .iter()
            .enumerate()
            .flat_map(|(k, &n)| std::iter::repeat_n(k, n))
            .collect(),
    };
    let robots = robot_cells
        .iter()
        .zip(&robot_types)
        .enumerate()
        .map(|(i, (&cell, &kind))| {
            let capacity = (0..types)
                .map(|k| {
                    let carries = match preset {
                        Preset::Basic => true,
                        Preset::Payload => k < BASIC_TYPES || k == BASIC_TYPES + kind,
                    };
                    if carries { uniform(&mut rng, p.capacity) } else { 0.0 }
                })
                .collect();
            Robot { id: format!("r{i}"), cell, capacity }
        })
        .collect();
    let basic_tasks = p.tasks / 4;
    let tasks = task_cells
        .iter()
        .enumerate()
        .map(|(i, &cell)| {
            let payload = match preset {
                Preset::Basic => 0,
                Preset::Payload if i < basic_tasks => rng.random_range(0..BASIC_TYPES),
                Preset::Payload => BASIC_TYPES + rng.random_range(0..SPECIFIC_TYPES),
            };
            let workload = uniform(&mut rng, p.workload);
            let deadline = uniform(&mut rng, p.deadline);
            Task::new(format!("t{i}"), cell, workload, payload, deadline)
        })
        .collect();
    Ok(InstanceSpec {
        map: map.to_string(),
        connectivity: Connectivity::Eight,
        speed: p.speed,
        payload_types: types,
        robots,
        tasks,
        distances: None,
    })
}

/// Task constraints to add to generated instances: a share of the tasks restricted to a few
/// robots, and priorities drawn from a list.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraints {
    /// The share of tasks (0 to 1) that get a `robots` list.
    pub allowed_share: f64,
    /// A restricted task allows 1 to this many robots, drawn among those equipped for it.
    pub allowed_max: usize,
    /// Each task's priority is drawn uniformly from these (empty: every priority stays 1).
    pub priorities: Vec<f64>,
}

impl Constraints {
    /// Whether these constraints change nothing.
    pub fn is_none(&self) -> bool {
        self.allowed_share == 0.0 && self.priorities.is_empty()
    }
}

/// Adds `c` to `spec` (drawn from `seed`, on a stream of its own: the robots, tasks and
/// distances stay those of the unconstrained instance, so the two compare directly).
///
/// ```
/// use mrta_core::map::Grid;
/// use mrta_core::problem::{Constraints, Preset, constrain, generate_instance};
/// let grid = Grid::from_fn(20, 20, |_| true);
/// let mut spec = generate_instance(Preset::Basic, &Preset::Basic.params(), &grid, "map.map", 1).unwrap();
/// let c = Constraints { allowed_share: 0.3, allowed_max: 3, priorities: vec![1.0, 2.0, 5.0] };
/// constrain(&mut spec, &c, 1);
/// let restricted = spec.tasks.iter().filter(|t| t.robots.is_some()).count();
/// assert!((20..=40).contains(&restricted));
/// assert!(spec.tasks.iter().all(|t| [1.0, 2.0, 5.0].contains(&t.priority)));
/// ```
pub fn constrain(spec: &mut InstanceSpec, c: &Constraints, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC0A5_7A1E);
    for task in &mut spec.tasks {
        if rng.random_bool(c.allowed_share.clamp(0.0, 1.0)) {
            let equipped: Vec<&Robot> =
                spec.robots.iter().filter(|r| r.capacity[task.payload] > 0.0).collect();
            let k = rng.random_range(1..=c.allowed_max.max(1)).min(equipped.len());
            if k > 0 {
                let mut picked = index::sample(&mut rng, equipped.len(), k).into_vec();
                picked.sort_unstable();
                task.robots = Some(picked.into_iter().map(|i| equipped[i].id.clone()).collect());
            }
        }
        if !c.priorities.is_empty() {
            task.priority = c.priorities[rng.random_range(0..c.priorities.len())];
        }
    }
}

/// Seed of instance `index` in a set generated with `seed`: a SplitMix64 step, so sets with
/// nearby seeds share no instances.
pub fn instance_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed.wrapping_add(index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
