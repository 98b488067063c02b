//! The liver perception: the abdominal paper's three models as one network with three heads on a
//! shared backbone (CPU time is the scarce resource here, and one pass per frame serves all three):
//! the standard-plane classifier (9 classes, 0 = not a standard plane), the intercostal classifier
//! (the probe lies in an intercostal space) and the organ segmentation into [`SEG_CLASSES`] classes of
//! what our anatomy has. Input: the curvilinear B-mode frame downsampled to `input_px` square.
//!
//! The backbone is four stride-2 convolution stages with group norm; the two classifiers read a
//! pooled feature vector of the last stage (also the SAC state's ultrasound features); the
//! segmentation is a small U-Net decoder (upsample the third stage, join the second, convolve,
//! upsample, join the first, convolve to the classes) at half the input's side. Labels come from the
//! frame truth at training time only; at run time [`LiverPerception`] reads the image alone.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d, Relu};
use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, log_softmax, sigmoid, softmax};
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::scores::Confusion;
use crate::train::Supervised;

/// Standard-plane classes: 0 (not a standard plane) and planes 1-8.
pub const PLANE_CLASSES: usize = 9;

/// Segmentation classes (the paper segments 16 organs; these are the ones our anatomy has). Which
/// tissue labels fall in each is the data's business (`sono_scan::liver_frames::seg_class`).
pub const SEG_CLASSES: usize = 12;
/// The liver's segmentation class.
pub const LIVER_CLASS: u8 = 1;
pub const SEG_NAMES: [&str; SEG_CLASSES] = [
    "background",
    "liver",
    "portal_vein",
    "hepatic_vein",
    "ivc",
    "aorta",
    "gallbladder",
    "kidney",
    "rib",
    "rib_shadow",
    "diaphragm",
    "lung",
];

/// The manifest's name of the liver perception.
pub const LIVER_MODEL: &str = "liver_perception";

#[derive(Config, Debug)]
pub struct LiverNetConfig {
    #[config(default = 64)]
    pub input_px: usize,
    /// Channels of the first stage; each further stage doubles them (four stages).
    #[config(default = 16)]
    pub base_channels: usize,
    #[config(default = 24)]
    pub decoder_channels: usize,
    #[config(default = 4)]
    pub groups: usize,
    #[config(default = 128)]
    pub feature_dim: usize,
}

/// The backbone's stride-2 stages.
const STAGES: usize = 4;

impl LiverNetConfig {
    /// Side of the segmentation's map (half the input's).
    pub fn seg_side(&self) -> usize {
        self.input_px / 2
    }

    pub fn init(&self, device: &Device) -> LiverNet {
        let conv = |c_in: usize, c_out: usize, stride: usize| {
            Conv2dConfig::new([c_in, c_out], [3, 3])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let channels = |s: usize| self.base_channels << s;
        let mut convs = Vec::with_capacity(STAGES);
        let mut norms = Vec::with_capacity(STAGES);
        let mut c_in = 1;
        for s in 0..STAGES {
            convs.push(conv(c_in, channels(s), 2));
            norms.push(GroupNormConfig::new(self.groups, channels(s)).init(device));
            c_in = channels(s);
        }
        let last_side = (self.input_px >> STAGES).max(1);
        LiverNet {
            convs,
            norms,
            project: LinearConfig::new(
                channels(STAGES - 1) * last_side * last_side,
                self.feature_dim,
            )
            .init(device),
            plane: LinearConfig::new(self.feature_dim, PLANE_CLASSES).init(device),
            intercostal: LinearConfig::new(self.feature_dim, 1).init(device),
            up: conv(channels(2) + channels(1), self.decoder_channels, 1),
            up_norm: GroupNormConfig::new(self.groups, self.decoder_channels).init(device),
            seg: conv(self.decoder_channels + channels(0), SEG_CLASSES, 1),
            act: Relu::new(),
        }
    }
}

#[derive(Module, Debug)]
pub struct LiverNet {
    convs: Vec<Conv2d>,
    norms: Vec<GroupNorm>,
    project: Linear,
    plane: Linear,
    intercostal: Linear,
    up: Conv2d,
    up_norm: GroupNorm,
    seg: Conv2d,
    act: Relu,
}

/// The heads of a batch: plane logits `[B, 9]`, intercostal logit `[B, 1]`, segmentation logits
/// `[B, SEG_CLASSES, S, S]` (S = the config's `seg_side`), and the features `[B, F]`.
#[derive(Debug, Clone)]
pub struct LiverHeads {
    pub plane: Tensor<2>,
    pub intercostal: Tensor<2>,
    pub seg: Tensor<4>,
    pub features: Tensor<2>,
}

/// Doubles a map's side by repeating each cell (nearest upsampling).
fn upsample2(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h, 1, w, 1])
        .expand([b, c, h, 2, w, 2])
        .reshape([b, c, 2 * h, 2 * w])
}

