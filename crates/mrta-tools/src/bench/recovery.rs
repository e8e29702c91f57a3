//! `mrta bench recovery`: how long a restarted server takes to answer for every stored session.
//! Sessions are created and driven through the service's own [`App`] on a real store, the App
//! is dropped (as a process that dies), and a new one on the same store answers each session
//! once: its first answer restores the session from its log.

use std::time::{Duration, Instant};

use serde::Serialize;

use mrta_core::fleet::{Event, IdleReplay};
use mrta_core::problem::{Preset, generate_instance};
use mrta_service::{App, ServiceConfig};

/// What one recovery run measured.
#[derive(Debug, Clone, Serialize)]
pub struct RecoveryBench {
    pub store: String,
    pub policy: String,
    pub sessions: usize,
    /// Events each session's log holds.
    pub events_per_session: usize,
    /// Creating and driving every session, before the restart.
    pub fill_s: f64,
    /// Opening the store again (schema check, maps), until the server could listen.
    pub open_ms: f64,
    /// Each session's first answer after the restart (GET: restore from the log).
    pub first_answer_p50_ms: f64,
    pub first_answer_p99_ms: f64,
    pub first_answer_max_ms: f64,
    /// From the restart to the last session's first answer, one after the other.
    pub all_answered_s: f64,
}

/// Fills `config.store` with `sessions` sessions on map `map_id` (7 robots, 100 tasks, `basic`),
/// each driven `events` idle events, then restarts and times each session's first answer.
pub fn bench_recovery(
    mut config: ServiceConfig,
    map_id: &str,
    policy: &str,
    sessions: usize,
    events: usize,
    progress: &dyn Fn(usize),
) -> Result<RecoveryBench, String> {
    config.limits.sessions = config.limits.sessions.max(sessions as u64 + 1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let tenant = mrta_service::Tenant::anonymous();
    let app = runtime.block_on(App::open(config.clone()))?;
    let grid = app.maps.find(&tenant, map_id).map_err(|e| e.to_string())?.grid.clone();
    let mut params = Preset::Basic.params();
    (params.robots, params.tasks) = (7, 100);
    let started = Instant::now();
    let mut ids = Vec::with_capacity(sessions);
    for seed in 0..sessions as u64 {
        let spec =
            generate_instance(Preset::Basic, &params, &grid, map_id, seed).map_err(|e| e.to_string())?;
        let fail = |e: mrta_service::ServiceError| format!("session {seed}: {e}");
        let created = app
            .create_session(
                app.weigh(&tenant, map_id, Some(policy.into()), policy, seed, spec)
                    .and_then(|w| app.solver.prepare(w))
                    .map_err(fail)?,
            )
            .map_err(fail)?;
        let mut queue =
            IdleReplay::new(app.view(&tenant, &created.id).map_err(fail)?.robots.into_iter().map(|r| r.id));
        let told = |q: &mut IdleReplay, assignments: &[mrta_core::fleet::Assignment]| {
            (assignments.iter().filter(|a| a.task.is_some())).for_each(|a| q.assigned(&a.robot, a.finish))
        };
        told(&mut queue, &created.assignments);
        for _ in 0..events {
            let Some((robot, time)) = queue.next_idle() else { break };
            let id = Some(format!("{robot}@{time}"));
            let reply = app.event(&tenant, &created.id, id, Event::idle(robot, time)).map_err(fail)?;
            told(&mut queue, &reply.assignments);
        }
        ids.push(created.id);
        progress(ids.len());
    }
    let fill_s = started.elapsed().as_secs_f64();
    drop(app);
    let restarted = Instant::now();
    let app = runtime.block_on(App::open(config.clone()))?;
    let open_ms = ms(restarted.elapsed());
    let mut hist = hdrhistogram::Histogram::<u64>::new(3).map_err(|e| e.to_string())?;
    for id in &ids {
        let asked = Instant::now();
        app.view(&tenant, id).map_err(|e| format!("session {id} after the restart: {e}"))?;
        hist.record(asked.elapsed().as_micros() as u64).map_err(|e| e.to_string())?;
    }
    let q = |p: f64| hist.value_at_quantile(p) as f64 / 1000.0;
    Ok(RecoveryBench {
        store: mrta_store::redact(&config.store),
        policy: policy.to_string(),
        sessions,
        events_per_session: events,
        fill_s,
        open_ms,
        first_answer_p50_ms: q(0.5),
        first_answer_p99_ms: q(0.99),
        first_answer_max_ms: hist.max() as f64 / 1000.0,
        all_answered_s: restarted.elapsed().as_secs_f64(),
    })
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}
