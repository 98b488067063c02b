//! Frames for the landmark encoder: the linear probe pressed onto the neck at random poses around the
//! carotid's course, each frame labelled from its ground truth (training only: the encoder never sees
//! truth at run time). Beside the poses a sonographer holds, the set has what a policy meets when it
//! errs: off-centre by up to 16 mm, turned up to 20 deg from transverse, rocked and fanned, pressed
//! lightly or hard, poorly coupled, and past the bifurcation. Deterministic for the split, the subject
//! seeds and the seed.

use std::ops::Range;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::UltrasoundFrame;
use sono_imaging::views::{LINEAR_PROBE, SkinPose, ViewSpec};
use sono_policies::encoder::{LandmarkSet, LandmarkTarget};
use sono_sim::patient::body::PatientBody;
use sono_sim::subject::{Split, Subject};

/// Share of the scanlines that must touch the skin for the artery to count as visible.
pub const VISIBLE_COUPLING: f64 = 0.5;

/// The labels of a frame: the artery counts as present when its centre lies in the image and most of
/// the probe couples (a lifted probe shows nothing).
pub fn landmark_target(frame: &UltrasoundFrame) -> LandmarkTarget {
    let t = &frame.truth;
    let artery = t.artery().filter(|a| {
        let [u, v] = a.centre_px;
        (0.0..frame.width as f64).contains(&u)
            && (0.0..frame.height as f64).contains(&v)
            && t.coupled_fraction >= VISIBLE_COUPLING
    });
    LandmarkTarget {
        artery_present: artery.is_some(),
        lateral_share: artery.map_or(0.5, |a| (a.centre_px[0] / frame.width as f64) as f32),
        depth_share: artery.map_or(0.5, |a| (a.centre_px[1] / frame.height as f64) as f32),
        bifurcation_visible: t.bifurcation_visible && t.coupled_fraction >= VISIBLE_COUPLING,
    }
}

/// A random probe pose on `subject`'s neck (see the module's text).
pub fn random_neck_pose(subject: &Subject, rng: &mut impl Rng) -> SkinPose {
    let c = &subject.carotid;
    let h = rng.random_range(0.005..c.bifurcation_height_m + 0.03);
    let x_m = subject.torso.clavicle_x_m + h;
    let y_m = c.lateral_offset_m
        + h * c.course_angle_deg.to_radians().tan()
        + rng.random_range(-0.016..0.016);
    let poorly_coupled = rng.random_bool(0.15);
    let tilt_deg = if poorly_coupled {
        rng.random_range(10.0..18.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
    } else {
        rng.random_range(-10.0..10.0)
    };
    let force_n = if rng.random_bool(0.1) {
        rng.random_range(0.2..1.0)
    } else {
        rng.random_range(1.0..8.0)
    };
    SkinPose {
        x_m,
        y_m,
        heading_deg: rng.random_range(-20.0..20.0),
        tilt_deg,
        fan_deg: rng.random_range(-12.0..12.0),
        force_n,
        probe: LINEAR_PROBE,
    }
}

/// `per_subject` frames of each subject `split`/`seeds`, at random neck poses and instants of the
/// breath and the heartbeat, downsampled to `input_px`. `progress` hears each subject done.
pub fn landmark_frames(
    split: Split,
    seeds: Range<u64>,
    per_subject: usize,
    input_px: usize,
    seed: u64,
    mut progress: impl FnMut(usize),
) -> Result<LandmarkSet> {
    let imager = crate::views::ViewImager::new(LINEAR_PROBE)?;
    let mut set = LandmarkSet::new(input_px);
    for (done, subject_seed) in seeds.enumerate() {
        let subject = Subject::generate(split, subject_seed);
        let body = PatientBody::from_subject(&subject);
        let anatomy = PatientAnatomy::new(&subject);
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed ^ subject_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let mut made = 0;
        while made < per_subject {
            let pose = random_neck_pose(&subject, &mut rng);
            let time_s = rng.random_range(0.0..10.0);
            let scatter_seed = rng.random();
            // A pose off the skin (past the neck's side) is drawn again.
            let Some(spec) = ViewSpec::on_skin(&body, &pose) else {
                continue;
            };
            let (frame, _) = imager.render(&anatomy, &body, &spec, time_s, scatter_seed);
            set.push(
                &frame.pixels,
                frame.width,
                frame.height,
                landmark_target(&frame),
            );
            made += 1;
        }
        progress(done + 1);
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_labelled_from_their_truth_and_repeat_for_a_seed() {
        let a = landmark_frames(Split::Train, 0..2, 20, 64, 3, |_| {}).unwrap();
        let b = landmark_frames(Split::Train, 0..2, 20, 64, 3, |_| {}).unwrap();
        assert_eq!(a, b, "the same frames for the same seed");
        assert_eq!((a.len(), a.images.len()), (40, 40 * 64 * 64));
        let present = a.targets.iter().filter(|t| t.artery_present).count();
        // Off-centre and poorly coupled poses hide the artery in some frames, not in most.
        assert!(
            (20..40).contains(&present),
            "{present} of 40 with the artery"
        );
        for t in a.targets.iter().filter(|t| t.artery_present) {
            assert!((0.0..1.0).contains(&t.lateral_share) && (0.0..1.0).contains(&t.depth_share));
        }
        let c = landmark_frames(Split::Train, 0..2, 20, 64, 4, |_| {}).unwrap();
        assert_ne!(a.images, c.images, "another seed, other poses");
    }
}
