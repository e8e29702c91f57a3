//! The reference model of a live fleet: the README's rules, written apart from `mrta-core`'s `fleet` and
//! deliberately simple. It keeps ids, not indices, recomputes every distance from scratch with
//! `pathfinding`'s A* on its own copy of the grid, and never decides: it checks the decisions
//! the fleet makes (valid, timed right, the right robots, none missed) and then follows them.

use mrta_core::fleet::{Assignment, Event};
use mrta_core::map::Cell;
use mrta_core::problem::{Robot, Task};

/// The cost of a diagonal step.
const SQRT2: f64 = std::f64::consts::SQRT_2;
/// A* needs an ordered cost: steps in units of 1e-9 cells.
const UNIT: f64 = 1e9;

/// The grid as a plain list of free cells.
#[derive(Debug, Clone)]
pub struct MGrid {
    pub width: u32,
    pub height: u32,
    pub free: Vec<bool>,
}

impl MGrid {
    pub fn is_free(&self, c: Cell) -> bool {
        c.x < self.width && c.y < self.height && self.free[(c.y * self.width + c.x) as usize]
    }

    pub fn set(&mut self, c: Cell, free: bool) {
        self.free[(c.y * self.width + c.x) as usize] = free;
    }

    pub fn free_cells(&self) -> Vec<Cell> {
        (0..self.height)
            .flat_map(|y| (0..self.width).map(move |x| Cell::new(x, y)))
            .filter(|&c| self.is_free(c))
            .collect()
    }

    /// The moves from `c`: eight neighbours, a diagonal only when both cells beside it are free.
    pub fn moves(&self, c: Cell) -> Vec<(Cell, f64)> {
        let mut out = Vec::new();
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
            let (x, y) = (c.x as i64 + dx, c.y as i64 + dy);
            if x < 0 || y < 0 {
                continue;
            }
            let n = Cell::new(x as u32, y as u32);
            let side = |sx: i64, sy: i64| self.is_free(Cell::new(sx as u32, sy as u32));
            let diagonal = dx != 0 && dy != 0;
            if self.is_free(n) && (!diagonal || (side(x, c.y as i64) && side(c.x as i64, y))) {
                out.push((n, if diagonal { SQRT2 } else { 1.0 }));
            }
        }
        out
    }

    /// The shortest-path distance, `None` when either end is blocked or no path joins them.
    pub fn distance(&self, from: Cell, to: Cell) -> Option<f64> {
        if !self.is_free(from) || !self.is_free(to) {
            return None;
        }
        let h = |c: &Cell| {
            let (dx, dy) = (c.x.abs_diff(to.x) as f64, c.y.abs_diff(to.y) as f64);
            ((dx.max(dy) + (SQRT2 - 1.0) * dx.min(dy)) * UNIT * (1.0 - 1e-12)).floor() as u64
        };
        let next = |c: &Cell| -> Vec<(Cell, u64)> {
            self.moves(*c).into_iter().map(|(n, d)| (n, (d * UNIT).round() as u64)).collect()
        };
        pathfinding::directed::astar::astar(&from, next, h, |c| *c == to).map(|(_, d)| d as f64 / UNIT)
    }
}

/// Where a robot is: a cell, and the task it did there when it is a task's.
#[derive(Debug, Clone, PartialEq)]
pub struct Place {
    pub cell: Cell,
    pub task: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Assigned,
    Waiting,
    Left,
}

#[derive(Debug, Clone)]
pub struct MRobot {
    pub id: String,
    pub capacity: Vec<f64>,
    pub status: Status,
    /// When it was last told something (a task, or that there is none; for a robot that left,
    /// when it left).
    pub since: f64,
    /// Where it set out from for its task; where it is when waiting.
    pub from: Place,
    /// Its task, with the arrival and finish it was told.
    pub task: Option<String>,
    pub arrive: f64,
    pub finish: f64,
    /// Every task it did or is doing, in order.
    pub visits: Vec<MVisit>,
}

