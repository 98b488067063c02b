//! Frames for the body-keypoint detector: the overhead camera over the torso of generated subjects,
//! the arm at home, at instants spread over the breath, with the camera moved a little each frame (a
//! patient never lies in quite the same place); each frame labelled with the keypoints' pixels from
//! the subject's truth (training and evaluation only). Deterministic for the split, the seeds and the
//! seed.

use std::ops::Range;

use anyhow::Result;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_imaging::camera::{CameraConfig, RgbdFrame, render_rgbd};
use sono_imaging::raster::Surface;
use sono_policies::body::{BodySet, BodyTarget, KEYPOINTS};
use sono_sim::patient::landmarks::BodyKeypoints;
use sono_sim::subject::{Split, Subject};
use sono_sim::world::SimWorld;

use crate::region::planning_camera;

/// How far the camera moves from the planning pose (m along x and y, rad about its axis).
pub const CAMERA_JITTER_M: [f64; 2] = [0.05, 0.03];
pub const CAMERA_JITTER_RAD: f64 = 0.06;

/// Simulated time between a subject's frames (s): frames spread over the breath.
pub const FRAME_INTERVAL_S: f64 = 0.37;

/// The labels of a frame: where each keypoint projects, and whether the camera sees its skin there.
pub fn body_target(frame: &RgbdFrame, keypoints: &BodyKeypoints) -> BodyTarget {
    let camera_from_world = frame.world_from_camera.inverse();
    let mut pixel = [[0.0f32; 2]; KEYPOINTS];
    let mut visible = [false; KEYPOINTS];
    for (k, p) in keypoints.points.iter().enumerate() {
        let Some([u, v]) = frame.config.project(&(camera_from_world * p.position_m)) else {
            continue;
        };
        pixel[k] = [u as f32, v as f32];
        let inside =
            (0.0..frame.width as f64).contains(&u) && (0.0..frame.height as f64).contains(&v);
        visible[k] =
            inside && frame.surface[v as usize * frame.width + u as usize] == Surface::Skin;
    }
    BodyTarget { pixel, visible }
}

/// The planning camera moved by a random jitter.
fn jittered_camera(rng: &mut impl Rng) -> Isometry3<f64> {
    let shift = Translation3::new(
        rng.random_range(-CAMERA_JITTER_M[0]..CAMERA_JITTER_M[0]),
        rng.random_range(-CAMERA_JITTER_M[1]..CAMERA_JITTER_M[1]),
        0.0,
    );
    let turn = UnitQuaternion::from_axis_angle(
        &Vector3::z_axis(),
        rng.random_range(-CAMERA_JITTER_RAD..CAMERA_JITTER_RAD),
    );
    let base = planning_camera();
    Isometry3::from_parts(shift * base.translation, turn * base.rotation)
}

/// One overhead frame of a subject, with its truth.
#[derive(Debug)]
pub struct BodyFrame<'a> {
    pub subject: &'a Subject,
    pub frame: RgbdFrame,
    pub keypoints: &'a BodyKeypoints,
}

/// Calls `each` with `per_subject` overhead frames of each subject `split`/`seeds`, and `subject_done`
/// after each subject.
pub fn for_each_body_frame(
    split: Split,
    seeds: Range<u64>,
    per_subject: usize,
    seed: u64,
    mut each: impl FnMut(BodyFrame),
    mut subject_done: impl FnMut(usize),
) -> Result<()> {
    let robot = sono_sim::robot::config::RobotConfig::load(&sono_sim::assets::robot())?;
    let probe = sono_sim::probe::ProbeSpec::load(&sono_sim::assets::probe("curvilinear_c5_2"))?;
    let config = CameraConfig::overhead();
    for (done, subject_seed) in seeds.enumerate() {
        let subject = Subject::generate(split, subject_seed);
        let mut world = SimWorld::new(&robot, probe.clone(), subject, Default::default(), seed)?;
        let keypoints = BodyKeypoints::of(&world.subject, &world.body).ok_or_else(|| {
            anyhow::anyhow!("subject {}: a keypoint misses the body", world.subject.id)
        })?;
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed ^ subject_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let steps = (FRAME_INTERVAL_S / world.config.dt_s).round() as usize;
        for _ in 0..per_subject {
            let camera = jittered_camera(&mut rng);
            let frame = render_rgbd(&config, &camera, &world, rng.random());
            each(BodyFrame {
                subject: &world.subject,
                frame,
                keypoints: &keypoints,
            });
            for _ in 0..steps {
                world.step();
            }
        }
        subject_done(done + 1);
    }
    Ok(())
}

/// `per_subject` overhead frames of each subject `split`/`seeds` as the detector's training set.
/// `progress` hears each subject done.
pub fn body_frames(
    split: Split,
    seeds: Range<u64>,
    per_subject: usize,
    seed: u64,
    progress: impl FnMut(usize),
) -> Result<BodySet> {
    let config = CameraConfig::overhead();
    let mut set = BodySet::new(config.width_px, config.height_px);
    for_each_body_frame(
        split,
        seeds,
        per_subject,
        seed,
        |f| {
            set.push(
                &f.frame.rgb,
                &f.frame.depth_m,
                body_target(&f.frame, f.keypoints),
            )
        },
        progress,
    )?;
    Ok(set)
}
