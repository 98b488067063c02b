//! `train`: the models' training commands over the session library's data and `sono_policies`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sono_policies::body::{BODY_MODEL, BodyKeypointConfig, BodyTraining};
use sono_policies::checkpoint::RunFiles;
use sono_policies::encoder::{LandmarkEncoderConfig, LandmarkSet};
use sono_policies::liver::{LIVER_MODEL, LiverMetrics, LiverNetConfig, LiverSet, LiverTraining};
use sono_policies::manifest::{DataSummary, Manifest};
use sono_policies::train::{
    ENCODER_MODEL, EncoderTraining, Outcome, Supervised, TrainSettings, train_supervised,
};
use sono_policies::ultradp::data::ChunkSet;
use sono_policies::ultradp::features::Inputs;
use sono_policies::ultradp::model::{ChunkModelConfig, Method};
use sono_policies::ultradp::train::{ChunkTrainSettings, train_chunk_model};
use sono_scan::body_frames::body_frames;
use sono_scan::demo_chunks::{
    ChunkSummary, PreparedShard, assemble, demo_chunks_shard, episode_files,
};
use sono_scan::landmark_frames::landmark_frames;
use sono_scan::liver_frames::liver_frames;
use sono_sim::subject::Split;

#[derive(Subcommand, Debug)]
pub enum TrainModel {
    /// The landmark encoder: frames at random neck poses of `train` subjects (validation: `val`
    /// subjects), labelled from the frame truth. Resumes from a checkpoint in --out.
    Encoder(EncoderArgs),
    /// The body-keypoint detector (xiphoid, navel, nipples) on overhead RGB-D frames of `train`
    /// subjects (validation: `val` subjects), labelled from the subjects' truth. Resumes from --out.
    Body(BodyArgs),
    /// The liver perception (standard plane, intercostal, organ segmentation) on curvilinear frames
    /// at and near the standard planes of `train` subjects (validation: `val` subjects), labelled
    /// from the frame truth. Resumes from --out.
    Liver(LiverArgs),
    /// A liver plane's SAC policy, learning in the simulation (physics, controllers, imaging and the
    /// shipped liver perception) on `train` subjects, each searched from its planned start.
    Sac(SacArgs),
    /// UltraDP's diffusion policy on recorded carotid demonstrations (`collect`), with the shipped
    /// landmark encoder frozen; `--without wrench` (or pose) trains an ablation. Resumes from --out.
    Ultradp(ChunkArgs),
    /// The behaviour-cloning baseline: the same inputs and data, the chunk regressed directly.
    Bc(ChunkArgs),
    /// Redraws a run folder's loss.csv as loss.png (a run in progress, or one from another machine).
    Curves {
        /// The run folder (holding loss.csv).
        run: PathBuf,
    },
}

#[derive(Args, Debug)]
pub struct ChunkArgs {
    /// Folders of training demonstrations (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "out/demos/train-a,out/demos/train-b"
    )]
    demos: Vec<PathBuf>,
    /// Folder of validation demonstrations (`collect --split val`): early stopping and selection.
    #[arg(long, default_value = "out/demos/val")]
    val_demos: PathBuf,
    /// Observation groups left out (ablations): wrench, pose, wrist, ultrasound.
    #[arg(long, value_delimiter = ',', value_parser = ["wrench", "pose", "wrist", "ultrasound"])]
    without: Vec<String>,
    #[arg(long, default_value_t = 12_000)]
    steps: usize,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 3e-4)]
    learning_rate: f64,
    #[arg(long, default_value_t = 500)]
    eval_every: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Run folder: the cached features, checkpoints, loss.csv, the weights and their manifest.
    /// Default `out/train/NAME`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Only prepare shard I of N of the data (the encoder's features of demonstration k % N == I)
    /// into the run folder, and stop; the run without --shard (the same arguments) assembles the
    /// shards' data and trains.
    #[arg(long, default_value = "0/1")]
    shard: sono_scan::shard::Shard,
    #[arg(long)]
    quiet: bool,
}