impl MRobot {
    /// Where it is or is heading.
    pub fn at(&self, tasks: &[MTask]) -> Place {
        match &self.task {
            Some(t) => Place { cell: find(tasks, t).map(|t| t.task.cell).unwrap(), task: Some(t.clone()) },
            None => self.from.clone(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct MVisit {
    pub task: String,
    pub arrive: f64,
    pub finish: f64,
    pub on_time: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskState {
    Pending,
    Held,
    Done,
}

#[derive(Debug, Clone)]
pub struct MTask {
    pub task: Task,
    pub state: TaskState,
}

fn find<'a>(tasks: &'a [MTask], id: &str) -> Option<&'a MTask> {
    tasks.iter().find(|t| t.task.id == id)
}

/// Why the model expects an event refused: the fleet's error kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Invalid,
    Conflict,
    NotFound,
    Duplicate,
    TooLarge,
    Stale,
}

/// Which decisions an accepted event's reply holds.
#[derive(Debug, Clone)]
pub enum Expect {
    /// Exactly one: this robot decides at this time.
    Decide(usize, f64),
    /// Waiting robots that can work now are given work (told at the event's time or when they
    /// became idle, whichever is later), earliest idle first.
    Wake(f64),
    /// The map changed: robots cut off from their task were released (and must be in the
    /// reply), then waiting robots are woken.
    Cells(f64, Vec<usize>),
    Nothing,
}

#[derive(Clone)]
pub struct Model {
    pub grid: MGrid,
    pub speed: f64,
    pub payload_types: usize,
    pub robots: Vec<MRobot>,
    pub tasks: Vec<MTask>,
    pub limits: (usize, usize),
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

impl Model {
    pub fn new(grid: MGrid, speed: f64, payload_types: usize, robots: &[Robot], tasks: &[Task]) -> Self {
        let robots = robots.iter().map(|r| Self::fresh(r, 0.0)).collect();
        let tasks = tasks.iter().map(|t| MTask { task: t.clone(), state: TaskState::Pending }).collect();
        Self { grid, speed, payload_types, robots, tasks, limits: (12, 60) }
    }

    fn fresh(r: &Robot, time: f64) -> MRobot {
        MRobot {
            id: r.id.clone(),
            capacity: r.capacity.clone(),
            status: Status::Waiting,
            since: time,
            from: Place { cell: r.cell, task: None },
            task: None,
            arrive: time,
            finish: time,
            visits: Vec::new(),
        }
    }

    pub fn robot(&self, id: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.id == id)
    }

    pub fn task(&self, id: &str) -> Option<&MTask> {
        find(&self.tasks, id)
    }

    pub fn pending(&self) -> usize {
        self.tasks.iter().filter(|t| t.state == TaskState::Pending).count()
    }

    /// Why robot `r` may not take task `t` now, or its distance there.
    pub fn valid(&self, r: usize, t: &MTask) -> Option<f64> {
        let robot = &self.robots[r];
        let task = &t.task;
        let allowed = task.robots.as_ref().is_none_or(|list| list.contains(&robot.id));
        if t.state != TaskState::Pending || !allowed || robot.capacity[task.payload] <= 0.0 {
            return None;
        }
        self.grid.distance(robot.at(&self.tasks).cell, task.cell)
    }

    pub fn has_work(&self, r: usize) -> bool {
        self.tasks.iter().any(|t| self.valid(r, t).is_some())
    }

    /// The model's verdict on `event` before anything changes: refused, or accepted with what
    /// its reply must hold (the state then changed by the event itself, not yet by decisions).
    pub fn apply(&mut self, event: &Event) -> Result<Expect, Refusal> {
        let time = event.time();
        if !(0.0..=1e12).contains(&time) {
            return Err(Refusal::Invalid);
        }
        match event {
            Event::Idle { robot, time, cell, finished } => {
                let r = self.robot(robot).ok_or(Refusal::Invalid)?;
                let me = &self.robots[r];
                if me.status == Status::Left {
                    return Err(Refusal::Conflict);
                }
                if *time <= me.since || finished.as_ref().is_some_and(|f| me.task.as_ref() != Some(f)) {
                    return Err(Refusal::Stale);
                }
                let here = me.at(&self.tasks);
                let moved = cell.filter(|&c| c != here.cell);
                if let Some(c) = moved
                    && !self.grid.is_free(c)
                {
                    return Err(Refusal::Invalid);
                }
                // the task it was on is done, now
                if let Some(t) = self.robots[r].task.take() {
                    let deadline = self.task(&t).unwrap().task.deadline;
                    self.set_state(&t, TaskState::Done);
                    let v = self.robots[r].visits.last_mut().unwrap();
                    (v.arrive, v.finish, v.on_time) = (v.arrive.min(*time), *time, *time <= deadline);
                }
                let me = &mut self.robots[r];
                me.from = match moved {
                    Some(cell) => Place { cell, task: None },
                    None => here,
                };
                (me.status, me.since) = (Status::Waiting, *time);
                Ok(Expect::Decide(r, *time))
            }
            Event::TaskAdded { task, .. } => {
                if !self.task_ok(task) {
                    return Err(Refusal::Invalid);
                }
                if self.task(&task.id).is_some() {
                    return Err(Refusal::Duplicate);
                }
                if self.tasks.len() + 1 > self.limits.1 {
                    return Err(Refusal::TooLarge);
                }
                self.tasks.push(MTask { task: task.clone(), state: TaskState::Pending });
                Ok(Expect::Wake(time))
            }
            Event::TaskCancelled { task, .. } => {
                let t = self.task(task).ok_or(Refusal::NotFound)?;
                if t.state != TaskState::Pending || self.tasks.len() == 1 {
                    return Err(Refusal::Conflict);
                }
                self.tasks.retain(|t| &t.task.id != task);
                Ok(Expect::Nothing)
            }
            Event::RobotJoined { robot, .. } => {
                let ok = !robot.id.is_empty()
                    && self.grid.is_free(robot.cell)
                    && robot.capacity.len() == self.payload_types;
                if !ok {
                    return Err(Refusal::Invalid);
                }
                let r = match self.robot(&robot.id) {
                    Some(r) if self.robots[r].status != Status::Left => return Err(Refusal::Duplicate),
                    Some(r) if time < self.robots[r].since => return Err(Refusal::Conflict),
                    Some(r) => {
                        let visits = std::mem::take(&mut self.robots[r].visits);
                        self.robots[r] = MRobot { visits, ..Self::fresh(robot, time) };
                        r
                    }
                    None if self.robots.len() + 1 > self.limits.0 => return Err(Refusal::TooLarge),
                    None => {
                        self.robots.push(Self::fresh(robot, time));
                        self.robots.len() - 1
                    }
                };
                Ok(Expect::Decide(r, time))
            }
            Event::RobotLeft { robot, .. } => {
                let r = self.member(robot, time)?;
                let released = self.robots[r].task.take().filter(|_| self.robots[r].finish > time);
                if let Some(t) = &released {
                    self.set_state(t, TaskState::Pending);
                    self.robots[r].visits.pop();
                } else if let Some(v) = self.robots[r].visits.last()
                    && self.task(&v.task).is_some_and(|t| t.state == TaskState::Held)
                {
                    // it finished as told before it left
                    let t = v.task.clone();
                    self.set_state(&t, TaskState::Done);
                }
                let me = &mut self.robots[r];
                (me.status, me.since, me.task) = (Status::Left, time, None);
                Ok(if released.is_some() { Expect::Wake(time) } else { Expect::Nothing })
            }
            Event::CapacityChanged { robot, capacity, .. } => {
                let r = self.member(robot, time)?;
                let ok = capacity.len() == self.payload_types
                    && capacity.iter().all(|&c| c == 0.0 || (1e-3..=1e9).contains(&c));
                if !ok {
                    return Err(Refusal::Invalid);
                }
                self.robots[r].capacity = capacity.clone();
                Ok(Expect::Wake(time))
            }
            Event::TaskConstraintsChanged { task, robots, priority, .. } => {
                let t = self.task(task).ok_or(Refusal::NotFound)?;
                if t.state != TaskState::Pending {
                    return Err(Refusal::Conflict);
                }
                if !self.list_ok(robots.as_deref()) || !(1e-6..=1e6).contains(priority) {
                    return Err(Refusal::Invalid);
                }
                let t = self.tasks.iter_mut().find(|t| &t.task.id == task).unwrap();
                (t.task.robots, t.task.priority) = (robots.clone(), *priority);
                Ok(Expect::Wake(time))
            }
            Event::CellsChanged { blocked, freed, .. } => {
                for r in 0..self.robots.len() {
                    let robot = &self.robots[r];
                    if robot.status != Status::Left && blocked.contains(&robot.at(&self.tasks).cell) {
                        return Err(Refusal::Conflict);
                    }
                }
                for &c in blocked {
                    self.grid.set(c, false);
                }
                for &c in freed {
                    self.grid.set(c, true);
                }
                // robots on their way to a task they can no longer reach from where they set out
                let mut stranded = Vec::new();
                for r in 0..self.robots.len() {
                    let robot = &self.robots[r];
                    let Some(t) = &robot.task else { continue };
                    let at = time.max(robot.since);
                    let cell = self.task(t).unwrap().task.cell;
                    if robot.arrive > at && self.grid.distance(robot.from.cell, cell).is_none() {
                        let t = t.clone();
                        self.set_state(&t, TaskState::Pending);
                        let me = &mut self.robots[r];
                        me.visits.pop();
                        (me.task, me.status, me.since) = (None, Status::Waiting, at);
                        stranded.push(r);
                    }
                }
                Ok(Expect::Cells(time, stranded))
            }
        }
    }

    fn member(&self, robot: &str, time: f64) -> Result<usize, Refusal> {
        let r = self.robot(robot).ok_or(Refusal::Invalid)?;
        match self.robots[r].status {
            Status::Left => Err(Refusal::Conflict),
            _ if time < self.robots[r].since => Err(Refusal::Conflict),
            _ => Ok(r),
        }
    }

    fn list_ok(&self, list: Option<&[String]>) -> bool {
        let Some(list) = list else { return true };
        let known = list.iter().all(|id| self.robot(id).is_some());
        let unique = list.iter().enumerate().all(|(i, id)| !list[..i].contains(id));
        !list.is_empty() && known && unique
    }

    fn task_ok(&self, t: &Task) -> bool {
        !t.id.is_empty()
            && self.grid.is_free(t.cell)
            && t.payload < self.payload_types
            && t.workload > 0.0
            && t.deadline > 0.0
            && self.list_ok(t.robots.as_deref())
    }

    fn set_state(&mut self, task: &str, state: TaskState) {
        self.tasks.iter_mut().find(|t| t.task.id == task).unwrap().state = state;
    }

    /// Checks one decision of a reply and follows it: robot `r` told `a` at `time`.
    pub fn decided(&mut self, r: usize, time: f64, a: &Assignment) -> Result<(), String> {
        let robot = &self.robots[r];
        if robot.status != Status::Waiting {
            return Err(format!("{} decides while {:?}", robot.id, robot.status));
        }
        if !close(a.time, time) {
            return Err(format!("{} told at {}, the model says {time}", robot.id, a.time));
        }
        let Some(task) = &a.task else {
            if self.has_work(r) {
                return Err(format!("{} told there is nothing, but it can take a task", robot.id));
            }
            self.robots[r].since = a.time;
            return Ok(());
        };
        let t = self.task(task).ok_or_else(|| format!("{} given {task:?}, not a task", robot.id))?;
        let d = self.valid(r, t).ok_or_else(|| format!("{} given {task:?}, not valid for it", robot.id))?;
        let arrive = a.time + d / self.speed;
        let finish = arrive + t.task.workload / robot.capacity[t.task.payload];
        let (got_arrive, got_finish) = (a.arrive.unwrap_or(f64::NAN), a.finish.unwrap_or(f64::NAN));
        if !close(got_arrive, arrive) || !close(got_finish, finish) {
            return Err(format!(
                "{} to {task:?} at {}: arrive/finish {got_arrive}/{got_finish}, the model says {arrive}/{finish}",
                robot.id, a.time
            ));
        }
        let deadline = t.task.deadline;
        let on_time = if close(finish, deadline) { a.on_time == Some(true) } else { finish <= deadline };
        if a.on_time != Some(on_time) {
            return Err(format!(
                "{} to {task:?}: on_time {:?}, the model says {on_time}",
                robot.id, a.on_time
            ));
        }
        let task = task.clone();
        let from = robot.at(&self.tasks);
        self.set_state(&task, TaskState::Held);
        let me = &mut self.robots[r];
        me.visits.push(MVisit { task: task.clone(), arrive: got_arrive, finish: got_finish, on_time });
        (me.status, me.since, me.from, me.task) = (Status::Assigned, a.time, from, Some(task));
        (me.arrive, me.finish) = (got_arrive, got_finish);
        Ok(())
    }

    fn index(&self, a: &Assignment) -> Result<usize, String> {
        self.robot(&a.robot).ok_or_else(|| format!("the reply names {:?}", a.robot))
    }

    /// Checks a whole reply against what the event leads the model to expect, following it.
    pub fn reply(&mut self, expect: &Expect, reply: &[Assignment]) -> Result<(), String> {
        let mut seen: Vec<usize> = Vec::new();
        match expect {
            Expect::Nothing if !reply.is_empty() => return Err(format!("expected no decision: {reply:?}")),
            Expect::Nothing => {}
            Expect::Decide(r, time) => {
                if reply.len() != 1 || reply[0].robot != self.robots[*r].id {
                    return Err(format!("expected one decision of {}: {reply:?}", self.robots[*r].id));
                }
                self.decided(*r, *time, &reply[0])?;
            }
            Expect::Wake(time) => {
                let mut last = (f64::NEG_INFINITY, 0);
                for a in reply {
                    let r = self.index(a)?;
                    let key = (self.robots[r].since, r);
                    if seen.contains(&r)
                        || a.task.is_none()
                        || key.0 < last.0
                        || (key.0 == last.0 && r < last.1)
                    {
                        return Err(format!(
                            "a wake wakes robots with work, once, earliest first: {reply:?}"
                        ));
                    }
                    (last, _) = (key, seen.push(r));
                    self.decided(r, time.max(self.robots[r].since), a)?;
                }
            }
            Expect::Cells(time, stranded) => {
                for a in reply {
                    let r = self.index(a)?;
                    if seen.contains(&r) || (a.task.is_none() && !stranded.contains(&r)) {
                        return Err(format!("a map change decides each robot once: {reply:?}"));
                    }
                    seen.push(r);
                    self.decided(r, time.max(self.robots[r].since), a)?;
                }
                if let Some(&r) = stranded.iter().find(|r| !seen.contains(r)) {
                    return Err(format!(
                        "{} was cut off from its task, and the reply omits it",
                        self.robots[r].id
                    ));
                }
            }
        }
        // after every event no waiting robot has work it could take
        if let Some(r) =
            (0..self.robots.len()).find(|&r| self.robots[r].status == Status::Waiting && self.has_work(r))
        {
            return Err(format!("{} waits, but it could take a task", self.robots[r].id));
        }
        Ok(())
    }
}
