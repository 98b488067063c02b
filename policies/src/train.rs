//! Training the landmark encoder: AdamW over shuffled mini-batches, validation after every epoch, the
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
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub validation: EncoderMetrics,
    pub seconds: f64,
}

/// Where a run stands: what a resumed run checks and continues from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState {
    config: serde_json::Value,
    settings: TrainSettings,
    data_hash: String,
    log: Vec<EpochLog>,
    best_epoch: Option<usize>,
}

/// What a finished run gives.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub best_epoch: usize,
    pub best: EncoderMetrics,
    pub log: Vec<EpochLog>,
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

/// Trains an encoder of `config` on `train`, validating on `validation` after every epoch, in `dir`
/// (created if needed). A checkpoint there from the same configuration, settings and data is resumed;
/// one from anything else is an error, so no run silently mixes two.
pub fn train_encoder(
    config: &LandmarkEncoderConfig,
    train: &LandmarkSet,
    validation: &LandmarkSet,
    settings: &TrainSettings,
    dir: &Path,
    mut progress: impl FnMut(Progress),
) -> Result<Outcome, PolicyError> {
    if train.is_empty() || validation.is_empty() {
        return Err(PolicyError::Data(format!(
            "{} training and {} validation frames: both sets need frames",
            train.len(),
            validation.len()
        )));
    }
    if train.input_px != config.input_px || validation.input_px != config.input_px {
        return Err(PolicyError::Data(format!(
            "frames of {} / {} px for an encoder of {} px",
            train.input_px, validation.input_px, config.input_px
        )));
    }
    let files = RunFiles {
        dir: dir.to_path_buf(),
    };
    std::fs::create_dir_all(dir).map_err(|e| file_error(dir)(e.to_string()))?;
    let config_json = serde_json::to_value(config).map_err(|e| file_error(dir)(e.to_string()))?;
    let data_hash = format!("{:016x}", data_hash(train, validation));
    // Flex draws every initialisation from one process-wide stream: seeding it and materialising
    // the parameters under one lock keeps a run's start its own when runs share a process (tests).
    let init = INIT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let device = crate::cpu(settings.seed);
    let train_device = device.clone().autodiff();
    let optimiser_config = AdamWConfig::new().with_weight_decay(settings.weight_decay as f32);
    let (mut model, mut optimiser, mut state) = if files.state().exists() {
        let state: RunState = read_json(&files.state())?;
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
        let model = config
            .init(&train_device)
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
        (config.init(&train_device), optimiser_config.init(), state)
    };
    // Parameters initialise on first use: one forward pass makes them, still under the lock.
    let _ = model.forward(train.images(&[0], &train_device));
    drop(init);
    state.settings = settings.clone();
    let started = Instant::now();
    let first_epoch = state.log.len();
    let batches = train.len().div_ceil(settings.batch.max(1));
    for epoch in first_epoch..settings.epochs {
        let epoch_started = Instant::now();
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            settings.seed ^ (epoch as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        ));
        let mut loss_sum = 0.0;
        for (b, chunk) in order.chunks(settings.batch.max(1)).enumerate() {
            let (_, heads) = model.forward(train.images(chunk, &train_device));
            let l = loss(heads, train.targets(chunk, &train_device));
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
        let validation_metrics = evaluate(&model.valid(), validation, settings.batch, &device);
        state.log.push(EpochLog {
            epoch,
            train_loss: loss_sum / train.len() as f64,
            validation: validation_metrics,
            seconds: epoch_started.elapsed().as_secs_f64(),
        });
        let best_loss = state
            .best_epoch
            .map_or(f64::INFINITY, |e| state.log[e].validation.loss);
        if validation_metrics.loss < best_loss {
            state.best_epoch = Some(epoch);
            save_module(&model, &files.best())?;
        }
        // The checkpoint: model and optimiser first, the state that points at them last.
        save_module(&model, &files.model())?;
        optimiser
            .save(files.optimiser())
            .map_err(|e| file_error(&files.optimiser())(e.to_string()))?;
        write_json(&files.state(), &state)?;
        write_log(&files.log_csv(), &state.log)?;
    }
    let best_epoch = state
        .best_epoch
        .ok_or_else(|| PolicyError::Data("no epoch ran (epochs = 0)".into()))?;
    Ok(Outcome {
        best_epoch,
        best: state.log[best_epoch].validation,
        epochs_run_now: state.log.len() - first_epoch,
        seconds: started.elapsed().as_secs_f64(),
        log: state.log,
        weights: files.best(),
    })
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

fn write_log(path: &Path, log: &[EpochLog]) -> Result<(), PolicyError> {
    write_csv(
        path,
        [
            "epoch",
            "train_loss",
            "validation_loss",
            "presence_accuracy",
            "lateral_error_mean",
            "lateral_error_p95",
            "depth_error_mean",
            "bifurcation_f1",
            "seconds",
        ],
        log.iter().map(|e| {
            let v = &e.validation;
            [
                e.epoch as f64,
                e.train_loss,
                v.loss,
                v.presence_accuracy,
                v.lateral_error_mean,
                v.lateral_error_p95,
                v.depth_error_mean,
                v.bifurcation_f1,
                e.seconds,
            ]
        }),
    )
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
    let manifest_path = crate::manifest::Manifest::path_for(weights);
    let manifest = crate::manifest::Manifest::load(&manifest_path)?;
    let config: LandmarkEncoderConfig = manifest.config_of(ENCODER_MODEL, &manifest_path)?;
    // The initial values are overwritten, but drawing them must not cut into a training run's stream.
    let _init = INIT.lock().unwrap_or_else(|e| e.into_inner());
    let model = config
        .init(device)
        .try_load_file(weights)
        .map_err(|e| PolicyError::Weights {
            path: weights.to_path_buf(),
            reason: e.to_string(),
        })?;
    Ok((model, config, manifest))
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