/// The arguments of a model trained on simulated frames (`EncoderArgs`, `BodyArgs`, `LiverArgs`): one definition,
/// each command with its own defaults (those of its shipped weights), and the settings and data
/// description a run takes from them.
macro_rules! frame_model_args {
    ($name:ident {
        train_subjects: $train:expr,
        frames_per_subject: $frames:expr,
        epochs: $epochs:expr,
        batch: $batch:expr,
        learning_rate: $lr:expr,
        out: $out:expr,
    }) => {
        #[derive(Args, Debug)]
        pub struct $name {
            /// Training subjects: `train` seeds 0 to N-1.
            #[arg(long, default_value_t = $train)]
            train_subjects: u64,
            /// Validation subjects: `val` seeds 0 to N-1.
            #[arg(long, default_value_t = 40)]
            val_subjects: u64,
            #[arg(long, default_value_t = $frames)]
            frames_per_subject: usize,
            #[arg(long, default_value_t = $epochs)]
            epochs: usize,
            #[arg(long, default_value_t = $batch)]
            batch: usize,
            #[arg(long, default_value_t = $lr)]
            learning_rate: f64,
            #[arg(long, default_value_t = 0)]
            seed: u64,
            /// Threads for the training (the data generation uses one).
            #[arg(long, default_value_t = 2)]
            threads: usize,
            /// Run folder: checkpoints, loss.csv, the trained weights and their manifest.
            #[arg(long, default_value = $out)]
            out: PathBuf,
            /// No progress bars.
            #[arg(long)]
            quiet: bool,
        }

        impl $name {
            fn settings(&self) -> TrainSettings {
                TrainSettings {
                    epochs: self.epochs,
                    batch: self.batch,
                    learning_rate: self.learning_rate,
                    weight_decay: 1e-4,
                    seed: self.seed,
                }
            }

            /// How `model` ships: the data (`frames`, as generated from these arguments) in its
            /// manifest.
            fn run<'a>(
                &'a self,
                model: &'a str,
                frames: &str,
                command_line: &'a str,
                params: usize,
            ) -> Run<'a> {
                Run {
                    out: &self.out,
                    quiet: self.quiet,
                    model,
                    description: format!(
                        "{frames}: train seeds 0-{} x {}, val seeds 0-{} x {}, seed {}",
                        self.train_subjects.saturating_sub(1),
                        self.frames_per_subject,
                        self.val_subjects.saturating_sub(1),
                        self.frames_per_subject,
                        self.seed
                    ),
                    command_line,
                    params,
                }
            }
        }
    };
}

frame_model_args!(EncoderArgs {
    train_subjects: 200,
    frames_per_subject: 100,
    epochs: 12,
    batch: 64,
    learning_rate: 1e-3,
    out: "out/train/encoder",
});

frame_model_args!(BodyArgs {
    train_subjects: 200,
    frames_per_subject: 10,
    epochs: 20,
    batch: 32,
    learning_rate: 2e-3,
    out: "out/train/body",
});

frame_model_args!(LiverArgs {
    train_subjects: 300,
    frames_per_subject: 50,
    epochs: 12,
    batch: 64,
    learning_rate: 2e-3,
    out: "out/train/liver",
});

