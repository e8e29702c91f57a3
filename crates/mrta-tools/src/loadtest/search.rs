//! `mrta loadtest --find-max`: the highest event rate a server answers within a latency SLO.
//!
//! Each probe is `runs` whole load tests at one rate (three by default: one run's p99 on a
//! shared machine is noise). A rate passes when no run failed, the runs' median p99 stayed
//! within the SLO and the server kept up in the median run (it answered at least 95% of the
//! offered rate: a server that falls behind slows its clients' pacing, which would hide the
//! queue).
//! The search ramps the rate by doubling until a probe fails (or halves it until one passes),
//! then bisects between the highest pass and the lowest failure, until they are within 10% or
//! the probe or time budget is spent.

use std::future::Future;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::LoadReport;

/// What a probe must meet, and how long the search may take.
#[derive(Debug, Clone, Copy)]
pub struct Search {
    pub slo_p99_ms: f64,
    /// The rate of the first probe.
    pub start_rate: f64,
    pub max_probes: usize,
    /// Load tests per probe (at least 1).
    pub runs: usize,
    /// The search's wall-clock budget: no probe starts that would end past it.
    pub budget: Duration,
    /// One run's length, to know whether another probe fits the budget.
    pub probe: Duration,
}

/// The lowest rate the search tries: below it the server is said to meet the SLO at no rate.
const MIN_RATE: f64 = 1.0;
/// The search ends when the highest pass is within this ratio of the lowest failure.
const RESOLUTION: f64 = 1.1;
/// The share of the offered rate a server must answer to keep up.
const KEPT_UP: f64 = 0.95;

/// One probe, as the search saw it.
#[derive(Debug, Clone, Serialize)]
pub struct Probe {
    pub rate: f64,
    pub pass: bool,
    /// Why it failed (`None` when it passed).
    pub why: Option<String>,
    /// The run whose p99 is the median, with every run's errors counted in.
    pub report: LoadReport,
    /// The lowest and highest p99 of its runs, in ms.
    pub p99_spread_ms: [f64; 2],
    /// Every run, in order.
    pub runs: Vec<LoadReport>,
}

impl Probe {
    /// The probe at `rate` of `runs` (at least one).
    fn of(slo_p99_ms: f64, rate: f64, mut runs: Vec<LoadReport>) -> Self {
        let mut by_p99 = runs.clone();
        by_p99.sort_by(|a, b| a.p99_ms.total_cmp(&b.p99_ms));
        let spread = [by_p99[0].p99_ms, by_p99[by_p99.len() - 1].p99_ms];
        let mut report = by_p99.swap_remove(by_p99.len() / 2);
        report.errors = runs.iter().map(|r| r.errors).sum();
        report.error_samples = runs.iter_mut().flat_map(|r| r.error_samples.clone()).take(5).collect();
        let why = verdict(slo_p99_ms, rate, &report);
        Probe { rate, pass: why.is_none(), why, report, p99_spread_ms: spread, runs }
    }
}

/// The search's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Capacity {
    pub slo_p99_ms: f64,
    /// The highest rate that passed (0 when none did).
    pub max_rate: f64,
    /// The p50 and p99 at `max_rate` (0 when none passed).
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// The lowest rate that failed, if one did: the capacity lies between the two.
    pub failed_at: Option<f64>,
    pub probes: Vec<Probe>,
}

/// Why `report` at `rate` misses the SLO, or `None` when it meets it.
fn verdict(slo_p99_ms: f64, rate: f64, report: &LoadReport) -> Option<String> {
    if report.errors > 0 {
        let first: String =
            report.error_samples.first().map_or("", |e| e.as_str()).chars().take(160).collect();
        return Some(format!("{} errors, the first: {first}", report.errors));
    }
    if report.events == 0 {
        return Some("no event answered".into());
    }
    if report.p99_ms > slo_p99_ms {
        return Some(format!("p99 {:.2} ms over {slo_p99_ms} ms", report.p99_ms));
    }
    if report.throughput_per_s < KEPT_UP * rate {
        return Some(format!("answered {:.0}/s of {rate:.0}/s", report.throughput_per_s));
    }
    None
}

