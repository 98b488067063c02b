//! The decision door end to end: a policy's actions drive the probe through the controllers, on the
//! decision clock, chunk by chunk, and the supervisor still checks what results.

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Vector3};
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy, Task};
use sono_scan::decide::{DECISION_PERIOD_S, run_policy};
use sono_scan::policies::PolicyRegistry;
use sono_scan::scenario::resolve_subject;

/// Slides along the probe's array (x) by `step_m` per action, `chunk` actions per decision, each
/// `action_s` long; remembers what it saw.
struct Slide {
    step_m: f64,
    force_n: f64,
    chunk: usize,
    action_s: Option<f64>,
    seen: Arc<Mutex<Vec<Observation>>>,
    start: Option<EpisodeContext>,
}

impl Slide {
    fn new(step_m: f64, chunk: usize, action_s: Option<f64>) -> Self {
        Self {
            step_m,
            force_n: 4.0,
            chunk,
            action_s,
            seen: Arc::default(),
            start: None,
        }
    }
}

impl Policy for Slide {
    fn name(&self) -> &str {
        "slide"
    }
    fn reset(&mut self, context: &EpisodeContext) {
        self.start = Some(context.clone());
    }
    fn act(&mut self, observation: &Observation) -> Decision {
        if let Ok(mut seen) = self.seen.lock() {
            seen.push(observation.clone());
        }
        let a = Action::new(Isometry3::translation(self.step_m, 0.0, 0.0), self.force_n);
        Decision {
            actions: vec![a; self.chunk],
            action_period_s: self.action_s,
        }
    }
}

fn subject() -> sono_sim::subject::Subject {
    resolve_subject("default", None, None).unwrap()
}

#[test]
fn the_hold_policy_decides_at_ten_hertz_and_keeps_the_contact() {
    let policy = PolicyRegistry::builtin()
        .make("hold", Task::Carotid)
        .unwrap();
    let o = run_policy(Task::Carotid, subject(), 0, policy, 2.0).unwrap();
    assert_eq!(o.policy, "hold");
    // 2 s at 10 Hz, the first decision at the hand-over.
    let expected = (2.0 / DECISION_PERIOD_S).round() as u64;
    assert!(
        o.decisions.abs_diff(expected) <= 1,
        "{} decisions",
        o.decisions
    );
    assert_eq!(o.actions as u64, o.decisions);
    // Not a success: the hold policy scans nothing and never finishes; but the supervisor never acted.
    assert!(!o.status.success);
    assert!(
        o.status
            .failure
            .as_deref()
            .unwrap_or("")
            .contains("not finished")
    );
    assert!(o.status.force_peak_n < 10.0, "{:?}", o.status);
    assert!(o.score.frames > 50, "{} frames scored", o.score.frames);
}

#[test]
fn chunks_run_one_action_per_period_and_the_clock_asks_again_when_they_ran() {
    // Four actions of 0.5 mm, 50 ms each, per decision: 10 mm/s along probe x for 2 s.
    let mut registry = PolicyRegistry::new();
    registry.register("slide", |_| Box::new(Slide::new(0.0005, 4, Some(0.05))));
    let policy = registry.make("slide", Task::Carotid).unwrap();
    let o = run_policy(Task::Carotid, subject(), 0, policy, 2.0).unwrap();
    let expected_actions = (2.0 / 0.05_f64).round() as usize;
    assert!(
        o.actions.abs_diff(expected_actions) <= 1,
        "{} actions",
        o.actions
    );
    assert!(o.decisions.abs_diff(o.actions as u64 / 4) <= 1);
    assert!(
        o.status
            .failure
            .as_deref()
            .unwrap_or("")
            .contains("not finished"),
        "{:?}",
        o.status
    );
}

