//! Training a chunk model (UltraDP's denoiser or the BC baseline) on demonstration windows: AdamW
//! with a warm-up and cosine decay of the learning rate, an exponential moving average of the weights
//! (the EMA is what is validated and shipped, as Chi et al. do), validation every `eval_every` steps on
//! held-out episodes, the best validation weights kept.
//!
//! Validation is what the policy would do: the EMA model samples a chunk for each validation window
//! (seeded noise, DDIM for the denoiser) and the error is the mean squared difference to the expert's
//! actions over the executed part, in normalised units; the training loss on the same windows is
//! logged beside it.
//!
//! Deterministic for a seed (each step's batch and noise are drawn from the seed and the step) and
//! resumable: at every validation the model, its EMA, the optimiser and the log are checkpointed, and a
//! run started again on the same data and settings goes on from the last checkpoint.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::data::ChunkSet;
use super::model::{ChunkModelConfig, ChunkNet, Method};
use crate::PolicyError;
use crate::checkpoint::{RunFiles, file_error, read_json, save_module, write_csv, write_json};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChunkTrainSettings {
    pub steps: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub warmup_steps: usize,
    pub weight_decay: f64,
    /// The EMA's decay ramps up as `1 - (1 + step / 10)^-0.75` (Chi et al.'s schedule) to this.
    pub ema_max_decay: f64,
    pub eval_every: usize,
    /// Validation windows sampled (evenly spread over the validation episodes).
    pub validation_windows: usize,
    pub seed: u64,
}

impl Default for ChunkTrainSettings {
    fn default() -> Self {
        Self {
            steps: 12_000,
            batch: 64,
            learning_rate: 3e-4,
            warmup_steps: 300,
            weight_decay: 1e-6,
            ema_max_decay: 0.999,
            eval_every: 500,
            validation_windows: 256,
            seed: 0,
        }
    }
}

impl ChunkTrainSettings {
    fn learning_rate_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.learning_rate * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = (self.steps - self.warmup_steps).max(1) as f64;
        let done = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * done).cos())
    }

    fn ema_decay_at(&self, step: usize) -> f64 {
        (1.0 - (1.0 + step as f64 / 10.0).powf(-0.75)).clamp(0.0, self.ema_max_decay)
    }
}

/// One validation's line of the log.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    pub step: usize,
    /// Mean training loss since the previous line.
    pub train_loss: f64,
    /// The EMA model's training loss on the validation windows.
    pub validation_loss: f64,
    /// Mean squared error of the EMA model's sampled chunks against the expert's, executed part,
    /// normalised units.
    pub validation_action_mse: f64,
    pub seconds: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunState {
    config: ChunkModelConfig,
    settings: ChunkTrainSettings,
    data_hash: String,
    log: Vec<StepLog>,
    best: Option<usize>,
}

/// What a finished run gives.
#[derive(Clone, Debug)]
pub struct ChunkOutcome {
    pub best: StepLog,
    pub log: Vec<StepLog>,
    pub steps_run_now: usize,
    pub seconds: f64,
    pub weights: PathBuf,
    pub data_hash: String,
}

/// Trains the model `config` describes on `train`, validating on `validation`, in `dir`.
pub fn train_chunk_model(
    config: &ChunkModelConfig,
    train: &ChunkSet,
    validation: &ChunkSet,
    settings: &ChunkTrainSettings,
    dir: &Path,
    progress: impl FnMut(&StepLog),
) -> Result<ChunkOutcome, PolicyError> {
    config.check().map_err(PolicyError::Data)?;
    let device = crate::cpu(settings.seed);
    let init = crate::train::init_lock();
    match config.method {
        Method::Diffusion => {
            let model = config.unet().init(&device.clone().autodiff());
            run(
                model, init, config, train, validation, settings, dir, progress,
            )
        }
        Method::Bc => {
            let model = config.bc().init(&device.clone().autodiff());
            run(
                model, init, config, train, validation, settings, dir, progress,
            )
        }
    }
}

