use std::time::{Duration, Instant};

use super::{RECREATE_SHARE, search};
use crate::policy::{Heuristic, run_episode};
use crate::problem::Instance;
use crate::problem::testing::scarce;
use crate::sim::SimState;

/// EDF's sequences of `instance`, by task index: a start for the searches.
pub(super) fn edf_sequences(instance: &Instance) -> Vec<Vec<usize>> {
    let edf = run_episode(instance, Heuristic::Edf.build(0).as_mut()).unwrap();
    let index = |id: &str| instance.tasks.iter().position(|t| t.id == id).unwrap();
    edf.robots.iter().map(|p| p.visits.iter().map(|v| index(&v.task)).collect()).collect()
}

#[test]
fn ruin_and_recreate_finds_more_on_time_than_the_small_moves_alone_in_as_many_moves() {
    let (mut with, mut without) = (0.0, 0.0);
    for seed in 0..4 {
        let (instance, _, _) = scarce(seed);
        let robots = edf_sequences(&instance);
        let base = SimState::new(&instance);
        let limits = (Instant::now() + Duration::from_secs(60), 300);
        let on_time = |share| {
            let (found, _) = search(&base, robots.clone(), limits, seed, share);
            found.map_or(0.0, |f| f.outcome.on_time)
        };
        with += on_time(RECREATE_SHARE);
        without += on_time(0.0);
    }
    assert!(with > without + 4.0, "with ruin and recreate {with} on time, without {without}");
}