#[derive(Args, Debug)]
pub struct SacArgs {
    /// The standard plane (1-8).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=8))]
    plane: u8,
    /// Training subjects: `train` seeds 0 to N-1 (environment i takes i, i + envs, ...).
    #[arg(long, default_value_t = 40)]
    subjects: u64,
    /// Environment steps on each subject.
    #[arg(long, default_value_t = 600)]
    steps_per_subject: u64,
    /// Random actions before the policy acts and learns.
    #[arg(long, default_value_t = 500)]
    warmup_steps: u64,
    #[arg(long, default_value_t = 1)]
    updates_per_step: usize,
    /// Hidden units of each of the two layers (actor and critics). 128 with batch 64: about 4.6 ms an
    /// update here, 256 with batch 128: about 17 ms.
    #[arg(long, default_value_t = 128)]
    hidden: usize,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Environments simulating in parallel, taking turns at the learner in a fixed order (the same
    /// run for a seed and a number of environments).
    #[arg(long, default_value_t = 2)]
    envs: usize,
    /// Validation after training: `val` subjects 0 to N-1, the policy's deterministic action against
    /// staying at each path's start.
    #[arg(long, default_value_t = 6)]
    val_subjects: u64,
    #[arg(long, default_value_t = 110)]
    val_steps_per_subject: u64,
    /// Run folder: the log and the actor's weights. Default `out/train/sac-planeN`.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(model: TrainModel, command_line: &str) -> Result<()> {
    match model {
        TrainModel::Encoder(args) => encoder(&args, command_line),
        TrainModel::Body(args) => body(&args, command_line),
        TrainModel::Liver(args) => liver(&args, command_line),
        TrainModel::Sac(args) => sac(&args, command_line),
        TrainModel::Ultradp(args) => chunk_model(Method::Diffusion, &args, command_line),
        TrainModel::Bc(args) => chunk_model(Method::Bc, &args, command_line),
        TrainModel::Curves { run } => {
            let files = RunFiles { dir: run.clone() };
            let name = run.file_name().map_or_else(
                || run.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            sono_scan::plot::loss_curves(&files.log_csv(), &files.curves_png(), &name, None)?;
            println!("wrote {}", files.curves_png().display());
            Ok(())
        }
    }
}

fn encoder(a: &EncoderArgs, command_line: &str) -> Result<()> {
    sono_policies::set_threads(a.threads);
    let config = LandmarkEncoderConfig::new();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let cache = FrameCache {
        out: &a.out,
        quiet: a.quiet,
        frames_per_subject: a.frames_per_subject,
        seed: a.seed,
    };
    let frames = |split: Split, subjects: u64, name: &str| {
        cache.get(
            name,
            subjects,
            config.input_px,
            LandmarkSet::load,
            LandmarkSet::save,
            |bar| {
                landmark_frames(
                    split,
                    0..subjects,
                    a.frames_per_subject,
                    config.input_px,
                    a.seed,
                    |_| bar.inc(1),
                )
            },
        )
    };
    let train = frames(Split::Train, a.train_subjects, "train")?;
    let val = frames(Split::Val, a.val_subjects, "val")?;
    let params = config.init(&sono_policies::cpu(0)).params();
    let frames = "linear-probe frames at random neck poses (sono_scan::landmark_frames)";
    let run = a.run(ENCODER_MODEL, frames, command_line, params);
    let shipped = train_and_ship::<EncoderTraining>(&config, &train, &val, &a.settings(), &run)?;
    let outcome = &shipped.outcome;
    // The lateral head's shares of the image width, in mm.
    let width_mm = sono_scan::policies::carotid_image_width_m()? * 1e3;
    for e in &outcome.log {
        println!(
            "epoch {:>2}: train loss {:.4}, validation loss {:.4}, presence {:.3}, lateral {:.2} mm, bifurcation F1 {:.3} ({:.0} s)",
            e.epoch,
            e.train_loss,
            e.validation.loss,
            e.validation.presence_accuracy,
            e.validation.lateral_error_mean * width_mm,
            e.validation.bifurcation_f1,
            e.seconds
        );
    }
    println!(
        "wrote {} (epoch {}: validation presence {:.3}, lateral {:.2} mm mean / {:.2} mm p95, bifurcation F1 {:.3})",
        shipped.weights.display(),
        outcome.best_epoch,
        outcome.best.presence_accuracy,
        outcome.best.lateral_error_mean * width_mm,
        outcome.best.lateral_error_p95 * width_mm,
        outcome.best.bifurcation_f1
    );
    Ok(())
}

/// Frame sets cached in a run folder, one file per set and its arguments.
struct FrameCache<'a> {
    out: &'a Path,
    quiet: bool,
    frames_per_subject: usize,
    seed: u64,
}

impl FrameCache<'_> {
    /// The `name` set of `subjects` subjects at `input_px` from its cache, or generated with a progress
    /// bar (`generate`) and cached.
    fn get<S>(
        &self,
        name: &str,
        subjects: u64,
        input_px: usize,
        load: impl Fn(&Path) -> Result<S, sono_policies::PolicyError>,
        save: impl Fn(&S, &Path) -> Result<(), sono_policies::PolicyError>,
        generate: impl FnOnce(&ProgressBar) -> Result<S>,
    ) -> Result<S> {
        let cache = self.out.join(format!(
            "frames-{name}-{subjects}x{}-seed{}-{input_px}px.bin",
            self.frames_per_subject, self.seed
        ));
        if let Ok(set) = load(&cache) {
            return Ok(set);
        }
        let bar = bar(self.quiet, subjects, &format!("{name} frames"));
        let set = generate(&bar)?;
        bar.finish_and_clear();
        save(&set, &cache)?;
        Ok(set)
    }
}

/// What a supervised run ships under.
struct Run<'a> {
    out: &'a Path,
    quiet: bool,
    /// The manifest's model name; the weights go to OUT/MODEL.bpk.
    model: &'a str,
    /// The data, for the manifest.
    description: String,
    command_line: &'a str,
    params: usize,
}

/// A finished and shipped run.
struct Shipped<M> {
    outcome: Outcome<M>,
    weights: PathBuf,
}

