//! The body-keypoint detector (the abdominal paper's keypoint model): a small CNN on the overhead RGB-D
//! frame that finds the xiphoid, the navel and both nipples. Stride-2 convolution stages with group
//! norm down to an eighth of the frame, one more stage at that scale, and a 1 x 1 convolution to one
//! heat map per keypoint; each map's soft-argmax (the softmax-weighted mean of the cells' centres) is
//! the keypoint's pixel, so the output is differentiable and finer than a cell. Labels come from the
//! subject's truth at training time only; at run time the detector's pixels, lifted to 3-D with the
//! depth there, are what the scan region is planned from.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d, Relu};
use burn::prelude::*;
use burn::tensor::activation::softmax;
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::train::Supervised;

/// Keypoints, in the order of `sono_sim::patient::landmarks::BodyKeypoints`.
pub const KEYPOINTS: usize = 4;

/// Input channels: R, G, B over 255, depth (m) less [`DEPTH_OFFSET_M`] over [`DEPTH_SCALE_M`] (0 where
/// invalid), and depth valid (0/1).
pub const CHANNELS: usize = 5;
pub const DEPTH_OFFSET_M: f32 = 1.0;
pub const DEPTH_SCALE_M: f32 = 0.2;

#[derive(Config, Debug)]
pub struct BodyKeypointConfig {
    /// Input frame (px), the overhead camera's.
    #[config(default = 160)]
    pub width_px: usize,
    #[config(default = 120)]
    pub height_px: usize,
    /// Channels of the first stage; each further stride-2 stage doubles them.
    #[config(default = 16)]
    pub base_channels: usize,
    /// Stride-2 stages (the heat maps are `2^stages` times coarser than the frame).
    #[config(default = 3)]
    pub stages: usize,
    #[config(default = 4)]
    pub groups: usize,
}

impl BodyKeypointConfig {
    fn last_channels(&self) -> usize {
        self.base_channels << (self.stages - 1)
    }

    /// Side of a heat-map cell (px of the frame).
    pub fn cell_px(&self) -> usize {
        1 << self.stages
    }

    pub fn init(&self, device: &Device) -> BodyKeypointNet {
        let conv = |c_in: usize, c_out: usize, stride: usize| {
            Conv2dConfig::new([c_in, c_out], [3, 3])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let mut convs = Vec::with_capacity(self.stages + 1);
        let mut norms = Vec::with_capacity(self.stages + 1);
        let mut c_in = CHANNELS;
        for s in 0..self.stages {
            let c_out = self.base_channels << s;
            convs.push(conv(c_in, c_out, 2));
            norms.push(GroupNormConfig::new(self.groups, c_out).init(device));
            c_in = c_out;
        }
        convs.push(conv(c_in, c_in, 1));
        norms.push(GroupNormConfig::new(self.groups, c_in).init(device));
        BodyKeypointNet {
            convs,
            norms,
            heat: Conv2dConfig::new([self.last_channels(), KEYPOINTS], [1, 1]).init(device),
            act: Relu::new(),
            cell_px: self.cell_px(),
        }
    }
}

#[derive(Module, Debug)]
pub struct BodyKeypointNet {
    convs: Vec<Conv2d>,
    norms: Vec<GroupNorm>,
    heat: Conv2d,
    act: Relu,
    cell_px: usize,
}

impl BodyKeypointNet {
    pub fn params(&self) -> usize {
        self.num_params()
    }

    /// The keypoints' pixels of each frame `[B, CHANNELS, H, W]`: `[frame][keypoint] = [u, v]`.
    pub fn pixels(&self, frames: Tensor<4>) -> Vec<[[f64; 2]; KEYPOINTS]> {
        let p = crate::floats(self.forward(frames));
        p.chunks_exact(2 * KEYPOINTS)
            .map(|f| std::array::from_fn(|k| [f64::from(f[2 * k]), f64::from(f[2 * k + 1])]))
            .collect()
    }

