//! The fleet against a reference model, in the style of proptest-state-machine and Jepsen's
//! checkers: seeded random events the way robots and networks produce them (`generate.rs`),
//! a deliberately simple model of what each must do (`model.rs`), and after every event a
//! check that the fleet's reply, its robots, its schedule, its routes and its forecast agree
//! with the model; refused events must change nothing; at the end the fleet restored from its
//! log must be the fleet that was. A failing sequence is shrunk and printed as JSON lines, to
//! become a regression test.
//!
//! `make test` plays at least 25,000 events over every policy; the long run is
//! `MRTA_FLEET_MODEL_EVENTS=1000000 cargo test --release -- --ignored fleet_model`.

mod generate;
mod model;
mod service;

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::Arc;

use mrta_core::fleet::{Assignment, Event, Fleet, FleetError, FleetLimits, Logged, RobotStatus};
use mrta_core::map::{Connectivity, DistanceCache, Grid, RoutingMap};
use mrta_core::policy::{Catalog, Device, Policy};
use mrta_core::problem::{Instance, InstanceSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use model::{MGrid, Model, Refusal, Status};

const LIMITS: FleetLimits = FleetLimits { robots: 12, tasks: 60 };
/// Events per sequence: long enough for robots to leave, come back and run out of work.
const SEQUENCE: usize = 120;

fn catalog() -> Catalog {
    Catalog::open(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"), Device::Cpu, false)
}

fn routing(grid: &MGrid) -> Arc<RoutingMap> {
    let g = Grid::from_fn(grid.width, grid.height, |c| grid.is_free(c));
    Arc::new(RoutingMap::new("model", Arc::new(g), Connectivity::Eight))
}

/// Everything a client can see of a fleet.
fn snapshot(f: &Fleet) -> String {
    let i = f.instance();
    format!("{:?} {:?} {:?} {:?} {}", f.robots(), f.schedule("x"), i.robots, i.tasks, f.revision())
}

fn refusal(e: &FleetError) -> Option<Refusal> {
    Some(match e {
        FleetError::Invalid { .. } => Refusal::Invalid,
        FleetError::Conflict { .. } => Refusal::Conflict,
        FleetError::NotFound { .. } => Refusal::NotFound,
        FleetError::Duplicate { .. } => Refusal::Duplicate,
        FleetError::TooLarge { .. } => Refusal::TooLarge,
        FleetError::Stale { .. } => Refusal::Stale,
        FleetError::Policy(_) => return None,
    })
}

/// `event` as a REST client posts it.
fn wire(event: &Event) -> serde_json::Value {
    json!(mrta_service::api::v1::Event::from(event.clone()))
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0)
}

/// One seeded sequence for one policy, played on a fleet and on the model side by side.
struct Run {
    policy_name: String,
    seed: u64,
    catalog: Catalog,
    policy: Box<dyn Policy>,
    fleet: Fleet,
    model: Model,
    instance: Instance,
    first: Vec<Assignment>,
    log: Vec<Logged>,
    revisions: HashMap<u64, Arc<RoutingMap>>,
    routing: Arc<RoutingMap>,
    start_revision: u64,
    cache: DistanceCache,
    clock: f64,
    /// Events by type and verdict, to show what a run exercised.
    stats: std::collections::BTreeMap<String, usize>,
    /// Each event's reply, or that it was refused.
    outcomes: Vec<Option<Vec<Assignment>>>,
}

impl Run {
    fn start(policy_name: &str, seed: u64) -> Result<(Self, ChaCha8Rng), String> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let catalog = catalog();
        // a model plays the payload types it was trained for; the rest two
        let info = catalog.list().into_iter().find(|p| p.name == policy_name);
        let payload_types = info.and_then(|p| p.payload_types).unwrap_or(2);
        let world = generate::world(&mut rng, payload_types);
        let routing = routing(&world.grid);
        let cache = DistanceCache::default();
        let spec: InstanceSpec = serde_json::from_value(json!({
            "map": "model", "speed": world.speed, "payload_types": payload_types,
            "robots": world.robots, "tasks": world.tasks
        }))
        .map_err(|e| e.to_string())?;
        let instance = Instance::new(spec, &routing, &cache).map_err(|e| e.to_string())?;
        let (_, mut policy) = catalog.build(Some(policy_name), seed).map_err(|e| e.to_string())?;
        let (fleet, first) = Fleet::start(instance.clone(), routing.clone(), LIMITS, policy.as_mut())
            .map_err(|e| e.to_string())?;
        let mut model = Model::new(world.grid, world.speed, payload_types, &world.robots, &world.tasks);
        model.limits = (LIMITS.robots, LIMITS.tasks);
        // every robot decides once at time 0, those with nothing told so last
        let mut seen = HashSet::new();
        for a in &first {
            let r = model.robot(&a.robot).ok_or("the start names an unknown robot")?;
            if !seen.insert(r) {
                return Err(format!("the start decides {} twice: {first:?}", a.robot));
            }
            model.decided(r, 0.0, a)?;
        }
        if seen.len() != model.robots.len() {
            return Err(format!("the start leaves robots out: {first:?}"));
        }
        let revisions = HashMap::from([(routing.revision(), routing.clone())]);
        let name = policy_name.to_string();
        let run = Self {
            policy_name: name,
            seed,
            catalog,
            policy,
            fleet,
            model,
            instance,
            first,
            log: Vec::new(),
            revisions,
            start_revision: routing.revision(),
            routing,
            cache,
            clock: 0.0,
            stats: Default::default(),
            outcomes: Vec::new(),
        };
        Ok((run, rng))
    }

    /// Plays `event` on both sides and checks that they agree.
    fn step(&mut self, event: &Event) -> Result<(), String> {
        let before = snapshot(&self.fleet);
        let saved = self.model.clone();
        let expected = self.model.apply(event);
        let result = match event {
            Event::CellsChanged { time, blocked, freed } => {
                self.fleet.check_cells(*time, blocked).and_then(|()| {
                    let mut grid = (**self.routing.grid()).clone();
                    blocked.iter().for_each(|&c| grid.set(c, false));
                    freed.iter().for_each(|&c| grid.set(c, true));
                    let next = Arc::new(RoutingMap::new("model", Arc::new(grid), Connectivity::Eight));
                    let reply =
                        self.fleet.apply(event.clone(), next.clone(), &self.cache, self.policy.as_mut());
                    if reply.is_ok() {
                        self.revisions.insert(next.revision(), next.clone());
                        self.routing = next;
                    }
                    reply
                })
            }
            _ => self.fleet.apply(event.clone(), self.routing.clone(), &self.cache, self.policy.as_mut()),
        };
        let kind = format!("{:?}", expected.as_ref().map(|_| ()).map_err(|r| *r));
        *self.stats.entry(format!("{} {kind}", event.kind())).or_default() += 1;
        match (expected, result) {
            (Err(want), Err(got)) => {
                self.outcomes.push(None);
                self.model = saved;
                if refusal(&got) != Some(want) {
                    return Err(format!("refused as {got:?}, the model says {want:?}"));
                }
                if snapshot(&self.fleet) != before {
                    return Err(format!("a refused event changed the fleet ({got})"));
                }
                Ok(())
            }
            (Err(want), Ok(reply)) => Err(format!("accepted ({reply:?}), the model refuses it: {want:?}")),
            (Ok(_), Err(got)) => Err(format!("refused: {got:?}; the model accepts it")),
            (Ok(expect), Ok(reply)) => {
                self.model.reply(&expect, &reply)?;
                self.clock = self.clock.max(event.time());
                let revision = self.routing.revision();
                self.outcomes.push(Some(reply.clone()));
                self.log.push(Logged { event: event.clone(), revision, reply });
                self.agree()
            }
        }
    }

    /// The fleet as its clients see it agrees with the model.
    fn agree(&mut self) -> Result<(), String> {
        let m = &self.model;
        let robots = self.fleet.robots();
        if robots.len() != m.robots.len() {
            return Err(format!("{} robots, the model has {}", robots.len(), m.robots.len()));
        }
        let schedule = self.fleet.schedule("x");
        for ((view, mine), plan) in robots.iter().zip(&m.robots).zip(&schedule.robots) {
            let who = &mine.id;
            let status = match view.status {
                RobotStatus::Assigned => Status::Assigned,
                RobotStatus::Waiting => Status::Waiting,
                RobotStatus::Left => Status::Left,
            };
            if view.id != *who || status != mine.status {
                return Err(format!("{who}: {view:?}, the model says {:?}", mine.status));
            }
            let visits: Vec<_> =
                plan.visits.iter().map(|v| (&v.task, v.arrive, v.finish, v.on_time)).collect();
            let expected: Vec<_> =
                mine.visits.iter().map(|v| (&v.task, v.arrive, v.finish, v.on_time)).collect();
            let same = visits.len() == expected.len()
                && visits
                    .iter()
                    .zip(&expected)
                    .all(|(a, b)| a.0 == b.0 && near(a.1, b.1) && near(a.2, b.2) && a.3 == b.3);
            if !same {
                return Err(format!("{who}'s visits: {visits:?}, the model says {expected:?}"));
            }
            if mine.status == Status::Left {
                continue;
            }
            let at = mine.at(&m.tasks);
            let time = if mine.status == Status::Assigned { mine.finish } else { mine.since };
            let ok = view.cell == at.cell
                && view.from == mine.from.cell
                && near(view.since, mine.since)
                && near(view.time, time)
                && view.task == at.task;
            if !ok {
                return Err(format!(
                    "{who}: {view:?}, the model says at {at:?} from {:?} since {} next idle {time}",
                    mine.from, mine.since
                ));
            }
        }
        let mut done = HashSet::new();
        if let Some(v) = schedule.robots.iter().flat_map(|p| &p.visits).find(|v| !done.insert(v.task.clone()))
        {
            return Err(format!("{} is done twice", v.task));
        }
        if self.fleet.pending_count() != m.pending() {
            return Err(format!(
                "{} tasks pending, the model says {}",
                self.fleet.pending_count(),
                m.pending()
            ));
        }
        self.routes_agree()?;
        self.forecast_holds()
    }

    /// Every robot on a task it can reach has a route from where it set out, a shortest path
    /// on the current grid; no other robot has one.
    fn routes_agree(&self) -> Result<(), String> {
        let m = &self.model;
        let routes = self.fleet.routes(&self.cache);
        let mut expected = Vec::new();
        for (r, robot) in m.robots.iter().enumerate() {
            let Some(task) = &robot.task else { continue };
            let to = m.task(task).unwrap().task.cell;
            if let Some(d) = m.grid.distance(robot.from.cell, to) {
                expected.push((r, d, to));
            }
        }
        if routes.len() != expected.len() {
            return Err(format!("{} routes, the model expects {}: {routes:?}", routes.len(), expected.len()));
        }
        for route in &routes {
            let r = m.robot(&route.robot).ok_or("a route for an unknown robot")?;
            let Some(&(_, d, to)) = expected.iter().find(|e| e.0 == r) else {
                return Err(format!("{} has a route, the model expects none", route.robot));
            };
            let cells = &route.route;
            if cells.first() != Some(&m.robots[r].from.cell) || cells.last() != Some(&to) {
                return Err(format!(
                    "{}'s route {cells:?} is not from {:?} to {to}",
                    route.robot, m.robots[r].from
                ));
            }
            let mut length = 0.0;
            for pair in cells.windows(2) {
                let step = m.grid.moves(pair[0]).into_iter().find(|(c, _)| *c == pair[1]);
                length += step
                    .ok_or_else(|| format!("{}'s route steps {} -> {}", route.robot, pair[0], pair[1]))?
                    .1;
            }
            if !near(length, d) {
                return Err(format!("{}'s route is {length} long, the shortest {d}", route.robot));
            }
        }
        Ok(())
    }

    /// The forecast accounts for every pending task once, each by a robot still in the fleet.
    fn forecast_holds(&mut self) -> Result<(), String> {
        // as the service forecasts: a policy that keeps a plan follows its copy, others start afresh
        let mut fresh = match self.policy.fork() {
            Some(copy) => copy,
            None => self.catalog.build(Some(&self.policy_name), self.seed).map_err(|e| e.to_string())?.1,
        };
        let f = self.fleet.forecast(fresh.as_mut()).map_err(|e| format!("forecast: {e}"))?;
        let m = &self.model;
        let mut named: Vec<&str> = f.tasks.iter().map(|t| t.task.as_str()).collect();
        named.extend(f.unassigned.iter().map(String::as_str));
        named.sort();
        let mut pending: Vec<&str> = m
            .tasks
            .iter()
            .filter(|t| t.state == model::TaskState::Pending)
            .map(|t| t.task.id.as_str())
            .collect();
        pending.sort();
        if named != pending {
            return Err(format!("the forecast covers {named:?}, the pending tasks are {pending:?}"));
        }
        for t in &f.tasks {
            let r = m.robot(&t.robot).ok_or("a forecast for an unknown robot")?;
            if m.robots[r].status == Status::Left || t.finish < t.arrive {
                return Err(format!("forecast {t:?} for {:?}", m.robots[r].status));
            }
        }
        Ok(())
    }

    /// The fleet rebuilt from its log is the fleet that was.
    fn restores(&self) -> Result<(), String> {
        let at = |rev: u64| self.revisions.get(&rev).cloned();
        let start = (self.start_revision, self.first.as_slice());
        let restored = Fleet::restore(self.instance.clone(), LIMITS, start, &self.log, &at, &self.cache)
            .map_err(|e| format!("restore: {e}"))?;
        if snapshot(&restored) != snapshot(&self.fleet) {
            return Err("the fleet restored from its log differs from the live one".into());
        }
        Ok(())
    }
}