#[test]
fn a_policy_sees_the_robots_own_observations_and_its_actions_move_the_target() {
    use sono_scan::decide::{ActiveDecider, set_decider};
    use sono_scan::scan::ScanApp;
    use sono_scan::task::demo_scenario;

    let subject = subject();
    let scenario = demo_scenario(Task::Carotid, &subject, 0).unwrap();
    let active = ActiveDecider::policy(
        Box::new(Slide::new(0.001, 1, None)),
        Task::Carotid,
        subject.id.clone(),
        0,
        DECISION_PERIOD_S,
    );
    let mut scan =
        ScanApp::with_extras(&scenario, subject, None, |app| set_decider(app, active)).unwrap();
    let mut start = None;
    while scan.sim().state().time_s < 40.0 {
        scan.update().unwrap();
        let a = scan.app.world().resource::<ActiveDecider>();
        if let Some(t0) = a.started_s {
            let t0 = *start.get_or_insert(t0);
            if scan.sim().state().time_s > t0 + 1.55 {
                break;
            }
        }
    }
    let t0 = start.expect("the policy took over");
    let a = scan.app.world().resource::<ActiveDecider>();
    let target = *a.target().unwrap();
    // 16 decisions of 1 mm along probe x (decisions at t0, t0 + 0.1, ..., t0 + 1.5).
    assert_eq!(a.decisions, 16);
    let first = a.taken.first().unwrap().0;
    assert!((first - t0).abs() < 1e-9);
    let hold = *scan.routine().hold_pose();
    let moved = hold.inverse() * target.world_from_probe;
    assert!(
        (moved.translation.vector - Vector3::new(0.016, 0.0, 0.0)).norm() < 1e-9,
        "{moved:?}"
    );
    assert!((target.pressing_force_n - 4.0).abs() < 1e-12);
    // The probe follows (the controller lags the moving target a little).
    let probe = scan.sim().state().world_from_probe;
    let travelled = hold.inverse() * probe;
    assert!(
        travelled.translation.vector.x > 0.010,
        "the probe moved {:?}",
        travelled.translation.vector
    );
    assert!(scan.safety().log.is_empty(), "{:?}", scan.safety().log);
}

#[test]
fn the_observation_carries_frames_wrench_and_pose_on_the_decision_clock() {
    let policy = Slide::new(0.0, 1, None);
    let seen = policy.seen.clone();
    let o = run_policy(Task::Carotid, subject(), 0, Box::new(policy), 1.0).unwrap();
    let seen = seen.lock().unwrap();
    assert_eq!(seen.len() as u64, o.decisions);
    for pair in seen.windows(2) {
        let dt = pair[1].time_s() - pair[0].time_s();
        assert!(
            (dt - DECISION_PERIOD_S).abs() < 1.5e-3,
            "{dt} s between decisions"
        );
    }
    // From the second decision on (imaging starts at the hand-over) every observation has a recent
    // ultrasound frame with the wrist camera's frame of the same instant, and the contact wrench.
    for obs in &seen[1..] {
        let us = obs.ultrasound.as_ref().expect("an ultrasound frame");
        assert!(obs.time_s() - us.time_s < 1.0 / 30.0 + 1e-6);
        assert_eq!(us.pixels.len(), us.width * us.height);
        assert!(
            us.pixels.iter().any(|p| *p > 0),
            "a coupled probe shows tissue"
        );
        let wrist = obs.wrist.as_ref().expect("a wrist frame");
        assert!((wrist.time_s - us.time_s).abs() < 1e-9);
        assert_eq!(wrist.depth_m.len(), wrist.width * wrist.height);
        let f = obs.pressing_force_n();
        assert!((2.0..8.0).contains(&f), "pressing {f} N");
    }
}

/// `name` (shipped) scans validation subjects 0 and 1 to the bifurcation, by UltraDP's definition of
/// success.
fn scans_two_validation_subjects(name: &str) {
    use sono_scan::eval::Trial;
    use sono_sim::subject::{Split, Subject};
    let registry = PolicyRegistry::builtin();
    for seed in 0..2 {
        let policy = registry
            .make(name, Task::Carotid)
            .unwrap_or_else(|e| panic!("the shipped `{name}` loads: {e:#}"));
        let outcome = run_policy(
            Task::Carotid,
            Subject::generate(Split::Val, seed),
            seed,
            policy,
            40.0,
        )
        .unwrap();
        let trial = Trial::carotid(name, seed, &outcome);
        assert!(
            trial.success,
            "{name} on validation subject {seed}: {trial:?}"
        );
    }
}

#[test]
fn the_shipped_visual_servoing_scans_two_validation_subjects_to_the_bifurcation() {
    scans_two_validation_subjects("vs");
}

#[test]
fn the_shipped_ultradp_scans_two_validation_subjects_to_the_bifurcation() {
    scans_two_validation_subjects("ultradp");
}
