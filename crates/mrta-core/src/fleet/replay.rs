//! The idle events of a fleet whose robots take exactly the predicted times: each assigned
//! robot reports idle when its task is expected to finish, earliest first (ties: robot order).
//! Driven this way a live session is the offline episode; the load test and the tests drive
//! sessions with it.

use std::collections::{BTreeMap, HashMap};

/// Robots waiting to report idle, by predicted finish.
#[derive(Debug, Default)]
pub struct IdleReplay {
    /// (finish as bits, robot order) -> robot; finishes are >= 0, so bits order as numbers.
    queue: BTreeMap<(u64, usize), String>,
    order: HashMap<String, usize>,
}

impl IdleReplay {
    /// Ties between robots finishing at the same time go to the first in `robots` (the
    /// instance's order, as the simulator breaks them); robots not listed come after.
    pub fn new<S: Into<String>>(robots: impl IntoIterator<Item = S>) -> Self {
        let order = robots.into_iter().enumerate().map(|(i, r)| (r.into(), i)).collect();
        Self { queue: BTreeMap::new(), order }
    }

    /// `robot` was assigned a task it finishes at `finish` (`None`: it was told there is
    /// nothing for it, and reports nothing).
    pub fn assigned(&mut self, robot: &str, finish: Option<f64>) {
        let Some(finish) = finish else { return };
        let next = self.order.len();
        let rank = *self.order.entry(robot.to_string()).or_insert(next);
        self.queue.insert((finish.to_bits(), rank), robot.to_string());
    }

    /// The next idle report, `(robot, time)`, or `None` when every robot is done.
    pub fn next_idle(&mut self) -> Option<(String, f64)> {
        self.queue.pop_first().map(|((finish, _), robot)| (robot, f64::from_bits(finish)))
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robots_report_earliest_first_and_ties_in_robot_order() {
        let mut q = IdleReplay::new(["r0", "r1", "r2"]);
        q.assigned("r2", Some(5.0));
        q.assigned("r1", Some(5.0));
        q.assigned("r0", Some(7.5));
        q.assigned("r9", None);
        let order: Vec<_> = std::iter::from_fn(|| q.next_idle()).collect();
        assert_eq!(order, [("r1".into(), 5.0), ("r2".into(), 5.0), ("r0".into(), 7.5)]);
        assert!(q.is_empty());
    }
}
