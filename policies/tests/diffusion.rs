//! UltraDP's denoiser and process: shapes, the schedule, deterministic sampling for a seed, guidance
//! moving the sample, and a tiny training run that learns a conditional chunk.

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sono_policies::diffusion::{Schedule, UnetConfig, epsilon_loss, gaussian};

const A: usize = 3;
const T: usize = 16;
const COND: usize = 4;

fn config() -> UnetConfig {
    UnetConfig::new(A, T, COND)
        .with_channels(vec![16, 32])
        .with_groups(4)
        .with_step_dim(16)
}

fn values(t: Tensor<3>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

#[test]
fn the_schedule_falls_from_one_to_nearly_zero_and_ddim_visits_every_tenth_step() {
    let s = Schedule::squared_cosine(100);
    assert_eq!(s.steps(), 100);
    assert!(
        s.alpha_bar[0] > 0.999 && s.alpha_bar[0] < 1.0,
        "{}",
        s.alpha_bar[0]
    );
    assert!(s.alpha_bar.windows(2).all(|w| w[1] < w[0]));
    assert!(s.alpha_bar[99] < 1e-3, "{}", s.alpha_bar[99]);
    // Halfway the signal and the noise weigh about the same (cosine schedule).
    assert!((s.alpha_bar[49] - 0.5).abs() < 0.06, "{}", s.alpha_bar[49]);
    assert_eq!(
        s.ddim_steps(10),
        vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
    );
}

#[test]
fn sampling_is_a_function_of_its_seed_and_guidance_shifts_it() {
    let device = sono_policies::cpu(1);
    let model = config().init(&device);
    let schedule = Schedule::squared_cosine(100);
    let cond = Tensor::<2>::from_data(
        TensorData::new(vec![0.1f32, -0.2, 0.3, 0.0], [1, COND]),
        &device,
    );
    let sample = |seed: u64, guidance: Option<&Tensor<3>>| {
        let noise = gaussian(&mut ChaCha8Rng::seed_from_u64(seed), [1, A, T], &device);
        values(schedule.ddim(&model, noise, cond.clone(), 10, guidance))
    };
    let a = sample(7, None);
    assert_eq!(a.len(), A * T);
    assert_eq!(a, sample(7, None), "the same seed, the same chunk");
    assert_ne!(a, sample(8, None), "another seed, another chunk");
    // A push on the first row only.
    let mut g = vec![0.0f32; A * T];
    g[..T].iter_mut().for_each(|v| *v = 0.05);
    let g = Tensor::<3>::from_data(TensorData::new(g, [1, A, T]), &device);
    let guided = sample(7, Some(&g));
    let row_mean = |v: &[f32], r: usize| v[r * T..(r + 1) * T].iter().sum::<f32>() / T as f32;
    assert!(
        row_mean(&guided, 0) > row_mean(&a, 0) + 0.02,
        "{} vs {}",
        row_mean(&guided, 0),
        row_mean(&a, 0)
    );
}

/// Chunks that are a ramp whose slope is the conditioning's first value: the denoiser must read its
/// conditioning to predict the noise well.
fn batch(rng: &mut ChaCha8Rng, b: usize, device: &Device) -> (Tensor<3>, Tensor<2>) {
    use rand::Rng;
    let mut x = Vec::with_capacity(b * A * T);
    let mut c = Vec::with_capacity(b * COND);
    for _ in 0..b {
        let slope: f32 = rng.random_range(-1.0..1.0);
        for r in 0..A {
            for t in 0..T {
                x.push(if r == 0 {
                    slope * (t as f32 / T as f32 - 0.5)
                } else {
                    0.3 * slope
                });
            }
        }
        c.extend([slope, 0.0, 0.0, 1.0]);
    }
    (
        Tensor::from_data(TensorData::new(x, [b, A, T]), device),
        Tensor::from_data(TensorData::new(c, [b, COND]), device),
    )
}

#[test]
fn a_tiny_training_run_lowers_the_loss() {
    use rand::Rng;
    let device = sono_policies::cpu(3).autodiff();
    let mut model = config().init(&device);
    let mut optim = AdamWConfig::new().init();
    let schedule = Schedule::squared_cosine(100);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut losses = Vec::new();
    for _ in 0..150 {
        let (x0, cond) = batch(&mut rng, 32, &device);
        let steps: Vec<usize> = (0..32).map(|_| rng.random_range(0..100)).collect();
        let noise = gaussian(&mut rng, [32, A, T], &device);
        let noisy = schedule.noised(x0, noise.clone(), &steps);
        let loss = epsilon_loss(model.forward(noisy, &steps, cond), noise);
        losses.push(f64::from(loss.clone().into_scalar::<f32>()));
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(2e-3, model, grads);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (first, last) = (mean(&losses[..20]), mean(&losses[130..]));
    assert!(last < 0.6 * first, "loss {first:.3} -> {last:.3}");
}
