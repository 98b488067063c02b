//! UltraDP's denoiser and its diffusion process (Chi et al.'s diffusion policy, as UltraDP uses it):
//! - [`Unet`]: a 1-D temporal convolution U-Net over an action chunk `[B, A, T]`, every residual block
//!   conditioned by FiLM (a per-channel scale and shift) on the diffusion step's sinusoidal embedding
//!   and the observation's features;
//! - [`Schedule`]: the squared-cosine noise schedule (Nichol and Dhariwal) over the training steps,
//!   the forward (noising) process and the epsilon-prediction loss;
//! - [`Schedule::ddim`]: deterministic DDIM sampling (eta 0) over a few of those steps, with an
//!   optional guidance shift added to every step's sample (UltraDP's inference-time guidance).
//!
//! Noise is drawn on the host from a caller's seeded ChaCha stream, not from the backend's global
//! generator: a sample depends on its seed only, whatever else runs in the process.

use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;
use burn::tensor::activation::mish;
use burn::tensor::ops::PadMode;
use rand::Rng;
use rand_distr::StandardNormal;

#[derive(Config, Debug)]
pub struct UnetConfig {
    /// Values per action (rows of the chunk).
    pub action_dim: usize,
    /// Actions per chunk (a multiple of 2 to the number of levels minus one).
    pub horizon: usize,
    /// Length of the observation's feature vector.
    pub cond_dim: usize,
    /// Channels of each level, from the finest.
    #[config(default = "vec![32, 64, 128]")]
    pub channels: Vec<usize>,
    #[config(default = 5)]
    pub kernel: usize,
    /// Groups of the group norms (divides every level's channels).
    #[config(default = 8)]
    pub groups: usize,
    /// Length of the diffusion step's embedding.
    #[config(default = 64)]
    pub step_dim: usize,
}

impl UnetConfig {
    pub fn init(&self, device: &Device) -> Unet {
        let film_dim = self.step_dim + self.cond_dim;
        let res =
            |i: usize, o: usize| ResBlock::new(i, o, self.kernel, self.groups, film_dim, device);
        let levels = self.channels.len();
        let mut down = Vec::with_capacity(levels);
        let mut c_in = self.action_dim;
        for (l, &c) in self.channels.iter().enumerate() {
            down.push(DownLevel {
                first: res(c_in, c),
                second: res(c, c),
                down: (l + 1 < levels).then(|| {
                    Conv1dConfig::new(c, c, 3)
                        .with_stride(2)
                        .with_padding(PaddingConfig1d::Explicit(1, 1))
                        .init(device)
                }),
            });
            c_in = c;
        }
        let last = self.channels[levels - 1];
        let mid = vec![res(last, last), res(last, last)];
        let mut up = Vec::with_capacity(levels - 1);
        for l in (0..levels - 1).rev() {
            let (c, c_above) = (self.channels[l], self.channels[l + 1]);
            up.push(UpLevel {
                first: res(2 * c_above, c),
                second: res(c, c),
                up: ConvTranspose1dConfig::new([c, c], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            });
        }
        let c0 = self.channels[0];
        Unet {
            step_in: LinearConfig::new(self.step_dim, 4 * self.step_dim).init(device),
            step_out: LinearConfig::new(4 * self.step_dim, self.step_dim).init(device),
            down,
            mid,
            up,
            final_block: ConvBlock::new(c0, c0, self.kernel, self.groups, device),
            final_conv: Conv1dConfig::new(c0, self.action_dim, 1).init(device),
        }
    }
}

/// `conv` applied to `x` `[B, C_in, T]` (stride 1, no dilation or groups). One chunk (`B` = 1, a
/// policy planning) goes as one matrix product of the weights `[C_out, C_in K]` with the input's K
/// shifted copies stacked `[1, C_in K, T]` (im2col): the same values as `Conv1d::forward` within f32
/// rounding, at a fraction of the cost of Flex's direct convolution, which was a third of a chunk's
/// time. Batches (training) keep the direct convolution: with gradients it is the faster there (500
/// training steps of batch 64 took 186 s through im2col against 143 s).
fn conv1d(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
    debug_assert!(conv.stride == 1 && conv.dilation == 1 && conv.groups == 1);
    let [b, c_in, t] = x.dims();
    if b > 1 {
        return conv.forward(x);
    }
    let w = conv.weight.val();
    let [c_out, _, k] = w.dims();
    let (left, right) = match conv.padding {
        PaddingConfig1d::Explicit(l, r) => (l, r),
        PaddingConfig1d::Valid => (0, 0),
        PaddingConfig1d::Same => ((k - 1) / 2, k / 2),
    };
    let t_out = t + left + right + 1 - k;
    let cols = if k == 1 && left == 0 && right == 0 {
        x
    } else {
        let padded = x.pad([(left, right)], PadMode::Constant(0.0));
        let shifted: Vec<Tensor<3>> = (0..k).map(|j| padded.clone().narrow(2, j, t_out)).collect();
        Tensor::<3>::stack::<4>(shifted, 2).reshape([b, c_in * k, t_out])
    };
    let y = w.reshape([1, c_out, c_in * k]).matmul(cols);
    match &conv.bias {
        Some(bias) => y + bias.val().reshape([1, c_out, 1]),
        None => y,
    }
}

/// Convolution, group norm, Mish.
#[derive(Module, Debug)]
struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    fn new(c_in: usize, c_out: usize, kernel: usize, groups: usize, device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(c_in, c_out, kernel)
                .with_padding(PaddingConfig1d::Explicit(kernel / 2, kernel / 2))
                .init(device),
            norm: GroupNormConfig::new(groups, c_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(conv1d(&self.conv, x)))
    }
}

