//! A fleet rebuilt from its log: its start and every accepted event with the reply it got.
//! The recorded decisions are imposed, never asked of a policy again, so a restored fleet is the
//! fleet that was, even when the model that decided is gone or has changed; each replayed reply
//! must equal the recorded one, or the log is refused.

use std::collections::VecDeque;
use std::sync::Arc;

use super::{Assignment, Event, Fleet, FleetError, FleetLimits};
use crate::map::{DistanceCache, RoutingMap};
use crate::policy::{Policy, PolicyError};
use crate::problem::Instance;
use crate::sim::SimState;

/// One accepted event of a fleet's log, the map revision it was applied on, and its reply.
#[derive(Debug, Clone, PartialEq)]
pub struct Logged {
    pub event: Event,
    pub revision: u64,
    pub reply: Vec<Assignment>,
}

/// Why a log cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    #[error("the log names map revision {0:016x}, which is not known")]
    UnknownRevision(u64),
    #[error("entry {entry}: {source}")]
    Refused { entry: usize, source: Box<FleetError> },
    #[error("entry {entry}: replayed, the event answered {replayed:?}, but the log recorded {recorded:?}")]
    Diverged { entry: usize, replayed: Vec<Assignment>, recorded: Vec<Assignment> },
}

/// A policy that answers what a reply recorded, in order: the decisions of one event.
struct Recorded {
    decisions: VecDeque<(String, String)>,
}

impl Recorded {
    fn of(reply: &[Assignment]) -> Self {
        let decisions = (reply.iter()).filter_map(|a| Some((a.robot.clone(), a.task.clone()?))).collect();
        Self { decisions }
    }
}

impl Policy for Recorded {
    fn name(&self) -> &str {
        "recorded"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let inst = state.instance();
        let asked = &inst.robots[robot].id;
        let disagree = |why: String| PolicyError::Inference(format!("the log disagrees: {why}"));
        let (who, task) = self
            .decisions
            .pop_front()
            .ok_or_else(|| disagree(format!("{asked} decides, the log has no decision left")))?;
        if &who != asked {
            return Err(disagree(format!("{asked} decides, the log says {who}")));
        }
        let t = (inst.tasks.iter().position(|t| t.id == task))
            .ok_or_else(|| disagree(format!("{who} was given {task:?}, which is not a task now")))?;
        Ok(Some(t))
    }
}

impl Fleet {
    /// The fleet `instance` became: started on map revision `start` (whose answer was
    /// `first`), then every entry of `log` applied on its revision with its recorded decisions.
    /// `routing_at` gives the routing of a revision of the fleet's map.
    pub fn restore(
        instance: Instance,
        limits: FleetLimits,
        (start, first): (u64, &[Assignment]),
        log: &[Logged],
        routing_at: &dyn Fn(u64) -> Option<Arc<RoutingMap>>,
        cache: &DistanceCache,
    ) -> Result<Self, RestoreError> {
        let routing = |rev| routing_at(rev).ok_or(RestoreError::UnknownRevision(rev));
        let check = |entry, replayed: Vec<Assignment>, recorded: &[Assignment]| {
            if replayed == recorded {
                Ok(())
            } else {
                Err(RestoreError::Diverged { entry, replayed, recorded: recorded.to_vec() })
            }
        };
        let refused = |entry| move |source| RestoreError::Refused { entry, source: Box::new(source) };
        let (mut fleet, replayed) =
            Fleet::start(instance, routing(start)?, limits, &mut Recorded::of(first)).map_err(refused(0))?;
        check(0, replayed, first)?;
        for (i, logged) in log.iter().enumerate() {
            let mut recorded = Recorded::of(&logged.reply);
            let replayed =
                (fleet.apply(logged.event.clone(), routing(logged.revision)?, cache, &mut recorded))
                    .map_err(refused(i + 1))?;
            check(i + 1, replayed, &logged.reply)?;
        }
        Ok(fleet)
    }
}
