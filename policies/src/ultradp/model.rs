//! The two chunk models, behind one trait so that training, validation and the policy treat them
//! alike:
//! - UltraDP's denoiser ([`Unet`]): trained on the epsilon-prediction loss at random diffusion steps,
//!   sampled with DDIM and the guidance shift;
//! - behaviour cloning ([`BcNet`], UltraDP's BC baseline): the same inputs, an MLP regressing the whole
//!   chunk (mean squared error), no diffusion, no guidance.
//!
//! [`ChunkModelConfig`] is what a manifest stores: which model, its network, the inputs it reads, the
//! window, the normalisation, the diffusion settings and the guidance scale.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::mish;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::data::WindowShape;
use super::features::{ACTION_DIM, Inputs, Normaliser, STEP_FEATURES};
use crate::diffusion::{Schedule, Unet, UnetConfig, epsilon_loss, gaussian};

/// Which chunk model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Diffusion,
    Bc,
}

#[derive(Config, Debug)]
pub struct BcConfig {
    pub cond_dim: usize,
    pub action_dim: usize,
    pub horizon: usize,
    #[config(default = 512)]
    pub hidden: usize,
    #[config(default = 3)]
    pub layers: usize,
}

impl BcConfig {
    pub fn init(&self, device: &Device) -> BcNet {
        let mut hidden = Vec::with_capacity(self.layers);
        let mut i = self.cond_dim;
        for _ in 0..self.layers {
            hidden.push(LinearConfig::new(i, self.hidden).init(device));
            i = self.hidden;
        }
        BcNet {
            hidden,
            out: LinearConfig::new(i, self.action_dim * self.horizon).init(device),
            action_dim: self.action_dim,
            horizon: self.horizon,
        }
    }
}

/// Behaviour cloning: features to the whole chunk, Mish between layers.
#[derive(Module, Debug)]
pub struct BcNet {
    hidden: Vec<Linear>,
    out: Linear,
    action_dim: usize,
    horizon: usize,
}

impl BcNet {
    pub fn params(&self) -> usize {
        self.num_params()
    }

    /// The chunk `[B, action_dim, horizon]` for conditions `[B, cond_dim]`.
    pub fn forward(&self, cond: Tensor<2>) -> Tensor<3> {
        let [b, _] = cond.dims();
        let mut x = cond;
        for l in &self.hidden {
            x = mish(l.forward(x));
        }
        self.out
            .forward(x)
            .reshape([b, self.action_dim, self.horizon])
    }
}

/// A model that turns a window's conditioning into a chunk of normalised actions.
pub trait ChunkNet: Module + Clone {
    /// The training loss of a batch: conditions `[B, C]` and expert chunks `[B, A, H]`.
    fn training_loss(
        &self,
        cond: Tensor<2>,
        chunks: Tensor<3>,
        schedule: &Schedule,
        rng: &mut ChaCha8Rng,
    ) -> Tensor<1>;

    /// Chunks `[B, A, H]` for conditions `[B, C]`; `guidance` (per DDIM step, normalised units) is
    /// for the diffusion model only.
    fn sample(
        &self,
        cond: Tensor<2>,
        config: &ChunkModelConfig,
        rng: &mut ChaCha8Rng,
        guidance: Option<&Tensor<3>>,
    ) -> Tensor<3>;
}

impl ChunkNet for Unet {
    fn training_loss(
        &self,
        cond: Tensor<2>,
        chunks: Tensor<3>,
        schedule: &Schedule,
        rng: &mut ChaCha8Rng,
    ) -> Tensor<1> {
        let device = chunks.device();
        let dims = chunks.dims();
        let steps: Vec<usize> = (0..dims[0])
            .map(|_| rng.random_range(0..schedule.steps()))
            .collect();
        let noise = gaussian(rng, dims, &device);
        let noisy = schedule.noised(chunks, noise.clone(), &steps);
        epsilon_loss(self.forward(noisy, &steps, cond), noise)
    }

    fn sample(
        &self,
        cond: Tensor<2>,
        config: &ChunkModelConfig,
        rng: &mut ChaCha8Rng,
        guidance: Option<&Tensor<3>>,
    ) -> Tensor<3> {
        let [b, _] = cond.dims();
        let noise = gaussian(rng, [b, ACTION_DIM, config.shape.horizon], &cond.device());
        config
            .schedule()
            .ddim(self, noise, cond, config.inference_steps, guidance)
    }
}

impl ChunkNet for BcNet {
    fn training_loss(
        &self,
        cond: Tensor<2>,
        chunks: Tensor<3>,
        _schedule: &Schedule,
        _rng: &mut ChaCha8Rng,
    ) -> Tensor<1> {
        (self.forward(cond) - chunks).powf_scalar(2.0).mean()
    }

