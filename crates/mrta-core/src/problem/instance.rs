//! Robots, tasks and validated instances, and the instance JSON shape they share with the API,
//! the trainer and the evaluation.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::map::distance::DistanceRows;
use crate::map::{
    Cell, Connectivity, DistanceCache, DistanceMatrices, Grid, MapError, Matrix, RoutingMap, read_map,
};

/// A robot: where it starts and its work capacity per payload type (0 = not equipped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    pub id: String,
    pub cell: Cell,
    pub capacity: Vec<f64>,
}

/// A task: where it is, how much work it takes, which payload type it needs, and its deadline;
/// optionally which robots may take it and how much it matters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    pub id: String,
    pub cell: Cell,
    pub workload: f64,
    pub payload: usize,
    pub deadline: f64,
    /// Only these robots (ids) may take the task; absent, any robot equipped for its payload.
    /// One id pins the task to that robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robots: Option<Vec<String>>,
    /// The task's weight in `weighted_success_rate` (a positive number, 1 when absent).
    #[serde(default = "default_priority", skip_serializing_if = "is_default_priority")]
    pub priority: f64,
}

fn default_priority() -> f64 {
    1.0
}

fn is_default_priority(p: &f64) -> bool {
    *p == 1.0
}

impl Task {
    /// A task any equipped robot may take, of priority 1.
    pub fn new(id: impl Into<String>, cell: Cell, workload: f64, payload: usize, deadline: f64) -> Self {
        Self { id: id.into(), cell, workload, payload, deadline, robots: None, priority: 1.0 }
    }

    /// Whether the robot with id `robot` may take this task (its `robots` list allows it).
    pub fn allows(&self, robot: &str) -> bool {
        self.robots.as_deref().is_none_or(|ids| ids.iter().any(|id| id == robot))
    }
}

/// The instance JSON as written: not yet checked.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceSpec {
    /// Map path, relative to the instance file.
    pub map: String,
    #[serde(default)]
    pub connectivity: Connectivity,
    pub speed: f64,
    pub payload_types: usize,
    pub robots: Vec<Robot>,
    pub tasks: Vec<Task>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distances: Option<DistanceRows>,
}

/// A checked instance with its distance matrices.
#[derive(Debug, Clone)]
pub struct Instance {
    pub map: String,
    pub connectivity: Connectivity,
    pub speed: f64,
    pub payload_types: usize,
    pub robots: Vec<Robot>,
    pub tasks: Vec<Task>,
    pub distances: DistanceMatrices,
    /// Width and height of the map, in cells (graph features normalise positions by them).
    pub map_size: (u32, u32),
}

/// Why an instance was refused.
#[derive(Debug, thiserror::Error)]
pub enum InstanceError {
    #[error("{file}: cannot read: {source}")]
    Io { file: PathBuf, source: std::io::Error },
    #[error("{file}:{line}:{column}: {message}")]
    Json { file: PathBuf, line: usize, column: usize, message: String },
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    /// Stopped half-way: nobody waited for it any more (see [`crate::cancel`]).
    #[error("cancelled before the distances were complete")]
    Cancelled,
}

fn invalid(field: impl Into<String>, message: impl Into<String>) -> InstanceError {
    InstanceError::Invalid { field: field.into(), message: message.into() }
}

/// Something worth telling the user that does not stop the instance from running.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning {
    pub field: String,
    pub message: String,
}