/// Trains a [`Supervised`] model with a progress bar, copies its best epoch's weights to
/// OUT/MODEL.bpk with their manifest, and draws the loss curves.
fn train_and_ship<T: Supervised>(
    config: &T::Config,
    train: &T::Set,
    val: &T::Set,
    settings: &TrainSettings,
    run: &Run,
) -> Result<Shipped<T::Metrics>> {
    let batches = T::len(train).div_ceil(settings.batch) as u64;
    let bar = bar(run.quiet, batches * settings.epochs as u64, "training");
    let outcome = train_supervised::<T>(config, train, val, settings, run.out, |p| {
        bar.set_position((p.epoch as u64) * batches + p.batch as u64);
        bar.set_message(format!(
            "epoch {}/{} loss {:.3}",
            p.epoch + 1,
            p.epochs,
            p.loss
        ));
    })?;
    bar.finish_and_clear();
    let weights = run.out.join(format!("{}.bpk", run.model));
    copy_weights(&outcome.weights, &weights)?;
    let manifest = Manifest {
        model: run.model.into(),
        config: serde_json::to_value(config)?,
        params: run.params,
        command: run.command_line.to_string(),
        data: DataSummary {
            description: run.description.clone(),
            hash: format!("{:016x}", T::data_hash(train, val)),
            train_frames: T::len(train),
            validation_frames: T::len(val),
        },
        commit: commit(),
        seed: settings.seed,
        epoch: outcome.best_epoch,
        epochs_run: outcome.log.len(),
        train_seconds: outcome.log.iter().map(|e| e.seconds).sum(),
        validation: serde_json::to_value(&outcome.best)?,
    };
    manifest.save(&Manifest::path_for(&weights))?;
    let files = RunFiles {
        dir: run.out.to_path_buf(),
    };
    let curves = files.curves_png();
    sono_scan::plot::loss_curves(
        &files.log_csv(),
        &curves,
        run.model,
        Some(outcome.best_epoch as f64),
    )?;
    println!("wrote {}", curves.display());
    Ok(Shipped { outcome, weights })
}