    /// The keypoints' pixels `[B, KEYPOINTS, 2]` (u, v of the frame) of frames `[B, CHANNELS, H, W]`.
    pub fn forward(&self, frames: Tensor<4>) -> Tensor<3> {
        let mut x = frames;
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = self.act.forward(norm.forward(conv.forward(x)));
        }
        let maps = self.heat.forward(x);
        let [b, k, h, w] = maps.dims();
        let device = maps.device();
        let weights = softmax(maps.reshape([b, k, h * w]), 2);
        // Cell centres in frame pixels.
        let cell = self.cell_px as f32;
        let us: Vec<f32> = (0..h * w).map(|i| ((i % w) as f32 + 0.5) * cell).collect();
        let vs: Vec<f32> = (0..h * w).map(|i| ((i / w) as f32 + 0.5) * cell).collect();
        let u =
            Tensor::<1>::from_data(TensorData::new(us, [h * w]), &device).reshape([1, 1, h * w]);
        let v =
            Tensor::<1>::from_data(TensorData::new(vs, [h * w]), &device).reshape([1, 1, h * w]);
        let pu = (weights.clone() * u).sum_dim(2);
        let pv = (weights * v).sum_dim(2);
        Tensor::cat(vec![pu, pv], 2)
    }
}

/// Squared pixel error over the visible keypoints, in cells (`[B, K, 2]` predictions and targets,
/// `[B, K]` visibility as 0/1).
pub fn loss(
    predicted: Tensor<3>,
    target: Tensor<3>,
    visible: Tensor<2>,
    cell_px: f32,
) -> Tensor<1> {
    let [b, k, _] = predicted.dims();
    let err = ((predicted - target) / cell_px)
        .powf_scalar(2.0)
        .sum_dim(2)
        .reshape([b, k]);
    let n = visible.clone().sum().clamp_min(1.0);
    (err * visible).sum() / n
}

/// One frame's labels: each keypoint's pixel and whether the camera sees it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyTarget {
    pub pixel: [[f32; 2]; KEYPOINTS],
    pub visible: [bool; KEYPOINTS],
}

/// Frames as the detector's input, with their labels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BodySet {
    pub width_px: usize,
    pub height_px: usize,
    /// `len() x CHANNELS x height x width` values, frame after frame.
    pub inputs: Vec<f32>,
    pub targets: Vec<BodyTarget>,
}

