//! Random events the way robots and networks produce them, drawn from the model's state:
//! idle reports early, late and on time, from the expected cell or another one, naming the
//! task or not; repeats and reports out of order; robots leaving while busy or waiting and
//! coming back elsewhere; capacities, constraints and tasks changing in every state; cells
//! blocked and freed on and off routes; and now and then something plainly wrong.

use mrta_core::fleet::Event;
use mrta_core::map::Cell;
use mrta_core::problem::{Robot, Task};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::model::{MGrid, Model, Status, TaskState};

/// A random world: a grid with a wall of two doors and scattered obstacles, robots and tasks.
pub struct World {
    pub grid: MGrid,
    pub speed: f64,
    pub robots: Vec<Robot>,
    pub tasks: Vec<Task>,
}

fn cell_in(rng: &mut ChaCha8Rng, cells: &[Cell]) -> Cell {
    cells[rng.random_range(0..cells.len())]
}

fn capacity(rng: &mut ChaCha8Rng, types: usize) -> Vec<f64> {
    let mut c: Vec<f64> =
        (0..types).map(|_| if rng.random_bool(0.3) { 0.0 } else { rng.random_range(0.5..2.0) }).collect();
    if c.iter().all(|&x| x == 0.0) {
        c[rng.random_range(0..types)] = 1.0;
    }
    c
}

pub fn world(rng: &mut ChaCha8Rng, payload_types: usize) -> World {
    let (width, height) = (rng.random_range(10..16), rng.random_range(7..11));
    let wall = width / 2;
    let doors = [rng.random_range(0..height), rng.random_range(0..height)];
    let mut free = Vec::new();
    for y in 0..height {
        for x in 0..width {
            free.push(if x == wall { doors.contains(&y) } else { !rng.random_bool(0.1) });
        }
    }
    let grid = MGrid { width, height, free };
    let cells = grid.free_cells();
    let robots = (0..rng.random_range(2..5))
        .map(|i| Robot {
            id: format!("r{i}"),
            cell: cell_in(rng, &cells),
            capacity: capacity(rng, payload_types),
        })
        .collect();
    let tasks = (0..rng.random_range(3..10))
        .map(|i| task(rng, &format!("t{i}"), &cells, 0.0, payload_types))
        .collect();
    World { grid, speed: [0.5, 1.0, 2.0][rng.random_range(0..3)], robots, tasks }
}

fn task(rng: &mut ChaCha8Rng, id: &str, cells: &[Cell], now: f64, types: usize) -> Task {
    let mut t = Task::new(
        id,
        cell_in(rng, cells),
        rng.random_range(1.0..10.0),
        rng.random_range(0..types),
        now + rng.random_range(10.0..120.0),
    );
    if rng.random_bool(0.2) {
        t.priority = [0.5, 2.0, 5.0][rng.random_range(0..3)];
    }
    t
}