/// Two convolution blocks, the first's output scaled and shifted per channel by the conditioning
/// (FiLM), with a residual path (a 1x1 convolution where the channels change).
#[derive(Module, Debug)]
struct ResBlock {
    first: ConvBlock,
    second: ConvBlock,
    film: Linear,
    residual: Option<Conv1d>,
}

impl ResBlock {
    fn new(
        c_in: usize,
        c_out: usize,
        kernel: usize,
        groups: usize,
        film_dim: usize,
        device: &Device,
    ) -> Self {
        Self {
            first: ConvBlock::new(c_in, c_out, kernel, groups, device),
            second: ConvBlock::new(c_out, c_out, kernel, groups, device),
            film: LinearConfig::new(film_dim, 2 * c_out).init(device),
            residual: (c_in != c_out).then(|| Conv1dConfig::new(c_in, c_out, 1).init(device)),
        }
    }

    /// The observation's share of the FiLM layer's output, `[B, 2 C]`: its inputs after the step
    /// embedding's `step_dim` (Mish is elementwise, so the layer splits into a step part and this).
    fn film_of_cond(&self, mish_cond: Tensor<2>, step_dim: usize) -> Tensor<2> {
        let w = self.film.weight.val();
        let [d_in, d_out] = w.dims();
        let y = mish_cond.matmul(w.narrow(0, step_dim, d_in - step_dim));
        match &self.film.bias {
            Some(bias) => y + bias.val().reshape([1, d_out]),
            None => y,
        }
    }

    /// `x` through the block, with the step embedding after Mish `mish_step` `[B, step_dim]` and the
    /// observation's share of the FiLM output ([`Self::film_of_cond`]).
    fn forward(&self, x: Tensor<3>, mish_step: Tensor<2>, film_cond: Tensor<2>) -> Tensor<3> {
        let h = self.first.forward(x.clone());
        let [b, c, _] = h.dims();
        let step_dim = mish_step.dims()[1];
        let film_step = mish_step.matmul(self.film.weight.val().narrow(0, 0, step_dim));
        let scale_shift = (film_step + film_cond).reshape([b, 2 * c, 1]);
        let scale = scale_shift.clone().narrow(1, 0, c);
        let shift = scale_shift.narrow(1, c, c);
        let h = self.second.forward(h * scale + shift);
        let skip = match &self.residual {
            Some(conv) => conv1d(conv, x),
            None => x,
        };
        h + skip
    }
}

#[derive(Module, Debug)]
struct DownLevel {
    first: ResBlock,
    second: ResBlock,
    down: Option<Conv1d>,
}

#[derive(Module, Debug)]
struct UpLevel {
    first: ResBlock,
    second: ResBlock,
    up: ConvTranspose1d,
}

/// The denoiser: noise in a noisy chunk, given the diffusion step and the observation's features.
#[derive(Module, Debug)]
pub struct Unet {
    step_in: Linear,
    step_out: Linear,
    down: Vec<DownLevel>,
    mid: Vec<ResBlock>,
    up: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv1d,
}

/// The observation's share of every FiLM layer of a [`Unet`], for all the denoising steps of a
/// chunk: computed once per observation ([`Unet::condition`]) instead of once per step.
#[derive(Clone, Debug)]
pub struct Conditioned {
    /// One per residual block, in the order of [`Unet::blocks`]: `[B, 2 C]`.
    film: Vec<Tensor<2>>,
}

