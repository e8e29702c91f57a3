//! The asynchronous allocation MDP (Algorithm 1 of the paper).
//!
//! The decision robot is the active robot with the smallest time (ties: lowest index). Its
//! valid tasks are pending, allowed (the task's `robots` list, when it has one, names it),
//! payload-compatible and reachable; a robot with none becomes
//! inactive for good (pending tasks only ever shrink). Assigning task t to robot r:
//! `arrive = time_r + d / speed`, `finish = arrive + workload_t / capacity_r[payload_t]`, the
//! robot moves to the task's cell and its time becomes `finish`.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::problem::Instance;

static EPISODES: AtomicU64 = AtomicU64::new(0);

/// Where a robot is: its start cell or the cell of the last task it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    Start,
    Task(usize),
}

/// One robot's part of the state.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// When the robot is next idle.
    pub time: f64,
    pub at: Location,
    /// Where it set out from for the task it is on (where it was idle when it took it); where
    /// it is when idle.
    pub from: Location,
    /// False once the robot has no valid task left.
    pub active: bool,
}

impl RobotState {
    /// Idle at `time` and `at`.
    pub fn idle(time: f64, at: Location) -> Self {
        Self { time, at, from: at, active: true }
    }
}

/// One task done by one robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Visit {
    pub task: usize,
    pub arrive: f64,
    pub start: f64,
    pub finish: f64,
    pub on_time: bool,
}

/// An assignment the state refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("robot index {robot} is out of range ({robots} robots)")]
    NoSuchRobot { robot: usize, robots: usize },
    #[error("task index {task} is out of range ({tasks} tasks)")]
    NoSuchTask { task: usize, tasks: usize },
    #[error("task {task} is not valid for robot {robot}: {reason}")]
    InvalidTask { robot: usize, task: usize, reason: &'static str },
}

/// An episode's progress without its instance: what a long-lived session keeps between events
/// (the state borrows its instance, the session owns it). The default is the progress of no
/// robots and no tasks, a placeholder while a state borrows the real one.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    episode: u64,
    robots: Vec<RobotState>,
    pending: Vec<bool>,
    n_pending: usize,
    visits: Vec<Vec<Visit>>,
}

impl Progress {
    /// A new episode id for the same progress: for when the instance itself changed (a
    /// robot's cell, say), so per-episode caches of policies start over.
    pub fn renew(&mut self) {
        self.episode = EPISODES.fetch_add(1, Ordering::Relaxed);
    }

    pub fn robot(&self, r: usize) -> &RobotState {
        &self.robots[r]
    }

    pub fn is_pending(&self, t: usize) -> bool {
        self.pending[t]
    }

    pub fn pending_count(&self) -> usize {
        self.n_pending
    }

    /// Tasks each robot has done (or is doing) so far, in order.
    pub fn visits(&self) -> &[Vec<Visit>] {
        &self.visits
    }

    /// A new pending task at the end; the caller appends it to the instance too.
    pub fn push_task(&mut self) {
        self.pending.push(true);
        self.n_pending += 1;
    }

    /// Drops pending task `t`; the caller removes it from the instance too. Later tasks move
    /// down one index, in the visits and the robots' locations alike.
    pub fn remove_task(&mut self, t: usize) {
        debug_assert!(self.pending[t], "only a pending task can be removed");
        self.pending.remove(t);
        self.n_pending -= 1;
        let shift = |i: &mut usize| {
            if *i > t {
                *i -= 1;
            }
        };
        self.visits.iter_mut().flatten().for_each(|v| shift(&mut v.task));
        for robot in &mut self.robots {
            for at in [&mut robot.at, &mut robot.from] {
                if let Location::Task(i) = at {
                    shift(i);
                }
            }
        }
    }

    /// A new robot at the end, idle at its start cell at `time`; the caller appends it to the
    /// instance too.
    pub fn push_robot(&mut self, time: f64) {
        self.robots.push(RobotState::idle(time, Location::Start));
        self.visits.push(Vec::new());
    }

    /// Robot `r` stops at `time` for good (until reported idle again). A task it would finish
    /// after `time` is not done: it goes back to pending and is returned.
    pub fn retire(&mut self, r: usize, time: f64) -> Option<usize> {
        self.release(r, time, false)
    }

    /// Robot `r`, idle with nothing to give back, stops for good (until reported idle again).
    pub fn retire_idle(&mut self, r: usize) {
        self.robots[r].active = false;
    }

    /// The task robot `r` is on its way to at `time` (given to it, not yet reached).
    pub fn heading_to(&self, r: usize, time: f64) -> Option<usize> {
        self.visits[r].last().filter(|v| v.arrive > time).map(|v| v.task)
    }

    /// Where robot `r` set out from for its current task: where it was idle when it took it
    /// (a reported cell is its start, [`Location::Start`]).
    pub fn origin(&self, r: usize) -> Location {
        self.robots[r].from
    }