/// The next event for the fleet the model describes; `clock` is the latest accepted time and
/// `serial` numbers new ids.
pub fn event(rng: &mut ChaCha8Rng, m: &Model, clock: f64, serial: usize) -> Event {
    let free = m.grid.free_cells();
    let blocked: Vec<Cell> = (0..m.grid.height)
        .flat_map(|y| (0..m.grid.width).map(move |x| Cell::new(x, y)))
        .filter(|&c| !m.grid.is_free(c))
        .collect();
    let present: Vec<usize> = (0..m.robots.len()).filter(|&r| m.robots[r].status != Status::Left).collect();
    let assigned: Vec<usize> =
        present.iter().copied().filter(|&r| m.robots[r].status == Status::Assigned).collect();
    let any = |rng: &mut ChaCha8Rng| rng.random_range(0..m.robots.len());
    let pick = |rng: &mut ChaCha8Rng, v: &[usize]| v[rng.random_range(0..v.len())];
    // most events come in order; some arrive late, carrying an earlier time
    let later = |rng: &mut ChaCha8Rng| {
        if rng.random_bool(0.1) {
            (clock - rng.random_range(0.0..5.0)).max(0.0)
        } else {
            clock + rng.random_range(0.0..3.0)
        }
    };
    let id = |r: usize| m.robots[r].id.clone();
    let mut roll = rng.random_range(0..100);
    if roll < 40 && assigned.is_empty() {
        // nobody is busy: tasks arrive (or, with nobody left, robots do)
        roll = if present.is_empty() { 61 } else { 73 + roll % 8 };
    }
    if (40..=54).contains(&roll) && present.is_empty() {
        roll = 61;
    }
    match roll {
        // a busy robot reports idle
        0..=39 => {
            let r = pick(rng, &assigned);
            let robot = &m.robots[r];
            let time = match rng.random_range(0..10) {
                0..=3 => robot.finish,
                4..=6 => robot.since + (robot.finish - robot.since) * rng.random_range(0.05..1.0),
                _ => robot.finish + rng.random_range(0.0..20.0),
            };
            let here = robot.at(&m.tasks).cell;
            let cell = match rng.random_range(0..20) {
                0..=11 => None,
                12..=13 => Some(here),
                14..=18 => Some(cell_in(rng, &free)),
                _ if !blocked.is_empty() => Some(cell_in(rng, &blocked)),
                _ => Some(Cell::new(m.grid.width + 3, 0)),
            };
            let finished = match rng.random_range(0..20) {
                0..=7 => None,
                8..=18 => robot.task.clone(),
                _ => Some(m.tasks[rng.random_range(0..m.tasks.len())].task.id.clone()),
            };
            Event::Idle { robot: id(r), time, cell, finished }
        }
        // a waiting robot reports in (from where it is, or elsewhere)
        40..=47 => {
            let r = pick(rng, &present);
            let cell = rng.random_bool(0.4).then(|| cell_in(rng, &free));
            Event::Idle {
                robot: id(r),
                time: m.robots[r].since + rng.random_range(0.01..10.0),
                cell,
                finished: None,
            }
        }
        // a repeat, or a report that arrives after a newer one
        48..=54 => {
            let r = pick(rng, &present);
            let robot = &m.robots[r];
            let time = if rng.random_bool(0.5) {
                robot.since
            } else {
                (robot.since - rng.random_range(0.0..5.0)).max(0.0)
            };
            let finished = rng.random_bool(0.5).then(|| robot.task.clone()).flatten();
            Event::Idle { robot: id(r), time, cell: None, finished }
        }
        55..=60 => {
            let r = any(rng);
            let robot = &m.robots[r];
            let time = match robot.status {
                Status::Assigned => robot.since + (robot.finish - robot.since) * rng.random_range(0.0..1.3),
                _ => later(rng).max(robot.since),
            };
            Event::RobotLeft { robot: id(r), time }
        }
        61..=66 => {
            let left: Vec<usize> =
                (0..m.robots.len()).filter(|&r| m.robots[r].status == Status::Left).collect();
            let (robot, time) = match rng.random_range(0..10) {
                0..=6 if !left.is_empty() => {
                    let r = pick(rng, &left);
                    (id(r), m.robots[r].since + rng.random_range(0.0..5.0))
                }
                0..=8 => (format!("n{serial}"), later(rng)),
                _ => (id(any(rng)), later(rng)),
            };
            let cell = if rng.random_bool(0.95) || blocked.is_empty() {
                cell_in(rng, &free)
            } else {
                cell_in(rng, &blocked)
            };
            Event::RobotJoined {
                time,
                robot: Robot { id: robot, cell, capacity: capacity(rng, m.payload_types) },
            }
        }
        67..=72 => {
            let r = any(rng);
            let mut capacity = capacity(rng, m.payload_types);
            if rng.random_bool(0.05) {
                capacity.push(1.0);
            }
            Event::CapacityChanged { robot: id(r), time: later(rng).max(m.robots[r].since), capacity }
        }
        73..=80 => {
            let mut t = task(rng, &format!("a{serial}"), &free, clock, m.payload_types);
            match rng.random_range(0..20) {
                0..=1 => t.id = m.tasks[rng.random_range(0..m.tasks.len())].task.id.clone(),
                2 if !blocked.is_empty() => t.cell = cell_in(rng, &blocked),
                3..=5 => t.robots = Some(vec![id(any(rng))]),
                _ => {}
            }
            Event::TaskAdded { time: later(rng), task: t }
        }
        81..=85 => {
            let task = if rng.random_bool(0.9) {
                m.tasks[rng.random_range(0..m.tasks.len())].task.id.clone()
            } else {
                "no-such-task".into()
            };
            Event::TaskCancelled { time: later(rng), task }
        }
        86..=89 => {
            let pending: Vec<&str> = m
                .tasks
                .iter()
                .filter(|t| t.state == TaskState::Pending)
                .map(|t| t.task.id.as_str())
                .collect();
            let task = if pending.is_empty() || rng.random_bool(0.2) {
                m.tasks[rng.random_range(0..m.tasks.len())].task.id.clone()
            } else {
                pending[rng.random_range(0..pending.len())].to_string()
            };
            let robots = match rng.random_range(0..4) {
                0 => None,
                1 => Some(vec![id(any(rng))]),
                2 => Some(vec![id(any(rng)), id(any(rng))]),
                _ => Some(vec!["ghost".to_string()]),
            };
            Event::TaskConstraintsChanged {
                time: later(rng),
                task,
                robots,
                priority: [1.0, 3.0][rng.random_range(0..2)],
            }
        }
        // the map changes: on routes, under robots, at doors
        90..=97 => {
            let mut block = Vec::new();
            if rng.random_bool(0.1) && !present.is_empty() {
                // under a robot, or where it is heading: refused
                block.push(m.robots[pick(rng, &present)].at(&m.tasks).cell);
            }
            for _ in 0..rng.random_range(0..4) {
                let c = if rng.random_bool(0.3) {
                    Cell::new(m.grid.width / 2, rng.random_range(0..m.grid.height))
                } else {
                    cell_in(rng, &free)
                };
                if !block.contains(&c) && m.grid.is_free(c) {
                    block.push(c);
                }
            }
            let mut freed = Vec::new();
            for _ in 0..rng.random_range(0..3) {
                if !blocked.is_empty() {
                    let c = cell_in(rng, &blocked);
                    if !freed.contains(&c) {
                        freed.push(c);
                    }
                }
            }
            Event::CellsChanged { time: later(rng), blocked: block, freed }
        }
        98 => Event::idle("nobody", clock),
        _ => Event::idle(id(any(rng)), if rng.random_bool(0.5) { f64::NAN } else { -1.0 }),
    }
}
