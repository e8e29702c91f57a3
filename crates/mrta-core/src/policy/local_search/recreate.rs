//! Ruin and recreate, the large move of the routing solvers' searches (SISR, Christiaens and
//! Vanden Berghe 2020): take out a few tasks near one another, then put each back where it
//! adds the least time without making any on-time task late, tasks that fit nowhere left at
//! the end of a sequence. The late tasks of the schedule join the ones taken out, so every move
//! also tries to bring them back on time. Insertions are checked in constant time from each
//! sequence's finish times and slacks (no robot waits, so a delay passes down a sequence
//! unchanged).

use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::sim::SimState;

/// The most tasks one move takes out (as routing searches take ~10 on 100 customers).
const MAX_REMOVED: usize = 12;
/// The chance that an insertion skips a position it could use ("blinks"), which varies the
/// sequences one removal can lead to.
const BLINK: f64 = 0.01;

/// A robot's sequence of on-time tasks with when each finishes, and each position's slack:
/// how much later the task there may finish without it or any task after it being late.
struct Route {
    tasks: Vec<usize>,
    finish: Vec<f64>,
    slack: Vec<f64>,
}

/// Travel and service times from the base state, the ones every check needs.
struct Times<'a, 'b> {
    base: &'a SimState<'b>,
}

impl Times<'_, '_> {
    /// Travel time to `t` for robot `r` from `from` (None: from where `r` is in the base).
    fn travel(&self, r: usize, from: Option<usize>, t: usize) -> f64 {
        let instance = self.base.instance();
        let d = match from {
            None => self.base.distance(r, t),
            Some(f) => instance.distances.task_task.get(f, t),
        };
        d.map_or(f64::INFINITY, |d| d / instance.speed)
    }

    fn service(&self, r: usize, t: usize) -> f64 {
        self.base.service_time(r, t).unwrap_or(f64::INFINITY)
    }

    fn deadline(&self, t: usize) -> f64 {
        self.base.instance().tasks[t].deadline
    }

    /// `tasks` timed for robot `r`; the late ones are moved to `late`.
    fn route(&self, r: usize, tasks: &[usize], late: &mut Vec<usize>) -> Route {
        let mut route =
            Route { tasks: Vec::with_capacity(tasks.len() + 4), finish: Vec::new(), slack: Vec::new() };
        let mut time = self.base.robot(r).time;
        for &t in tasks {
            // summed in the simulator's order, so both agree to the last bit
            let done = time + self.travel(r, route.tasks.last().copied(), t) + self.service(r, t);
            if done <= self.deadline(t) {
                route.tasks.push(t);
                route.finish.push(done);
                time = done;
            } else {
                late.push(t);
            }
        }
        self.reslack(&mut route);
        route
    }

    /// Recomputes `route`'s finish times and slacks.
    fn retime(&self, r: usize, route: &mut Route) {
        route.finish.clear();
        let mut time = self.base.robot(r).time;
        for i in 0..route.tasks.len() {
            let t = route.tasks[i];
            time = time + self.travel(r, i.checked_sub(1).map(|p| route.tasks[p]), t) + self.service(r, t);
            route.finish.push(time);
        }
        self.reslack(route);
    }

    /// Recomputes `route`'s slacks from its finish times.
    fn reslack(&self, route: &mut Route) {
        let n = route.tasks.len();
        route.slack = vec![f64::INFINITY; n + 1];
        for i in (0..n).rev() {
            route.slack[i] = route.slack[i + 1].min(self.deadline(route.tasks[i]) - route.finish[i]);
        }
    }

    /// The time that putting `t` at position `at` of robot `r`'s route adds to the tasks
    /// after it (to the route's end, at its end), if `t` and every task after it stay on time.
    fn insertion(&self, r: usize, route: &Route, at: usize, t: usize) -> Option<f64> {
        let prev = at.checked_sub(1).map(|p| route.tasks[p]);
        let start = prev.map_or(self.base.robot(r).time, |_| route.finish[at - 1]);
        let done = start + self.travel(r, prev, t) + self.service(r, t);
        if done > self.deadline(t) {
            return None;
        }
        let Some(&next) = route.tasks.get(at) else {
            return Some(done - start);
        };
        let later = done + self.travel(r, Some(t), next) + self.service(r, next) - route.finish[at];
        (later <= route.slack[at]).then_some(later)
    }
}

