//! A teacher's labels along another policy's episode, for imitation learning (DAgger): the
//! episode follows given per-robot task sequences (the student's), and at each decision the
//! teacher says what it would do in that state. The teacher's answers are recorded, never
//! played, so a teacher that keeps a plan (`plan`) repairs it from wherever the student went.
//!
//! A robot whose sequence has no valid next task goes on with EDF's choice, and its sequence
//! stays where it was: the rule of the trainer's own replay (`training/mrta_train/teacher.py`),
//! so the states it rebuilds are these.

use std::collections::HashMap;

use super::{Edf, EpisodeError, Policy, PolicyError};
use crate::problem::Instance;
use crate::sim::{Plans, Schedule, SimState};

/// The teacher's choice at each decision of each robot, in the robot's order, by ids (`None`
/// where it chose nothing).
pub type Labels = HashMap<String, Vec<Option<String>>>;

/// The episode that follows `follow` on `instance`, and `teacher`'s label at each of its
/// decisions. An id `follow` names that the instance does not have is an error.
pub fn label_episode(
    instance: &Instance,
    follow: &Plans,
    teacher: &mut dyn Policy,
) -> Result<(Schedule, Labels), EpisodeError> {
    let sequences = indexed(instance, follow).map_err(|e| failed("follow", PolicyError::Inference(e)))?;
    let mut state = SimState::new(instance);
    let mut next = vec![0; instance.robots.len()];
    let mut labels: Vec<Vec<Option<usize>>> = vec![Vec::new(); instance.robots.len()];
    while let Some(r) = state.decision_robot() {
        if crate::cores::checkpoint() {
            return Err(EpisodeError::Cancelled);
        }
        labels[r].push(teacher.choose(&state, r).map_err(|e| failed(teacher.name(), e))?);
        let planned = sequences[r].get(next[r]).copied().filter(|&t| state.is_valid(r, t));
        let t = match planned {
            Some(t) => {
                next[r] += 1;
                t
            }
            None => Edf
                .choose(&state, r)
                .map_err(|e| failed("edf", e))?
                .expect("the decision robot has a valid task"),
        };
        state.assign(r, t).map_err(|source| EpisodeError::Invalid { policy: "follow".into(), source })?;
    }
    let ids =
        |seq: Vec<Option<usize>>| seq.into_iter().map(|t| t.map(|t| instance.tasks[t].id.clone())).collect();
    let labels =
        instance.robots.iter().zip(labels).map(|(robot, seq)| (robot.id.clone(), ids(seq))).collect();
    Ok((Schedule::from_state(&state, "follow"), labels))
}

fn failed(policy: &str, source: PolicyError) -> EpisodeError {
    match source {
        PolicyError::Cancelled => EpisodeError::Cancelled,
        source => EpisodeError::Failed { policy: policy.to_string(), source },
    }
}

/// `follow`'s sequences by robot index, in task indices.
fn indexed(instance: &Instance, follow: &Plans) -> Result<Vec<Vec<usize>>, String> {
    let tasks: HashMap<&str, usize> =
        instance.tasks.iter().enumerate().map(|(i, t)| (t.id.as_str(), i)).collect();
    let robots: HashMap<&str, usize> =
        instance.robots.iter().enumerate().map(|(i, r)| (r.id.as_str(), i)).collect();
    let mut sequences = vec![Vec::new(); instance.robots.len()];
    for (robot, seq) in follow {
        let r = *robots.get(robot.as_str()).ok_or_else(|| format!("unknown robot {robot:?}"))?;
        sequences[r] = (seq.iter())
            .map(|id| {
                tasks.get(id.as_str()).copied().ok_or_else(|| format!("robot {robot:?}: unknown task {id:?}"))
            })
            .collect::<Result<_, _>>()?;
    }
    Ok(sequences)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{Heuristic, run_episode};
    use crate::problem::testing::scarce;

    /// The sequences of `schedule`, by ids.
    fn plans_of(instance: &Instance, schedule: &Schedule) -> Plans {
        let ids = |r: usize| schedule.robots[r].visits.iter().map(|v| v.task.clone()).collect();
        instance.robots.iter().enumerate().map(|(r, robot)| (robot.id.clone(), ids(r))).collect()
    }

    #[test]
    fn following_a_policy_s_own_episode_labels_each_decision_with_what_it_did() {
        let (instance, ..) = scarce(3);
        let played = run_episode(&instance, Heuristic::Bigmrta.build(0).as_mut()).unwrap();
        let follow = plans_of(&instance, &played);
        let (followed, labels) =
            label_episode(&instance, &follow, Heuristic::Bigmrta.build(0).as_mut()).unwrap();
        assert_eq!(plans_of(&instance, &followed), follow, "the episode is the one followed");
        let chose: Plans =
            labels.into_iter().map(|(r, seq)| (r, seq.into_iter().map(Option::unwrap).collect())).collect();
        assert_eq!(chose, follow, "a deterministic teacher labels its own episode with its own choices");
    }

    #[test]
    fn another_teacher_labels_the_student_s_states_and_the_student_s_episode_goes_on() {
        let (instance, ..) = scarce(4);
        let student = run_episode(&instance, Heuristic::Edf.build(0).as_mut()).unwrap();
        let follow = plans_of(&instance, &student);
        let (followed, labels) =
            label_episode(&instance, &follow, Heuristic::Nearest.build(0).as_mut()).unwrap();
        assert_eq!(plans_of(&instance, &followed), follow);
        // every decision got a label, and nearest differs from EDF somewhere
        for (robot, seq) in &follow {
            assert_eq!(labels[robot].len(), seq.len(), "robot {robot}: a label per decision");
        }
        let differ = follow
            .iter()
            .flat_map(|(r, seq)| seq.iter().zip(&labels[r]))
            .filter(|(s, l)| l.as_ref() != Some(*s));
        assert!(differ.count() > 0, "nearest and EDF decide alike everywhere?");
    }

    #[test]
    fn a_robot_whose_sequence_runs_out_goes_on_with_edf() {
        let (instance, ..) = scarce(5);
        let edf = run_episode(&instance, Heuristic::Edf.build(0).as_mut()).unwrap();
        let (followed, labels) =
            label_episode(&instance, &Plans::new(), Heuristic::Nearest.build(0).as_mut()).unwrap();
        assert_eq!(
            plans_of(&instance, &followed),
            plans_of(&instance, &edf),
            "nothing to follow: EDF's episode"
        );
        let unknown = Plans::from([("nobody".to_string(), vec![])]);
        let err = label_episode(&instance, &unknown, &mut Edf).unwrap_err();
        assert!(err.to_string().contains("unknown robot \"nobody\""), "{err}");
        assert!(labels.values().map(Vec::len).sum::<usize>() > 0);
    }
}
