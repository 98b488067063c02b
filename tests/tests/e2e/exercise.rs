//! Trainer mode without a window: every shipped exercise is passable (the scripted sonographer passes
//! it) and its scoring fails a bad operator for the reason expected: the pressing operator on the force
//! range in every exercise, the drifting one on centring (the first carotid exercise, compared with the
//! expert's ghost). A policy's attempt against its own ghost matches it frame for frame.

use sono_scan::exercise::run::{RunOptions, run};
use sono_scan::exercise::trainee::Trainee;
use sono_scan::exercise::{Exercise, shipped};

/// An attempt, in a folder that lives as long as the returned guard.
fn attempt(
    exercise: &Exercise,
    trainee: Trainee,
    ghost: Option<Trainee>,
) -> (tempfile::TempDir, sono_scan::exercise::run::AttemptOutcome) {
    let dir = tempfile::tempdir().unwrap();
    let options = RunOptions {
        out: dir.path().join("attempt"),
        ghost,
        trainee: Some("ci".into()),
        history_dir: dir.path().join("history"),
    };
    let o = run(exercise, &trainee, &options).unwrap();
    let a = &o.attempt.assessment;
    eprintln!(
        "{} by {}: {} ({:.0}), ended: {}\n  {}",
        exercise.name,
        trainee.as_str(),
        if a.passed { "passed" } else { "failed" },
        a.score,
        o.ended,
        a.verdicts
            .iter()
            .map(|v| v.line.as_str())
            .collect::<Vec<_>>()
            .join("\n  ")
    );
    for file in [&o.debrief.html, &o.debrief.plots] {
        assert!(
            std::fs::metadata(file).unwrap().len() > 500,
            "{}",
            file.display()
        );
    }
    let history = sono_scan::exercise::history::read(
        &sono_scan::exercise::history::history_path(&options.history_dir, "ci").unwrap(),
    )
    .unwrap();
    assert_eq!(history.attempts.len(), 1);
    (dir, o)
}

fn failed(o: &sono_scan::exercise::run::AttemptOutcome) -> Vec<&str> {
    o.attempt
        .assessment
        .verdicts
        .iter()
        .filter(|v| !v.passed)
        .map(|v| v.key.as_str())
        .collect()
}

/// The expert passes `name`; the pressing operator fails it on the force.
fn expert_passes_and_pressing_fails(name: &str) {
    let exercise = Exercise::find(name).unwrap();
    let (_dir, expert) = attempt(&exercise, Trainee::Scripted, None);
    assert!(
        expert.attempt.assessment.passed,
        "{name}: the expert failed {:?}",
        failed(&expert)
    );
    let (_dir, pressing) = attempt(&exercise, Trainee::Pressing, None);
    assert!(
        !pressing.attempt.assessment.passed,
        "{name}: the pressing operator passed"
    );
    assert!(
        failed(&pressing).contains(&"force_in_range_min"),
        "{name}: {:?}",
        failed(&pressing)
    );
}

#[test]
fn every_shipped_exercise_is_tested_here() {
    let names: Vec<String> = shipped().unwrap().into_iter().map(|e| e.name).collect();
    assert_eq!(
        names,
        [
            "carotid-1-normal",
            "liver-1-breath-hold",
            "carotid-2-high-bmi",
            "liver-2-breathing",
            "liver-3-high-bmi",
            "liver-4-protocol",
        ],
        "a shipped exercise without its test below"
    );
}

#[test]
fn carotid_1_normal() {
    expert_passes_and_pressing_fails("carotid-1-normal");
}

#[test]
fn carotid_2_high_bmi() {
    expert_passes_and_pressing_fails("carotid-2-high-bmi");
}

#[test]
fn liver_1_breath_hold() {
    expert_passes_and_pressing_fails("liver-1-breath-hold");
}

#[test]
fn liver_2_breathing() {
    expert_passes_and_pressing_fails("liver-2-breathing");
}

#[test]
fn liver_3_high_bmi() {
    expert_passes_and_pressing_fails("liver-3-high-bmi");
}

#[test]
fn liver_4_protocol() {
    expert_passes_and_pressing_fails("liver-4-protocol");
}

#[test]
fn a_drifting_operator_fails_on_centring_and_strays_from_the_ghost() {
    let exercise = Exercise::find("carotid-1-normal").unwrap();
    let (_dir, o) = attempt(&exercise, Trainee::Drifting, Some(Trainee::Scripted));
    assert!(
        failed(&o).contains(&"centred_share_min"),
        "{:?}",
        failed(&o)
    );
    let ghost = o.attempt.ghost.as_ref().unwrap();
    assert_eq!(ghost.expert, "scripted");
    eprintln!(
        "ghost: {} frames, SSIM {:.3}, {:.1} mm from the expert's path",
        ghost.matched_frames, ghost.ssim_mean, ghost.path_distance_mean_mm
    );
    assert!(ghost.matched_frames >= 10, "{ghost:?}");
    assert!(ghost.path_distance_mean_mm > 1.0, "{ghost:?}");
    assert!(ghost.ssim_mean < 0.99, "{ghost:?}");
    let html = std::fs::read_to_string(&o.debrief.html).unwrap();
    assert!(html.contains("Against the expert (ghost)"), "{html}");
    assert!(html.contains("NOT PASSED"));
}

#[test]
fn a_registered_policy_does_an_exercise_through_the_door_and_matches_its_own_ghost() {
    let exercise = Exercise::find("carotid-1-normal").unwrap();
    let vs = Trainee::Policy("vs".into());
    let (_dir, o) = attempt(&exercise, vs.clone(), Some(vs));
    assert_eq!(o.attempt.decider, "policy:vs");
    let a = &o.attempt.assessment;
    assert!(a.metrics.frames > 100, "{} frames", a.metrics.frames);
    // Every threshold of the file is judged, whatever the policy did.
    assert_eq!(a.verdicts.len(), 8, "{:?}", a.verdicts);
    assert!(a.metrics.force_mean_n > 1.0, "{:?}", a.metrics);
    // The same policy on the same subject and seed as the ghost: the same path and images.
    let ghost = o.attempt.ghost.as_ref().unwrap();
    assert_eq!(ghost.expert, "policy:vs");
    assert!(ghost.matched_frames >= 10, "{ghost:?}");
    assert!(ghost.path_distance_mean_mm < 1e-6, "{ghost:?}");
    assert!(ghost.ssim_mean > 0.9999, "{ghost:?}");
}
