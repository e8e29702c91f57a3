//! Builds the model inputs for the decision robot from a simulator state, and keeps them up to
//! date between decisions of one episode.

use crate::sim::{Location, SimState};

/// The feature spec this builder implements; model cards must name the same.
pub const SPEC_VERSION: u32 = 1;
/// Attributes per robot-task edge.
pub const EDGE_FEATURES: usize = 4;

pub const fn robot_feature_count(payload_types: usize) -> usize {
    9 + payload_types
}

pub const fn task_feature_count(payload_types: usize) -> usize {
    5 + payload_types
}

/// The ONNX inputs of one state (batch of one), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphFeatures {
    pub robots: usize,
    pub tasks: usize,
    pub payload_types: usize,
    /// [R, 9 + P]
    pub robot_x: Vec<f32>,
    /// [T, 5 + P]
    pub task_x: Vec<f32>,
    /// [R, T, 4]
    pub edge_x: Vec<f32>,
    /// [R, T]
    pub edge_mask: Vec<bool>,
    /// [T]: valid tasks of the decision robot
    pub action_mask: Vec<bool>,
    pub robot: usize,
}

impl GraphFeatures {
    /// Features of `state` with `robot` deciding, built from scratch. Times are normalised by
    /// the largest deadline D, positions by the map size, distances by the map diagonal; t0 is
    /// the robot's time.
    pub fn build(state: &SimState<'_>, robot: usize) -> Self {
        let mut graph = GraphState::default();
        graph.update(state, robot);
        graph.features
    }
}

/// What a robot's edge row was computed from: it is stale once the robot moves.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RowKey {
    time: f64,
    at: Location,
}

/// The features of one episode kept between decisions. A decision moves one robot and takes
/// one task off the pending list, so [`GraphState::update`] recomputes the node features (a few
/// numbers per node, all `t0`-relative), the edge rows of the robots that moved and the
/// columns of the tasks that stopped being pending, and reports which rows changed: a model
/// can then refresh whatever it derives from those rows alone.
#[derive(Debug, Clone)]
pub struct GraphState {
    features: GraphFeatures,
    episode: Option<u64>,
    rows: Vec<RowKey>,
    pending: Vec<bool>,
    changed: Vec<usize>,
    removed: Vec<usize>,
    rebuilt: bool,
}

impl Default for GraphState {
    fn default() -> Self {
        let features = GraphFeatures {
            robots: 0,
            tasks: 0,
            payload_types: 0,
            robot_x: Vec::new(),
            task_x: Vec::new(),
            edge_x: Vec::new(),
            edge_mask: Vec::new(),
            action_mask: Vec::new(),
            robot: 0,
        };
        Self {
            features,
            episode: None,
            rows: Vec::new(),
            pending: Vec::new(),
            changed: Vec::new(),
            removed: Vec::new(),
            rebuilt: false,
        }
    }
}

/// Instance-wide normalisers.
struct Scale {
    d_max: f64,
    diag: f64,
    w: f64,
    h: f64,
    cap_max: f64,
    w_max: f64,
}

impl Scale {
    fn of(state: &SimState<'_>) -> Self {
        let inst = state.instance();
        let (w, h) = (f64::from(inst.map_size.0), f64::from(inst.map_size.1));
        Self {
            d_max: inst.max_deadline(),
            diag: (w * w + h * h).sqrt(),
            w,
            h,
            cap_max: inst
                .robots
                .iter()
                .flat_map(|r| r.capacity.iter().copied())
                .fold(0.0, f64::max)
                .max(1e-9),
            w_max: inst.tasks.iter().map(|t| t.workload).fold(0.0, f64::max).max(1e-9),
        }
    }
}

impl GraphState {
    /// The features as of the last update.
    pub fn features(&self) -> &GraphFeatures {
        &self.features
    }

    /// Robot rows whose edges the last update recomputed (every row after a rebuild).
    pub fn changed_rows(&self) -> &[usize] {
        &self.changed
    }

    /// Tasks the last update found no longer pending (their edge columns are now empty).
    pub fn removed_tasks(&self) -> &[usize] {
        &self.removed
    }

    /// Which tasks are pending, as of the last update.
    pub fn pending(&self) -> &[bool] {
        &self.pending
    }

    /// Whether the last update started from scratch (a new episode).
    pub fn rebuilt(&self) -> bool {
        self.rebuilt
    }