impl LiverNet {
    pub fn params(&self) -> usize {
        self.num_params()
    }

    pub fn forward(&self, images: Tensor<4>) -> LiverHeads {
        let mut x = images;
        let mut stages = Vec::with_capacity(STAGES);
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = self.act.forward(norm.forward(conv.forward(x)));
            stages.push(x.clone());
        }
        let [b, c, h, w] = x.dims();
        let features = self
            .act
            .forward(self.project.forward(x.reshape([b, c * h * w])));
        let joined = Tensor::cat(vec![upsample2(stages[2].clone()), stages[1].clone()], 1);
        let decoded = self
            .act
            .forward(self.up_norm.forward(self.up.forward(joined)));
        let seg = self
            .seg
            .forward(Tensor::cat(vec![upsample2(decoded), stages[0].clone()], 1));
        LiverHeads {
            plane: self.plane.forward(features.clone()),
            intercostal: self.intercostal.forward(features.clone()),
            seg,
            features,
        }
    }
}

/// One frame's labels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiverTarget {
    pub plane: u8,
    pub intercostal: bool,
}

/// The loss of a batch: cross-entropy of the plane, binary cross-entropy of the intercostal flag
/// (`[B, 1]` as 0/1), per-pixel cross-entropy of the segmentation (`[B, S, S]` classes), summed with
/// weights 1, 1, 1.
pub fn loss(
    heads: &LiverHeads,
    plane: Tensor<1, Int>,
    intercostal: Tensor<2>,
    seg: Tensor<3, Int>,
) -> Tensor<1> {
    let [b, _] = heads.plane.dims();
    let plane_ce = -log_softmax(heads.plane.clone(), 1)
        .gather(1, plane.reshape([b, 1]))
        .mean();
    let logit = heads.intercostal.clone();
    // -[y log s(x) + (1 - y) log(1 - s(x))] = (1 - y) x - log s(x).
    let ic_bce = ((intercostal.neg() + 1.0) * logit.clone() - log_sigmoid(logit)).mean();
    let [_, _, sh, sw] = heads.seg.dims();
    let seg_ce = -log_softmax(heads.seg.clone(), 1)
        .gather(1, seg.reshape([b, 1, sh, sw]))
        .mean();
    plane_ce + ic_bce + seg_ce
}

/// Frames as the network's input, with their labels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LiverSet {
    pub input_px: usize,
    pub seg_side: usize,
    /// `len() x input_px x input_px` grey levels, frame after frame.
    pub images: Vec<u8>,
    /// `len() x seg_side x seg_side` segmentation classes, frame after frame.
    pub seg: Vec<u8>,
    pub targets: Vec<LiverTarget>,
}

#[derive(Serialize, Deserialize)]
struct SetHeader {
    input_px: usize,
    seg_side: usize,
    targets: Vec<LiverTarget>,
}

