//! Supervised training (the landmark encoder, the body-keypoint detector): AdamW over shuffled mini-batches, validation after every epoch, the
//! best epoch's weights kept. Deterministic for a seed (initialisation from the seeded device, each
//! epoch's order from the seed and the epoch), and resumable: after every epoch the model, the
//! optimiser and the log are checkpointed, and a run started again on the same data and settings goes
//! on from there.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::checkpoint::{RunFiles, file_error, read_json, save_module, write_csv, write_json};
use crate::encoder::{
    EncoderMetrics, LandmarkEncoder, LandmarkEncoderConfig, LandmarkSet, evaluate, loss,
};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSettings {
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub seed: u64,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            epochs: 12,
            batch: 64,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            seed: 0,
        }
    }
}

/// One epoch's line of the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochLog<M> {
    pub epoch: usize,
    pub train_loss: f64,
    pub validation: M,
    pub seconds: f64,
}

/// Where a run stands: what a resumed run checks and continues from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState<M> {
    config: serde_json::Value,
    settings: TrainSettings,
    data_hash: String,
    log: Vec<EpochLog<M>>,
    best_epoch: Option<usize>,
}

/// What a finished run gives.
#[derive(Clone, Debug)]
pub struct Outcome<M> {
    pub best_epoch: usize,
    pub best: M,
    pub log: Vec<EpochLog<M>>,
    /// Epochs this call ran (the rest came from the checkpoint).
    pub epochs_run_now: usize,
    pub seconds: f64,
    pub weights: PathBuf,
}

/// Progress inside an epoch.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    pub epoch: usize,
    pub epochs: usize,
    pub batch: usize,
    pub batches: usize,
    pub loss: f64,
}

/// A model [`train_supervised`] trains: frames with labels, a loss per mini-batch, metrics on a
/// validation set whose loss picks the best epoch.
pub trait Supervised {
    type Config: Serialize;
    type Model: Module + Clone;
    type Set;
    type Metrics: Clone + Serialize + DeserializeOwned;
    /// The log's columns after `epoch` and `train_loss` (and before `seconds`).
    const METRIC_COLUMNS: &'static [&'static str];

    fn init(config: &Self::Config, device: &Device) -> Self::Model;
    fn len(set: &Self::Set) -> usize;
    /// Whether `set` is what a model of `config` takes (an error saying why not).
    fn check(config: &Self::Config, set: &Self::Set) -> Result<(), PolicyError>;
    /// The mean loss over the frames `batch` of `set`.
    fn loss(model: &Self::Model, set: &Self::Set, batch: &[usize], device: &Device) -> Tensor<1>;
    fn evaluate(
        model: &Self::Model,
        set: &Self::Set,
        batch: usize,
        device: &Device,
    ) -> Self::Metrics;
    fn validation_loss(metrics: &Self::Metrics) -> f64;
    /// The values of [`Supervised::METRIC_COLUMNS`].
    fn metric_row(metrics: &Self::Metrics) -> Vec<f64>;
    /// The fingerprint of a training and a validation set.
    fn data_hash(train: &Self::Set, validation: &Self::Set) -> u64;
}