#[allow(clippy::too_many_arguments, reason = "the run's parts, passed once")]
fn run<M: ChunkNet>(
    fresh: M,
    init: std::sync::MutexGuard<'static, ()>,
    config: &ChunkModelConfig,
    train: &ChunkSet,
    validation: &ChunkSet,
    settings: &ChunkTrainSettings,
    dir: &Path,
    mut progress: impl FnMut(&StepLog),
) -> Result<ChunkOutcome, PolicyError> {
    let train_windows = train.windows();
    let validation_windows = spread(&validation.windows(), settings.validation_windows);
    if train_windows.is_empty() || validation_windows.is_empty() {
        return Err(PolicyError::Data(format!(
            "{} training and {} validation decisions: both sets need demonstrations",
            train_windows.len(),
            validation_windows.len()
        )));
    }
    let files = RunFiles {
        dir: dir.to_path_buf(),
    };
    std::fs::create_dir_all(dir).map_err(|e| file_error(dir)(e.to_string()))?;
    let data_hash = format!(
        "{:016x}",
        crate::manifest::fingerprint(&[
            &train.fingerprint().to_le_bytes(),
            &validation.fingerprint().to_le_bytes(),
        ])
    );
    let optimiser_config = AdamWConfig::new().with_weight_decay(settings.weight_decay as f32);
    // One forward pass materialises the lazily initialised parameters under the init lock.
    let device = crate::cpu(settings.seed);
    let train_device = device.clone().autodiff();
    let probe = train.batch(
        &train_windows[..1],
        config.shape,
        &config.normaliser,
        &config.inputs,
        &train_device,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let schedule = config.schedule();
    let _ = fresh.training_loss(probe.0, probe.1, &schedule, &mut rng);
    let (mut model, mut ema, mut optimiser, mut state) = if files.state().exists() {
        let state: RunState = read_json(&files.state())?;
        let same = ChunkTrainSettings {
            steps: settings.steps,
            ..state.settings.clone()
        } == *settings;
        if state.config != *config || !same || state.data_hash != data_hash {
            return Err(file_error(&files.state())(
                "a checkpoint of another run (configuration, settings or data differ): continue it \
                 with the same arguments, or start afresh in another directory"
                    .into(),
            ));
        }
        let model = fresh
            .clone()
            .try_load_file(files.model())
            .map_err(|e| file_error(&files.model())(e.to_string()))?;
        let ema = fresh
            .valid()
            .try_load_file(files.ema())
            .map_err(|e| file_error(&files.ema())(e.to_string()))?;
        let optimiser: ModuleOptimizer = optimiser_config
            .init()
            .load(files.optimiser())
            .map_err(|e| file_error(&files.optimiser())(e.to_string()))?;
        (model, ema, optimiser, state)
    } else {
        let state = RunState {
            config: config.clone(),
            settings: settings.clone(),
            data_hash: data_hash.clone(),
            log: Vec::new(),
            best: None,
        };
        let ema = fresh.valid();
        (fresh, ema, optimiser_config.init(), state)
    };
    drop(init);
    state.settings = settings.clone();
    let started = Instant::now();
    let first_step = state.log.last().map_or(0, |l| l.step);
    let mut since = Instant::now();
    let (mut loss_sum, mut loss_n) = (0.0, 0usize);
    for step in first_step..settings.steps {
        let mut rng = ChaCha8Rng::seed_from_u64(
            settings.seed ^ (step as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        let batch: Vec<(usize, usize)> = sample(
            &mut rng,
            train_windows.len(),
            settings.batch.min(train_windows.len()),
        )
        .iter()
        .map(|k| train_windows[k])
        .collect();
        let (cond, chunks) = train.batch(
            &batch,
            config.shape,
            &config.normaliser,
            &config.inputs,
            &train_device,
        );
        let loss = model.training_loss(cond, chunks, &schedule, &mut rng);
        let value = f64::from(loss.clone().into_scalar::<f32>());
        if !value.is_finite() {
            return Err(PolicyError::Data(format!(
                "the training loss is {value} at step {step}: lower the learning rate"
            )));
        }
        loss_sum += value;
        loss_n += 1;
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optimiser.step(settings.learning_rate_at(step), model, grads);
        ema = crate::average::blend(ema, &model, settings.ema_decay_at(step));
        let done = step + 1;
        if done.is_multiple_of(settings.eval_every) || done == settings.steps {
            let (validation_loss, validation_action_mse) = validate(
                &ema,
                config,
                validation,
                &validation_windows,
                &schedule,
                &device,
                settings.seed,
            );
            let line = StepLog {
                step: done,
                train_loss: loss_sum / loss_n.max(1) as f64,
                validation_loss,
                validation_action_mse,
                seconds: since.elapsed().as_secs_f64(),
            };
            (loss_sum, loss_n, since) = (0.0, 0, Instant::now());
            state.log.push(line);
            let best_mse = state
                .best
                .map_or(f64::INFINITY, |b| state.log[b].validation_action_mse);
            if validation_action_mse < best_mse {
                state.best = Some(state.log.len() - 1);
                save_module(&ema, &files.best())?;
            }
            save_module(&model, &files.model())?;
            save_module(&ema, &files.ema())?;
            optimiser
                .save(files.optimiser())
                .map_err(|e| file_error(&files.optimiser())(e.to_string()))?;
            write_json(&files.state(), &state)?;
            write_log(&files.log_csv(), &state.log)?;
            progress(&line);
        }
    }
    let best = state
        .best
        .map(|b| state.log[b])
        .ok_or_else(|| PolicyError::Data("no validation ran (steps = 0)".into()))?;
    Ok(ChunkOutcome {
        best,
        steps_run_now: settings.steps.saturating_sub(first_step),
        seconds: started.elapsed().as_secs_f64(),
        log: state.log,
        weights: files.best(),
        data_hash,
    })
}

/// `n` windows spread evenly over `all` (all of them if there are fewer).
fn spread(all: &[(usize, usize)], n: usize) -> Vec<(usize, usize)> {
    if all.len() <= n {
        return all.to_vec();
    }
    (0..n).map(|k| all[k * all.len() / n]).collect()
}

/// The validation loss and the sampled chunks' error of `model` on `windows`.
fn validate<M: ChunkNet>(
    model: &M,
    config: &ChunkModelConfig,
    set: &ChunkSet,
    windows: &[(usize, usize)],
    schedule: &crate::diffusion::Schedule,
    device: &Device,
    seed: u64,
) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005e_ed0f_7a1d);
    let (mut loss, mut mse, mut n) = (0.0, 0.0, 0usize);
    for part in windows.chunks(128) {
        let (cond, chunks) = set.batch(
            part,
            config.shape,
            &config.normaliser,
            &config.inputs,
            device,
        );
        loss += f64::from(
            model
                .training_loss(cond.clone(), chunks.clone(), schedule, &mut rng)
                .into_scalar::<f32>(),
        ) * part.len() as f64;
        let sampled = model.sample(cond, config, &mut rng, None);
        let executed = |t: Tensor<3>| t.narrow(2, 0, config.execute);
        let err = (executed(sampled) - executed(chunks))
            .powf_scalar(2.0)
            .mean();
        mse += f64::from(err.into_scalar::<f32>()) * part.len() as f64;
        n += part.len();
    }
    (loss / n as f64, mse / n as f64)
}

fn write_log(path: &Path, log: &[StepLog]) -> Result<(), PolicyError> {
    write_csv(
        path,
        &[
            "step",
            "train_loss",
            "validation_loss",
            "validation_action_mse",
            "seconds",
        ],
        log.iter().map(|l| {
            [
                l.step as f64,
                l.train_loss,
                l.validation_loss,
                l.validation_action_mse,
                l.seconds,
            ]
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ultradp::data::EpisodeChunks;
    use crate::ultradp::features::{ACTION_DIM, Inputs, STEP_FEATURES};

    /// Episodes whose action follows one feature: a model that learns anything learns that.
    fn set(episodes: usize, seed: u64) -> ChunkSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = ChunkSet::default();
        for e in 0..episodes {
            let mut ep = EpisodeChunks {
                name: format!("e{e}"),
                ..Default::default()
            };
            for _ in 0..20 {
                let x: f32 = rand::Rng::random_range(&mut rng, -1.0..1.0);
                let mut f = vec![0.0; STEP_FEATURES];
                f[0] = x;
                let mut a = [0.0; ACTION_DIM];
                a[0] = 1e-3 * x;
                a[3] = 1.0;
                a[7] = 1.0;
                a[9] = 5.0;
                ep.push(&f, &a);
            }
            out.episodes.push(ep);
        }
        out
    }

    #[test]
    fn the_denoiser_learns_to_predict_the_noise() {
        let train = set(8, 1);
        let validation = set(2, 2);
        let mut config = ChunkModelConfig::new(Method::Diffusion, Inputs::ALL, train.normaliser());
        config.shape.history = 1;
        config.shape.horizon = 4;
        config.execute = 2;
        config.channels = vec![16, 32];
        let settings = ChunkTrainSettings {
            steps: 1200,
            batch: 32,
            learning_rate: 3e-3,
            warmup_steps: 10,
            eval_every: 300,
            validation_windows: 40,
            ..ChunkTrainSettings::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let done =
            train_chunk_model(&config, &train, &validation, &settings, dir.path(), |_| {}).unwrap();
        // Predicting no noise at all scores 1 (the noise is standard normal): the trained denoiser
        // must do much better, and its sampled chunks must come closer to the data as it trains (a
        // run this short samples poorly still: the real one needs thousands of steps).
        let (first, last) = (done.log[0], *done.log.last().unwrap());
        assert!(last.validation_loss < 0.6, "{:?}", done.log);
        assert!(
            last.validation_action_mse < 0.95 * first.validation_action_mse,
            "{:?}",
            done.log
        );
    }

    #[test]
    fn bc_learns_and_a_resumed_run_continues_where_it_stopped() {
        let train = set(8, 1);
        let validation = set(2, 2);
        let mut config = ChunkModelConfig::new(Method::Bc, Inputs::ALL, train.normaliser());
        config.bc_hidden = 32;
        config.bc_layers = 2;
        config.shape.history = 1;
        config.shape.horizon = 2;
        config.execute = 1;
        config.channels = vec![8];
        let settings = ChunkTrainSettings {
            steps: 200,
            batch: 32,
            learning_rate: 3e-3,
            warmup_steps: 10,
            eval_every: 100,
            validation_windows: 40,
            ..ChunkTrainSettings::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let half = ChunkTrainSettings {
            steps: 100,
            ..settings.clone()
        };
        let first =
            train_chunk_model(&config, &train, &validation, &half, dir.path(), |_| {}).unwrap();
        assert_eq!(first.log.len(), 1);
        let done =
            train_chunk_model(&config, &train, &validation, &settings, dir.path(), |_| {}).unwrap();
        assert_eq!(done.steps_run_now, 100);
        assert_eq!(done.log.len(), 2);
        // Predicting the mid-range action scores E[x^2] / ACTION_DIM (x uniform on [-1, 1], the
        // other entries constant): the model must do far better than that.
        let mid_range_mse = 1.0 / 3.0 / ACTION_DIM as f64;
        assert!(
            done.best.validation_action_mse < 0.25 * mid_range_mse,
            "{:?}",
            done.log
        );
        // Other settings in the same directory are refused, by file.
        let other = ChunkTrainSettings {
            batch: 16,
            ..settings
        };
        let err = train_chunk_model(&config, &train, &validation, &other, dir.path(), |_| {})
            .unwrap_err();
        assert!(err.to_string().contains("checkpoint.json"), "{err}");
    }
}