fn body(a: &BodyArgs, command_line: &str) -> Result<()> {
    sono_policies::set_threads(a.threads);
    let config = BodyKeypointConfig::new();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let frames = |split: Split, subjects: u64, name: &str| {
        let bar = bar(a.quiet, subjects, &format!("{name} frames"));
        let set = body_frames(split, 0..subjects, a.frames_per_subject, a.seed, |_| {
            bar.inc(1)
        });
        bar.finish_and_clear();
        set
    };
    let train = frames(Split::Train, a.train_subjects, "train")?;
    let val = frames(Split::Val, a.val_subjects, "val")?;
    let params = config.init(&sono_policies::cpu(0)).params();
    let frames =
        "overhead RGB-D frames over the breath, the camera jittered (sono_scan::body_frames)";
    let run = a.run(BODY_MODEL, frames, command_line, params);
    let shipped = train_and_ship::<BodyTraining>(&config, &train, &val, &a.settings(), &run)?;
    let outcome = &shipped.outcome;
    let px = |m: &sono_policies::body::BodyMetrics| {
        m.pixel_error_mean
            .iter()
            .map(|e| format!("{e:.2}"))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    for e in &outcome.log {
        println!(
            "epoch {:>2}: train loss {:.4}, validation loss {:.4}, pixel error xiphoid / navel / nipples {} ({:.0} s)",
            e.epoch,
            e.train_loss,
            e.validation.loss,
            px(&e.validation),
            e.seconds
        );
    }
    println!(
        "wrote {} (epoch {}: validation pixel error xiphoid / navel / nipples {})",
        shipped.weights.display(),
        outcome.best_epoch,
        px(&outcome.best)
    );
    Ok(())
}

fn liver(a: &LiverArgs, command_line: &str) -> Result<()> {
    sono_policies::set_threads(a.threads);
    let config = LiverNetConfig::new();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let cache = FrameCache {
        out: &a.out,
        quiet: a.quiet,
        frames_per_subject: a.frames_per_subject,
        seed: a.seed,
    };
    let frames = |split: Split, subjects: u64, name: &str| {
        cache.get(
            name,
            subjects,
            config.input_px,
            LiverSet::load,
            LiverSet::save,
            |bar| {
                liver_frames(
                    split,
                    0..subjects,
                    a.frames_per_subject,
                    &config,
                    a.seed,
                    |_| bar.inc(1),
                )
            },
        )
    };
    let train = frames(Split::Train, a.train_subjects, "train")?;
    let val = frames(Split::Val, a.val_subjects, "val")?;
    let params = config.init(&sono_policies::cpu(0)).params();
    let frames =
        "curvilinear frames at, near and away from the standard planes (sono_scan::liver_frames)";
    let run = a.run(LIVER_MODEL, frames, command_line, params);
    let shipped = train_and_ship::<LiverTraining>(&config, &train, &val, &a.settings(), &run)?;
    let line = |m: &LiverMetrics| {
        format!(
            "plane accuracy {:.3}, macro F1 {:.3}, intercostal accuracy {:.3}, segmentation aAcc {:.3}, mIoU {:.3}",
            m.plane_accuracy, m.plane_macro_f1, m.intercostal_accuracy, m.seg_aacc, m.seg_miou
        )
    };
    let outcome = &shipped.outcome;
    for e in &outcome.log {
        println!(
            "epoch {:>2}: train loss {:.4}, validation loss {:.4}, {} ({:.0} s)",
            e.epoch,
            e.train_loss,
            e.validation.loss,
            line(&e.validation),
            e.seconds
        );
    }
    println!(
        "wrote {} (epoch {}: validation {})",
        shipped.weights.display(),
        outcome.best_epoch,
        line(&outcome.best)
    );
    Ok(())
}

fn sac(a: &SacArgs, command_line: &str) -> Result<()> {
    use sono_policies::sac::{ReplayBuffer, Sac, SacConfig, plane_model};
    use sono_scan::plane_search::{
        ACTION_DIM, Learner, SearchMode, SearchStats, learner_rng, organ_weights, state_dim,
    };
    use std::sync::{Arc, Mutex};
    anyhow::ensure!(a.envs >= 1, "--envs must be at least 1");
    sono_policies::set_threads(a.threads);
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/train/sac-plane{}", a.plane)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let commit = commit();
    let perception = sono_policies::liver::LiverPerception::shipped()?;
    let started = std::time::Instant::now();
    let weights = organ_weights(&perception, 1000..1040, 100)?;
    println!(
        "organ weights of plane {}: {:?} ({:.0} s)",
        a.plane,
        weights[usize::from(a.plane - 1)]
            .0
            .iter()
            .map(|w| (w * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        started.elapsed().as_secs_f64()
    );
    let features = perception.feature_dim();
    let config = SacConfig::new(state_dim(features), ACTION_DIM)
        .with_hidden(a.hidden)
        .with_batch(a.batch);
    let learner = Arc::new(Mutex::new(Learner {
        sac: Sac::new(config.clone(), a.seed),
        buffer: ReplayBuffer::new(state_dim(features), ACTION_DIM, 200_000),
        rng: learner_rng(a.seed),
        weights,
        warmup_steps: a.warmup_steps,
        updates_per_step: a.updates_per_step,
        stats: SearchStats::default(),
        env_stats: vec![SearchStats::default(); a.envs],
    }));
    let model = plane_model(a.plane);
    let weights_path = out.join(format!("{model}.bpk"));
    let train_started = std::time::Instant::now();
    let trained = run_searches(
        &learner,
        a,
        Split::Train,
        0..a.subjects,
        a.steps_per_subject,
        SearchMode::Learn,
        Some(&out.join("search.csv")),
        Some(&weights_path),
    )?;
    let train_seconds = train_started.elapsed().as_secs_f64();
    learner
        .lock()
        .expect("learner")
        .sac
        .save_actor(&weights_path)?;
    println!(
        "trained: {} steps, {} paths, {} reached ({:.1} %), {:.0} s ({:.1} steps/s)",
        trained.steps,
        trained.paths,
        trained.successes,
        100.0 * trained.successes as f64 / trained.paths.max(1) as f64,
        train_seconds,
        trained.steps as f64 / train_seconds
    );
    // Validation: the deterministic policy and, for comparison, staying at each path's start.
    let mut validation = serde_json::Map::new();
    for (name, mode) in [
        ("policy", SearchMode::Act),
        ("stay_at_start", SearchMode::Stay),
    ] {
        let v = run_searches(
            &learner,
            a,
            Split::Val,
            0..a.val_subjects,
            a.val_steps_per_subject,
            mode,
            None,
            None,
        )?;
        let rate = v.successes as f64 / v.paths.max(1) as f64;
        println!(
            "validation, {name}: {} of {} paths reached the plane ({:.1} %) on val subjects 0-{}",
            v.successes,
            v.paths,
            100.0 * rate,
            a.val_subjects.saturating_sub(1)
        );
        validation.insert(
            name.into(),
            serde_json::json!({
                "paths": v.paths,
                "reached": v.successes,
                "success_rate": rate,
                "return_per_path": v.return_sum / v.paths.max(1) as f64,
            }),
        );
    }
    let l = learner.lock().expect("learner");
    let manifest = Manifest {
        model: model.clone(),
        config: serde_json::to_value(&config)?,
        params: l.sac.actor_params(),
        command: command_line.to_string(),
        data: DataSummary {
            description: format!(
                "the plane search's environment: train subjects 0-{} ({} steps each, {} environments in turn), validation on val subjects 0-{} ({} steps each)",
                a.subjects.saturating_sub(1),
                a.steps_per_subject,
                a.envs,
                a.val_subjects.saturating_sub(1),
                a.val_steps_per_subject
            ),
            hash: "none (no stored data set: the frames are made as it runs)".into(),
            train_frames: trained.steps as usize,
            validation_frames: 0,
        },
        commit,
        seed: a.seed,
        epoch: a.subjects as usize,
        epochs_run: a.subjects as usize,
        train_seconds,
        validation: serde_json::Value::Object(validation),
    };
    manifest.save(&Manifest::path_for(&weights_path))?;
    println!(
        "wrote {} and its manifest ({:.0} s in all)",
        weights_path.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Searches of `a.plane` on `subjects` of `split`, `steps` each, in `a.envs` environments taking
/// turns at the learner (environment i takes subjects i, i + envs, ...). Each subject's row goes to
/// `log` and the actor to `checkpoint` as it ends. Returns the steps of all.
#[allow(
    clippy::too_many_arguments,
    reason = "one call for training and one for each validation mode; a struct for them would be used once each"
)]
fn run_searches(
    learner: &std::sync::Arc<std::sync::Mutex<sono_scan::plane_search::Learner>>,
    a: &SacArgs,
    split: Split,
    subjects: std::ops::Range<u64>,
    steps: u64,
    mode: sono_scan::plane_search::SearchMode,
    log: Option<&std::path::Path>,
    checkpoint: Option<&std::path::Path>,
) -> Result<sono_scan::plane_search::SearchStats> {
    use sono_scan::plane_search::{SearchSpec, SearchStats, Turn, Turns, search_subject};
    {
        let mut l = learner.lock().expect("learner");
        l.stats = SearchStats {
            steps: l.stats.steps,
            ..SearchStats::default()
        };
        l.env_stats = vec![SearchStats::default(); a.envs];
    }
    let steps_before = learner.lock().expect("learner").stats.steps;
    let turns = Turns::new(a.envs);
    let rows = std::sync::Mutex::new(Vec::<[f64; 10]>::new());
    const COLUMNS: [&str; 10] = [
        "subject",
        "steps",
        "paths",
        "reached",
        "return_per_path",
        "wall_s",
        "steps_per_s",
        "driven_s",
        "alpha",
        "decide_s",
    ];
    /// Marks an environment finished however its thread ends, so the others never wait on it.
    struct Finish<'a>(&'a Turns, usize);
    impl Drop for Finish<'_> {
        fn drop(&mut self) {
            self.0.finish(self.1);
        }
    }
    let env_run = |env: usize| -> Result<()> {
        let _finish = Finish(&turns, env);
        let detector = sono_policies::body::BodyDetector::shipped()?;
        let perception = std::sync::Arc::new(sono_policies::liver::LiverPerception::shipped()?);
        for subject_seed in subjects.clone().skip(env).step_by(a.envs) {
            let t0 = std::time::Instant::now();
            let before = learner.lock().expect("learner").env_stats[env];
            let subject = sono_sim::subject::Subject::generate(split, subject_seed);
            let spec = SearchSpec {
                plane: a.plane,
                steps,
                mode,
                turn: Some(Turn {
                    turns: std::sync::Arc::clone(&turns),
                    env,
                }),
                perception: std::sync::Arc::clone(&perception),
            };
            let outcome =
                match search_subject(learner, &detector, subject, a.seed ^ subject_seed, spec) {
                    Ok(outcome) => outcome,
                    // A subject the planning cannot serve is a failure of the planning, not of the run.
                    Err(e) => {
                        println!("{split:?} subject {subject_seed}: skipped: {e:#}");
                        continue;
                    }
                };
            let l = learner.lock().expect("learner");
            let after = l.env_stats[env];
            let n = after.steps - before.steps;
            let paths = after.paths - before.paths;
            let wall_s = t0.elapsed().as_secs_f64();
            let reached = after.successes - before.successes;
            let return_per_path = (after.return_sum - before.return_sum) / paths.max(1) as f64;
            let decide_s = after.decide_s - before.decide_s;
            let row = [
                subject_seed as f64,
                n as f64,
                paths as f64,
                reached as f64,
                return_per_path,
                wall_s,
                n as f64 / wall_s,
                outcome.driven_s,
                after.last_update.map_or(f64::NAN, |u| u.alpha),
                decide_s,
            ];
            println!(
                "{split:?} subject {subject_seed} (env {env}): {n} steps, {paths} paths, {reached} reached, return {return_per_path:.3} a path, {wall_s:.1} s (deciding {decide_s:.1} s), {:?}",
                outcome.status
            );
            if let Some(path) = checkpoint {
                l.sac.save_actor(path)?;
            }
            drop(l);
            let mut rows = rows.lock().expect("rows");
            rows.push(row);
            rows.sort_by(|x, y| x[0].total_cmp(&y[0]));
            if let Some(path) = log {
                sono_policies::checkpoint::write_csv(path, &COLUMNS, &*rows)?;
            }
        }
        Ok(())
    };
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..a.envs)
            .map(|env| scope.spawn(move || env_run(env)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| anyhow::bail!("an environment panicked"))
            })
            .collect::<Result<Vec<()>>>()
    })?;
    let l = learner.lock().expect("learner");
    let mut total = l.stats;
    total.steps -= steps_before;
    Ok(total)
}