    fn sample(
        &self,
        cond: Tensor<2>,
        _config: &ChunkModelConfig,
        _rng: &mut ChaCha8Rng,
        _guidance: Option<&Tensor<3>>,
    ) -> Tensor<3> {
        self.forward(cond).clamp(-1.0, 1.0)
    }
}

/// Everything a chunk model's manifest stores besides its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkModelConfig {
    pub method: Method,
    pub inputs: Inputs,
    pub shape: WindowShape,
    /// Actions of each chunk executed before the next is planned.
    pub execute: usize,
    /// Channels of the U-Net's levels (diffusion) or the MLP's width and depth (BC).
    pub channels: Vec<usize>,
    pub bc_hidden: usize,
    pub bc_layers: usize,
    /// Diffusion steps of training and of DDIM inference.
    pub diffusion_steps: usize,
    pub inference_steps: usize,
    pub normaliser: Normaliser,
    /// Guidance scale (diffusion only): the share of the artery's lateral offset a chunk's executed
    /// actions are shifted to correct. Chosen by the sweep on validation subjects.
    pub guidance_scale: f64,
}

impl ChunkModelConfig {
    /// UltraDP's settings for `method` (the normaliser fitted later).
    pub fn new(method: Method, inputs: Inputs, normaliser: Normaliser) -> Self {
        Self {
            method,
            inputs,
            shape: WindowShape {
                history: 2,
                horizon: 16,
            },
            execute: 8,
            channels: vec![32, 64, 128],
            bc_hidden: 512,
            bc_layers: 3,
            diffusion_steps: 100,
            inference_steps: 10,
            normaliser,
            guidance_scale: 0.0,
        }
    }

    pub fn cond_dim(&self) -> usize {
        self.shape.history * STEP_FEATURES
    }

    pub fn schedule(&self) -> Schedule {
        Schedule::squared_cosine(self.diffusion_steps)
    }

    pub fn unet(&self) -> UnetConfig {
        UnetConfig::new(ACTION_DIM, self.shape.horizon, self.cond_dim())
            .with_channels(self.channels.clone())
    }

    pub fn bc(&self) -> BcConfig {
        BcConfig::new(self.cond_dim(), ACTION_DIM, self.shape.horizon)
            .with_hidden(self.bc_hidden)
            .with_layers(self.bc_layers)
    }

    /// The settings make a model this code can run.
    pub fn check(&self) -> Result<(), String> {
        self.normaliser.check()?;
        let levels = self.channels.len().max(1) as u32;
        if self.shape.history == 0
            || self.execute == 0
            || self.execute > self.shape.horizon
            || !self
                .shape
                .horizon
                .is_multiple_of(1 << (levels.saturating_sub(1)))
        {
            return Err(format!(
                "window {:?} executing {}: history and execution must be at least 1, execution at \
                 most the horizon, the horizon a multiple of 2^(levels - 1)",
                self.shape, self.execute
            ));
        }
        if self.inference_steps == 0 || self.inference_steps > self.diffusion_steps {
            return Err(format!(
                "{} inference steps of {} diffusion steps",
                self.inference_steps, self.diffusion_steps
            ));
        }
        if !self.guidance_scale.is_finite() || self.guidance_scale < 0.0 {
            return Err(format!("guidance scale {}", self.guidance_scale));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn both_models_give_chunks_of_the_window_shape() {
        let device = crate::cpu(0);
        let norm = Normaliser {
            observation_mean: vec![0.0; STEP_FEATURES],
            observation_std: vec![1.0; STEP_FEATURES],
            action_mid: vec![0.0; ACTION_DIM],
            action_half_range: vec![1.0; ACTION_DIM],
        };
        let mut config = ChunkModelConfig::new(Method::Diffusion, Inputs::ALL, norm);
        config.channels = vec![8, 16];
        config.bc_hidden = 16;
        config.check().unwrap();
        let cond = Tensor::<2>::zeros([3, config.cond_dim()], &device);
        let chunks = Tensor::<3>::zeros([3, ACTION_DIM, 16], &device);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let unet = config.unet().with_groups(4).init(&device);
        let bc = config.bc().init(&device);
        let schedule = config.schedule();
        for loss in [
            unet.training_loss(cond.clone(), chunks.clone(), &schedule, &mut rng),
            bc.training_loss(cond.clone(), chunks.clone(), &schedule, &mut rng),
        ] {
            assert!(loss.into_scalar::<f32>().is_finite());
        }
        assert_eq!(
            unet.sample(cond.clone(), &config, &mut rng, None).dims(),
            [3, 10, 16]
        );
        let out = bc.sample(cond, &config, &mut rng, None);
        assert_eq!(out.dims(), [3, 10, 16]);
        let v = out.into_data().try_into_vec::<f32>().unwrap();
        assert!(v.iter().all(|x| x.abs() <= 1.0));
        config.execute = 17;
        assert!(config.check().is_err());
    }
}