impl LiverSet {
    pub fn new(input_px: usize, seg_side: usize) -> Self {
        Self {
            input_px,
            seg_side,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.targets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Adds a `width x height` frame (grey `pixels`, segmentation classes `classes` per pixel) with
    /// its plane class and intercostal flag; the image is downsampled by area, the classes by the
    /// nearest sample.
    pub fn push(
        &mut self,
        pixels: &[u8],
        classes: &[u8],
        width: usize,
        height: usize,
        target: LiverTarget,
    ) {
        self.images.extend(crate::encoder::downsample(
            pixels,
            width,
            height,
            self.input_px,
        ));
        let s = self.seg_side;
        self.seg.extend((0..s * s).map(|i| {
            let (v, u) = (i / s, i % s);
            classes[(2 * v + 1) * height / (2 * s) * width + (2 * u + 1) * width / (2 * s)]
        }));
        self.targets.push(target);
    }

    /// The images of frames `indices` as `[B, 1, P, P]` grey levels over 255.
    pub fn images(&self, indices: &[usize], device: &Device) -> Tensor<4> {
        crate::encoder::image_batch(&self.images, self.input_px, indices, device)
    }

    /// The segmentation classes of frame `i` (`seg_side` squared, row-major).
    pub fn seg_of(&self, i: usize) -> &[u8] {
        let s2 = self.seg_side * self.seg_side;
        &self.seg[i * s2..(i + 1) * s2]
    }

    /// The labels of frames `indices`: plane classes `[B]`, intercostal flags `[B, 1]`, segmentation
    /// classes `[B, S, S]`.
    pub fn labels(
        &self,
        indices: &[usize],
        device: &Device,
    ) -> (Tensor<1, Int>, Tensor<2>, Tensor<3, Int>) {
        let b = indices.len();
        let plane: Vec<i64> = indices
            .iter()
            .map(|&i| i64::from(self.targets[i].plane))
            .collect();
        let ic: Vec<f32> = indices
            .iter()
            .map(|&i| f32::from(u8::from(self.targets[i].intercostal)))
            .collect();
        let seg: Vec<i64> = indices
            .iter()
            .flat_map(|&i| self.seg_of(i).iter().map(|&c| i64::from(c)))
            .collect();
        let s = self.seg_side;
        (
            Tensor::from_data(TensorData::new(plane, [b]), device),
            Tensor::from_data(TensorData::new(ic, [b, 1]), device),
            Tensor::from_data(TensorData::new(seg, [b, s, s]), device),
        )
    }

    /// Writes the set to `path` (labels as a JSON header line, then the images' and the
    /// segmentation's bytes), whole or not at all.
    pub fn save(&self, path: &std::path::Path) -> Result<(), PolicyError> {
        let header = SetHeader {
            input_px: self.input_px,
            seg_side: self.seg_side,
            targets: self.targets.clone(),
        };
        crate::checkpoint::write_blob(path, &header, &[&self.images, &self.seg])
    }

    /// Reads a set [`LiverSet::save`] wrote, checking that its images and maps are all there.
    pub fn load(path: &std::path::Path) -> Result<Self, PolicyError> {
        let (header, mut bytes): (SetHeader, _) = crate::checkpoint::read_blob(path)?;
        let n = header.targets.len();
        let image_bytes = n * header.input_px * header.input_px;
        if bytes.len() != image_bytes + n * header.seg_side * header.seg_side {
            return Err(crate::checkpoint::file_error(path)(format!(
                "{} bytes after the header for {n} frames of {} px with {} px maps",
                bytes.len(),
                header.input_px,
                header.seg_side
            )));
        }
        let seg = bytes.split_off(image_bytes);
        Ok(Self {
            input_px: header.input_px,
            seg_side: header.seg_side,
            images: bytes,
            seg,
            targets: header.targets,
        })
    }
}

/// What the network reads in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LiverReading {
    /// Probability of each plane class (0 = not a standard plane).
    pub plane_probabilities: [f64; PLANE_CLASSES],
    pub intercostal_probability: f64,
    /// The most likely segmentation class per cell, `seg_side` squared, row-major.
    pub seg: Vec<u8>,
    pub seg_side: usize,
    /// The pooled features (the SAC state's ultrasound part).
    pub features: Vec<f32>,
}

impl LiverReading {
    /// The most likely plane class.
    pub fn plane(&self) -> u8 {
        argmax(&self.plane_probabilities) as u8
    }

    pub fn intercostal(&self) -> bool {
        self.intercostal_probability > 0.5
    }