impl Unet {
    /// The predicted noise `[B, A, T]` of chunks `noisy` at diffusion `steps` (one per chunk) given
    /// the features `cond` `[B, cond_dim]`.
    pub fn forward(&self, noisy: Tensor<3>, steps: &[usize], cond: Tensor<2>) -> Tensor<3> {
        self.forward_conditioned(noisy, steps, &self.condition(cond))
    }

    /// The features `cond` `[B, cond_dim]` prepared for [`Self::forward_conditioned`].
    pub fn condition(&self, cond: Tensor<2>) -> Conditioned {
        let mish_cond = mish(cond);
        let step_dim = self.step_dim();
        Conditioned {
            film: self
                .blocks()
                .map(|block| block.film_of_cond(mish_cond.clone(), step_dim))
                .collect(),
        }
    }

    /// [`Self::forward`] with the features prepared by [`Self::condition`] (the same values).
    pub fn forward_conditioned(
        &self,
        noisy: Tensor<3>,
        steps: &[usize],
        cond: &Conditioned,
    ) -> Tensor<3> {
        let device = noisy.device();
        let embedding = step_embedding(steps, self.step_dim(), &device);
        let step = mish(self.step_out.forward(mish(self.step_in.forward(embedding))));
        let mut film = cond.film.iter().cloned();
        let mut block = |b: &ResBlock, x: Tensor<3>| {
            let f = film.next().expect("one FiLM share per block");
            b.forward(x, step.clone(), f)
        };
        let mut x = noisy;
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = block(&level.first, x);
            x = block(&level.second, x);
            skips.push(x.clone());
            if let Some(down) = &level.down {
                x = down.forward(x);
            }
        }
        for b in &self.mid {
            x = block(b, x);
        }
        for level in &self.up {
            let skip = skips.pop().expect("one skip per level");
            x = block(&level.first, Tensor::cat(vec![x, skip], 1));
            x = block(&level.second, x);
            x = level.up.forward(x);
        }
        conv1d(&self.final_conv, self.final_block.forward(x))
    }

    /// Length of the diffusion step's embedding.
    fn step_dim(&self) -> usize {
        self.step_in.weight.dims()[0]
    }

    /// The residual blocks in the order [`Self::forward_conditioned`] runs them.
    fn blocks(&self) -> impl Iterator<Item = &ResBlock> {
        let down = self.down.iter().flat_map(|l| [&l.first, &l.second]);
        let up = self.up.iter().flat_map(|l| [&l.first, &l.second]);
        down.chain(&self.mid).chain(up)
    }

    pub fn params(&self) -> usize {
        self.num_params()
    }
}

/// Sinusoidal embeddings `[B, dim]` of diffusion steps (half sines, half cosines, periods
/// geometric from 1 to 10^4 steps).
fn step_embedding(steps: &[usize], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let mut v = Vec::with_capacity(steps.len() * dim);
    for &k in steps {
        let row: Vec<f64> = (0..half)
            .map(|i| k as f64 * (-(i as f64) * scale).exp())
            .collect();
        v.extend(row.iter().map(|a| a.sin() as f32));
        v.extend(row.iter().map(|a| a.cos() as f32));
        v.extend(std::iter::repeat_n(0.0, dim - 2 * half));
    }
    Tensor::from_data(TensorData::new(v, [steps.len(), dim]), device)
}

/// The noise schedule of a diffusion process with `steps` training steps.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// Cumulative products of (1 - beta) after each step, `alpha_bar[k]` for step k.
    pub alpha_bar: Vec<f64>,
}

/// The largest beta the squared-cosine schedule allows (its last steps would reach 1).
const MAX_BETA: f64 = 0.999;