impl std::fmt::Display for Warning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl Instance {
    /// Checks `spec` against `grid`. Distances come from `spec.distances` when given (checked
    /// for shape and sign), else from `cache` over `map`.
    pub fn new(spec: InstanceSpec, map: &RoutingMap, cache: &DistanceCache) -> Result<Self, InstanceError> {
        validate(&spec, map.grid())?;
        if map.connectivity() != spec.connectivity {
            return Err(invalid("connectivity", "does not match the prepared map's connectivity"));
        }
        let distances = match &spec.distances {
            Some(rows) => distances_from_rows(rows, spec.robots.len(), spec.tasks.len())?,
            None => {
                let robots: Vec<Cell> = spec.robots.iter().map(|r| r.cell).collect();
                let tasks: Vec<Cell> = spec.tasks.iter().map(|t| t.cell).collect();
                let stop = crate::cores::checkpoint;
                (cache.matrices_until(map, &robots, &tasks, stop)).ok_or(InstanceError::Cancelled)?
            }
        };
        let map_size = (map.grid().width(), map.grid().height());
        let InstanceSpec { map, connectivity, speed, payload_types, robots, tasks, .. } = spec;
        Ok(Self { map, connectivity, speed, payload_types, robots, tasks, distances, map_size })
    }

    /// Back to the JSON shape; `with_distances` fills `distances`.
    pub fn to_spec(&self, with_distances: bool) -> InstanceSpec {
        InstanceSpec {
            map: self.map.clone(),
            connectivity: self.connectivity,
            speed: self.speed,
            payload_types: self.payload_types,
            robots: self.robots.clone(),
            tasks: self.tasks.clone(),
            distances: with_distances.then(|| DistanceRows {
                robot_task: self.distances.robot_task.to_rows(),
                task_task: self.distances.task_task.to_rows(),
            }),
        }
    }

    /// Whether task `t`'s `robots` list lets robot `r` take it.
    pub fn allowed(&self, r: usize, t: usize) -> bool {
        self.tasks[t].allows(&self.robots[r].id)
    }

    /// Whether robot `r` can ever do task `t`: allowed to, equipped for its payload and able
    /// to reach it.
    pub fn can_serve(&self, r: usize, t: usize) -> bool {
        self.allowed(r, t)
            && self.robots[r].capacity[self.tasks[t].payload] > 0.0
            && self.distances.robot_task.get(r, t).is_some()
    }

    /// Tasks that no robot can serve: reported, not fatal; the simulator leaves them unassigned.
    pub fn warnings(&self) -> Vec<Warning> {
        (0..self.tasks.len())
            .filter(|&t| !(0..self.robots.len()).any(|r| self.can_serve(r, t)))
            .map(|t| {
                let task = &self.tasks[t];
                let who = match &task.robots {
                    None => "no robot".to_string(),
                    Some(ids) => format!("none of its allowed robots {ids:?}"),
                };
                Warning {
                    field: format!("tasks[{t}]"),
                    message: format!(
                        "task {:?} (payload {}) cannot be served: {who} is equipped for its payload and can reach its cell",
                        task.id, task.payload
                    ),
                }
            })
            .collect()
    }

    /// The sum of the tasks' priorities (the denominator of `weighted_success_rate`).
    pub fn total_priority(&self) -> f64 {
        self.tasks.iter().map(|t| t.priority).sum()
    }

    /// The largest deadline (D_max in the reward), at least a tiny positive number.
    pub fn max_deadline(&self) -> f64 {
        self.tasks.iter().map(|t| t.deadline).fold(f64::MIN_POSITIVE, f64::max)
    }
}

/// The ranges numbers must be in, so that every time the simulator computes stays finite (a
/// service time is at most workload / capacity = 1e12, a travel time at most a path of every
/// cell of the largest map over the slowest speed) and exact enough to compare.
pub mod bounds {
    /// Cells per time unit.
    pub const SPEED: (f64, f64) = (1e-3, 1e6);
    /// Work units per time unit, for an equipped robot (0 = not equipped).
    pub const CAPACITY: (f64, f64) = (1e-3, 1e9);
    pub const WORKLOAD: (f64, f64) = (1e-6, 1e9);
    pub const DEADLINE: (f64, f64) = (1e-6, 1e12);
    /// A task's weight: the ratio of the largest to the smallest stays exact in a sum.
    pub const PRIORITY: (f64, f64) = (1e-6, 1e6);
    /// Event times of a live fleet.
    pub const TIME: (f64, f64) = (0.0, 1e12);
}