/// The best checkpoint's weights to the run's named weights file.
fn copy_weights(from: &std::path::Path, to: &std::path::Path) -> Result<()> {
    std::fs::copy(from, to)
        .map(|_| ())
        .with_context(|| format!("cannot copy {} to {}", from.display(), to.display()))
}

/// One validation line of a chunk model's run.
fn step_line(l: &sono_policies::ultradp::train::StepLog) -> String {
    format!(
        "step {:>6}: train loss {:.4}, validation loss {:.4}, validation action error {:.4} ({:.0} s)",
        l.step, l.train_loss, l.validation_loss, l.validation_action_mse, l.seconds
    )
}

/// The manifest's name of a chunk model: `ultradp`, `bc`, or an ablation (`ultradp_no_wrench`).
pub fn chunk_model_name(method: Method, without: &[String]) -> String {
    let mut name = match method {
        Method::Diffusion => "ultradp".to_string(),
        Method::Bc => "bc".to_string(),
    };
    for w in without {
        name += &format!("_no_{w}");
    }
    name
}

fn chunk_model(method: Method, a: &ChunkArgs, command_line: &str) -> Result<()> {
    sono_policies::set_threads(a.threads);
    let name = chunk_model_name(method, &a.without);
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/train").join(&name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let files = RunFiles { dir: out.clone() };
    let detector = sono_scan::policies::shipped_detector()?;
    let data = |dirs: &[PathBuf], what: &str| -> Result<(ChunkSet, usize, Vec<String>)> {
        let files = episode_files(dirs)?;
        let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
        let key = sono_policies::manifest::fingerprint(&[names.join("\n").as_bytes()]);
        let stem = format!("features-{what}-{key:016x}");
        let cache = out.join(format!("{stem}.bin"));
        if a.shard.is_whole() {
            if let Ok(set) = ChunkSet::load(&cache) {
                return Ok((set, files.len(), Vec::new()));
            }
            if let Some(summary) = assemble_shards(&out, &stem)? {
                summary.set.save(&cache)?;
                return Ok((summary.set, files.len(), skipped_lines(&summary.skipped)));
            }
        }
        let bar = bar(
            a.quiet,
            files
                .iter()
                .enumerate()
                .filter(|(k, _)| a.shard.holds(*k as u64))
                .count() as u64,
            &format!("{what} demonstrations"),
        );
        let (set, prepared) = demo_chunks_shard(&files, a.shard, &detector, |_| bar.inc(1))?;
        bar.finish_and_clear();
        let skipped: Vec<(PathBuf, String)> = prepared
            .skipped
            .iter()
            .map(|(_, p, why)| (p.clone(), why.clone()))
            .collect();
        if a.shard.is_whole() {
            set.save(&cache)?;
        } else {
            let part = format!("{stem}.shard-{}-of-{}", a.shard.index, a.shard.count);
            set.save(&out.join(format!("{part}.bin")))?;
            let sidecar = out.join(format!("{part}.json"));
            std::fs::write(&sidecar, serde_json::to_string_pretty(&prepared)? + "\n")
                .with_context(|| format!("cannot write {}", sidecar.display()))?;
        }
        Ok((set, files.len(), skipped_lines(&skipped)))
    };
    let (train, train_files, skipped_train) = data(&a.demos, "train")?;
    let (val, val_files, skipped_val) = data(std::slice::from_ref(&a.val_demos), "val")?;
    for s in skipped_train.iter().chain(&skipped_val) {
        println!("skipped {s}");
    }
    if !a.shard.is_whole() {
        println!(
            "prepared shard {} of the data in {} ({} training and {} validation episodes); once every \
             shard is, the same command without --shard assembles them and trains",
            a.shard,
            out.display(),
            train.episodes.len(),
            val.episodes.len()
        );
        return Ok(());
    }
    println!(
        "{} training episodes ({} decisions) of {train_files} files, {} validation episodes ({} decisions) of {val_files}",
        train.episodes.len(),
        train.decisions(),
        val.episodes.len(),
        val.decisions()
    );
    let mut inputs = Inputs::ALL;
    for w in &a.without {
        match w.as_str() {
            "wrench" => inputs.wrench = false,
            "pose" => inputs.pose = false,
            "wrist" => inputs.wrist = false,
            _ => inputs.ultrasound = false,
        }
    }
    let config = ChunkModelConfig::new(method, inputs, train.normaliser());
    let settings = ChunkTrainSettings {
        steps: a.steps,
        batch: a.batch,
        learning_rate: a.learning_rate,
        eval_every: a.eval_every,
        seed: a.seed,
        ..ChunkTrainSettings::default()
    };
    let bar = bar(a.quiet, a.steps as u64, "training");
    let outcome = train_chunk_model(&config, &train, &val, &settings, &out, |l| {
        bar.set_position(l.step as u64);
        bar.set_message(format!(
            "loss {:.4}, validation action error {:.4}",
            l.train_loss, l.validation_action_mse
        ));
        if a.quiet {
            println!("{}", step_line(l));
        }
        // The curves so far, redrawn at every validation for whoever watches a long run.
        if let Err(e) =
            sono_scan::plot::loss_curves(&files.log_csv(), &files.curves_png(), &name, None)
        {
            bar.println(format!("warning: {e:#}"));
        }
    })?;
    bar.finish_and_clear();
    // With the progress bar, the log once at the end (quiet runs printed it as it came).
    if !a.quiet {
        for l in &outcome.log {
            println!("{}", step_line(l));
        }
    }
    let weights = out.join(format!("{name}.bpk"));
    copy_weights(&outcome.weights, &weights)?;
    let params = match method {
        Method::Diffusion => config.unet().init(&sono_policies::cpu(0)).params(),
        Method::Bc => config.bc().init(&sono_policies::cpu(0)).params(),
    };
    let manifest = Manifest {
        model: name.clone(),
        config: serde_json::to_value(&config)?,
        params,
        command: command_line.to_string(),
        data: DataSummary {
            description: format!(
                "scripted-sonographer carotid demonstrations: training {} ({} episodes, {} decisions), validation {} ({} episodes, {} decisions); frozen shipped landmark encoder",
                a.demos
                    .iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                train.episodes.len(),
                train.decisions(),
                a.val_demos.display(),
                val.episodes.len(),
                val.decisions()
            ),
            hash: outcome.data_hash.clone(),
            train_frames: train.decisions(),
            validation_frames: val.decisions(),
        },
        commit: commit(),
        seed: a.seed,
        epoch: outcome.best.step,
        epochs_run: outcome.log.last().map_or(0, |l| l.step),
        train_seconds: outcome.log.iter().map(|l| l.seconds).sum(),
        validation: serde_json::to_value(outcome.best)?,
    };
    manifest.save(&Manifest::path_for(&weights))?;
    let curves = files.curves_png();
    sono_scan::plot::loss_curves(
        &files.log_csv(),
        &curves,
        &name,
        Some(outcome.best.step as f64),
    )?;
    println!("wrote {}", curves.display());
    println!(
        "wrote {} (step {}: validation action error {:.4}, loss {:.4})",
        weights.display(),
        outcome.best.step,
        outcome.best.validation_action_mse,
        outcome.best.validation_loss
    );
    Ok(())
}

