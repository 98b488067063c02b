//! Demonstrations: the scripted sonographer's carotid scans on training subjects keep the artery
//! centred and reach the bifurcation; the episodes hold every topic; replaying the recorded operator
//! input re-drives the simulation along the recorded trajectory.

use sono_record::loader::episode_steps;
use sono_record::plugin::Detail;
use sono_record::prelude::*;
use sono_record::schema::TOPICS;
use sono_scan::collect::{Collection, collect, collect_episode};
use sono_scan::replay::replay_episode;
use sono_scan::task::Task;
use sono_sim::subject::{Split, Subject};

#[test]
fn scripted_carotid_demos_keep_the_artery_centred_and_replay_exactly() {
    let dir = tempfile::tempdir().unwrap();
    // Training subjects the demonstrator was not looked at on while it was written.
    let collection = Collection::new(Task::Carotid, Split::Train, 3, dir.path()).seeds(40, 100);
    let outcomes = collect(&collection, |_| {}).unwrap();
    let (mut frames, mut centred) = (0.0, 0.0);
    for o in &outcomes {
        eprintln!(
            "{}: {} ({}), centred {:.1} % of {} frames, mean offset {:.2} mm / {:.1} px, {:.0} mm in {:.1} s, delay {:.2} s",
            o.subject,
            o.success,
            o.reason,
            100.0 * o.centred_share,
            o.frames,
            o.mean_offset_mm,
            o.mean_offset_px,
            o.scanned_mm,
            o.scan_duration_s,
            o.reaction_delay_s
        );
        assert!(o.success, "{}: {}", o.subject, o.reason);
        assert!(
            o.centred_share > 0.85,
            "{}: {:.3}",
            o.subject,
            o.centred_share
        );
        assert!(
            o.scanned_mm > 20.0,
            "{} scanned only {:.0} mm",
            o.subject,
            o.scanned_mm
        );
        assert_eq!(o.safety_events, 0);
        frames += o.frames as f64;
        centred += o.centred_share * o.frames as f64;
    }
    assert!(
        centred / frames > 0.9,
        "artery centred {:.1} % of the demo frames",
        100.0 * centred / frames
    );

    // The episode file: metadata, result, every topic, a mark at the bifurcation.
    let path = &outcomes[0].path;
    let ep = Episode::open(path).unwrap();
    assert!(ep.status.is_complete() && ep.undecoded == 0);
    assert_eq!(ep.meta.task, "carotid");
    assert_eq!(ep.meta.split, "train");
    assert_eq!(ep.meta.subject, Subject::generate(Split::Train, 40).id);
    assert_eq!(ep.meta.operator, "scripted-sonographer");
    assert!(ep.result.as_ref().unwrap().success);
    for t in TOPICS.iter().filter(|t| t.topic != "/safety") {
        assert!(
            ep.topic(t.topic).next().is_some(),
            "no {} messages",
            t.topic
        );
    }
    let marks: Vec<_> = ep.topic("/marks").collect();
    assert_eq!(marks.len(), 1);

    // Open-loop replay of the recorded hand wrench and force target (a data set's episode keeps it
    // at every step): the same trajectory.
    let r = replay_episode(path).unwrap();
    eprintln!(
        "replay: {} poses compared, max {:.2e} m, {:.2e} rad",
        r.compared_poses, r.max_position_error_m, r.max_rotation_error_rad
    );
    assert!(r.compared_poses > 500);
    assert!(r.max_position_error_m < 1e-9 && r.max_rotation_error_rad < 1e-9);

    // A data set's episode keeps only the frames its decisions see: a 30 fps export, a row a frame,
    // is refused with the reason and the file.
    let err = sono_scan::lerobot::export(
        dir.path(),
        &dir.path().join("lerobot"),
        30,
        sono_scan::shard::Shard::WHOLE,
    )
    .unwrap_err()
    .to_string();
    let first = &sono_record::reader::episode_paths(dir.path()).unwrap()[0];
    assert!(
        err.contains("--detail dataset") && err.contains(&first.display().to_string()),
        "{err}"
    );
}

