//! The decision door end to end: a policy's actions drive the probe through the controllers, on the
//! decision clock, chunk by chunk, and the supervisor still checks what results.

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Vector3};
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy, Task};
use sono_scan::decide::{ActiveDecider, DECISION_PERIOD_S, run_decider, run_policy, set_decider};
use sono_scan::policies::PolicyRegistry;
use sono_scan::scan::ScanApp;
use sono_scan::scenario::resolve_subject;
use sono_scan::task::demo_scenario;
use sono_sim::subject::{Split, Subject};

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

/// A carotid scan of `subject` (episode `seed`) with `policy` behind the door.
fn scan_with(policy: Box<dyn Policy>, subject: Subject, seed: u64) -> ScanApp {
    let scenario = demo_scenario(Task::Carotid, &subject, seed).unwrap();
    let active = ActiveDecider::policy(
        policy,
        Task::Carotid,
        subject.id.clone(),
        seed,
        DECISION_PERIOD_S,
    );
    ScanApp::with_extras(&scenario, subject, None, |app| set_decider(app, active)).unwrap()
}

/// The shipped policy `name` on validation subject `seed` (episode `seed`); `off_loop` plans it on a
/// worker thread, as the app does.
fn shipped_on_val(name: &str, seed: u64, off_loop: bool) -> ScanApp {
    let mut policy = PolicyRegistry::builtin().make(name, Task::Carotid).unwrap();
    if off_loop {
        policy.decide_off_loop();
    }
    scan_with(policy, Subject::generate(Split::Val, seed), seed)
}