/// Plays `events` (or, with none given, `count` generated ones) for `policy` from `seed`: the
/// events played, and the first disagreement with the event it came at.
fn play(policy: &str, seed: u64, events: Option<&[Event]>, count: usize) -> (Vec<Event>, Option<String>) {
    let (played, failed, _) = play_run(policy, seed, events, count);
    (played, failed)
}

/// [`play`], with the run itself when it started.
fn play_run(
    policy: &str,
    seed: u64,
    events: Option<&[Event]>,
    count: usize,
) -> (Vec<Event>, Option<String>, Option<Run>) {
    let (mut run, mut rng) = match Run::start(policy, seed) {
        Ok(started) => started,
        Err(e) => return (Vec::new(), Some(format!("at the start: {e}")), None),
    };
    let mut played = Vec::new();
    for i in 0..events.map_or(count, <[Event]>::len) {
        let event = match events {
            Some(given) => given[i].clone(),
            None => generate::event(&mut rng, &run.model, run.clock, i),
        };
        played.push(event.clone());
        if let Err(e) = run.step(&event) {
            return (played, Some(format!("event {i} ({}): {e}", wire(&event))), Some(run));
        }
    }
    let failed = run.restores().err();
    if std::env::var_os("MRTA_FLEET_MODEL_STATS").is_some() {
        eprintln!("{policy} seed {seed}: {:?}", run.stats);
    }
    (played, failed, Some(run))
}

