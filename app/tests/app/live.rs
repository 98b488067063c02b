//! The window's path to the simulation, without a window: the simulation thread runs an operator's
//! session; keys move the probe in assist mode, the recording buttons save an episode, pause and single
//! step hold and advance the clock, reset starts another decision maker; the trainer judges the saved
//! episode; the saved episode opens in replay with the same view fields; an exercise is coached live
//! with the expert's ghost beside it.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use sono_scan::live::Decider;
use sono_teleop::mapping::DeviceAction;
use sono_teleop::plugin::TeleopPlugin;
use sonodojo_app::link::{SimCommand, SimLink};
use sonodojo_app::reconstruction::Published;
use sonodojo_app::replay::Replay;
use sonodojo_app::ui_state::{EpisodeChoice, SessionSettings, options_for};
use sonodojo_app::view::View;

fn wait_for(link: &SimLink, what: &str, limit_s: f64, ok: impl Fn(&View) -> bool) -> View {
    let start = Instant::now();
    loop {
        let v = link.latest();
        assert!(v.error.is_none(), "{what}: {:?}", v.error);
        if ok(&v) {
            return v;
        }
        assert!(
            start.elapsed().as_secs_f64() < limit_s,
            "{what}: not within {limit_s} s (t = {:.2} s, phase {}, log {:?})",
            v.time_s,
            v.phase,
            v.session.log
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A trainer with `name` picked, its histories (and ghosts) under `dir/trainees`.
fn trainer_on(dir: &std::path::Path, name: &str) -> sonodojo_app::trainer::Trainer {
    let mut trainer = sonodojo_app::trainer::Trainer::new("test", dir.join("trainees"));
    let i = trainer
        .exercises
        .as_ref()
        .unwrap()
        .iter()
        .position(|e| e.name == name);
    assert!(i.is_some(), "no exercise {name}");
    trainer.select(i);
    trainer
}

/// Polls the trainer's workers while `busy` holds, at most 15 000 times 20 ms apart (a guard against
/// a hang, not a timing expectation).
fn poll_while(
    trainer: &mut sonodojo_app::trainer::Trainer,
    what: &str,
    busy: impl Fn(&sonodojo_app::trainer::Trainer) -> bool,
) {
    for _ in 0..15_000 {
        if !busy(trainer) {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
        trainer.poll();
    }
    panic!("{what}: nothing came");
}

/// A session's settings recording into `dir/demos`, with the keyboard only.
fn settings(dir: &std::path::Path) -> SessionSettings {
    SessionSettings {
        out: dir.join("demos"),
        operator: "test".into(),
        devices: TeleopPlugin::keyboard_only(),
    }
}

/// The simulation thread running `decider` on the default episode, running.
fn start(decider: Decider, settings: &SessionSettings) -> SimLink {
    let choice = EpisodeChoice {
        decider,
        ..EpisodeChoice::default()
    };
    SimLink::start(options_for(&choice, settings).unwrap(), true)
}

#[test]
fn keys_record_pause_step_reset_and_replay() {
    let dir = tempfile::tempdir().unwrap();
    let settings = settings(dir.path());
    let mut link = start(Decider::Operator, &settings);
    link.send(SimCommand::SetSpeed(8.0));
    let v = wait_for(&link, "contact", 600.0, |v| {
        v.session.log.iter().any(|l| l.contains("in contact"))
    });
    assert_eq!(v.drive_mode, sono_control::target::DriveMode::Assist);
    assert!(v.ultrasound.is_some() && v.wrist.is_some());
    // The shipped encoder reads the live frames: in contact on the lower neck it finds the artery
    // where the frame's truth has it.
    wait_for(&link, "the encoder's detection", 60.0, |v| {
        v.ultrasound.as_ref().is_some_and(|u| {
            let truth = u.truth.as_ref().and_then(|t| t.artery());
            matches!((&u.detection, truth), (Some(Ok(d)), Some(a))
                if d.artery_probability > 0.5
                    && (d.lateral_share * u.width as f64 - a.centre_px[0]).abs() < 16.0)
        })
    });

    // The reconstruction grows from the frames formed: on the lower neck it holds common carotid.
    let v = wait_for(&link, "the reconstruction", 60.0, |v| {
        v.reconstruction
            .as_ref()
            .is_some_and(|r| r.cloud.coverage.imaged_share > 0.0 && !r.cloud.surface.is_empty())
    });
    let live = v.reconstruction.unwrap();
    assert_eq!(live.labels, "label maps");
    assert!(live.error.is_none() && live.cloud.frames > 0);
    assert!(
        live.cloud.coverage.precision > 0.5,
        "{:?}",
        live.cloud.coverage
    );

    link.send(SimCommand::Button(DeviceAction::RecordToggle));
    let v = wait_for(&link, "recording", 60.0, |v| v.session.recording.is_some());
    let (p0, t0) = (v.world_from_probe.translation.vector, v.time_s);
    link.send(SimCommand::Keys(BTreeSet::from(["KeyW".to_string()])));
    let v = wait_for(&link, "1 s of pushing", 120.0, |v| v.time_s > t0 + 1.0);
    link.send(SimCommand::Keys(BTreeSet::new()));
    let moved_m = (v.world_from_probe.translation.vector - p0).norm();
    assert!(moved_m > 0.002, "the probe moved {moved_m} m");
    link.send(SimCommand::Button(DeviceAction::Mark));
    link.send(SimCommand::Button(DeviceAction::RecordToggle));
    let v = wait_for(&link, "saved", 60.0, |v| v.session.saved == 1);
    assert!(v.history.len() > 50, "{} wrench samples", v.history.len());

    // The trainer judges the saved episode on its worker thread; against an exercise on another
    // subject it says so, naming both.
    let saved = v
        .session
        .last_saved
        .clone()
        .expect("the saved episode's path");
    assert!(saved.is_file(), "{}", saved.display());
    let mut trainer = trainer_on(dir.path(), "carotid-1-normal");
    trainer.judge(saved.clone());
    poll_while(&mut trainer, "the verdict", |t| t.is_judging());
    let err = trainer.last.as_ref().unwrap().as_ref().unwrap_err();
    assert!(
        err.contains("a carotid episode on subject") && err.contains("carotid-1-normal"),
        "{err}"
    );

    // Pause holds the clock; a step advances it by one update (10 ms).
    link.send(SimCommand::Pause);
    let v = wait_for(&link, "paused", 30.0, |v| !v.running);
    let (t1, seen) = (v.time_s, v.published);
    // Thirty more views from the paused thread (about a quarter second of it running): the clock stays.
    let v = wait_for(&link, "views while paused", 30.0, |v| {
        v.published >= seen + 30
    });
    let t2 = v.time_s;
    assert!((t2 - t1).abs() < 1e-9, "paused clock moved {t1} -> {t2}");
    link.send(SimCommand::Step);
    let v = wait_for(&link, "single step", 30.0, |v| v.time_s > t2);
    assert!(
        (v.time_s - t2 - 0.01).abs() < 1e-6,
        "{} -> {}",
        t2,
        v.time_s
    );

    // Reset to another decision maker: a fresh episode.
    let scripted = EpisodeChoice {
        decider: Decider::ScriptedSonographer,
        ..EpisodeChoice::default()
    };
    link.send(SimCommand::Reset(Box::new(
        options_for(&scripted, &settings).unwrap(),
    )));
    link.send(SimCommand::Run);
    let v = wait_for(&link, "reset", 60.0, |v| {
        v.decider == Decider::ScriptedSonographer.label() && v.time_s < t2
    });
    assert_eq!(v.session.saved, 0);
    link.quit();

    // The saved episode replays through the same view.
    let files: Vec<_> = std::fs::read_dir(dir.path().join("demos"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let mut replay = Replay::open(&files[0]).unwrap();
    assert!(replay.frames() > 10, "{} frames", replay.frames());
    assert!(replay.duration_s() > 0.9, "{} s", replay.duration_s());
    let mid = replay.view_at(replay.start_s + replay.duration_s() / 2.0);
    assert!(mid.ultrasound.as_ref().is_some_and(|u| u.truth.is_some()));
    assert!(mid.wrist.is_some() && !mid.solids.is_empty() && mid.wrench.is_some());
    let end = replay.view_at(replay.end_s);
    assert!(
        end.session.log.iter().any(|l| l.contains("mark")),
        "{:?}",
        end.session.log
    );
    // Scrubbing: the probe at the start and the end are where the recording had them.
    let start = replay.view_at(replay.start_s);
    let travel = (end.world_from_probe.translation.vector
        - start.world_from_probe.translation.vector)
        .norm();
    assert!(travel > 0.001, "{travel}");
    assert!(
        replay
            .score_until(sono_scan::task::Task::Carotid, replay.end_s)
            .centring
            .frames
            > 0
    );

    // The replay grows the reconstruction up to its playhead, as `reconstruct` does from the file
    // (on its own grid: the same figures within the voxelisation's differences).
    let wait_replay = |replay: &mut Replay, t: f64, ok: &dyn Fn(&Published) -> bool| {
        let start = Instant::now();
        loop {
            if let Some(p) = replay.reconstruction_at(t).filter(|p| ok(p)) {
                return p;
            }
            assert!(
                start.elapsed().as_secs() < 120,
                "no reconstruction at {t} s"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let end_s = replay.end_s;
    replay.reconstruction_at(end_s);
    let all = replay.reconstruction_frames_given();
    assert!(
        all + 2 >= replay.frames(),
        "{all} of {} frames with a pose",
        replay.frames()
    );
    let whole = wait_replay(&mut replay, end_s, &|p| p.frames_received == all);
    assert_eq!(whole.labels, "anatomy");
    let command = sono_scan::reconstruct::reconstruct_episode(
        &files[0],
        &sono_scan::reconstruct::ReconstructOptions::default(),
    )
    .unwrap()
    .report
    .coverage;
    let c = whole.cloud.coverage;
    assert!(c.imaged_share > 0.0, "{c:?}");
    assert!(
        (c.imaged_share - command.imaged_share).abs() < 0.05
            && (c.volume_ratio - command.volume_ratio).abs() < 0.05,
        "replay {c:?} against the command's {command:?}"
    );
    // Scrubbing back starts it again from the first frame.
    let early = replay.start_s + replay.duration_s() / 4.0;
    replay.reconstruction_at(early);
    let n_early = replay.reconstruction_frames_given();
    assert!(n_early < all);
    let back = wait_replay(&mut replay, early, &|p| p.frames_received == n_early);
    assert!(back.cloud.frames < whole.cloud.frames);
    assert!(back.cloud.coverage.imaged_share <= c.imaged_share);

    // A file that is not an episode names itself.
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"not mcap").unwrap();
    let e = format!("{:#}", Replay::open(&bad).unwrap_err());
    assert!(e.contains("bad.mcap"), "{e}");
}

/// A policy in the window: its explanation reaches the view (what it sees, its plan, the track on the
/// image), sampled plans come on demand, and the operator takes the probe and hands it back.
#[test]
fn a_policy_explains_itself_samples_plans_and_is_taken_over() {
    let dir = tempfile::tempdir().unwrap();
    let link = start(Decider::Policy("ultradp".into()), &settings(dir.path()));
    link.send(SimCommand::SetSpeed(8.0));
    let v = wait_for(&link, "a plan", 600.0, |v| {
        v.explanation.as_ref().is_some_and(|e| e.plan.is_some())
    });
    assert!(v.can_take_over && !v.operator_has_probe);
    let e = v.explanation.unwrap();
    assert_eq!(e.seen[0].name, "common carotid");
    // The encoder's own detection is not run twice: the policy's reading is the one shown.
    assert!(v.ultrasound.as_ref().is_some_and(|u| u.detection.is_none()));
    wait_for(&link, "the plan's track on the image", 60.0, |v| {
        v.plan_track_shares.len() == 17
    });
    link.send(SimCommand::SamplePlans(3));
    wait_for(&link, "sampled plans", 60.0, |v| v.sampled_plans.len() == 3);
    link.send(SimCommand::TakeOver(true));
    let v = wait_for(&link, "taken over", 60.0, |v| v.operator_has_probe);
    assert_eq!(v.drive_mode, sono_control::target::DriveMode::Assist);
    link.send(SimCommand::TakeOver(false));
    let v = wait_for(&link, "handed back", 60.0, |v| !v.operator_has_probe);
    assert!(
        v.session.log.iter().any(|l| l.contains("handed back")),
        "{:?}",
        v.session.log
    );
}

/// The learned liver protocol in the window: once the contact routine hands over it shows its
/// progress (plane 1 running with its best frame so far, the step counter), the classifier's readings,
/// its segmentation and the region it planned on the body; the pressing force plot's target rises by
/// the inspiration increase while inspiration is detected; the operator takes the probe, the protocol
/// waits, and after the hand-back it goes on.
#[test]
fn the_liver_protocol_shows_its_progress_and_is_taken_over() {
    use sono_decide::PartState;
    let dir = tempfile::tempdir().unwrap();
    let choice = EpisodeChoice {
        task: sono_scan::task::Task::Liver,
        decider: Decider::LiverProtocol,
        ..EpisodeChoice::default()
    };
    let link = SimLink::start(options_for(&choice, &settings(dir.path())).unwrap(), true);
    link.send(SimCommand::SetSpeed(8.0));
    let moves = |v: &View| {
        v.explanation
            .as_ref()
            .and_then(|e| e.progress.as_ref())
            .map_or(0, |p| p.total_moves)
    };
    let v = wait_for(&link, "the protocol's policy moves", 900.0, |v| {
        moves(v) >= 3
    });
    assert!(v.can_take_over && !v.operator_has_probe);
    assert_eq!(v.controller, "force_position");
    let e = v.explanation.as_ref().unwrap();
    let progress = e.progress.as_ref().unwrap();
    assert_eq!(progress.parts[0].state, PartState::Running);
    assert_eq!(progress.moves_limit, Some(20));
    assert!(
        progress.parts[0].thumbnail.is_some(),
        "plane 1's best frame so far"
    );
    assert_eq!(e.classes.len(), 10);
    assert!(e.segmentation.is_some());
    let plan = e.body_plan.as_ref().unwrap();
    assert!(
        plan.outline_world_m.len() > 20,
        "{}",
        plan.outline_world_m.len()
    );
    assert!(plan.points_world_m.iter().any(|(n, _)| n == "intercostal"));
    // The plan's points lie on the patient: within 1.5 cm of the body's surface (it breathes).
    let body = v.body.as_ref().unwrap();
    for (name, p) in &plan.points_world_m {
        let skin = body.surface_height_m(p.x, p.y, 0.0).unwrap();
        assert!((p.z - skin).abs() < 0.015, "{name}: {} vs skin {skin}", p.z);
    }

    // Taken over as soon as the policy moves (the default subject's scan is stopped by the speed
    // limit at about 43 s; see README): paused for each command, so that the sim time between them
    // does not depend on the machine's load.
    link.send(SimCommand::Pause);
    wait_for(&link, "paused", 60.0, |v| !v.running);
    link.send(SimCommand::TakeOver(true));
    // The door sees the operator's mode at its next step.
    link.send(SimCommand::Step);
    let v = wait_for(&link, "taken over", 60.0, |v| v.operator_has_probe);
    let held = moves(&v);
    let t = v.time_s;
    link.send(SimCommand::Run);
    let v = wait_for(&link, "half a second with the operator", 120.0, |v| {
        v.time_s > t + 0.5
    });
    assert_eq!(
        moves(&v),
        held,
        "the protocol waits while the operator has the probe"
    );
    link.send(SimCommand::Pause);
    wait_for(&link, "paused again", 60.0, |v| !v.running);
    link.send(SimCommand::TakeOver(false));
    link.send(SimCommand::Step);
    let v = wait_for(&link, "handed back", 60.0, |v| !v.operator_has_probe);
    let back_s = v.time_s;
    link.send(SimCommand::Run);
    // It decides again: a move planned after the hand-back.
    wait_for(&link, "the protocol going on", 120.0, |v| {
        v.explanation
            .as_ref()
            .and_then(|e| e.plan.as_ref())
            .is_some_and(|p| p.planned_at_s > back_s)
    });

    // Breathing: inspiration detected, and the target higher then by the scenario's increase.
    // A whole inspiration: detected, then no longer.
    let closed = |v: &View| {
        v.history
            .iter()
            .skip_while(|s| s.inspiration != Some(true))
            .any(|s| s.inspiration == Some(false))
    };
    let v = wait_for(&link, "an inspiration in the force plot", 300.0, closed);
    // The controller's target is rate-limited (force_position: 1.25 N/s), so it climbs through each
    // inspiration (about 3 s here: the whole 2 N) and falls after it; over a span it rises by more
    // than half the increase.
    let at = |t: f64| {
        v.history
            .iter()
            .find(|s| s.time_s >= t)
            .and_then(|s| s.force_target_n)
            .unwrap()
    };
    let mut spans = sonodojo_app::view::inspiration_spans(&v.history);
    // The last span may still be open.
    if v.history.last().unwrap().inspiration == Some(true) {
        spans.pop();
    }
    assert!(!spans.is_empty());
    let rises: Vec<f64> = spans.iter().map(|(a, b)| at(*b) - at(*a)).collect();
    let trace: Vec<String> = v
        .history
        .iter()
        .step_by(10)
        .map(|s| {
            format!(
                "{:.2}:{:?}:{:.2}",
                s.time_s,
                s.inspiration,
                s.force_target_n.unwrap()
            )
        })
        .collect();
    assert!(
        rises.iter().all(|r| *r > 1.0),
        "the target over the spans {spans:?} rose by {rises:?}; {trace:?}"
    );
}

/// An exercise in the window: the simulation coaches the operator from the hand-over (verdicts so
/// far, the bifurcation not reached yet), again from the start of a recording; the expert's ghost,
/// recorded on the trainer's worker, starts where the operator's probe is at the hand-over; the
/// recorded attempt is judged against the ghost, with the coach's last verdicts on the same
/// thresholds, and its debrief's pictures are decoded for the window.
#[test]
fn an_exercise_is_coached_live_with_the_experts_ghost_beside_it() {
    use sono_scan::exercise::coach::Standing;
    let dir = tempfile::tempdir().unwrap();
    let settings = settings(dir.path());
    let exercise = sono_scan::exercise::Exercise::find("carotid-1-normal").unwrap();
    let choice = sonodojo_app::ui_state::exercise_choice(&exercise);
    let link = SimLink::start(options_for(&choice, &settings).unwrap(), true);
    link.send(SimCommand::SetSpeed(8.0));
    link.send(SimCommand::Coach(Some(Box::new(exercise.clone()))));
    let mut trainer = trainer_on(dir.path(), &exercise.name);
    trainer.ghost.show = true;
    trainer.want_ghost();
    assert!(trainer.ghost.is_running());

    let v = wait_for(&link, "the coach after the hand-over", 600.0, |v| {
        v.coach.as_ref().is_some_and(|c| c.elapsed_s > 0.3)
    });
    let handover_s = v.started_at_s.expect("the hand-over time");
    let c = v.coach.as_ref().unwrap();
    assert_eq!(c.exercise, "carotid-1-normal");
    let bifurcation = c
        .verdicts
        .iter()
        .find(|l| l.key == "bifurcation_required")
        .unwrap();
    assert_eq!(bifurcation.standing, Standing::NotYet);

    poll_while(&mut trainer, "the ghost", |t| t.ghost.is_running());
    assert!(trainer.ghost.error.is_none(), "{:?}", trainer.ghost.error);
    let ghost = trainer.ghost_track().expect("the ghost").clone();
    assert_eq!(ghost.expert, "scripted");
    // The operator has not moved the probe: it is where the expert began, at the hand-over.
    let here = v.world_from_probe.translation.vector;
    let start = ghost.pose_at(0.0).unwrap().translation.vector;
    assert!((start - here).norm() < 0.005, "{start} against {here}");
    assert!(ghost.distance_to_path_m(&here).unwrap() < 0.005);
    // At the operator's time the ghost has moved on up the neck.
    let later = ghost.pose_at(v.time_s - handover_s + 5.0).unwrap();
    assert!((later.translation.vector - start).norm() > 0.005);

    // Recording starts the attempt again; the coach follows it.
    link.send(SimCommand::Button(DeviceAction::RecordToggle));
    let v = wait_for(&link, "recording", 60.0, |v| v.session.recording.is_some());
    wait_for(&link, "the coach on the recording", 60.0, |v| {
        v.coach
            .as_ref()
            .and_then(|c| c.start_s)
            .is_some_and(|s| s > handover_s + 0.25)
    });
    let t0 = v.time_s;
    wait_for(&link, "1.5 s recorded", 120.0, |v| {
        v.time_s > t0 + 1.5 && v.coach.as_ref().is_some_and(|c| c.elapsed_s > 1.0)
    });
    link.send(SimCommand::Button(DeviceAction::RecordToggle));
    let v = wait_for(&link, "saved", 60.0, |v| v.session.saved == 1);
    // The coach stops with the recording: its last view is the attempt's.
    std::thread::sleep(Duration::from_millis(600));
    let live = link.latest().coach.unwrap();
    assert!(live.elapsed_s >= 1.0, "{}", live.elapsed_s);
    let saved = v.session.last_saved.clone().unwrap();
    trainer.judge(saved);
    poll_while(&mut trainer, "the verdict", |t| t.is_judging());
    let judged = trainer.last.as_ref().unwrap().as_ref().unwrap();
    let a = &judged.attempt.assessment;
    let keys = |v: Vec<&str>| v.join(", ");
    assert_eq!(
        keys(live.verdicts.iter().map(|l| l.key.as_str()).collect()),
        keys(a.verdicts.iter().map(|l| l.key.as_str()).collect())
    );
    assert!(
        (live.elapsed_s - a.metrics.time_s).abs() < 0.1,
        "live {} s, judged {} s",
        live.elapsed_s,
        a.metrics.time_s
    );
    assert!(!a.passed, "holding still does not reach the bifurcation");
    let g = judged
        .attempt
        .ghost
        .as_ref()
        .expect("compared with the ghost");
    assert_eq!(g.expert, "scripted");
    assert!(g.matched_frames > 0, "{g:?}");
    assert!(trainer.show_debrief);
    let labels: Vec<_> = trainer.debrief_images.iter().map(|d| d.label).collect();
    assert!(labels.contains(&"plots"), "{labels:?}");
    assert!(
        trainer
            .debrief_images
            .iter()
            .all(|d| d.rgba.len() == 4 * d.width * d.height)
    );
}
