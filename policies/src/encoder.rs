//! The landmark encoder: UltraDP's pretrained ultrasound encoder (interpretation.md). A small CNN on the
//! ultrasound frame, downsampled to `input_px` square: stride-2 convolution stages with group norm, the
//! last stage's map flattened (not pooled: the heads need to know where things are) and projected to
//! the feature vector, and four heads read from it: artery present (logit),
//! the common carotid's lateral and depth position as shares of the image's width and height, and
//! bifurcation visible (logit). Labels come from the frame truth at training time only: at run time the
//! network is what locates the artery (guidance, visual servoing, the trainee overlay).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d, Relu};
use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, sigmoid};
use serde::{Deserialize, Serialize};
use sono_decide::score::DetectionScore;

/// Weight of the position heads' squared error (in shares of the image, about 0.4 mm a hundredth
/// across the linear image) against the two classification losses: an error of 0.05 costs as much as
/// a confident mistake's cross-entropy.
pub const POSITION_LOSS_WEIGHT: f64 = 100.0;

#[derive(Config, Debug)]
pub struct LandmarkEncoderConfig {
    /// Side of the square input image (px).
    #[config(default = 64)]
    pub input_px: usize,
    /// Channels of the first stage; each further stage doubles them.
    #[config(default = 16)]
    pub base_channels: usize,
    #[config(default = 4)]
    pub stages: usize,
    /// Groups of the group norms (divides every stage's channels).
    #[config(default = 4)]
    pub groups: usize,
    /// Length of the feature vector the policies read.
    #[config(default = 128)]
    pub feature_dim: usize,
}

impl LandmarkEncoderConfig {
    /// Channels of the last stage.
    fn last_channels(&self) -> usize {
        self.base_channels << (self.stages - 1)
    }

    /// Side of the last stage's map (px).
    fn last_side(&self) -> usize {
        (self.input_px >> self.stages).max(1)
    }

    pub fn init(&self, device: &Device) -> LandmarkEncoder {
        let mut convs = Vec::with_capacity(self.stages);
        let mut norms = Vec::with_capacity(self.stages);
        let mut c_in = 1;
        for s in 0..self.stages {
            let c_out = self.base_channels << s;
            convs.push(
                Conv2dConfig::new([c_in, c_out], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            norms.push(GroupNormConfig::new(self.groups, c_out).init(device));
            c_in = c_out;
        }
        LandmarkEncoder {
            convs,
            norms,
            project: LinearConfig::new(
                self.last_channels() * self.last_side() * self.last_side(),
                self.feature_dim,
            )
            .init(device),
            heads: LinearConfig::new(self.feature_dim, HEADS).init(device),
            act: Relu::new(),
        }
    }
}

/// Outputs of the heads, in this order: presence logit, lateral, depth (before the sigmoid),
/// bifurcation logit.
const HEADS: usize = 4;

#[derive(Module, Debug)]
pub struct LandmarkEncoder {
    convs: Vec<Conv2d>,
    norms: Vec<GroupNorm>,
    project: Linear,
    heads: Linear,
    act: Relu,
}

impl LandmarkEncoder {
    /// The pooled features `[B, feature_dim]` and the raw heads `[B, 4]` of images `[B, 1, P, P]`
    /// (grey levels over 255).
    pub fn forward(&self, images: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let mut x = images;
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = self.act.forward(norm.forward(conv.forward(x)));
        }
        let [b, c, h, w] = x.dims();
        let features = self
            .act
            .forward(self.project.forward(x.reshape([b, c * h * w])));
        let heads = self.heads.forward(features.clone());
        (features, heads)
    }

    pub fn params(&self) -> usize {
        self.num_params()
    }

    /// The landmarks the heads read from a batch.
    pub fn landmarks(&self, images: Tensor<4>) -> Vec<Landmarks> {
        let (_, heads) = self.forward(images);
        read_heads(heads)
    }
}

/// What the encoder sees in one frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Landmarks {
    /// Probability that the carotid is in view.
    pub artery_probability: f64,
    /// Its centre as shares of the image's width (0 left, 1 right) and height (0 at the face).
    pub lateral_share: f64,
    pub depth_share: f64,
    /// Probability that the bifurcation is in view.
    pub bifurcation_probability: f64,
}