impl Schedule {
    /// Nichol and Dhariwal's squared-cosine schedule, offset 0.008.
    pub fn squared_cosine(steps: usize) -> Self {
        let f = |t: f64| {
            ((t / steps as f64 + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let mut alpha_bar = Vec::with_capacity(steps);
        let mut product = 1.0;
        for k in 0..steps {
            let beta = (1.0 - f(k as f64 + 1.0) / f(k as f64)).min(MAX_BETA);
            product *= 1.0 - beta;
            alpha_bar.push(product);
        }
        Self { alpha_bar }
    }

    pub fn steps(&self) -> usize {
        self.alpha_bar.len()
    }

    /// `x0` noised to each of `steps` with `noise` (all `[B, A, T]`, one step per chunk).
    pub fn noised(&self, x0: Tensor<3>, noise: Tensor<3>, steps: &[usize]) -> Tensor<3> {
        let device = x0.device();
        let per = |f: &dyn Fn(f64) -> f64| {
            let v: Vec<f32> = steps.iter().map(|&k| f(self.alpha_bar[k]) as f32).collect();
            Tensor::<1>::from_data(TensorData::new(v, [steps.len()]), &device).reshape([
                steps.len(),
                1,
                1,
            ])
        };
        x0 * per(&|a| a.sqrt()) + noise * per(&|a| (1.0 - a).sqrt())
    }

    /// The diffusion steps DDIM visits in `inference_steps` steps, from the noisiest ("leading"
    /// spacing: 90, 80, ..., 0 for 10 of 100).
    pub fn ddim_steps(&self, inference_steps: usize) -> Vec<usize> {
        let ratio = (self.steps() / inference_steps.max(1)).max(1);
        (0..inference_steps.min(self.steps()))
            .rev()
            .map(|i| i * ratio)
            .collect()
    }

    /// DDIM (eta 0) from Gaussian `noise` `[B, A, T]` to chunks, with the denoiser `model` and features
    /// `cond`. After every step the sample is shifted by `guidance` (`[B, A, T]`, in the sample's
    /// units), and predicted clean chunks are clipped to [-1, 1] (the normalised action range).
    pub fn ddim(
        &self,
        model: &Unet,
        noise: Tensor<3>,
        cond: Tensor<2>,
        inference_steps: usize,
        guidance: Option<&Tensor<3>>,
    ) -> Tensor<3> {
        let [b, _, _] = noise.dims();
        let visits = self.ddim_steps(inference_steps);
        let cond = model.condition(cond);
        let mut x = noise;
        for (i, &k) in visits.iter().enumerate() {
            let eps = model.forward_conditioned(x.clone(), &vec![k; b], &cond);
            let a = self.alpha_bar[k];
            let a_prev = visits.get(i + 1).map_or(1.0, |&kp| self.alpha_bar[kp]);
            let x0 = ((x.clone() - eps * (1.0 - a).sqrt()) / a.sqrt()).clamp(-1.0, 1.0);
            // The noise consistent with the sample and the clipped estimate.
            let eps = (x - x0.clone() * a.sqrt()) / (1.0 - a).sqrt();
            x = x0 * a_prev.sqrt() + eps * (1.0 - a_prev).sqrt();
            if let Some(g) = guidance {
                x = x + g.clone();
            }
        }
        x
    }
}

/// A `[B, A, T]` tensor of standard normal draws from `rng`.
pub fn gaussian(rng: &mut impl Rng, shape: [usize; 3], device: &Device) -> Tensor<3> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// The epsilon-prediction loss: mean squared error of the predicted noise.
pub fn epsilon_loss(predicted: Tensor<3>, noise: Tensor<3>) -> Tensor<1> {
    (predicted - noise).powf_scalar(2.0).mean()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn the_matrix_product_convolution_of_one_chunk_is_burns() {
        let device = Device::flex();
        for (c_in, c_out, k, t) in [(7, 32, 5, 16), (64, 32, 1, 8), (128, 128, 5, 4)] {
            let conv = Conv1dConfig::new(c_in, c_out, k)
                .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
                .init(&device);
            let x = Tensor::<3>::random([1, c_in, t], Distribution::Normal(0.0, 1.0), &device);
            let ours = conv1d(&conv, x.clone());
            let burns = conv.forward(x);
            assert_eq!(ours.dims(), burns.dims());
            let err: f32 = (ours - burns.clone()).abs().max().into_scalar();
            let scale: f32 = burns.abs().max().into_scalar();
            assert!(
                err < 1e-5 * scale,
                "{c_in}->{c_out} k {k}: {err} of {scale}"
            );
        }
    }

    #[test]
    fn the_film_layer_split_into_step_and_observation_is_the_layer() {
        let device = Device::flex();
        let block = ResBlock::new(32, 64, 5, 8, 64 + 20, &device);
        let step = Tensor::<2>::random([2, 64], Distribution::Normal(0.0, 1.0), &device);
        let cond = Tensor::<2>::random([2, 20], Distribution::Normal(0.0, 1.0), &device);
        let whole = block
            .film
            .forward(mish(Tensor::cat(vec![step.clone(), cond.clone()], 1)));
        let w = block.film.weight.val();
        let split = mish(step).matmul(w.narrow(0, 0, 64)) + block.film_of_cond(mish(cond), 64);
        let err: f32 = (whole - split).abs().max().into_scalar();
        assert!(err < 1e-5, "{err}");
    }
}