    /// Brings the features up to `state` with `robot` deciding. A state of another episode,
    /// or one where a task became pending again, is rebuilt from scratch.
    pub fn update(&mut self, state: &SimState<'_>, robot: usize) -> &GraphFeatures {
        let inst = state.instance();
        let (n_r, n_t) = (inst.robots.len(), inst.tasks.len());
        let rebuild = self.episode != Some(state.episode())
            || self.rows.len() != n_r
            || self.pending.len() != n_t
            || (0..n_t).any(|t| state.is_pending(t) && !self.pending[t]);
        let scale = Scale::of(state);
        let f = &mut self.features;
        if rebuild {
            *f = GraphFeatures {
                robots: n_r,
                tasks: n_t,
                payload_types: inst.payload_types,
                robot_x: Vec::new(),
                task_x: Vec::new(),
                edge_x: vec![0.0; n_r * n_t * EDGE_FEATURES],
                edge_mask: vec![false; n_r * n_t],
                action_mask: Vec::new(),
                robot,
            };
            self.episode = Some(state.episode());
            self.pending = vec![true; n_t];
            self.rows.clear();
        }
        self.rebuilt = rebuild;
        self.changed.clear();
        self.removed.clear();
        // Columns of tasks no longer pending: no edges.
        for t in 0..n_t {
            if self.pending[t] && !state.is_pending(t) {
                self.pending[t] = false;
                self.removed.push(t);
                for r in 0..n_r {
                    let i = r * n_t + t;
                    f.edge_mask[i] = false;
                    f.edge_x[i * EDGE_FEATURES..(i + 1) * EDGE_FEATURES].fill(0.0);
                }
            }
        }
        // Rows of robots that moved.
        for r in 0..n_r {
            let rs = state.robot(r);
            let key = RowKey { time: rs.time, at: rs.at };
            if self.rows.get(r) == Some(&key) {
                continue;
            }
            edge_row(state, r, &scale, &mut f.edge_x, &mut f.edge_mask);
            if r < self.rows.len() {
                self.rows[r] = key;
            } else {
                self.rows.push(key);
            }
            self.changed.push(r);
        }
        f.robot = robot;
        node_features(state, robot, &scale, &mut f.robot_x, &mut f.task_x);
        f.action_mask = state.mask(robot);
        &self.features
    }
}

/// Robot `r`'s edges to every task: [T, 4] attributes and [T] mask.
fn edge_row(state: &SimState<'_>, r: usize, s: &Scale, edge_x: &mut [f32], edge_mask: &mut [bool]) {
    let inst = state.instance();
    let n_t = inst.tasks.len();
    let time = state.robot(r).time;
    for t in 0..n_t {
        let i = r * n_t + t;
        let attrs = &mut edge_x[i * EDGE_FEATURES..(i + 1) * EDGE_FEATURES];
        // an edge joins the robot to each task it could take: pending, allowed, equipped, reachable
        let (Some(d), Some(service), true) =
            (state.distance(r, t), state.service_time(r, t), state.is_pending(t) && inst.allowed(r, t))
        else {
            edge_mask[i] = false;
            attrs.fill(0.0);
            continue;
        };
        let travel = d / inst.speed;
        let finish = time + travel + service;
        let slack = ((inst.tasks[t].deadline - finish) / s.d_max).clamp(-1.0, 1.0);
        edge_mask[i] = true;
        attrs.copy_from_slice(&[
            (1.0 - d / s.diag) as f32,
            (travel / s.d_max) as f32,
            slack as f32,
            (service / s.d_max) as f32,
        ]);
    }
}

/// Robot and task node features; everything `t0`-relative, so recomputed at every decision.
fn node_features(
    state: &SimState<'_>,
    robot: usize,
    s: &Scale,
    robot_x: &mut Vec<f32>,
    task_x: &mut Vec<f32>,
) {
    let inst = state.instance();
    let p = inst.payload_types;
    let t0 = state.robot(robot).time;
    robot_x.clear();
    for (r, rs) in state.robots().iter().enumerate() {
        let cell = match rs.at {
            Location::Start => inst.robots[r].cell,
            Location::Task(t) => inst.tasks[t].cell,
        };
        let arrive = state.visits()[r].last().map_or(0.0, |v| v.arrive);
        let idle = rs.time <= t0;
        let moving = !idle && t0 < arrive;
        let active = rs.active && state.valid_tasks(r).next().is_some();
        robot_x.push((f64::from(cell.x) / s.w) as f32);
        robot_x.push((f64::from(cell.y) / s.h) as f32);
        robot_x.push(((rs.time - t0) / s.d_max) as f32);
        robot_x.push((rs.time / s.d_max) as f32);
        robot_x.extend(inst.robots[r].capacity.iter().map(|&c| (c / s.cap_max) as f32));
        for flag in [idle, moving, !idle && !moving, r == robot, active] {
            robot_x.push(f32::from(u8::from(flag)));
        }
    }
    task_x.clear();
    for (t, task) in inst.tasks.iter().enumerate() {
        task_x.push((f64::from(task.cell.x) / s.w) as f32);
        task_x.push((f64::from(task.cell.y) / s.h) as f32);
        task_x.push((task.deadline / s.d_max) as f32);
        task_x.push(((task.deadline - t0) / s.d_max) as f32);
        task_x.push(f32::from(u8::from(state.is_pending(t))));
        task_x.extend((0..p).map(|k| if k == task.payload { (task.workload / s.w_max) as f32 } else { 0.0 }));
    }
}