impl BodySet {
    pub fn new(width_px: usize, height_px: usize) -> Self {
        Self {
            width_px,
            height_px,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.targets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Adds a frame (`rgb` row-major, `depth_m` NaN where invalid) with its labels.
    pub fn push(&mut self, rgb: &[u8], depth_m: &[f32], target: BodyTarget) {
        self.inputs.extend(input_channels(rgb, depth_m));
        self.targets.push(target);
    }

    fn frame_len(&self) -> usize {
        CHANNELS * self.width_px * self.height_px
    }

    /// Frames `indices` as `[B, CHANNELS, H, W]`.
    pub fn inputs(&self, indices: &[usize], device: &Device) -> Tensor<4> {
        let n = self.frame_len();
        let v: Vec<f32> = indices
            .iter()
            .flat_map(|&i| self.inputs[i * n..(i + 1) * n].iter().copied())
            .collect();
        Tensor::from_data(
            TensorData::new(v, [indices.len(), CHANNELS, self.height_px, self.width_px]),
            device,
        )
    }

    /// The labels of frames `indices`: pixels `[B, K, 2]` and visibility `[B, K]`.
    pub fn targets(&self, indices: &[usize], device: &Device) -> (Tensor<3>, Tensor<2>) {
        let px: Vec<f32> = indices
            .iter()
            .flat_map(|&i| self.targets[i].pixel.into_iter().flatten())
            .collect();
        let vis: Vec<f32> = indices
            .iter()
            .flat_map(|&i| self.targets[i].visible.map(|v| f32::from(u8::from(v))))
            .collect();
        (
            Tensor::from_data(TensorData::new(px, [indices.len(), KEYPOINTS, 2]), device),
            Tensor::from_data(TensorData::new(vis, [indices.len(), KEYPOINTS]), device),
        )
    }
}

/// An RGB-D frame as the detector's channels (channel-major): the one conversion of training and run
/// time.
pub fn input_channels(rgb: &[u8], depth_m: &[f32]) -> Vec<f32> {
    let n = depth_m.len();
    let mut out = vec![0.0f32; CHANNELS * n];
    for i in 0..n {
        for c in 0..3 {
            out[c * n + i] = f32::from(rgb[3 * i + c]) / 255.0;
        }
        let d = depth_m[i];
        if d.is_finite() {
            out[3 * n + i] = (d - DEPTH_OFFSET_M) / DEPTH_SCALE_M;
            out[4 * n + i] = 1.0;
        }
    }
    out
}

/// The manifest's name of the body-keypoint detector.
pub const BODY_MODEL: &str = "body_keypoints";

/// How well a detector finds the keypoints on a set of frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyMetrics {
    /// The training loss over the set (squared error in heat-map cells, visible keypoints).
    pub loss: f64,
    /// Mean pixel distance per keypoint over the frames that see it.
    pub pixel_error_mean: [f64; KEYPOINTS],
    pub frames: usize,
}

/// The detector's pixels for the frames of `set`, `batch` at a time: `[frame][keypoint] = [u, v]`.
pub fn predict(
    net: &BodyKeypointNet,
    set: &BodySet,
    batch: usize,
    device: &Device,
) -> Vec<[[f64; 2]; KEYPOINTS]> {
    let mut out = Vec::with_capacity(set.len());
    let indices: Vec<usize> = (0..set.len()).collect();
    for chunk in indices.chunks(batch.max(1)) {
        out.extend(net.pixels(set.inputs(chunk, device)));
    }
    out
}

/// The detector's metrics on `set`.
pub fn evaluate(
    net: &BodyKeypointNet,
    set: &BodySet,
    batch: usize,
    device: &Device,
) -> BodyMetrics {
    let predicted = predict(net, set, batch, device);
    let cell = net.cell_px as f64;
    let (mut squared, mut seen) = (0.0, 0usize);
    let mut error = [0.0; KEYPOINTS];
    let mut count = [0usize; KEYPOINTS];
    for (p, t) in predicted.iter().zip(&set.targets) {
        for k in 0..KEYPOINTS {
            if !t.visible[k] {
                continue;
            }
            let du = p[k][0] - f64::from(t.pixel[k][0]);
            let dv = p[k][1] - f64::from(t.pixel[k][1]);
            squared += (du * du + dv * dv) / (cell * cell);
            seen += 1;
            error[k] += du.hypot(dv);
            count[k] += 1;
        }
    }
    BodyMetrics {
        loss: squared / seen.max(1) as f64,
        pixel_error_mean: std::array::from_fn(|k| error[k] / count[k].max(1) as f64),
        frames: set.len(),
    }
}

/// The body-keypoint detector as `train::train_supervised` trains it.
#[derive(Debug)]
pub struct BodyTraining;

impl Supervised for BodyTraining {
    type Config = BodyKeypointConfig;
    type Model = BodyKeypointNet;
    type Set = BodySet;
    type Metrics = BodyMetrics;
    const METRIC_COLUMNS: &'static [&'static str] = &[
        "validation_loss",
        "xiphoid_px",
        "navel_px",
        "right_nipple_px",
        "left_nipple_px",
    ];

    fn init(config: &Self::Config, device: &Device) -> Self::Model {
        config.init(device)
    }

    fn len(set: &Self::Set) -> usize {
        set.len()
    }

