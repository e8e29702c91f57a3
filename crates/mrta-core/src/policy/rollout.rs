//! The rollout policy of approximate dynamic programming: at each decision, a few candidate
//! tasks, each followed on a copy of the state by a fast base policy to the end of the
//! episode; the candidate whose simulated episode finishes the most tasks on time wins (counted
//! by priority; ties: the higher reward, then the earlier candidate).
//!
//! The base policy's own choice is always the first candidate, so the rollout's ending is
//! never worse than the base policy's from the same state; with a base policy that is
//! sequentially consistent (a deterministic heuristic or a model, either of which decides
//! from the state alone), the rollout's whole episode is then never worse than the base
//! policy's. The other candidates are the guide's best, tried best first until `k` or the
//! time budget is spent.
//!
//! Its options are part of its name, so a session's policy name says exactly how it
//! decides: `rollout` (the defaults) or `rollout:guide=e2an-basic,base=edf,k=4,budget_ms=20`.
//! A model as the base (`base=e2an-scarce`) plays out as well as the model decides, at a
//! model decision per simulated step: a decision costs about k × (tasks left) of them.

use std::time::{Duration, Instant};

use super::{Heuristic, PLAN, Policy, PolicyError, decide};
use crate::sim::{Outcome, SimState};

/// The name of the rollout policy, and the prefix of a name with options.
pub const ROLLOUT: &str = "rollout";

/// Candidates per decision by default: base's choice and the guide's best three.
const DEFAULT_K: usize = 4;
/// The most candidates a name may ask for.
const MAX_K: usize = 64;
/// The longest per-decision budget a name may ask for.
const MAX_BUDGET_MS: f64 = 10_000.0;

/// The options of a rollout policy, as its name spells them.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutSpec {
    /// Ranks the candidates: a heuristic or a model; `None` until resolved to the bundled
    /// model that fits the instance.
    pub guide: Option<String>,
    /// Plays the rest of every simulated episode: edf, nearest, bigmrta or a model.
    pub base: String,
    /// Candidates per decision, base's choice included.
    pub k: usize,
    /// Time one decision may take before it tries no further candidate (the base policy's
    /// choice is always tried); `None`: no limit but `k`.
    pub budget_ms: Option<f64>,
}

impl Default for RolloutSpec {
    fn default() -> Self {
        Self { guide: None, base: Heuristic::Bigmrta.as_str().into(), k: DEFAULT_K, budget_ms: None }
    }
}

impl RolloutSpec {
    /// `Some` when `name` names a rollout policy: its options, or what is wrong with them.
    pub fn parse(name: &str) -> Option<Result<Self, String>> {
        super::options_of(name, ROLLOUT).map(|options| Self::with_options(options?))
    }

    fn with_options(options: Vec<(&str, &str)>) -> Result<Self, String> {
        let mut spec = Self::default();
        for (key, value) in options {
            match key {
                "guide" if value.starts_with(ROLLOUT) => {
                    return Err("rollout option guide cannot be a rollout policy".into());
                }
                "guide" if !value.is_empty() => spec.guide = Some(value.to_string()),
                "base" => {
                    // random would make the playouts a lottery; a search inside a search, too slow
                    let unfit = value.is_empty()
                        || Heuristic::named(value) == Some(Heuristic::Random)
                        || value.starts_with(ROLLOUT)
                        || value.starts_with(PLAN);
                    if unfit {
                        return Err(format!(
                            "rollout option base={value:?}: must be edf, nearest, bigmrta or a model"
                        ));
                    }
                    spec.base = value.to_string();
                }
                "k" => {
                    spec.k = value.parse().ok().filter(|k| (1..=MAX_K).contains(k)).ok_or_else(|| {
                        format!("rollout option k={value:?}: must be a whole number from 1 to {MAX_K}")
                    })?;
                }
                "budget_ms" => {
                    let ms: f64 = value.parse().ok().filter(|ms| (0.0..=MAX_BUDGET_MS).contains(ms)).ok_or_else(
                        || format!("rollout option budget_ms={value:?}: must be a number from 0 to {MAX_BUDGET_MS}"),
                    )?;
                    spec.budget_ms = Some(ms);
                }
                _ => {
                    return Err(format!(
                        "rollout option {key:?} is not known (guide, base, k and budget_ms are)"
                    ));
                }
            }
        }
        Ok(spec)
    }

    /// The name that spells every option, the form a session records.
    pub fn name(&self) -> String {
        let mut name = format!("{ROLLOUT}:");
        if let Some(guide) = &self.guide {
            name += &format!("guide={guide},");
        }
        name += &format!("base={},k={}", self.base, self.k);
        if let Some(ms) = self.budget_ms {
            name += &format!(",budget_ms={ms}");
        }
        name
    }
}

