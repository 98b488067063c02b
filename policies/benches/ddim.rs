//! UltraDP's inference cost on one core:
//! - `diffusion/ddim10_chunk_guided`: one DDIM-10 chunk of a denoiser of the shipped one's shape, its
//!   untrained weights saved and read back as a policy's are (10 values
//!   per action: a pose increment, position and 6-D rotation, and the desired force; 16 actions) on
//!   a 2-step history of frozen features (128 ultrasound, 64 wrist camera, 9 pose, 6 wrench per step),
//!   with a guidance shift. Target: 25 ms or less (issue 13; the paper's reference needs 100 ms on a
//!   desktop GPU).
//! - `diffusion/denoiser_forward`: one denoiser evaluation (ten of them make a chunk).
//! - `chunk_policy/replan_guided`: the shipped `ultradp` deciding with a new chunk, as it does every
//!   eight decisions: the history normalised, a guided DDIM-10 chunk, the actions decoded into poses
//!   (the encoder has already read the frame).
//! - `chunk_policy/encoder_frame`: the shipped landmark encoder reading one 256 x 256 frame (every
//!   new frame, for the features, the guidance and the stop).

use std::hint::black_box;
use std::sync::Arc;

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_decide::{EpisodeContext, Observation, Policy, RgbdImage, Sensed, Task, UltrasoundImage};
use sono_policies::diffusion::{Schedule, UnetConfig, gaussian};
use sono_policies::encoder::Detector;
use sono_policies::ultradp::policy::{ChunkModel, ChunkPolicy};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::JointVector;

const ACTION_DIM: usize = 10;
const HORIZON: usize = 16;
const COND_DIM: usize = 2 * (128 + 64 + 9 + 6);

fn bench(c: &mut Criterion) {
    // One core: the simulation has the other.
    sono_policies::set_threads(1);
    let device = sono_policies::cpu(0);
    // Saved and read back, as a policy's weights are: a freshly initialised module's lazy parameters
    // cost about a fifth more per chunk (27.0 against 22.4 ms, measured side by side).
    let config = UnetConfig::new(ACTION_DIM, HORIZON, COND_DIM);
    let dir = tempfile::tempdir().expect("a temporary folder");
    let file = dir.path().join("denoiser.bpk");
    config
        .init(&device)
        .save_file(&file)
        .expect("the denoiser saved");
    let model = config
        .init(&device)
        .try_load_file(&file)
        .expect("the denoiser read back");
    let schedule = Schedule::squared_cosine(100);
    let cond = gaussian(&mut ChaCha8Rng::seed_from_u64(1), [1, 1, COND_DIM], &device)
        .reshape([1, COND_DIM]);
    let guidance = Tensor::<3>::full([1, ACTION_DIM, HORIZON], 0.01, &device);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut group = c.benchmark_group("diffusion");
    group.bench_function("ddim10_chunk_guided", |b| {
        b.iter(|| {
            let noise = gaussian(&mut rng, [1, ACTION_DIM, HORIZON], &device);
            let chunk = schedule.ddim(&model, noise, cond.clone(), 10, Some(&guidance));
            black_box(chunk.into_data())
        })
    });
    group.bench_function("denoiser_forward", |b| {
        let noisy = gaussian(&mut rng, [1, ACTION_DIM, HORIZON], &device);
        b.iter(|| {
            black_box(
                model
                    .forward(noisy.clone(), &[50], cond.clone())
                    .into_data(),
            )
        })
    });
    group.finish();
    eprintln!("denoiser parameters: {}", model.params());
    shipped_policy(c);
}

/// A speckle-like frame and a wrist frame, the probe pressing 5 N, an artery-free encoder reading.
fn observation(index: u64) -> Observation {
    let mut rng = ChaCha8Rng::seed_from_u64(index);
    let (w, h) = (256, 256);
    let pixels = (0..w * h).map(|_| rng.random_range(0..200u8)).collect();
    let ultrasound = UltrasoundImage {
        time_s: 0.1 * index as f64,
        index,
        width: w,
        height: h,
        pixels,
    };
    let (ww, wh) = (96, 72);
    let wrist = RgbdImage {
        time_s: ultrasound.time_s,
        width: ww,
        height: wh,
        rgb: vec![120; ww * wh * 3],
        depth_m: vec![0.2; ww * wh],
    };
    let contact = Wrench {
        force_n: Vector3::new(0.0, 0.0, 5.0),
        torque_nm: Vector3::zeros(),
    };
    let sensed = Sensed {
        time_s: ultrasound.time_s,
        q_rad: JointVector::zeros(),
        world_from_probe: Isometry3::translation(0.5, 0.0, 0.3),
        ft_raw_sensor: contact,
        wrench_probe: Some(contact),
        contact: None,
        inspiration: None,
    };
    Observation::new(sensed, Some(Arc::new(ultrasound)), Some(Arc::new(wrist)))
}

fn shipped_policy(c: &mut Criterion) {
    let model = Arc::new(ChunkModel::shipped("ultradp").expect("the shipped ultradp weights"));
    let detector = Arc::new(Detector::shipped().expect("the shipped encoder weights"));
    let mut policy = ChunkPolicy::new("ultradp", model, detector.clone(), 0.038, true);
    policy.reset(&EpisodeContext {
        task: Task::Carotid,
        subject: "bench".into(),
        seed: 0,
        start_s: 0.0,
        dt_s: 0.001,
        decision_period_s: 0.1,
        world_from_probe: Isometry3::translation(0.5, 0.0, 0.3),
        pressing_force_n: 5.0,
    });
    let obs = observation(1);
    let _ = policy.act(&obs);
    let mut group = c.benchmark_group("chunk_policy");
    group.bench_function("replan_guided", |b| {
        b.iter(|| {
            // Stale plans dropped: the next decision plans a chunk (the frame is already read).
            policy.resume();
            black_box(policy.act(&obs))
        })
    });
    let frame = observation(2);
    let us = frame.ultrasound.as_ref().unwrap();
    group.bench_function("encoder_frame", |b| {
        b.iter(|| black_box(detector.detect(&us.pixels, us.width, us.height)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