fn read_heads(heads: Tensor<2>) -> Vec<Landmarks> {
    let [b, _] = heads.dims();
    let p = crate::floats(sigmoid(heads));
    (0..b)
        .map(|i| {
            let h = &p[i * HEADS..(i + 1) * HEADS];
            Landmarks {
                artery_probability: f64::from(h[0]),
                lateral_share: f64::from(h[1]),
                depth_share: f64::from(h[2]),
                bifurcation_probability: f64::from(h[3]),
            }
        })
        .collect()
}

/// The labels of one frame, from its ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkTarget {
    pub artery_present: bool,
    /// The artery's centre as shares of the width and height (ignored when it is absent).
    pub lateral_share: f32,
    pub depth_share: f32,
    pub bifurcation_visible: bool,
}

/// Frames at the encoder's input size with their labels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LandmarkSet {
    pub input_px: usize,
    /// `len() x input_px x input_px` grey levels, frame after frame, row-major.
    pub images: Vec<u8>,
    pub targets: Vec<LandmarkTarget>,
}

impl LandmarkSet {
    pub fn new(input_px: usize) -> Self {
        Self {
            input_px,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.targets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Adds a frame of `width x height` grey levels, downsampled to the input size.
    pub fn push(&mut self, pixels: &[u8], width: usize, height: usize, target: LandmarkTarget) {
        self.images
            .extend(downsample(pixels, width, height, self.input_px));
        self.targets.push(target);
    }

    /// Writes the set to `path`: a JSON header line (input size, frame count, labels), then the images'
    /// bytes, whole or not at all.
    pub fn save(&self, path: &std::path::Path) -> Result<(), crate::PolicyError> {
        let header = SetHeader {
            input_px: self.input_px,
            frames: self.len(),
            targets: self.targets.clone(),
        };
        crate::checkpoint::write_blob(path, &header, &[&self.images])
    }

    /// Reads a set [`LandmarkSet::save`] wrote, checking that its images are all there.
    pub fn load(path: &std::path::Path) -> Result<Self, crate::PolicyError> {
        let (header, images): (SetHeader, _) = crate::checkpoint::read_blob(path)?;
        let want = header.frames * header.input_px * header.input_px;
        if images.len() != want || header.targets.len() != header.frames {
            return Err(crate::checkpoint::file_error(path)(format!(
                "{} image bytes and {} labels for {} frames of {} px",
                images.len(),
                header.targets.len(),
                header.frames,
                header.input_px
            )));
        }
        Ok(Self {
            input_px: header.input_px,
            images,
            targets: header.targets,
        })
    }

    /// The images of frames `indices` as a `[B, 1, P, P]` tensor of grey levels over 255.
    pub fn images(&self, indices: &[usize], device: &Device) -> Tensor<4> {
        image_batch(&self.images, self.input_px, indices, device)
    }

    /// The labels of frames `indices` as `[B, 4]` (present, lateral, depth, bifurcation as 0/1 and
    /// shares).
    pub fn targets(&self, indices: &[usize], device: &Device) -> Tensor<2> {
        let v: Vec<f32> = indices
            .iter()
            .flat_map(|&i| {
                let t = &self.targets[i];
                [
                    f32::from(u8::from(t.artery_present)),
                    t.lateral_share,
                    t.depth_share,
                    f32::from(u8::from(t.bifurcation_visible)),
                ]
            })
            .collect();
        Tensor::from_data(TensorData::new(v, [indices.len(), HEADS]), device)
    }
}

/// Frames `indices` of `images` (square `px x px` grey frames one after another) as a
/// `[B, 1, px, px]` tensor of grey levels over 255.
pub(crate) fn image_batch(
    images: &[u8],
    px: usize,
    indices: &[usize],
    device: &Device,
) -> Tensor<4> {
    let p2 = px * px;
    let frames: Vec<&[u8]> = indices
        .iter()
        .map(|&i| &images[i * p2..(i + 1) * p2])
        .collect();
    image_tensor(&frames, px, device)
}

/// Square `px x px` grey frames as a `[B, 1, px, px]` tensor of grey levels over 255: the one conversion
/// of training and run time.
pub(crate) fn image_tensor(frames: &[&[u8]], px: usize, device: &Device) -> Tensor<4> {
    let v: Vec<f32> = frames
        .iter()
        .flat_map(|f| f.iter().map(|g| f32::from(*g) / 255.0))
        .collect();
    Tensor::from_data(TensorData::new(v, [frames.len(), 1, px, px]), device)
}

#[derive(Serialize, Deserialize)]
struct SetHeader {
    input_px: usize,
    frames: usize,
    targets: Vec<LandmarkTarget>,
}

/// Box-filters a `width x height` grey image to `out_px x out_px` (each output pixel the mean of the
/// input pixels whose centres fall in it).
pub fn downsample(pixels: &[u8], width: usize, height: usize, out_px: usize) -> Vec<u8> {
    downsample_to(pixels, (width, height), (out_px, out_px))
}

/// Box-filters a grey image of `size` (width, height) to `out` (width, height), as [`downsample`].
pub fn downsample_to(pixels: &[u8], size: (usize, usize), out: (usize, usize)) -> Vec<u8> {
    let ((width, height), (out_w, out_h)) = (size, out);
    let mut sum = vec![0u32; out_w * out_h];
    let mut count = vec![0u32; out_w * out_h];
    for v in 0..height {
        let ov = v * out_h / height;
        for u in 0..width {
            let o = ov * out_w + u * out_w / width;
            sum[o] += u32::from(pixels[v * width + u]);
            count[o] += 1;
        }
    }
    sum.iter()
        .zip(&count)
        .map(|(s, n)| ((s + n / 2) / (*n).max(1)) as u8)
        .collect()
}

/// The training loss of raw heads `[B, 4]` against targets `[B, 4]`: the two cross-entropies and the
/// position error where the artery is present, weighted by [`POSITION_LOSS_WEIGHT`].
pub fn loss(heads: Tensor<2>, targets: Tensor<2>) -> Tensor<1> {
    let [b, _] = heads.dims();
    let col = |t: &Tensor<2>, c: usize| t.clone().slice([0..b, c..c + 1]);
    let bce = |logit: Tensor<2>, y: Tensor<2>| {
        // softplus(x) - x y, written stably as (1 - y) x - log sigmoid(x).
        ((y.neg() + 1.0) * logit.clone() - log_sigmoid(logit)).mean()
    };
    let present = col(&targets, 0);
    let presence = bce(col(&heads, 0), present.clone());
    let bifurcation = bce(col(&heads, 3), col(&targets, 3));
    let position_pred = sigmoid(heads.slice([0..b, 1..3]));
    let position_err =
        (position_pred - targets.slice([0..b, 1..3])).powf_scalar(2.0) * present.clone();
    let position = position_err.sum() / (present.sum() * 2.0).clamp_min(1.0);
    presence + bifurcation + position * POSITION_LOSS_WEIGHT
}

/// Figures of the encoder on a labelled set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EncoderMetrics {
    pub frames: usize,
    pub loss: f64,
    /// Share of frames whose artery-present call (probability over 1/2) is right.
    pub presence_accuracy: f64,
    /// Mean and 95th percentile of the lateral error where the artery is present (shares of the
    /// width; mm once multiplied by the image width).
    pub lateral_error_mean: f64,
    pub lateral_error_p95: f64,
    pub depth_error_mean: f64,
    /// F1 of the bifurcation-visible call.
    pub bifurcation_f1: f64,
}

/// Evaluates `model` on every frame of `set`, `batch` at a time.
pub fn evaluate(
    model: &LandmarkEncoder,
    set: &LandmarkSet,
    batch: usize,
    device: &Device,
) -> EncoderMetrics {
    let (mut loss_sum, mut right) = (0.0, 0usize);
    let (mut lateral, mut depth) = (Vec::new(), Vec::new());
    let mut bifurcation = DetectionScore::default();
    let all: Vec<usize> = (0..set.len()).collect();
    for chunk in all.chunks(batch.max(1)) {
        let (_, heads) = model.forward(set.images(chunk, device));
        let l = loss(heads.clone(), set.targets(chunk, device)).into_scalar::<f32>();
        loss_sum += f64::from(l) * chunk.len() as f64;
        for (i, lm) in chunk.iter().zip(read_heads(heads)) {
            let t = &set.targets[*i];
            right += usize::from((lm.artery_probability > 0.5) == t.artery_present);
            if t.artery_present {
                lateral.push((lm.lateral_share - f64::from(t.lateral_share)).abs());
                depth.push((lm.depth_share - f64::from(t.depth_share)).abs());
            }
            bifurcation.push(lm.bifurcation_probability > 0.5, t.bifurcation_visible);
        }
    }
    let n = set.len().max(1) as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    lateral.sort_by(f64::total_cmp);
    let p95 = crate::p95(&lateral);
    EncoderMetrics {
        frames: set.len(),
        loss: loss_sum / n,
        presence_accuracy: right as f64 / n,
        lateral_error_mean: mean(&lateral),
        lateral_error_p95: p95,
        depth_error_mean: mean(&depth),
        bifurcation_f1: bifurcation.f1(),
    }
}

/// The encoder at run time: it locates the artery in each new ultrasound frame (no ground truth).
#[derive(Debug)]
pub struct Detector {
    model: LandmarkEncoder,
    input_px: usize,
    feature_dim: usize,
    device: Device,
}

impl Detector {
    pub fn new(model: LandmarkEncoder, config: &LandmarkEncoderConfig, device: Device) -> Self {
        Self {
            model: model.valid(),
            input_px: config.input_px,
            feature_dim: config.feature_dim,
            device,
        }
    }