    /// [`Progress::retire`], except that the robot stays `active`: it may take work again.
    /// A robot that gives up its task is back where it set out from.
    pub fn release(&mut self, r: usize, time: f64, active: bool) -> Option<usize> {
        let unfinished = self.visits[r].last().filter(|v| v.finish > time).map(|v| v.task);
        let mut at = self.robots[r].at;
        if let Some(t) = unfinished {
            self.visits[r].pop();
            self.pending[t] = true;
            self.n_pending += 1;
            at = self.robots[r].from;
        }
        self.robots[r] = RobotState { time, at, from: at, active };
        unfinished
    }

    /// Robot `r` reports its current task (its last visit) done at `time`: a fact, early or
    /// late, so the visit ends then (and was reached by then) and is never released again.
    /// `deadline` is the task's.
    pub fn finish_visit(&mut self, r: usize, time: f64, deadline: f64) {
        if let Some(v) = self.visits[r].last_mut() {
            (v.arrive, v.start, v.finish) = (v.arrive.min(time), v.start.min(time), time);
            v.on_time = time <= deadline;
        }
    }
}

/// How an episode went ([`SimState::outcome`]), or a schedule: the priority done on time
/// (a sum of priorities, or a schedule's weighted success rate), and the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub on_time: f64,
    pub reward: f64,
}

impl Outcome {
    /// Whether this beats `other`: more priority done on time, then a higher reward. Sums
    /// within rounding of each other are equal: the same tasks on time add the same
    /// priorities in another order.
    pub fn beats(self, other: Outcome) -> bool {
        let tie = (self.on_time - other.on_time).abs()
            <= 1e-9 * self.on_time.abs().max(other.on_time.abs()).max(1.0);
        if tie { self.reward > other.reward } else { self.on_time > other.on_time }
    }
}

/// The simulation state of one episode.
#[derive(Debug, Clone)]
pub struct SimState<'a> {
    instance: &'a Instance,
    /// Everything that changes: the state is its progress on a borrowed instance.
    p: Progress,
}

impl<'a> SimState<'a> {
    /// Every robot at its start cell at time 0, every task pending.
    pub fn new(instance: &'a Instance) -> Self {
        let robots = vec![RobotState::idle(0.0, Location::Start); instance.robots.len()];
        let p = Progress {
            episode: EPISODES.fetch_add(1, Ordering::Relaxed),
            robots,
            pending: vec![true; instance.tasks.len()],
            n_pending: instance.tasks.len(),
            visits: vec![Vec::new(); instance.robots.len()],
        };
        Self { instance, p }
    }