/// One update; then the simulated time and the hand-over's, once the policy drives (`None` before;
/// no hand-over by 40 s fails).
fn step_driving(scan: &mut ScanApp) -> Option<(f64, f64)> {
    scan.update().unwrap();
    let now = scan.sim().state().time_s;
    let started = scan.app.world().resource::<ActiveDecider>().started_s;
    assert!(started.is_some() || now < 40.0, "no hand-over");
    started.map(|t0| (now, t0))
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
fn a_policy_is_not_asked_once_the_safety_supervisor_has_the_arm() {
    let policy = Slide::new(0.0005, 1, None);
    let seen = policy.seen.clone();
    let mut scan = scan_with(Box::new(policy), subject(), 0);
    // Half a second of driving.
    while step_driving(&mut scan).is_none_or(|(now, t0)| now < t0 + 0.5) {}
    let asked = seen.lock().unwrap().len();
    assert!(asked >= 4, "{asked}");
    scan.app
        .world_mut()
        .write_message(sono_control::plugin::SafetyRequest::EStop);
    // 1.2 s more (the e-stop fails the run, so the updates go straight to the app).
    for _ in 0..120 {
        scan.app.update();
    }
    assert_ne!(scan.safety().supervisor.state().name(), "normal");
    let after = seen.lock().unwrap().len();
    // At most the decision of the step the stop came in.
    assert!(
        after <= asked + 1,
        "asked {asked} times before the stop, {after} by 1.2 s after"
    );
    // A headless episode ends once the supervisor has had the arm for a second (it used to drive on
    // to its time limit, nobody asking the policy).
    let now = scan.sim().state().time_s;
    let a = scan.app.world().resource::<ActiveDecider>();
    assert_eq!(
        sono_scan::decide::policy_episode_ending(a, now, 40.0),
        Some(sono_scan::status::Ending::SafetyStop)
    );
    assert_eq!(
        sono_scan::decide::policy_episode_ending(a, now - 0.5, 40.0),
        None
    );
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
    let mut scan = scan_with(Box::new(Slide::new(0.001, 1, None)), subject(), 0);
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

/// Counts the decisions a policy is asked for and the times it is told to resume.
struct Counting {
    inner: Slide,
    asked: Arc<Mutex<(u64, u64)>>,
}

impl Policy for Counting {
    fn name(&self) -> &str {
        "counting"
    }
    fn reset(&mut self, context: &EpisodeContext) {
        self.inner.reset(context);
    }
    fn act(&mut self, observation: &Observation) -> Decision {
        self.asked.lock().unwrap().0 += 1;
        self.inner.act(observation)
    }
    fn resume(&mut self) {
        self.asked.lock().unwrap().1 += 1;
    }
}

#[test]
fn an_operator_takes_the_probe_from_a_policy_and_hands_it_back() {
    use sono_control::plugin::OperatorCommand;
    use sono_control::target::DriveMode;
    use sono_scan::live::take_over;

    let asked = Arc::new(Mutex::new((0, 0)));
    let policy = Counting {
        inner: Slide::new(0.0005, 1, None),
        asked: asked.clone(),
    };
    let mut scan = scan_with(Box::new(policy), subject(), 0);
    let run_for = |scan: &mut ScanApp, s: f64| {
        let end = scan.sim().state().time_s + s;
        while scan.sim().state().time_s < end {
            scan.update().unwrap();
        }
    };
    // Not before the policy drives.
    assert!(take_over(scan.app.world_mut(), true).is_err());
    while !scan.app.world().resource::<ActiveDecider>().handed_over() {
        assert!(scan.sim().state().time_s < 40.0, "no hand-over");
        scan.update().unwrap();
    }
    run_for(&mut scan, 0.5);
    let before = *asked.lock().unwrap();
    assert!(before.0 >= 4, "{before:?}");
    // The operator takes over, switches to teleop and slides the probe 5 mm along its y.
    take_over(scan.app.world_mut(), true).unwrap();
    assert!(
        take_over(scan.app.world_mut(), true).is_err(),
        "taken twice"
    );
    {
        let mut op = scan.app.world_mut().resource_mut::<OperatorCommand>();
        assert_eq!(op.mode, DriveMode::Assist);
        assert!(
            (op.input.force_target_n - 4.0).abs() < 1e-9,
            "the policy's force"
        );
        op.mode = DriveMode::Teleop;
        op.input.twist_linear_probe_m_per_s = Vector3::new(0.0, 0.01, 0.0);
    }
    let probe_at_take = scan.sim().state().world_from_probe;
    run_for(&mut scan, 0.5);
    scan.app.world_mut().resource_mut::<OperatorCommand>().input = Default::default();
    run_for(&mut scan, 0.3);
    assert!(
        scan.app
            .world()
            .resource::<ActiveDecider>()
            .operator_has_probe()
    );
    assert_eq!(
        asked.lock().unwrap().0,
        before.0,
        "no decisions while taken over"
    );
    let moved = probe_at_take.inverse() * scan.sim().state().world_from_probe;
    assert!(
        moved.translation.vector.y > 0.003,
        "the operator's slide: {:?}",
        moved.translation.vector
    );
    // Handed back: the policy resumes from where the probe is.
    take_over(scan.app.world_mut(), false).unwrap();
    scan.update().unwrap();
    let handed_back = scan.sim().state().world_from_probe;
    run_for(&mut scan, 0.5);
    let after = *asked.lock().unwrap();
    assert_eq!(after.1, 1, "told to resume once");
    assert!(after.0 >= before.0 + 4, "{after:?}");
    let a = scan.app.world().resource::<ActiveDecider>();
    assert!(!a.operator_has_probe());
    let from_hand_back = handed_back.inverse() * a.target().unwrap().world_from_probe;
    assert!(
        from_hand_back.translation.vector.y.abs() < 1e-3,
        "the target starts from the probe, not the old plan: {:?}",
        from_hand_back.translation.vector
    );
    assert_eq!(
        scan.app.world().resource::<OperatorCommand>().mode,
        DriveMode::Autonomous
    );
    assert!(scan.safety().log.is_empty(), "{:?}", scan.safety().log);
}

/// The shipped `ultradp` explains itself (what it sees, the chunk it executes, the guidance) and
/// draws other samples on demand without changing its episode.
#[test]
fn ultradp_explains_its_plan_and_samples_others_without_changing_the_episode() {
    let run = |sample: bool| {
        let mut scan = shipped_on_val("ultradp", 0, false);
        let mut samples = Vec::new();
        loop {
            let Some((now, t0)) = step_driving(&mut scan) else {
                continue;
            };
            let a = scan.app.world().resource::<ActiveDecider>();
            if sample && samples.is_empty() && now > t0 + 1.0 {
                let e = a.explain().expect("ultradp explains itself");
                let artery = &e.seen[0];
                assert_eq!(artery.name, "common carotid");
                assert!((0.0..=1.0).contains(&artery.confidence));
                let plan = e.plan.expect("a plan");
                assert_eq!(plan.world_from_probe.len(), 17, "the pose, then 16 actions");
                assert_eq!(plan.executed, 8);
                assert!(e.guidance_probe_m.is_some(), "ultradp guides");
                assert!(e.activity.contains("chunk"), "{}", e.activity);
                let mut a = scan.app.world_mut().resource_mut::<ActiveDecider>();
                samples = a.sample_plans(3);
                let more = a.sample_plans(1);
                assert_eq!(samples.len(), 3);
                assert!(
                    samples
                        .iter()
                        .all(|s| s.world_from_probe[0] == plan.world_from_probe[0])
                );
                assert!(
                    samples[0] != samples[1] && samples[1] != more[0],
                    "the spread"
                );
            }
            if now > t0 + 2.5 {
                return (
                    scan.app.world().resource::<ActiveDecider>().taken.clone(),
                    samples,
                );
            }
        }
    };
    let (sampled, samples) = run(true);
    assert_eq!(samples.len(), 3);
    let (plain, _) = run(false);
    assert_eq!(
        sampled, plain,
        "drawing samples leaves the episode as it was"
    );
}

#[test]
fn visual_servoing_explains_what_it_sees_its_step_and_why_it_stopped() {
    let fresh = PolicyRegistry::builtin().make("vs", Task::Carotid).unwrap();
    assert!(
        fresh
            .explain()
            .is_some_and(|e| e.plan.is_none() && e.seen.is_empty())
    );
    let mut scan = shipped_on_val("vs", 0, false);
    let mut checked_midway = false;
    loop {
        let Some((now, t0)) = step_driving(&mut scan) else {
            continue;
        };
        let a = scan.app.world().resource::<ActiveDecider>();
        let e = a.explain().unwrap();
        if !checked_midway && now > t0 + 2.0 {
            checked_midway = true;
            let names: Vec<&str> = e.seen.iter().map(|l| l.name.as_str()).collect();
            assert_eq!(names, ["common carotid", "bifurcation"]);
            let plan = e.plan.as_ref().expect("the last step");
            assert_eq!((plan.world_from_probe.len(), plan.executed), (2, 1));
            assert!(e.guidance_probe_m.is_none());
            assert!(
                e.activity.contains("off centre") || e.activity.contains("not detected"),
                "{}",
                e.activity
            );
        }
        if let Some((_, why, _)) = a.finished() {
            assert!(checked_midway);
            assert_eq!(e.finished.as_deref(), Some(why));
            assert!(e.activity.starts_with("stopped: "), "{}", e.activity);
            break;
        }
        assert!(now < t0 + 40.0, "vs did not finish");
    }
    let mut a = scan.app.world_mut().resource_mut::<ActiveDecider>();
    assert!(a.sample_plans(2).is_empty(), "the rule is deterministic");
}

/// Off the loop (the app), `ultradp` plans on a worker thread: decisions keep their 10 Hz clock and new
/// chunks keep landing. (When each lands depends on the machine, so only that is checked.)
#[test]
fn ultradp_off_the_loop_keeps_deciding_while_it_plans() {
    let mut scan = shipped_on_val("ultradp", 1, true);
    let mut plan_times = Vec::new();
    loop {
        let Some((now, t0)) = step_driving(&mut scan) else {
            continue;
        };
        let a = scan.app.world().resource::<ActiveDecider>();
        if let Some(t) = a.explain().and_then(|e| e.plan).map(|p| p.planned_at_s)
            && plan_times
                .last()
                .is_none_or(|last: &f64| (last - t).abs() > 1e-9)
        {
            plan_times.push(t);
        }
        if now > t0 + 4.0 || a.finished().is_some() {
            let driven_s = now - t0;
            let expected = (driven_s / 0.1).floor() as u64;
            assert!(
                a.decisions + 1 >= expected,
                "{} decisions in {driven_s:.2} s",
                a.decisions
            );
            break;
        }
    }
    assert!(plan_times.len() >= 3, "chunks planned at {plan_times:?}");
    assert!(scan.safety().log.is_empty(), "{:?}", scan.safety().log);
}

/// `eval --record`: every trial's episode is written to MCAP with the evaluation's verdict, and the
/// decisions the policy took are in it.
#[test]
fn an_evaluation_records_each_trial_with_its_verdict() {
    use sono_record::reader::Episode;
    use sono_scan::eval::{EvalPlan, evaluate};

    let dir = tempfile::tempdir().unwrap();
    let plan = EvalPlan {
        task: Task::Carotid,
        methods: vec!["hold".into()],
        split: Split::Val,
        trials: 1,
        first_subject_seed: 3,
        max_driven_s: 1.5,
        record: Some(dir.path().to_path_buf()),
        shard: sono_scan::shard::Shard::WHOLE,
    };
    let evaluation = evaluate(&plan, &PolicyRegistry::builtin(), 1, |_| {}).unwrap();
    let trial = &evaluation.trials[0];
    assert!(!trial.success, "hold never stops: {trial:?}");
    let path = plan.episode_path("hold", 0).unwrap();
    assert!(
        path.ends_with("carotid-hold-val-0003-seed0.mcap"),
        "{path:?}"
    );
    let episode = Episode::open(&path).unwrap();
    assert_eq!(episode.meta.operator, "hold");
    assert_eq!(episode.meta.subject_seed, Some(3));
    let result = episode.result.as_ref().expect("a finished recording");
    assert!(!result.success);
    assert_eq!(Some(result.notes.as_str()), trial.failure.as_deref());
    let decisions = episode.topic("/action").count();
    assert!(decisions >= 10, "{decisions} decisions recorded");
}

/// A policy's frames pipelined (formed while the simulation steps on, the default without a recorder)
/// make the same episode as frames formed in the step they are due: the same observations at the same
/// decisions, the same score and album, to an ending at the driving limit (where the frames still in
/// the making are handed over as the immediate delivery hands them over).
#[test]
fn pipelined_frames_make_the_same_episode_as_immediate_ones() {
    let run = |immediate: bool| {
        let policy = Slide::new(0.0005, 4, None);
        let seen = policy.seen.clone();
        let subject = subject();
        let mut active = ActiveDecider::policy(
            Box::new(policy),
            Task::Carotid,
            subject.id.clone(),
            0,
            DECISION_PERIOD_S,
        )
        .keeping_frames();
        if immediate {
            active = active.immediate_frames();
        }
        let outcome = run_decider(Task::Carotid, subject, 0, active, 1.5).unwrap();
        let seen = seen.lock().unwrap().clone();
        (outcome, seen)
    };
    let (pipelined, pipelined_seen) = run(false);
    let (immediate, immediate_seen) = run(true);
    assert!(immediate.decisions >= 4, "{immediate:?}");
    assert!(immediate.score.frames >= 40, "{:?}", immediate.score);
    assert_eq!(
        serde_json::to_value(&pipelined).unwrap(),
        serde_json::to_value(&immediate).unwrap()
    );
    // Debug text: the wrist depth's invalid pixels are NaN, equal only as text.
    assert_eq!(format!("{pipelined_seen:?}"), format!("{immediate_seen:?}"));
    let album = |o: &sono_scan::decide::PolicyOutcome| {
        o.album
            .as_ref()
            .unwrap()
            .frames
            .iter()
            .map(|f| (f.along_m, f.time_s, f.pixels.clone()))
            .collect::<Vec<_>>()
    };
    assert!(!album(&immediate).is_empty());
    assert_eq!(album(&pipelined), album(&immediate));
}

/// With frames only for the decisions (a policy's training), each decision after the first reads a
/// new frame formed in the step that ends at its own instant, one frame per decision and none
/// between; a chunk's queued actions ask for none until it has run. Without the wrist camera no
/// observation has its frame.
#[test]
fn frames_only_for_decisions_come_one_each_at_its_instant_and_no_wrist() {
    let policy = Slide::new(0.0005, 2, None);
    let seen = policy.seen.clone();
    let subject = subject();
    let active = ActiveDecider::policy(
        Box::new(policy),
        Task::Carotid,
        subject.id.clone(),
        0,
        DECISION_PERIOD_S,
    )
    .frames_for_decisions_only()
    .without_wrist_camera();
    let outcome = run_decider(Task::Carotid, subject, 0, active, 1.5).unwrap();
    let seen = seen.lock().unwrap().clone();
    assert!(seen.len() >= 6, "{} decisions", seen.len());
    // The hand-over's decision comes before any frame.
    assert!(seen[0].ultrasound.is_none());
    let first = seen[1].ultrasound.as_ref().expect("a frame").index;
    for (k, o) in seen.iter().enumerate().skip(1) {
        let frame = o
            .ultrasound
            .as_ref()
            .expect("a frame for every later decision");
        assert_eq!(
            frame.index,
            first + k as u64 - 1,
            "decision {k}: one new frame each"
        );
        let now_s = o.sensed.time_s;
        assert!(
            (now_s - frame.time_s).abs() < 1e-9,
            "decision {k} at {now_s} s reads a frame of {} s",
            frame.time_s
        );
        if k >= 2 {
            // Chunks of two actions: decisions 0.2 s apart.
            let dt = now_s - seen[k - 1].sensed.time_s;
            assert!((dt - 2.0 * DECISION_PERIOD_S).abs() < 1e-6, "{dt}");
        }
    }
    // The score counted those frames only (a stream would have made 30 a second).
    let frames = outcome.score.frames;
    assert!(
        frames + 1 >= seen.len() as u64 && frames <= seen.len() as u64 + 1,
        "{frames} frames for {} decisions",
        seen.len()
    );
}

/// A shipped plane policy finds its plane on a validation subject: plane 3's (the left portal vein's
/// umbilical part, the array across the body), acting on its mean from the plane's start through the
/// decision door with the real physics and imaging, reaches the plane (the perception's probability
/// above 0.95) on at least two of the paths of val subject 0, and more often than staying at each
/// path's start does there. (Measured at b08becd on val subjects 0-5: the policy on 5-59 paths of
/// each, staying on 0-10; the paths-reached rates of the other planes hang on few easy subjects.)
#[test]
fn a_shipped_plane_policy_finds_its_plane_on_a_validation_subject() {
    use sono_scan::plane_search::{Learner, SearchMode, SearchSpec, search_subject};
    let plane = 3;
    let perception = Arc::new(sono_policies::liver::LiverPerception::shipped().unwrap());
    let detector = sono_policies::body::BodyDetector::shipped().unwrap();
    let reached = |mode: SearchMode| {
        let sac = sono_policies::sac::shipped_policy(plane).unwrap();
        let learner = Arc::new(Mutex::new(Learner::acting(sac, 0)));
        let spec = SearchSpec {
            plane,
            steps: 110,
            mode,
            turn: None,
            perception: Arc::clone(&perception),
        };
        let outcome = search_subject(
            &learner,
            &detector,
            Subject::generate(Split::Val, 0),
            0,
            spec,
        )
        .unwrap();
        assert!(outcome.status.success, "{:?}", outcome.status);
        let stats = learner.lock().unwrap().stats;
        (stats.successes, stats.paths)
    };
    let (policy, paths) = reached(SearchMode::Act);
    let (stay, _) = reached(SearchMode::Stay);
    println!(
        "plane {plane}: the policy reached it on {policy} of {paths} paths, staying on {stay}"
    );
    assert!(policy >= 2, "{policy} of {paths} paths");
    assert!(policy > stay, "policy {policy}, staying {stay}");
}
