//! How far each plane's search starts from its target, over train subjects: the measurement behind
//! `sono_scan::region::START_TILT_DEG`. Run: `cargo run --release -p sono_scan --example start_errors`.
//!
//! Per plane: the start pose's distance, array angle and beam angle from the target
//! (`PlaneTarget::pose_error`), the target's beam seen from the start's skin normal (turned toward
//! the head and toward the patient's right: what the start tilt is the mean of), and the share of
//! starts already within the plane's pose tolerances.

use nalgebra::Vector3;
use sono_imaging::planes::{
    ARRAY_TOLERANCE_DEG, BEAM_TOLERANCE_DEG, LiverPlanes, POSITION_TOLERANCE_M,
};
use sono_scan::region::{LandmarkSource, RegionConfig, plan_from_overhead, planning_world};
use sono_sim::subject::{Split, Subject};

/// One start against its target.
struct StartError {
    distance_m: f64,
    array_deg: f64,
    beam_deg: f64,
    cranial_deg: f64,
    rightward_deg: f64,
    /// The target's skin site from the start's, top view (m): toward the head, toward the right.
    offset_m: [f64; 2],
    within: bool,
}

const SUBJECTS: u64 = 40;

fn main() -> anyhow::Result<()> {
    let detector = sono_policies::body::BodyDetector::shipped()?;
    let mut by_plane: Vec<Vec<StartError>> = (0..8).map(|_| Vec::new()).collect();
    for seed in 0..SUBJECTS {
        let subject = Subject::generate(Split::Train, seed);
        let world = planning_world(subject.clone(), seed)?;
        let config = RegionConfig::default();
        let (region, _) =
            match plan_from_overhead(&world, LandmarkSource::Detected(&detector), seed, &config) {
                Ok(plan) => plan,
                Err(e) => {
                    println!("{}: no region: {e}", subject.id);
                    continue;
                }
            };
        let torso = sono_imaging::torso::TorsoAnatomy::new(&subject);
        let planes = LiverPlanes::new(&subject, &world.body, &torso);
        for plane in 1..=8u8 {
            let (Some(target), Some(pose), Some(start)) = (
                planes.target(plane),
                region.start_pose(plane),
                region.search_start(plane),
            ) else {
                continue;
            };
            let (distance_m, array_deg, beam_deg) = target.pose_error(&pose);
            let inward = -start.skin.normal.normalize();
            let head = (Vector3::x() - inward * inward.x).normalize();
            let right = head.cross(&inward);
            let beam = target.rotation * Vector3::z();
            let along = |axis: &Vector3<f64>| beam.dot(axis).atan2(beam.dot(&inward)).to_degrees();
            by_plane[usize::from(plane - 1)].push(StartError {
                distance_m,
                array_deg,
                beam_deg,
                cranial_deg: along(&head),
                rightward_deg: along(&right),
                offset_m: [
                    target.skin.position_m.x - start.skin.position_m.x,
                    target.skin.position_m.y - start.skin.position_m.y,
                ],
                within: distance_m < POSITION_TOLERANCE_M
                    && array_deg < ARRAY_TOLERANCE_DEG
                    && beam_deg < BEAM_TOLERANCE_DEG,
            });
        }
    }
    for (i, errors) in by_plane.iter().enumerate() {
        let n = errors.len().max(1) as f64;
        let mean = |f: fn(&StartError) -> f64| errors.iter().map(f).sum::<f64>() / n;
        let max = |f: fn(&StartError) -> f64| errors.iter().map(f).fold(0.0, f64::max);
        println!(
            "plane {}: {} starts; distance mean {:.1} max {:.1} mm, array mean {:.1} max {:.1} deg, \
             beam mean {:.1} max {:.1} deg; target beam {:.1} deg cranial, {:.1} deg rightward; \
             target site {:.1} mm headward, {:.1} mm rightward; within tolerance {:.2}",
            i + 1,
            errors.len(),
            1e3 * mean(|e| e.distance_m),
            1e3 * max(|e| e.distance_m),
            mean(|e| e.array_deg),
            max(|e| e.array_deg),
            mean(|e| e.beam_deg),
            max(|e| e.beam_deg),
            mean(|e| e.cranial_deg),
            mean(|e| e.rightward_deg),
            1e3 * mean(|e| e.offset_m[0]),
            1e3 * mean(|e| e.offset_m[1]),
            mean(|e| f64::from(u8::from(e.within))),
        );
    }
    Ok(())
}