    pub fn instance(&self) -> &'a Instance {
        self.instance
    }

    /// The progress, to resume later with [`SimState::resume`].
    pub fn into_progress(self) -> Progress {
        self.p
    }

    /// Resumes `progress` on `instance` (the one it was made on, possibly updated in place
    /// with the same robots and tasks).
    pub fn resume(instance: &'a Instance, p: Progress) -> Self {
        debug_assert_eq!((p.robots.len(), p.pending.len()), (instance.robots.len(), instance.tasks.len()));
        Self { instance, p }
    }

    /// A robot reports itself idle at `time` and `at`, which may differ from what the
    /// simulator expected (a live fleet is late or early, or moved elsewhere). It becomes
    /// active again; the caller checks that the report is plausible.
    pub fn report_idle(&mut self, r: usize, time: f64, at: Location) {
        self.p.robots[r] = RobotState::idle(time, at);
    }

    /// A process-unique id of this episode (clones share it): lets a policy keep per-episode
    /// caches and know when a state belongs to another episode.
    pub fn episode(&self) -> u64 {
        self.p.episode
    }

    pub fn robots(&self) -> &[RobotState] {
        &self.p.robots
    }

    pub fn robot(&self, r: usize) -> &RobotState {
        &self.p.robots[r]
    }

    pub fn is_pending(&self, t: usize) -> bool {
        self.p.pending[t]
    }

    pub fn pending_count(&self) -> usize {
        self.p.n_pending
    }

    /// Tasks each robot has done so far, in order.
    pub fn visits(&self) -> &[Vec<Visit>] {
        &self.p.visits
    }

    /// Grid distance from robot `r`'s location to task `t`, `None` when unreachable.
    pub fn distance(&self, r: usize, t: usize) -> Option<f64> {
        let d = &self.instance.distances;
        match self.p.robots[r].at {
            Location::Start => d.robot_task.get(r, t),
            Location::Task(from) => d.task_task.get(from, t),
        }
    }

    /// Travel time from robot `r`'s location to task `t`.
    pub fn travel_time(&self, r: usize, t: usize) -> Option<f64> {
        self.distance(r, t).map(|d| d / self.instance.speed)
    }

    /// Time robot `r` needs to do task `t` once there; `None` when not equipped.
    pub fn service_time(&self, r: usize, t: usize) -> Option<f64> {
        let task = &self.instance.tasks[t];
        let cap = self.instance.robots[r].capacity[task.payload];
        (cap > 0.0).then(|| task.workload / cap)
    }

    /// When robot `r` would finish task `t` if it went there now.
    pub fn finish_time(&self, r: usize, t: usize) -> Option<f64> {
        Some(self.p.robots[r].time + self.travel_time(r, t)? + self.service_time(r, t)?)
    }

    /// Whether robot `r` would finish task `t` by its deadline if it went there now.
    pub fn on_time(&self, r: usize, t: usize) -> bool {
        self.finish_time(r, t).is_some_and(|f| f <= self.instance.tasks[t].deadline)
    }

    /// Why task `t` is not valid for robot `r` (pending, allowed, payload-compatible,
    /// reachable).
    fn invalid_reason(&self, r: usize, t: usize) -> Option<&'static str> {
        if !self.p.pending[t] {
            Some("it is not pending")
        } else if !self.instance.allowed(r, t) {
            Some("the robot is not in the task's `robots` list")
        } else if self.service_time(r, t).is_none() {
            Some("the robot is not equipped for its payload")
        } else if self.distance(r, t).is_none() {
            Some("its cell is unreachable from the robot")
        } else {
            None
        }
    }

    pub fn is_valid(&self, r: usize, t: usize) -> bool {
        self.invalid_reason(r, t).is_none()
    }

    /// Valid tasks of robot `r`, in index order.
    pub fn valid_tasks(&self, r: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.p.pending.len()).filter(move |&t| self.is_valid(r, t))
    }

    /// The mask of robot `r`: `mask[t]` is true when `t` is valid.
    pub fn mask(&self, r: usize) -> Vec<bool> {
        (0..self.p.pending.len()).map(|t| self.is_valid(r, t)).collect()
    }

    /// The next decision robot, deactivating robots that have no valid task left. `None` ends
    /// the episode: no task is pending or no robot is active.
    pub fn decision_robot(&mut self) -> Option<usize> {
        loop {
            if self.p.n_pending == 0 {
                return None;
            }
            let r = self.peek_decision_robot()?;
            if self.valid_tasks(r).next().is_some() {
                return Some(r);
            }
            self.p.robots[r].active = false;
        }
    }

    /// The active robot with the smallest time (ties: lowest index), without checking its mask.
    pub fn peek_decision_robot(&self) -> Option<usize> {
        let mut best: Option<usize> = None;
        for (r, s) in self.p.robots.iter().enumerate() {
            if s.active && best.is_none_or(|b| s.time < self.p.robots[b].time) {
                best = Some(r);
            }
        }
        best
    }

    /// How the episode has gone so far: the priorities of the tasks finished on time summed
    /// (their count when every priority is 1), and the reward ([`crate::sim::reward`]) with
    /// every pending task counted as never assigned. Allocates nothing, so a rollout can score
    /// each simulated ending.
    pub fn outcome(&self) -> Outcome {
        let tasks = &self.instance.tasks;
        let visits = self.p.visits.iter().flatten();
        let on_time = visits.clone().filter(|v| v.on_time).map(|v| tasks[v.task].priority).sum();
        let late = visits.filter(|v| !v.on_time).map(|v| v.finish / tasks[v.task].deadline);
        let never = std::iter::repeat_n(1.0, self.p.n_pending);
        let end: f64 = self.p.robots.iter().map(|r| r.time).sum();
        Outcome { on_time, reward: super::schedule::reward_from(self.instance, late.chain(never), end) }
    }

    /// Robot `r` goes to task `t` and does it.
    pub fn assign(&mut self, r: usize, t: usize) -> Result<Visit, SimError> {
        if r >= self.p.robots.len() {
            return Err(SimError::NoSuchRobot { robot: r, robots: self.p.robots.len() });
        }
        if t >= self.p.pending.len() {
            return Err(SimError::NoSuchTask { task: t, tasks: self.p.pending.len() });
        }
        if let Some(reason) = self.invalid_reason(r, t) {
            return Err(SimError::InvalidTask { robot: r, task: t, reason });
        }
        // Both are Some for a valid task, checked above.
        let (travel, service) =
            (self.travel_time(r, t).unwrap_or(f64::NAN), self.service_time(r, t).unwrap_or(f64::NAN));
        let arrive = self.p.robots[r].time + travel;
        let finish = arrive + service;
        let visit = Visit {
            task: t,
            arrive,
            start: arrive,
            finish,
            on_time: finish <= self.instance.tasks[t].deadline,
        };
        let robot = &mut self.p.robots[r];
        (robot.time, robot.from, robot.at) = (finish, robot.at, Location::Task(t));
        self.p.pending[t] = false;
        self.p.n_pending -= 1;
        self.p.visits[r].push(visit);
        Ok(visit)
    }
}
