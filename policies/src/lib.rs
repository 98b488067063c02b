//! Learned decision makers and their perception, in burn 0.22 on its pure-Rust CPU backend (Flex).
//!
//! - [`encoder`]: the landmark encoder (UltraDP's pretraining): a small CNN on the ultrasound frame with
//!   heads for artery present, its normalised lateral and depth position, and bifurcation visible.
//! - [`diffusion`]: UltraDP's denoiser (a FiLM-conditioned 1-D temporal U-Net), its squared-cosine
//!   schedule and DDIM sampling with guidance.
//! - [`body`]: the body-keypoint detector on the overhead RGB-D frame (liver scan planning).
//! - [`liver`]: the liver perception: standard plane, intercostal flag and organ segmentation in one
//!   network; [`scores`]: the paper's classification and segmentation scores with bootstrap intervals.
//! - [`sac`]: soft actor-critic for the per-plane liver search; [`plane_reward`]: its reward (eq. 10);
//!   [`average`]: weight averaging (EMA, Polyak).
//! - [`train`]: the supervised training loop (encoder, body detector, liver perception): seeded,
//!   resumable from its last epoch, with a loss log;
//!   [`checkpoint`]: a run's state and log files, written so that a killed run keeps its last copy.
//! - [`servo`]: the visual-servoing baseline: a rule on the encoder's detection, under force control.
//! - [`ultradp`]: UltraDP's diffusion policy and the behaviour-cloning baseline: features, data,
//!   models, training, and the policy that runs them with guidance.
//! - [`watch`]: what every carotid scanner watches: the encoder's reading of each new frame and when
//!   the scan ends (the bifurcation seen, the artery lost, too far).
//! - [`weights`]: where the shipped weights are.
//! - [`manifest`]: what every shipped weights file carries beside it (the command that trained it, the
//!   data set's hash, the commit, the seed, the validation figures), and loading with clear errors.
//!
//! Models run on [`cpu`]: Flex, one thread by default (batch-1 inference gains nothing from a second
//! one and the simulation needs it), seeded for determinism.

pub mod average;
pub mod body;
pub mod checkpoint;
pub mod diffusion;
pub mod encoder;
pub mod error;
pub mod liver;
pub mod manifest;
pub mod plane_reward;
pub mod sac;
pub mod scores;
pub mod servo;
pub mod train;
pub mod ultradp;
pub mod watch;
pub mod weights;

pub use error::PolicyError;

use burn::prelude::Device;

/// The CPU device every model of this crate runs on, its random stream seeded with `seed` (parameter
/// initialisation draws from it in the order parameters are first used).
pub fn cpu(seed: u64) -> Device {
    let device = Device::flex();
    device.seed(seed);
    device
}

/// Sets the number of threads Flex may use (rayon's global pool); only the first call in a process
/// takes effect, later ones return `false`.
pub fn set_threads(threads: usize) -> bool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build_global()
        .is_ok()
}

/// A tensor's values, row-major: every model here computes in f32, so anything else is a programming
/// error.
pub(crate) fn floats<const D: usize>(t: burn::prelude::Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("the models compute in f32")
}

/// The 95th percentile of values sorted ascending, as every evaluation here reports it: the value at
/// index floor(0.95 n) (the last one for small n); 0 for no values.
pub fn p95(sorted: &[f64]) -> f64 {
    sorted
        .get(((sorted.len() as f64 * 0.95) as usize).min(sorted.len().saturating_sub(1)))
        .copied()
        .unwrap_or(0.0)
}