/// Searches with `probe(rate)` (a load test at that rate), calling `seen` after each probe.
pub async fn find_max<F, Fut>(s: Search, mut probe: F, mut seen: impl FnMut(&Probe)) -> Capacity
where
    F: FnMut(f64) -> Fut,
    Fut: Future<Output = LoadReport>,
{
    let started = Instant::now();
    let mut probes: Vec<Probe> = Vec::new();
    let (mut pass, mut fail): (Option<f64>, Option<f64>) = (None, None);
    let mut rate = s.start_rate.max(MIN_RATE);
    let runs = s.runs.max(1);
    while probes.len() < s.max_probes && started.elapsed() + s.probe * runs as u32 <= s.budget {
        let mut reports = Vec::with_capacity(runs);
        for _ in 0..runs {
            reports.push(probe(rate).await);
        }
        let p = Probe::of(s.slo_p99_ms, rate, reports);
        seen(&p);
        if p.pass {
            pass = Some(pass.map_or(rate, |p| p.max(rate)));
        } else {
            fail = Some(fail.map_or(rate, |f| f.min(rate)));
        }
        probes.push(p);
        rate = match (pass, fail) {
            (Some(lo), None) => lo * 2.0,
            (None, Some(hi)) if hi / 2.0 >= MIN_RATE => hi / 2.0,
            (None, Some(_)) => break,
            (Some(lo), Some(hi)) if hi / lo > RESOLUTION => ((lo + hi) / 2.0).round(),
            _ => break,
        };
    }
    let best = probes.iter().filter(|p| p.pass).max_by(|a, b| a.rate.total_cmp(&b.rate));
    Capacity {
        slo_p99_ms: s.slo_p99_ms,
        max_rate: best.map_or(0.0, |p| p.rate),
        p50_ms: best.map_or(0.0, |p| p.report.p50_ms),
        p99_ms: best.map_or(0.0, |p| p.report.p99_ms),
        failed_at: fail,
        probes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report of a server that answers everything up to `capacity` per second in 5 ms at
    /// p99, and past it falls behind.
    fn server(capacity: f64, rate: f64) -> LoadReport {
        let kept = rate <= capacity;
        LoadReport {
            transport: "http",
            sessions: 1,
            policy: "edf".into(),
            duration_s: 10.0,
            warmup_s: 0.0,
            events: (rate.min(capacity) * 10.0) as u64,
            sessions_created: 1,
            errors: 0,
            throughput_per_s: rate.min(capacity),
            p50_ms: 1.0,
            p95_ms: 2.0,
            p99_ms: if kept { 5.0 } else { 200.0 },
            max_ms: 10.0,
            creations_timed: 0,
            create_p50_ms: 0.0,
            create_p99_ms: 0.0,
            on_time: None,
            error_samples: Vec::new(),
        }
    }

    fn search(start_rate: f64, max_probes: usize) -> Search {
        let (budget, probe) = (Duration::from_secs(3600), Duration::from_secs(1));
        Search { slo_p99_ms: 25.0, start_rate, max_probes, runs: 1, budget, probe }
    }

    fn run(s: Search, capacity: f64) -> Capacity {
        let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
        rt.block_on(find_max(s, |rate| async move { server(capacity, rate) }, |_| {}))
    }

    #[test]
    fn the_search_ramps_then_bisects_to_within_ten_percent() {
        let c = run(search(100.0, 20), 730.0);
        assert!(c.max_rate <= 730.0 && c.max_rate * RESOLUTION >= c.failed_at.unwrap(), "{c:?}");
        assert!(c.max_rate >= 730.0 / 1.2, "{}", c.max_rate);
        let rates: Vec<f64> = c.probes.iter().map(|p| p.rate).collect();
        assert_eq!(&rates[..4], &[100.0, 200.0, 400.0, 800.0], "{rates:?}");
        assert_eq!(c.p99_ms, 5.0);
        assert!(c.probes.iter().all(|p| p.pass == (p.rate <= 730.0)));
    }

    #[test]
    fn a_server_slower_than_the_first_rate_is_found_by_halving() {
        let c = run(search(1000.0, 20), 90.0);
        assert!((90.0 / 1.2..=90.0).contains(&c.max_rate), "{c:?}");
        assert!(c.probes[0].why.as_deref().unwrap().contains("p99"), "{:?}", c.probes[0].why);
    }

    #[test]
    fn the_search_keeps_to_its_probes_and_time() {
        assert_eq!(run(search(100.0, 3), 730.0).probes.len(), 3);
        let none = Search { budget: Duration::from_millis(500), ..search(100.0, 20) };
        let c = run(none, 730.0);
        assert!(c.probes.is_empty() && c.max_rate == 0.0, "{c:?}");
        // a server that never meets the SLO: no rate passes, and the search stops at MIN_RATE
        let c = run(search(8.0, 20), 0.5);
        assert_eq!((c.max_rate, c.probes.len()), (0.0, 4), "{c:?}");
    }

    #[test]
    fn a_probe_is_judged_by_its_runs_median_and_fails_on_any_error() {
        let run = |p99_ms: f64, errors: u64| LoadReport { p99_ms, errors, ..server(1000.0, 100.0) };
        let p = Probe::of(25.0, 100.0, vec![run(5.0, 0), run(300.0, 0), run(6.0, 0)]);
        assert!(p.pass && p.report.p99_ms == 6.0 && p.p99_spread_ms == [5.0, 300.0], "{p:?}");
        assert_eq!(p.runs.len(), 3, "every run is kept");
        let p = Probe::of(25.0, 100.0, vec![run(5.0, 0), run(5.0, 1), run(6.0, 0)]);
        assert!(!p.pass && p.report.errors == 1, "{p:?}");
    }
}