#[test]
fn two_episodes_on_one_subject_are_different_demonstrations() {
    let dir = tempfile::tempdir().unwrap();
    let subject = Subject::generate(Split::Train, 41);
    let a = sono_scan::collect::collect_carotid_episode(
        subject.clone(),
        Some(41),
        1,
        &dir.path().join("a.mcap"),
    )
    .unwrap();
    let b = sono_scan::collect::collect_carotid_episode(
        subject,
        Some(41),
        2,
        &dir.path().join("b.mcap"),
    )
    .unwrap();
    assert!(a.success && b.success);
    // The first again, every sample kept: the data set's episode is about a third of it and rebuilds
    // the same decisions, frame for frame.
    let full = collect_episode(
        Task::Carotid,
        Subject::generate(Split::Train, 41),
        Some(41),
        1,
        &dir.path().join("a-full.mcap"),
        Detail::Full,
    )
    .unwrap();
    let size = |p: &std::path::Path| std::fs::metadata(p).unwrap().len();
    eprintln!(
        "data set's episode {:.1} MB, full {:.1} MB",
        size(&a.path) as f64 * 1e-6,
        size(&full.path) as f64 * 1e-6
    );
    assert!(size(&a.path) * 5 < size(&full.path) * 2);
    let decisions = |p: &std::path::Path| episode_steps(&Episode::open(p).unwrap()).unwrap();
    let (data, all) = (decisions(&a.path), decisions(&full.path));
    assert!(data.steps.len() > 50);
    assert_eq!(data.first_difference(&all), None);
    assert!((a.reaction_delay_s - b.reaction_delay_s).abs() > 1e-6);
    // Same subject, same start: the probe paths part by more than a millimetre somewhere.
    let poses = |p: &std::path::Path| -> Vec<(u64, nalgebra::Vector3<f64>)> {
        Episode::open(p)
            .unwrap()
            .samples
            .iter()
            .filter_map(|(t, s)| match s {
                sono_record::messages::Sample::ProbePose(p) => Some((*t, p.translation.vector)),
                _ => None,
            })
            .collect()
    };
    let (pa, pb) = (poses(&a.path), poses(&b.path));
    let apart = pa
        .iter()
        .zip(&pb)
        .filter(|(x, y)| x.0 == y.0)
        .map(|(x, y)| (x.1 - y.1).norm())
        .fold(0.0, f64::max);
    eprintln!(
        "two demonstrations on one subject: paths up to {:.1} mm apart",
        apart * 1e3
    );
    assert!(apart > 1e-3, "the demonstrations are the same path");
}

#[test]
fn the_scripted_liver_demo_visits_the_standard_planes() {
    let dir = tempfile::tempdir().unwrap();
    let collection = Collection::new(Task::Liver, Split::Train, 1, dir.path()).seeds(40, 100);
    let outcomes = collect(&collection, |_| {}).unwrap();
    let o = &outcomes[0];
    let found: Vec<u8> = o
        .planes
        .iter()
        .filter(|p| p.found)
        .map(|p| p.plane)
        .collect();
    eprintln!(
        "{}: {} ({}), planes found {found:?}, searches {:?} s, {:.1} s in all",
        o.subject,
        o.success,
        o.reason,
        o.planes
            .iter()
            .map(|p| (p.search_s * 10.0).round() / 10.0)
            .collect::<Vec<_>>(),
        o.scan_duration_s
    );
    assert_eq!(o.planes.len(), 8, "every plane is tried");
    assert!(found.len() >= 6, "found only {found:?}");
    assert_eq!(o.safety_events, 0);
    // The marks name the planes; the episode replays onto the recorded trajectory.
    let ep = Episode::open(&o.path).unwrap();
    let marks = ep.topic("/marks").count();
    assert_eq!(marks, 8);
    let r = replay_episode(&o.path).unwrap();
    assert!(r.max_position_error_m < 1e-9, "{r:?}");
}