/// Field-by-field checks of a spec against its grid.
pub fn validate(spec: &InstanceSpec, grid: &Grid) -> Result<(), InstanceError> {
    within("speed", spec.speed, bounds::SPEED)?;
    if spec.payload_types == 0 {
        return Err(invalid("payload_types", "must be at least 1"));
    }
    if spec.robots.is_empty() {
        return Err(invalid("robots", "needs at least one robot"));
    }
    if spec.tasks.is_empty() {
        return Err(invalid("tasks", "needs at least one task"));
    }
    let mut ids = std::collections::HashMap::new();
    for (i, r) in spec.robots.iter().enumerate() {
        let field = format!("robots[{i}]");
        unique_id(&mut ids, &r.id, format!("{field}.id"), "robots")?;
        check_robot(&field, r, grid, spec.payload_types)?;
    }
    let robot_ids: std::collections::HashSet<&str> = ids.keys().copied().collect();
    ids.clear();
    for (i, t) in spec.tasks.iter().enumerate() {
        let field = format!("tasks[{i}]");
        unique_id(&mut ids, &t.id, format!("{field}.id"), "tasks")?;
        check_task(&field, t, grid, spec.payload_types)?;
        check_allowed(&format!("{field}.robots"), t.robots.as_deref(), |id| robot_ids.contains(id))?;
    }
    Ok(())
}

/// Checks a task's `robots` list (named `field` in errors): not empty, no id twice, and every
/// id one that `known` accepts (a robot of the instance or the fleet).
pub fn check_allowed(
    field: &str,
    robots: Option<&[String]>,
    known: impl Fn(&str) -> bool,
) -> Result<(), InstanceError> {
    let Some(ids) = robots else { return Ok(()) };
    if ids.is_empty() {
        return Err(invalid(
            field,
            "must name at least one robot (leave it out to let any robot take the task)",
        ));
    }
    for (k, id) in ids.iter().enumerate() {
        if !known(id) {
            return Err(invalid(format!("{field}[{k}]"), format!("no robot {id:?}")));
        }
        if ids[..k].contains(id) {
            return Err(invalid(format!("{field}[{k}]"), format!("robot {id:?} is listed twice")));
        }
    }
    Ok(())
}

/// Checks one robot (named `field` in errors) against the grid, except for its id's uniqueness.
pub fn check_robot(field: &str, r: &Robot, grid: &Grid, payload_types: usize) -> Result<(), InstanceError> {
    if r.id.is_empty() {
        return Err(invalid(format!("{field}.id"), "must not be empty"));
    }
    free_cell(format!("{field}.cell"), r.cell, grid)?;
    check_capacity(&format!("{field}.capacity"), &r.capacity, payload_types)
}

/// Checks a capacity vector: one finite entry >= 0 per payload type.
pub fn check_capacity(field: &str, capacity: &[f64], payload_types: usize) -> Result<(), InstanceError> {
    if capacity.len() != payload_types {
        return Err(invalid(
            field,
            format!("has {} entries, expected payload_types = {payload_types}", capacity.len()),
        ));
    }
    for (k, &c) in capacity.iter().enumerate() {
        if c != 0.0 {
            let (lo, hi) = bounds::CAPACITY;
            if !(lo..=hi).contains(&c) {
                let message = format!("must be 0 (not equipped) or in [{lo:e}, {hi:e}], got {c}");
                return Err(invalid(format!("{field}[{k}]"), message));
            }
        }
    }
    Ok(())
}

