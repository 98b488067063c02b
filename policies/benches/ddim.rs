//! UltraDP's inference cost on one core:
//! - `diffusion/ddim10_chunk_guided`: one DDIM-10 chunk of the shipped denoiser's shape (10 values
//!   per action: a pose increment, position and 6-D rotation, and the desired force; 16 actions) on
//!   a 2-step history of frozen features (128 ultrasound, 64 wrist camera, 9 pose, 6 wrench per step),
//!   with a guidance shift. Target: 25 ms or less (issue 13; the paper's reference needs 100 ms on a
//!   desktop GPU).
//! - `diffusion/denoiser_forward`: one denoiser evaluation (ten of them make a chunk).

use std::hint::black_box;

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sono_policies::diffusion::{Schedule, UnetConfig, gaussian};

const ACTION_DIM: usize = 10;
const HORIZON: usize = 16;
const COND_DIM: usize = 2 * (128 + 64 + 9 + 6);

fn bench(c: &mut Criterion) {
    // One core: the simulation has the other.
    sono_policies::set_threads(1);
    let device = sono_policies::cpu(0);
    let model = UnetConfig::new(ACTION_DIM, HORIZON, COND_DIM).init(&device);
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
}

criterion_group!(benches, bench);
criterion_main!(benches);
