use super::*;
use crate::policy::run_episode;
use crate::problem::testing::scarce;

#[test]
fn names_parse_to_options_and_back() {
    assert_eq!(PlanSpec::parse("plan"), Some(Ok(PlanSpec::default())));
    assert_eq!(PlanSpec::parse("planner"), None);
    assert_eq!(PlanSpec::parse("edf"), None);
    let spec = PlanSpec::parse("plan:budget_ms=50,improve_ms=2.5").unwrap().unwrap();
    assert_eq!(spec, PlanSpec { budget_ms: 50.0, improve_ms: 2.5 });
    assert_eq!(PlanSpec::parse(&spec.name()), Some(Ok(spec)));
    for (name, says) in [
        ("plan:budget_ms=-1", "budget_ms=\"-1\""),
        ("plan:improve_ms=x", "improve_ms=\"x\""),
        ("plan:depth=3", "\"depth\" is not known"),
        ("plan:k", "not KEY=VALUE"),
    ] {
        let err = PlanSpec::parse(name).unwrap().unwrap_err();
        assert!(err.contains(says), "{name}: {err}");
    }
}

#[test]
fn followed_offline_the_plan_does_at_least_as_well_as_each_episode_it_starts_from() {
    // one policy for every instance, as an evaluation runs it: each episode planned afresh
    let mut plan = Plan::new(PlanSpec { budget_ms: 100.0, improve_ms: 0.0 }, 0);
    for seed in 0..4 {
        let (instance, _, _) = scarce(seed);
        let planned = run_episode(&instance, &mut plan).unwrap();
        for h in STARTS {
            let episode = run_episode(&instance, h.build(0).as_mut()).unwrap();
            assert!(
                planned.weighted_success_rate >= episode.weighted_success_rate,
                "seed {seed}: plan {} < {h} {}",
                planned.success,
                episode.success
            );
        }
    }
}