    fn check(config: &Self::Config, set: &Self::Set) -> Result<(), PolicyError> {
        if (set.width_px, set.height_px) == (config.width_px, config.height_px) {
            Ok(())
        } else {
            Err(PolicyError::Data(format!(
                "frames of {} x {} px for a detector of {} x {} px",
                set.width_px, set.height_px, config.width_px, config.height_px
            )))
        }
    }

    fn loss(model: &Self::Model, set: &Self::Set, batch: &[usize], device: &Device) -> Tensor<1> {
        let (target, visible) = set.targets(batch, device);
        loss(
            model.forward(set.inputs(batch, device)),
            target,
            visible,
            model.cell_px as f32,
        )
    }

    fn evaluate(
        model: &Self::Model,
        set: &Self::Set,
        batch: usize,
        device: &Device,
    ) -> Self::Metrics {
        evaluate(model, set, batch, device)
    }

    fn validation_loss(metrics: &Self::Metrics) -> f64 {
        metrics.loss
    }

    fn metric_row(m: &Self::Metrics) -> Vec<f64> {
        let mut row = vec![m.loss];
        row.extend(m.pixel_error_mean);
        row
    }

    fn data_hash(train: &Self::Set, validation: &Self::Set) -> u64 {
        let bytes = |s: &BodySet| {
            let mut b: Vec<u8> = s.inputs.iter().flat_map(|x| x.to_le_bytes()).collect();
            b.extend(serde_json::to_vec(&s.targets).unwrap_or_default());
            b
        };
        crate::manifest::fingerprint(&[&bytes(train), &bytes(validation)])
    }
}

/// Loads the detector's weights through their manifest: the model, its configuration, the manifest.
pub fn load_body_detector(
    weights: &std::path::Path,
    device: &Device,
) -> Result<
    (
        BodyKeypointNet,
        BodyKeypointConfig,
        crate::manifest::Manifest,
    ),
    PolicyError,
> {
    crate::train::load_supervised::<BodyTraining>(weights, BODY_MODEL, device)
}

/// The detector at run time: the network and its device.
#[derive(Debug)]
pub struct BodyDetector {
    net: BodyKeypointNet,
    width_px: usize,
    height_px: usize,
    device: Device,
}

impl BodyDetector {
    pub fn new(net: BodyKeypointNet, config: &BodyKeypointConfig, device: Device) -> Self {
        Self {
            net: net.valid(),
            width_px: config.width_px,
            height_px: config.height_px,
            device,
        }
    }

    /// The detector of `weights`, read through its manifest (errors name the file).
    pub fn load(weights: &std::path::Path) -> Result<Self, PolicyError> {
        let device = Device::flex();
        let (net, config, _) = load_body_detector(weights, &device)?;
        Ok(Self::new(net, &config, device))
    }

    /// The shipped detector (`policies/weights/body_keypoints.bpk`).
    pub fn shipped() -> Result<Self, PolicyError> {
        Self::load(&crate::weights::path(BODY_MODEL))
    }

    /// The keypoints' pixels (u, v; in the order of [`KEYPOINTS`]) on an overhead RGB-D frame of the
    /// detector's size (`rgb` row-major, `depth_m` NaN where invalid).
    pub fn detect(
        &self,
        rgb: &[u8],
        depth_m: &[f32],
        width_px: usize,
        height_px: usize,
    ) -> Result<[[f64; 2]; KEYPOINTS], PolicyError> {
        if (width_px, height_px) != (self.width_px, self.height_px)
            || depth_m.len() != width_px * height_px
            || rgb.len() != 3 * width_px * height_px
        {
            return Err(PolicyError::Data(format!(
                "a {width_px} x {height_px} frame ({} colour and {} depth values) for a detector of {} x {} px",
                rgb.len(),
                depth_m.len(),
                self.width_px,
                self.height_px
            )));
        }
        let x = Tensor::from_data(
            TensorData::new(
                input_channels(rgb, depth_m),
                [1, CHANNELS, height_px, width_px],
            ),
            &self.device,
        );
        Ok(self.net.pixels(x).pop().expect("one frame in, one out"))
    }
}