/// One ruin and recreate move on `robots` (task indices per robot, after `base`) whose late
/// tasks are `late`: the new sequences, or None when there is nothing to take out.
pub(super) fn ruin_and_recreate(
    base: &SimState<'_>,
    robots: &[Vec<usize>],
    late: &[usize],
    rng: &mut ChaCha8Rng,
    can: &impl Fn(usize, usize) -> bool,
) -> Option<Vec<Vec<usize>>> {
    let times = Times { base };
    // a mask, not `late.contains`: hundreds of tasks can be late at 100 robots and 1,000 tasks
    let mut is_late = vec![false; base.instance().tasks.len()];
    late.iter().for_each(|&t| is_late[t] = true);
    let mut pool: Vec<usize> = Vec::new();
    let mut routes: Vec<Route> = robots
        .iter()
        .enumerate()
        .map(|(r, seq)| {
            let kept: Vec<usize> = seq.iter().copied().filter(|&t| !is_late[t]).collect();
            times.route(r, &kept, &mut pool)
        })
        .collect();
    pool.extend_from_slice(late);
    let on_time: Vec<usize> = routes.iter().flat_map(|r| r.tasks.iter().copied()).collect();
    if on_time.is_empty() {
        return None;
    }
    // ruin: the tasks nearest a random one, by the distance between their cells
    let seed = on_time[rng.random_range(0..on_time.len())];
    let tt = &base.instance().distances.task_task;
    let mut near = on_time;
    near.sort_by(|&a, &b| {
        let d = |t: usize| if t == seed { -1.0 } else { tt.get(seed, t).unwrap_or(f64::INFINITY) };
        d(a).total_cmp(&d(b))
    });
    let removed = rng.random_range(1..=MAX_REMOVED.min(near.len()));
    near.truncate(removed);
    for (r, route) in routes.iter_mut().enumerate() {
        if route.tasks.iter().any(|t| near.contains(t)) {
            route.tasks.retain(|t| !near.contains(t));
            times.retime(r, route);
        }
    }
    pool.extend_from_slice(&near);
    // recreate, in one of three orders: at random, the earliest deadline first, the nearest
    match rng.random_range(0..3) {
        0 => pool.shuffle(rng),
        1 => pool.sort_by(|&a, &b| times.deadline(a).total_cmp(&times.deadline(b))),
        _ => pool.sort_by(|&a, &b| {
            let d = |t: usize| tt.get(seed, t).unwrap_or(f64::INFINITY);
            d(a).total_cmp(&d(b))
        }),
    }
    let mut left = Vec::new();
    for t in pool {
        let mut best: Option<(f64, usize, usize)> = None;
        for (r, route) in routes.iter().enumerate().filter(|&(r, _)| can(r, t)) {
            for at in 0..=route.tasks.len() {
                if let Some(cost) = times.insertion(r, route, at, t)
                    && best.is_none_or(|(c, _, _)| cost < c)
                    && !rng.random_bool(BLINK)
                {
                    best = Some((cost, r, at));
                }
            }
        }
        match best {
            Some((_, r, at)) => {
                routes[r].tasks.insert(at, t);
                times.retime(r, &mut routes[r]);
            }
            None => left.push(t),
        }
    }
    // what fits nowhere goes late, at the end of the sequence of a robot that can do it and
    // ends soonest, the earliest deadline first
    left.sort_by(|&a, &b| times.deadline(a).total_cmp(&times.deadline(b)));
    let mut ends: Vec<f64> = routes
        .iter()
        .enumerate()
        .map(|(r, route)| route.finish.last().copied().unwrap_or(base.robot(r).time))
        .collect();
    let mut robots: Vec<Vec<usize>> = routes.into_iter().map(|r| r.tasks).collect();
    for t in left {
        let r = (0..robots.len()).filter(|&r| can(r, t)).min_by(|&a, &b| ends[a].total_cmp(&ends[b]))?;
        ends[r] += times.travel(r, robots[r].last().copied(), t) + times.service(r, t);
        robots[r].push(t);
    }
    Some(robots)
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::policy::local_search::Sequences;
    use crate::policy::local_search::tests::edf_sequences;
    use crate::problem::testing::scarce;

    #[test]
    fn an_insertion_is_allowed_exactly_when_a_replay_keeps_every_task_on_time_and_costs_its_delay() {
        let mut checked = (0, 0);
        for seed in 0..3 {
            let (instance, _, _) = scarce(seed);
            let base = SimState::new(&instance);
            let times = Times { base: &base };
            for (r, seq) in edf_sequences(&instance).iter().enumerate() {
                let route = times.route(r, seq, &mut Vec::new());
                for t in
                    (0..instance.tasks.len()).filter(|&t| !route.tasks.contains(&t) && base.is_valid(r, t))
                {
                    for at in 0..=route.tasks.len() {
                        let mut tasks = route.tasks.clone();
                        tasks.insert(at, t);
                        let mut replay = base.clone();
                        let visits: Vec<_> = tasks.iter().map(|&u| replay.assign(r, u).unwrap()).collect();
                        let margin = (visits.iter().map(|v| instance.tasks[v.task].deadline - v.finish))
                            .fold(f64::INFINITY, f64::min);
                        let allowed = times.insertion(r, &route, at, t);
                        assert_eq!(
                            allowed.is_some(),
                            margin >= 0.0,
                            "robot {r}, task {t} at {at}: margin {margin}"
                        );
                        if let Some(cost) = allowed {
                            let (new, old) = match route.finish.get(at) {
                                Some(&old) => (visits[at + 1].finish, old),
                                None => (
                                    visits[at].finish,
                                    route.finish.last().copied().unwrap_or(base.robot(r).time),
                                ),
                            };
                            assert!((cost - (new - old)).abs() < 1e-9, "cost {cost}, delay {}", new - old);
                        }
                        checked.0 += 1;
                        checked.1 += usize::from(allowed.is_some());
                    }
                }
            }
        }
        // both answers were exercised, many times
        assert!(checked.1 > 100 && checked.0 - checked.1 > 100, "{checked:?}");
    }

    #[test]
    fn a_move_keeps_every_task_once_on_a_robot_that_can_do_it() {
        for seed in 0..3 {
            let (instance, _, _) = scarce(seed);
            let base = SimState::new(&instance);
            let can = |r: usize, t: usize| base.is_valid(r, t);
            let mut robots = edf_sequences(&instance);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut all: Vec<usize> = robots.concat();
            all.sort_unstable();
            for _ in 0..200 {
                let late = Sequences::scored(&base, robots.clone()).unwrap().late;
                robots = ruin_and_recreate(&base, &robots, &late, &mut rng, &can).unwrap();
                let mut now: Vec<usize> = robots.concat();
                now.sort_unstable();
                assert_eq!(now, all, "seed {seed}");
                for (r, seq) in robots.iter().enumerate() {
                    assert!(seq.iter().all(|&t| can(r, t)), "seed {seed}: robot {r} got a task it cannot do");
                }
            }
        }
    }
}