    /// The encoder of `weights`, read through its manifest (errors name the file).
    pub fn load(weights: &std::path::Path) -> Result<Self, crate::PolicyError> {
        let device = Device::flex();
        let (model, config, _) = crate::train::load_encoder(weights, &device)?;
        Ok(Self::new(model, &config, device))
    }

    /// The shipped encoder (`policies/weights/landmark_encoder.bpk`).
    pub fn shipped() -> Result<Self, crate::PolicyError> {
        Self::load(&crate::weights::path(crate::train::ENCODER_MODEL))
    }

    /// The landmarks and the features of one `width x height` grey frame.
    pub fn detect(&self, pixels: &[u8], width: usize, height: usize) -> (Landmarks, Vec<f32>) {
        self.detect_batch(&[(pixels, width, height)])
            .pop()
            .expect("one frame in, one out")
    }

    /// [`Detector::detect`] of several frames in one pass (the same numbers, batched).
    pub fn detect_batch(&self, frames: &[(&[u8], usize, usize)]) -> Vec<(Landmarks, Vec<f32>)> {
        if frames.is_empty() {
            return Vec::new();
        }
        let small: Vec<Vec<u8>> = frames
            .iter()
            .map(|(p, w, h)| downsample(p, *w, *h, self.input_px))
            .collect();
        let refs: Vec<&[u8]> = small.iter().map(Vec::as_slice).collect();
        let (features, heads) =
            self.model
                .forward(image_tensor(&refs, self.input_px, &self.device));
        let [_, dim] = features.dims();
        let features = crate::floats(features);
        read_heads(heads)
            .into_iter()
            .zip(features.chunks(dim))
            .map(|(l, f)| (l, f.to_vec()))
            .collect()
    }

    /// Length of the feature vector.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }
}