/// The shortest sequence found that still fails: events dropped, half the sequence first,
/// then ever smaller pieces (the model judges whatever is left, refusals included).
fn shrink(policy: &str, seed: u64, mut events: Vec<Event>) -> (Vec<Event>, String) {
    let fails = |events: &[Event]| play(policy, seed, Some(events), 0).1;
    let mut why = fails(&events).unwrap_or_default();
    let mut chunk = events.len().div_ceil(2);
    while chunk >= 1 {
        let mut i = 0;
        while i < events.len() {
            let mut fewer = events.clone();
            fewer.drain(i..(i + chunk).min(events.len()));
            match fails(&fewer) {
                Some(e) => (events, why) = (fewer, e),
                None => i += chunk,
            }
        }
        if chunk == 1 {
            break;
        }
        chunk = chunk.div_ceil(2);
    }
    (events, why)
}

/// Plays `events` generated events for `policy` over seeds from `seed`, panicking with the
/// shrunk sequence at the first disagreement; returns how many events were played.
fn check(policy: &str, seed: u64, events: usize) -> usize {
    let mut played = 0;
    let mut s = seed;
    while played < events {
        let (sequence, failed) = play(policy, s, None, SEQUENCE.min(events - played));
        if let Some(why) = failed {
            let (small, why_small) = shrink(policy, s, sequence);
            let lines: Vec<String> = small.iter().map(|e| wire(e).to_string()).collect();
            panic!(
                "{policy}, seed {s}: {why}\nshrunk to {} events ({why_small}):\n{}",
                small.len(),
                lines.join("\n")
            );
        }
        played += sequence.len();
        s += 1;
    }
    played
}