/// Trains a model of `config` on `train`, validating on `validation` after every epoch, in `dir`
/// (created if needed). A checkpoint there from the same configuration, settings and data is resumed;
/// one from anything else is an error, so no run silently mixes two.
pub fn train_supervised<T: Supervised>(
    config: &T::Config,
    train: &T::Set,
    validation: &T::Set,
    settings: &TrainSettings,
    dir: &Path,
    mut progress: impl FnMut(Progress),
) -> Result<Outcome<T::Metrics>, PolicyError> {
    if T::len(train) == 0 || T::len(validation) == 0 {
        return Err(PolicyError::Data(format!(
            "{} training and {} validation frames: both sets need frames",
            T::len(train),
            T::len(validation)
        )));
    }
    T::check(config, train)?;
    T::check(config, validation)?;
    let files = RunFiles {
        dir: dir.to_path_buf(),
    };
    std::fs::create_dir_all(dir).map_err(|e| file_error(dir)(e.to_string()))?;
    let config_json = serde_json::to_value(config).map_err(|e| file_error(dir)(e.to_string()))?;
    let data_hash = format!("{:016x}", T::data_hash(train, validation));
    // Flex draws every initialisation from one process-wide stream: seeding it and materialising
    // the parameters under one lock keeps a run's start its own when runs share a process (tests).
    let init = init_lock();
    let device = crate::cpu(settings.seed);
    let train_device = device.clone().autodiff();
    let optimiser_config = AdamWConfig::new().with_weight_decay(settings.weight_decay as f32);
    let (mut model, mut optimiser, mut state) = if files.state().exists() {
        let state: RunState<T::Metrics> = read_json(&files.state())?;
        // More epochs continue a run; anything else makes it another run.
        let same_settings = TrainSettings {
            epochs: settings.epochs,
            ..state.settings.clone()
        } == *settings;
        if state.config != config_json || !same_settings || state.data_hash != data_hash {
            return Err(file_error(&files.state())(
                "a checkpoint of another run (configuration, settings or data differ): \
                 continue it with the same arguments, or start afresh in another directory"
                    .into(),
            ));
        }
        let model = T::init(config, &train_device)
            .try_load_file(files.model())
            .map_err(|e| file_error(&files.model())(e.to_string()))?;
        let optimiser: ModuleOptimizer = optimiser_config
            .init()
            .load(files.optimiser())
            .map_err(|e| file_error(&files.optimiser())(e.to_string()))?;
        (model, optimiser, state)
    } else {
        let state = RunState {
            config: config_json,
            settings: settings.clone(),
            data_hash,
            log: Vec::new(),
            best_epoch: None,
        };
        (
            T::init(config, &train_device),
            optimiser_config.init(),
            state,
        )
    };
    // Parameters initialise on first use: one forward pass makes them, still under the lock.
    let _ = T::loss(&model, train, &[0], &train_device);
    drop(init);
    state.settings = settings.clone();
    let started = Instant::now();
    let first_epoch = state.log.len();
    let n = T::len(train);
    let batches = n.div_ceil(settings.batch.max(1));
    for epoch in first_epoch..settings.epochs {
        let epoch_started = Instant::now();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            settings.seed ^ (epoch as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        ));
        let mut loss_sum = 0.0;
        for (b, chunk) in order.chunks(settings.batch.max(1)).enumerate() {
            let l = T::loss(&model, train, chunk, &train_device);
            let value = f64::from(l.clone().into_scalar::<f32>());
            loss_sum += value * chunk.len() as f64;
            let grads = GradientsParams::from_grads(l.backward(), &model);
            model = optimiser.step(settings.learning_rate, model, grads);
            progress(Progress {
                epoch,
                epochs: settings.epochs,
                batch: b + 1,
                batches,
                loss: value,
            });
        }
        let validation_metrics = T::evaluate(&model.valid(), validation, settings.batch, &device);
        let validation_loss = T::validation_loss(&validation_metrics);
        state.log.push(EpochLog {
            epoch,
            train_loss: loss_sum / n as f64,
            validation: validation_metrics,
            seconds: epoch_started.elapsed().as_secs_f64(),
        });
        let best_loss = state.best_epoch.map_or(f64::INFINITY, |e| {
            T::validation_loss(&state.log[e].validation)
        });
        if validation_loss < best_loss {
            state.best_epoch = Some(epoch);
            save_module(&model, &files.best())?;
        }
        // The checkpoint: model and optimiser first, the state that points at them last.
        save_module(&model, &files.model())?;
        optimiser
            .save(files.optimiser())
            .map_err(|e| file_error(&files.optimiser())(e.to_string()))?;
        write_json(&files.state(), &state)?;
        write_log::<T>(&files.log_csv(), &state.log)?;
    }
    let best_epoch = state
        .best_epoch
        .ok_or_else(|| PolicyError::Data("no epoch ran (epochs = 0)".into()))?;
    Ok(Outcome {
        best_epoch,
        best: state.log[best_epoch].validation.clone(),
        epochs_run_now: state.log.len() - first_epoch,
        seconds: started.elapsed().as_secs_f64(),
        log: state.log,
        weights: files.best(),
    })
}

fn write_log<T: Supervised>(path: &Path, log: &[EpochLog<T::Metrics>]) -> Result<(), PolicyError> {
    let mut header = vec!["epoch", "train_loss"];
    header.extend_from_slice(T::METRIC_COLUMNS);
    header.push("seconds");
    write_csv(
        path,
        &header,
        log.iter().map(|e| {
            let mut row = vec![e.epoch as f64, e.train_loss];
            row.extend(T::metric_row(&e.validation));
            row.push(e.seconds);
            row
        }),
    )
}

