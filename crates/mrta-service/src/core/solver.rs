//! What runs the policies: the catalog and the distance-field cache. It builds a weighed
//! request's instance (its distances) and solves it, once or within a search budget.

use mrta_core::map::DistanceCache;
use mrta_core::policy::{Catalog, SearchReport, anytime_solve, run_episode};
use mrta_core::problem::Instance;
use mrta_core::sim::Schedule;

use super::{InstanceRequest, Weighed};
use crate::ServiceError;

pub struct Solver {
    pub catalog: Catalog,
    pub cache: DistanceCache,
}

impl Solver {
    /// Builds a weighed request's instance: its distances (blocking, the bulk of the work).
    pub fn prepare(&self, weighed: Weighed) -> Result<InstanceRequest, ServiceError> {
        let routing = weighed.map.routing(weighed.spec.connectivity);
        let instance = Instance::new(weighed.spec.clone(), routing, &self.cache)?;
        Ok(InstanceRequest { weighed, instance })
    }

    /// Runs the simulator to the end (blocking: call it off the async executor); with a
    /// search budget, the best schedule found in it ([`anytime_solve`]) and how it was found.
    pub fn solve(&self, req: InstanceRequest) -> Result<(Schedule, Option<SearchReport>), ServiceError> {
        let w = &req.weighed;
        let (name, mut policy) = self.catalog.build(Some(&w.policy), w.seed)?;
        let span = tracing::info_span!("solve", map = %w.map.id, policy = %name);
        let _enter = span.enter();
        let (schedule, search) = match w.search {
            None => (run_episode(&req.instance, policy.as_mut())?, None),
            Some(budget) => {
                let guide = || Ok::<_, ServiceError>(self.catalog.build(Some(&w.policy), w.seed)?.1);
                let (schedule, report) = anytime_solve(&req.instance, policy.as_mut(), guide, budget)?;
                (schedule, Some(report))
            }
        };
        schedule
            .validate(&req.instance)
            .map_err(|e| ServiceError::Internal(format!("schedule invalid: {e}")))?;
        Ok((schedule, search))
    }
}
