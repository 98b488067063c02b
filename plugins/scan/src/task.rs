//! The scan tasks and the scenarios their demonstrations start from.

use anyhow::{Context, Result};
use sono_sim::subject::Subject;

use crate::liver::PlaneGoal;
use crate::scenario::{Landmark, Scenario};

/// The scenario every carotid demonstration starts from.
pub const CAROTID_DEMO_SCENARIO: &str = "carotid_demo";

/// The scan tasks (defined with the decision door, which tells a policy its task).
pub use sono_decide::Task;

/// The scenario a task's demonstrations start from.
pub const LIVER_DEMO_SCENARIO: &str = "liver_demo";
/// The learned liver protocol's scenario (and its plane policies' training): the hybrid
/// force-position controller with the inspiration force increase.
pub const LIVER_PROTOCOL_SCENARIO: &str = "liver_protocol";

/// [`LIVER_PROTOCOL_SCENARIO`] for episode `seed`.
pub fn liver_protocol_scenario(seed: u64) -> Result<Scenario> {
    let mut scenario = Scenario::find(LIVER_PROTOCOL_SCENARIO)?;
    scenario.seed = seed;
    Ok(scenario)
}

/// The scenario of `task` with episode `seed`, its start placed for `subject`: the liver protocol
/// starts over plane 1's skin site.
pub fn demo_scenario(task: Task, subject: &Subject, seed: u64) -> Result<Scenario> {
    let mut scenario = Scenario::find(match task {
        Task::Carotid => CAROTID_DEMO_SCENARIO,
        Task::Liver => LIVER_DEMO_SCENARIO,
    })?;
    scenario.seed = seed;
    if task == Task::Liver {
        let goals = liver_goals(subject)?;
        let p = goals[0].world_from_probe.translation.vector;
        scenario.landmark = Landmark::SkinAbove { x_m: p.x, y_m: p.y };
    }
    Ok(scenario)
}

/// The liver planes of `subject` in the paper's order (1-6, 7, 8), as target poses.
pub fn liver_goals(subject: &Subject) -> Result<Vec<PlaneGoal>> {
    use sono_imaging::planes::LiverPlanes;
    use sono_imaging::torso::TorsoAnatomy;
    let body = sono_sim::patient::body::PatientBody::from_subject(subject);
    let planes = LiverPlanes::new(subject, &body, &TorsoAnatomy::new(subject));
    (1..=8)
        .map(|n| {
            let t = planes
                .target(n)
                .with_context(|| format!("subject `{}` has no target for plane {n}", subject.id))?;
            Ok(PlaneGoal {
                plane: n,
                world_from_probe: t.world_from_probe(),
            })
        })
        .collect()
}

/// The routine scenario of a task (the decider [`crate::live::Decider::Routine`]).
pub fn routine_scenario(task: Task) -> &'static str {
    match task {
        Task::Carotid => "carotid_sweep",
        Task::Liver => "abdomen_sweep_pid_breathing",
    }
}