    /// The segmentation class at pixel `k` of the `width x height` frame that was read (the map's cell
    /// over it).
    pub fn class_at(&self, k: usize, width: usize, height: usize) -> u8 {
        let side = self.seg_side;
        let (u, v) = (k % width.max(1), k / width.max(1));
        let cell = (v * side / height.max(1)).min(side - 1) * side
            + (u * side / width.max(1)).min(side - 1);
        self.seg[cell]
    }

    /// The share of the map in each segmentation class.
    pub fn seg_shares(&self) -> [f64; SEG_CLASSES] {
        let mut share = [0.0; SEG_CLASSES];
        for &c in &self.seg {
            share[c as usize] += 1.0;
        }
        share.map(|n| n / self.seg.len().max(1) as f64)
    }
}

fn argmax(v: &[f64]) -> usize {
    v.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i)
}

/// Reads a batch's heads, frame by frame.
pub fn read_heads(heads: LiverHeads) -> Vec<LiverReading> {
    let [b, _, s, _] = heads.seg.dims();
    let plane = crate::floats(softmax(heads.plane, 1));
    let ic = crate::floats(sigmoid(heads.intercostal));
    let features = crate::floats(heads.features);
    let f = features.len() / b.max(1);
    let seg = heads
        .seg
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("argmax gives integers");
    (0..b)
        .map(|i| LiverReading {
            plane_probabilities: std::array::from_fn(|c| f64::from(plane[i * PLANE_CLASSES + c])),
            intercostal_probability: f64::from(ic[i]),
            seg: seg[i * s * s..(i + 1) * s * s]
                .iter()
                .map(|&c| c as u8)
                .collect(),
            seg_side: s,
            features: features[i * f..(i + 1) * f].to_vec(),
        })
        .collect()
}

/// The network's readings of the frames of `set`, `batch` at a time, with the mean loss.
pub fn predict(
    net: &LiverNet,
    set: &LiverSet,
    batch: usize,
    device: &Device,
) -> (Vec<LiverReading>, f64) {
    let mut out = Vec::with_capacity(set.len());
    let mut loss_sum = 0.0;
    let all: Vec<usize> = (0..set.len()).collect();
    for chunk in all.chunks(batch.max(1)) {
        let heads = net.forward(set.images(chunk, device));
        let (plane, ic, seg) = set.labels(chunk, device);
        let l = loss(&heads, plane, ic, seg).into_scalar::<f32>();
        loss_sum += f64::from(l) * chunk.len() as f64;
        out.extend(read_heads(heads));
    }
    (out, loss_sum / set.len().max(1) as f64)
}

/// The three confusion matrices of readings against their set's labels (frames `range`): planes,
/// intercostal (0 = no, 1 = yes), segmentation cells.
pub fn confusions(
    readings: &[LiverReading],
    set: &LiverSet,
    range: std::ops::Range<usize>,
) -> [Confusion; 3] {
    let mut plane = Confusion::new(PLANE_CLASSES);
    let mut ic = Confusion::new(2);
    let mut seg = Confusion::new(SEG_CLASSES);
    for i in range {
        let (r, t) = (&readings[i], &set.targets[i]);
        plane.add(usize::from(t.plane), usize::from(r.plane()));
        ic.add(usize::from(t.intercostal), usize::from(r.intercostal()));
        for (&truth, &p) in set.seg_of(i).iter().zip(&r.seg) {
            seg.add(usize::from(truth), usize::from(p));
        }
    }
    [plane, ic, seg]
}

/// How well the network reads a set (training's validation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiverMetrics {
    pub loss: f64,
    pub plane_accuracy: f64,
    pub plane_macro_f1: f64,
    pub intercostal_accuracy: f64,
    /// Segmentation pixel accuracy (aAcc) and mean IoU.
    pub seg_aacc: f64,
    pub seg_miou: f64,
    pub frames: usize,
}