/// `skipped FILE: why` lines.
fn skipped_lines(skipped: &[(PathBuf, String)]) -> Vec<String> {
    skipped
        .iter()
        .map(|(p, why)| format!("{}: {why}", p.display()))
        .collect()
}

/// The shards of the data preparation `stem` in `out` (`STEM.shard-I-of-N.bin` and `.json`, from
/// `--shard I/N` runs) assembled, if there are any; an incomplete set is an error naming the missing.
fn assemble_shards(out: &Path, stem: &str) -> Result<Option<ChunkSummary>> {
    let prefix = format!("{stem}.shard-");
    let mut parts = Vec::new();
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(None);
    };
    let mut sidecars: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| e == "json")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
        })
        .collect();
    sidecars.sort();
    for sidecar in sidecars {
        let text = std::fs::read_to_string(&sidecar)
            .with_context(|| format!("cannot read {}", sidecar.display()))?;
        let prepared: PreparedShard = serde_json::from_str(&text).with_context(|| {
            format!("{}: not a shard of the data preparation", sidecar.display())
        })?;
        let set = ChunkSet::load(&sidecar.with_extension("bin"))?;
        parts.push((set, prepared));
    }
    if parts.is_empty() {
        return Ok(None);
    }
    let n = parts.len();
    let summary = assemble(parts).with_context(|| format!("{}: {stem}", out.display()))?;
    println!("assembled the data of {n} shards ({stem})");
    Ok(Some(summary))
}

pub(crate) fn bar(quiet: bool, len: u64, what: &str) -> ProgressBar {
    if crate::jobs::is_child() {
        return crate::jobs::child_bar(len);
    }
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len).with_prefix(what.to_string());
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({eta})")
            .expect("a valid template"),
    );
    bar
}

/// The commit of the tree (`git describe --always --dirty`), or "unknown" outside a checkout.
/// What trained a model: `git describe --always --dirty` of the working tree, or
/// `SONODOJO_TRAIN_COMMIT` where a script runs a binary it built at a commit while the tree moves on.
fn commit() -> String {
    if let Ok(commit) = std::env::var("SONODOJO_TRAIN_COMMIT") {
        return commit;
    }
    std::process::Command::new("git")
        .args(["describe", "--always", "--dirty"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}