/// Checks one task (named `field` in errors) against the grid, except for its id's uniqueness
/// and its `robots` list ([`check_allowed`]).
pub fn check_task(field: &str, t: &Task, grid: &Grid, payload_types: usize) -> Result<(), InstanceError> {
    if t.id.is_empty() {
        return Err(invalid(format!("{field}.id"), "must not be empty"));
    }
    free_cell(format!("{field}.cell"), t.cell, grid)?;
    // a task always takes time: an idle report at the moment a task was given is a repeat
    within(&format!("{field}.workload"), t.workload, bounds::WORKLOAD)?;
    within(&format!("{field}.deadline"), t.deadline, bounds::DEADLINE)?;
    within(&format!("{field}.priority"), t.priority, bounds::PRIORITY)?;
    if t.payload >= payload_types {
        return Err(invalid(
            format!("{field}.payload"),
            format!("{} is out of range: payload_types = {payload_types}", t.payload),
        ));
    }
    Ok(())
}

/// `v` within `[lo, hi]` (NaN never is).
pub fn within(field: &str, v: f64, (lo, hi): (f64, f64)) -> Result<(), InstanceError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(invalid(field, format!("must be in [{lo:e}, {hi:e}], got {v}")))
    }
}

fn free_cell(field: String, c: Cell, grid: &Grid) -> Result<(), InstanceError> {
    if !grid.contains(c) {
        Err(invalid(field, format!("cell {c} is outside the {}x{} map", grid.width(), grid.height())))
    } else if !grid.is_free(c) {
        Err(invalid(field, format!("cell {c} is blocked")))
    } else {
        Ok(())
    }
}

fn unique_id<'a>(
    seen: &mut std::collections::HashMap<&'a str, usize>,
    id: &'a str,
    field: String,
    list: &str,
) -> Result<(), InstanceError> {
    if id.is_empty() {
        return Err(invalid(field, "must not be empty"));
    }
    let index = seen.len();
    if let Some(first) = seen.insert(id, index) {
        return Err(invalid(field, format!("duplicate id {id:?} (first used by {list}[{first}])")));
    }
    Ok(())
}

fn distances_from_rows(
    rows: &DistanceRows,
    n_robots: usize,
    n_tasks: usize,
) -> Result<DistanceMatrices, InstanceError> {
    let matrix = |name: &str, m: &[Vec<Option<f64>>], n_rows: usize| -> Result<Matrix, InstanceError> {
        if m.len() != n_rows {
            return Err(invalid(
                format!("distances.{name}"),
                format!("has {} rows, expected {n_rows}", m.len()),
            ));
        }
        for (i, row) in m.iter().enumerate() {
            for (j, d) in row.iter().enumerate() {
                if let Some(d) = *d
                    && !(d.is_finite() && d >= 0.0)
                {
                    return Err(invalid(
                        format!("distances.{name}[{i}][{j}]"),
                        format!("must be a finite number >= 0 or null, got {d}"),
                    ));
                }
            }
        }
        Matrix::from_rows(m, n_tasks).map_err(|i| {
            invalid(
                format!("distances.{name}[{i}]"),
                format!("has {} entries, expected {n_tasks}", m[i].len()),
            )
        })
    };
    Ok(DistanceMatrices {
        robot_task: matrix("robot_task", &rows.robot_task, n_robots)?,
        task_task: matrix("task_task", &rows.task_task, n_tasks)?,
    })
}

/// Reads an instance file, its map (relative to the file) and its distances.
pub fn load_instance(path: &Path, cache: &DistanceCache) -> Result<Instance, InstanceError> {
    let spec = read_spec(path)?;
    let map_path = map_path(path, &spec.map);
    let grid = read_map(&map_path)?;
    let map = RoutingMap::new(map_path.to_string_lossy(), Arc::new(grid), spec.connectivity);
    Instance::new(spec, &map, cache)
}

/// The map file an instance names, resolved against the instance file's folder.
pub fn map_path(instance_file: &Path, map: &str) -> PathBuf {
    instance_file.parent().unwrap_or(Path::new("")).join(map)
}

/// Parses an instance file without checking it against its map.
pub fn read_spec(path: &Path) -> Result<InstanceSpec, InstanceError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| InstanceError::Io { file: path.to_path_buf(), source })?;
    serde_json::from_str(&text).map_err(|e| InstanceError::Json {
        file: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string().split(" at line ").next().unwrap_or_default().to_string(),
    })
}