/// The landmark encoder as [`train_supervised`] trains it.
#[derive(Debug)]
pub struct EncoderTraining;

impl Supervised for EncoderTraining {
    type Config = LandmarkEncoderConfig;
    type Model = LandmarkEncoder;
    type Set = LandmarkSet;
    type Metrics = EncoderMetrics;
    const METRIC_COLUMNS: &'static [&'static str] = &[
        "validation_loss",
        "presence_accuracy",
        "lateral_error_mean",
        "lateral_error_p95",
        "depth_error_mean",
        "bifurcation_f1",
    ];

    fn init(config: &Self::Config, device: &Device) -> Self::Model {
        config.init(device)
    }

    fn len(set: &Self::Set) -> usize {
        set.len()
    }

    fn check(config: &Self::Config, set: &Self::Set) -> Result<(), PolicyError> {
        if set.input_px == config.input_px {
            Ok(())
        } else {
            Err(PolicyError::Data(format!(
                "frames of {} px for an encoder of {} px",
                set.input_px, config.input_px
            )))
        }
    }

    fn loss(model: &Self::Model, set: &Self::Set, batch: &[usize], device: &Device) -> Tensor<1> {
        let (_, heads) = model.forward(set.images(batch, device));
        loss(heads, set.targets(batch, device))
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

    fn metric_row(v: &Self::Metrics) -> Vec<f64> {
        vec![
            v.loss,
            v.presence_accuracy,
            v.lateral_error_mean,
            v.lateral_error_p95,
            v.depth_error_mean,
            v.bifurcation_f1,
        ]
    }

    fn data_hash(train: &Self::Set, validation: &Self::Set) -> u64 {
        data_hash(train, validation)
    }
}

/// Trains the landmark encoder ([`train_supervised`] with [`EncoderTraining`]).
pub fn train_encoder(
    config: &LandmarkEncoderConfig,
    train: &LandmarkSet,
    validation: &LandmarkSet,
    settings: &TrainSettings,
    dir: &Path,
    progress: impl FnMut(Progress),
) -> Result<Outcome<EncoderMetrics>, PolicyError> {
    train_supervised::<EncoderTraining>(config, train, validation, settings, dir, progress)
}

/// The fingerprint of a training and a validation set.
pub fn data_hash(train: &LandmarkSet, validation: &LandmarkSet) -> u64 {
    let labels = |s: &LandmarkSet| serde_json::to_vec(&s.targets).unwrap_or_default();
    crate::manifest::fingerprint(&[
        &train.images,
        &labels(train),
        &validation.images,
        &labels(validation),
    ])
}

/// Loads encoder weights through their manifest: the model, its configuration and the manifest.
pub fn load_encoder(
    weights: &Path,
    device: &Device,
) -> Result<
    (
        LandmarkEncoder,
        LandmarkEncoderConfig,
        crate::manifest::Manifest,
    ),
    PolicyError,
> {
    load_supervised::<EncoderTraining>(weights, ENCODER_MODEL, device)
}

/// Loads a [`Supervised`] model's weights through their manifest (which must name `model`): the
/// model, its configuration and the manifest.
pub fn load_supervised<T: Supervised>(
    weights: &Path,
    model: &str,
    device: &Device,
) -> Result<(T::Model, T::Config, crate::manifest::Manifest), PolicyError>
where
    T::Config: DeserializeOwned,
{
    let manifest_path = crate::manifest::Manifest::path_for(weights);
    let manifest = crate::manifest::Manifest::load(&manifest_path)?;
    let config: T::Config = manifest.config_of(model, &manifest_path)?;
    // The initial values are overwritten, but drawing them must not cut into a training run's stream.
    let _init = init_lock();
    let net = T::init(&config, device)
        .try_load_file(weights)
        .map_err(|e| PolicyError::Weights {
            path: weights.to_path_buf(),
            reason: e.to_string(),
        })?;
    Ok((net, config, manifest))
}

/// Held while a run seeds the backend's random stream and initialises its model.
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Takes [`INIT`] (a panicked holder left nothing half-done that matters: the lock only orders draws).
pub(crate) fn init_lock() -> std::sync::MutexGuard<'static, ()> {
    INIT.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The manifest's name of the landmark encoder.
pub const ENCODER_MODEL: &str = "landmark_encoder";