pub fn evaluate(net: &LiverNet, set: &LiverSet, batch: usize, device: &Device) -> LiverMetrics {
    let (readings, loss) = predict(net, set, batch, device);
    let [plane, ic, seg] = confusions(&readings, set, 0..set.len());
    LiverMetrics {
        loss,
        plane_accuracy: plane.accuracy(),
        plane_macro_f1: plane.macro_f1(),
        intercostal_accuracy: ic.accuracy(),
        seg_aacc: seg.accuracy(),
        seg_miou: seg.miou(),
        frames: set.len(),
    }
}

/// The liver perception as `train::train_supervised` trains it.
#[derive(Debug)]
pub struct LiverTraining;

impl Supervised for LiverTraining {
    type Config = LiverNetConfig;
    type Model = LiverNet;
    type Set = LiverSet;
    type Metrics = LiverMetrics;
    const METRIC_COLUMNS: &'static [&'static str] = &[
        "validation_loss",
        "plane_accuracy",
        "plane_macro_f1",
        "intercostal_accuracy",
        "seg_aacc",
        "seg_miou",
    ];

    fn init(config: &Self::Config, device: &Device) -> Self::Model {
        config.init(device)
    }

    fn len(set: &Self::Set) -> usize {
        set.len()
    }

    fn check(config: &Self::Config, set: &Self::Set) -> Result<(), PolicyError> {
        if (set.input_px, set.seg_side) == (config.input_px, config.seg_side()) {
            Ok(())
        } else {
            Err(PolicyError::Data(format!(
                "frames of {} px with {} px maps for a network of {} px with {} px maps",
                set.input_px,
                set.seg_side,
                config.input_px,
                config.seg_side()
            )))
        }
    }

    fn loss(model: &Self::Model, set: &Self::Set, batch: &[usize], device: &Device) -> Tensor<1> {
        let (plane, ic, seg) = set.labels(batch, device);
        loss(&model.forward(set.images(batch, device)), plane, ic, seg)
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
        vec![
            m.loss,
            m.plane_accuracy,
            m.plane_macro_f1,
            m.intercostal_accuracy,
            m.seg_aacc,
            m.seg_miou,
        ]
    }

    fn data_hash(train: &Self::Set, validation: &Self::Set) -> u64 {
        let labels = |s: &LiverSet| serde_json::to_vec(&s.targets).unwrap_or_default();
        crate::manifest::fingerprint(&[
            &train.images,
            &train.seg,
            &labels(train),
            &validation.images,
            &validation.seg,
            &labels(validation),
        ])
    }
}

/// Loads the liver perception's weights through their manifest.
pub fn load_liver_net(
    weights: &std::path::Path,
    device: &Device,
) -> Result<(LiverNet, LiverNetConfig, crate::manifest::Manifest), PolicyError> {
    crate::train::load_supervised::<LiverTraining>(weights, LIVER_MODEL, device)
}

/// The liver perception at run time.
#[derive(Debug)]
pub struct LiverPerception {
    net: LiverNet,
    input_px: usize,
    feature_dim: usize,
    device: Device,
}

impl LiverPerception {
    pub fn new(net: LiverNet, config: &LiverNetConfig, device: Device) -> Self {
        Self {
            net: net.valid(),
            input_px: config.input_px,
            feature_dim: config.feature_dim,
            device,
        }
    }

    /// The size of a reading's feature vector.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The perception of `weights`, read through its manifest (errors name the file).
    pub fn load(weights: &std::path::Path) -> Result<Self, PolicyError> {
        let device = Device::flex();
        let (net, config, _) = load_liver_net(weights, &device)?;
        Ok(Self::new(net, &config, device))
    }

    /// The shipped perception (`policies/weights/liver_perception.bpk`).
    pub fn shipped() -> Result<Self, PolicyError> {
        Self::load(&crate::weights::path(LIVER_MODEL))
    }

    /// What the network reads in one `width x height` grey frame.
    pub fn read(&self, pixels: &[u8], width: usize, height: usize) -> LiverReading {
        let small = crate::encoder::downsample(pixels, width, height, self.input_px);
        read_heads(self.net.forward(crate::encoder::image_tensor(
            &[&small],
            self.input_px,
            &self.device,
        )))
        .pop()
        .expect("one frame in, one out")
    }
}