/// The rollout policy (see the module's documentation).
pub struct Rollout {
    name: String,
    guide: Box<dyn Policy>,
    base: Box<dyn Policy>,
    k: usize,
    budget: Option<Duration>,
    /// Past it, every decision is the base policy's (an anytime search finishing in time).
    deadline: Option<Instant>,
    ranked: Vec<usize>,
}

impl Rollout {
    /// A rollout over `base` with the candidates of `guide`, named `name`.
    pub fn new(name: String, guide: Box<dyn Policy>, base: Box<dyn Policy>, spec: &RolloutSpec) -> Self {
        let budget = spec.budget_ms.map(|ms| Duration::from_secs_f64(ms / 1000.0));
        Self { name, guide, base, k: spec.k, budget, deadline: None, ranked: Vec::new() }
    }

    /// The same rollout deciding as its base policy alone from `deadline` on.
    pub fn until(self, deadline: Instant) -> Self {
        Self { deadline: Some(deadline), ..self }
    }

    /// The outcome of `robot` taking `task` now and the base policy deciding every step
    /// after it, on a copy of `state`.
    fn simulate(&mut self, state: &SimState<'_>, robot: usize, task: usize) -> Result<Outcome, PolicyError> {
        let mut sim = state.clone();
        let broke = |e: &dyn std::fmt::Display| PolicyError::Inference(format!("rollout: {e}"));
        sim.assign(robot, task).map_err(|e| broke(&e))?;
        while let Some(r) = sim.decision_robot() {
            decide(&mut sim, self.base.as_mut(), r).map_err(|e| match e {
                super::EpisodeError::Cancelled => PolicyError::Cancelled,
                e => broke(&e),
            })?;
        }
        Ok(sim.outcome())
    }
}

impl Policy for Rollout {
    fn name(&self) -> &str {
        &self.name
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let started = Instant::now();
        let Some(first) = self.base.choose(state, robot)? else { return Ok(None) };
        if self.k == 1 || self.deadline.is_some_and(|d| started >= d) {
            // one candidate: nothing to compare it with
            return Ok(Some(first));
        }
        let mut best = (first, self.simulate(state, robot, first)?);
        let mut ranked = std::mem::take(&mut self.ranked);
        let ranking = self.guide.rank(state, robot, &mut ranked);
        if ranking.is_ok() {
            for &task in ranked.iter().filter(|&&t| t != first).take(self.k - 1) {
                if self.budget.is_some_and(|b| started.elapsed() >= b) {
                    break;
                }
                let outcome = self.simulate(state, robot, task)?;
                if outcome.beats(best.1) {
                    best = (task, outcome);
                }
            }
        }
        self.ranked = ranked;
        ranking?;
        Ok(Some(best.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_to_options_and_back() {
        assert_eq!(RolloutSpec::parse("rollout"), Some(Ok(RolloutSpec::default())));
        assert_eq!(RolloutSpec::parse("edf"), None);
        assert_eq!(RolloutSpec::parse("rollouts"), None);
        let spec =
            RolloutSpec::parse("rollout:guide=e2an-basic,base=bigmrta,k=8,budget_ms=12.5").unwrap().unwrap();
        assert_eq!(
            spec,
            RolloutSpec {
                guide: Some("e2an-basic".into()),
                base: "bigmrta".into(),
                k: 8,
                budget_ms: Some(12.5)
            }
        );
        assert_eq!(RolloutSpec::parse(&spec.name()), Some(Ok(spec)));
        assert_eq!(RolloutSpec::default().name(), "rollout:base=bigmrta,k=4");
        // a model may play the episodes out: the catalog resolves it like the guide
        let spec = RolloutSpec::parse("rollout:base=e2an-scarce,k=2").unwrap().unwrap();
        assert_eq!(spec.base, "e2an-scarce");
    }

    #[test]
    fn bad_options_are_named() {
        for (name, says) in [
            ("rollout:k=0", "k=\"0\""),
            ("rollout:k=x", "k=\"x\""),
            ("rollout:base=random", "base=\"random\""),
            ("rollout:base=rollout", "edf, nearest, bigmrta or a model"),
            ("rollout:base=plan", "base=\"plan\""),
            ("rollout:budget_ms=-1", "budget_ms"),
            ("rollout:depth=3", "\"depth\" is not known"),
            ("rollout:k", "not KEY=VALUE"),
            ("rollout:guide=rollout", "cannot be a rollout"),
        ] {
            let err = RolloutSpec::parse(name).unwrap().unwrap_err();
            assert!(err.contains(says), "{name}: {err}");
        }
    }
}