/// Events per policy in `make test`: 25,000 and more over the seven.
const PER_POLICY: usize = 3_600;

#[test]
fn fleet_model_edf() {
    check("edf", 1_000, PER_POLICY);
}

#[test]
fn fleet_model_nearest() {
    check("nearest", 2_000, PER_POLICY);
}

#[test]
fn fleet_model_bigmrta() {
    check("bigmrta", 3_000, PER_POLICY);
}

#[test]
fn fleet_model_random() {
    check("random", 4_000, PER_POLICY);
}

#[test]
fn fleet_model_rollout() {
    check("rollout:guide=edf,base=bigmrta,k=3", 5_000, PER_POLICY);
}

#[test]
fn fleet_model_plan() {
    check("plan:budget_ms=20,improve_ms=1", 7_000, PER_POLICY);
}

#[test]
fn fleet_model_e2an() {
    check("e2an-basic", 6_000, PER_POLICY);
}

#[test]
fn fleet_model_every_bundled_model() {
    let models: Vec<String> =
        catalog().list().into_iter().filter(|p| p.kind == "model").map(|p| p.name).collect();
    assert!(models.len() >= 9, "the bundled models: {models:?}");
    for (k, model) in models.iter().enumerate() {
        check(model, 8_000 + 100 * k as u64, 600);
    }
}

/// The long run: `MRTA_FLEET_MODEL_EVENTS` events (1,000,000 unless set) per policy.
#[test]
#[ignore]
fn fleet_model_long() {
    let events: usize =
        std::env::var("MRTA_FLEET_MODEL_EVENTS").ok().and_then(|v| v.parse().ok()).unwrap_or(1_000_000);
    let policies = [
        "edf",
        "nearest",
        "bigmrta",
        "random",
        "rollout:guide=edf,base=bigmrta,k=3",
        "plan:budget_ms=20,improve_ms=1",
        "e2an-basic",
    ];
    for (k, policy) in policies.into_iter().enumerate() {
        let played = check(policy, 1_000_000 * (k as u64 + 1), events.div_ceil(policies.len()));
        eprintln!("fleet_model_long: {policy}: {played} events, 0 disagreements");
    }
}
