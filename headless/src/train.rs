//! `train`: the models' training commands over the session library's data and `sono_policies`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sono_policies::encoder::{LandmarkEncoderConfig, LandmarkSet};
use sono_policies::manifest::{DataSummary, Manifest};
use sono_policies::train::{ENCODER_MODEL, TrainSettings, data_hash, train_encoder};
use sono_scan::landmark_frames::landmark_frames;
use sono_sim::subject::Split;

#[derive(Subcommand, Debug)]
pub enum TrainModel {
    /// The landmark encoder: frames at random neck poses of `train` subjects (validation: `val`
    /// subjects), labelled from the frame truth. Resumes from a checkpoint in --out.
    Encoder(EncoderArgs),
}

#[derive(Args, Debug)]
pub struct EncoderArgs {
    /// Training subjects: `train` seeds 0 to N-1.
    #[arg(long, default_value_t = 200)]
    train_subjects: u64,
    /// Validation subjects: `val` seeds 0 to N-1.
    #[arg(long, default_value_t = 40)]
    val_subjects: u64,
    #[arg(long, default_value_t = 100)]
    frames_per_subject: usize,
    #[arg(long, default_value_t = 12)]
    epochs: usize,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    learning_rate: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Threads for the training (the data generation uses one).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Run folder: frames, checkpoints, loss.csv, the trained weights and their manifest.
    #[arg(long, default_value = "out/train/encoder")]
    out: PathBuf,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

pub fn run(model: TrainModel, command_line: &str) -> Result<()> {
    match model {
        TrainModel::Encoder(args) => encoder(&args, command_line),
    }
}

fn encoder(a: &EncoderArgs, command_line: &str) -> Result<()> {
    sono_policies::set_threads(a.threads);
    let config = LandmarkEncoderConfig::new();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let frames = |split: Split, subjects: u64, name: &str| -> Result<LandmarkSet> {
        let cache = a.out.join(format!(
            "frames-{name}-{subjects}x{}-seed{}-{}px.bin",
            a.frames_per_subject, a.seed, config.input_px
        ));
        if let Ok(set) = LandmarkSet::load(&cache) {
            return Ok(set);
        }
        let bar = bar(a.quiet, subjects, &format!("{name} frames"));
        let set = landmark_frames(
            split,
            0..subjects,
            a.frames_per_subject,
            config.input_px,
            a.seed,
            |_| bar.inc(1),
        )?;
        bar.finish_and_clear();
        set.save(&cache)?;
        Ok(set)
    };
    let train = frames(Split::Train, a.train_subjects, "train")?;
    let val = frames(Split::Val, a.val_subjects, "val")?;
    let settings = TrainSettings {
        epochs: a.epochs,
        batch: a.batch,
        learning_rate: a.learning_rate,
        weight_decay: 1e-4,
        seed: a.seed,
    };
    let batches = train.len().div_ceil(a.batch) as u64;
    let bar = bar(a.quiet, batches * a.epochs as u64, "training");
    let outcome = train_encoder(&config, &train, &val, &settings, &a.out, |p| {
        bar.set_position((p.epoch as u64) * batches + p.batch as u64);
        bar.set_message(format!(
            "epoch {}/{} loss {:.3}",
            p.epoch + 1,
            p.epochs,
            p.loss
        ));
    })?;
    bar.finish_and_clear();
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
    let weights = a.out.join("landmark_encoder.bpk");
    std::fs::copy(&outcome.weights, &weights).with_context(|| {
        format!(
            "cannot copy {} to {}",
            outcome.weights.display(),
            weights.display()
        )
    })?;
    let manifest = Manifest {
        model: ENCODER_MODEL.into(),
        config: serde_json::to_value(&config)?,
        params: config.init(&sono_policies::cpu(0)).params(),
        command: command_line.to_string(),
        data: DataSummary {
            description: format!(
                "linear-probe frames at random neck poses (sono_scan::landmark_frames): train seeds 0-{} x {}, val seeds 0-{} x {}, seed {}",
                a.train_subjects.saturating_sub(1),
                a.frames_per_subject,
                a.val_subjects.saturating_sub(1),
                a.frames_per_subject,
                a.seed
            ),
            hash: format!("{:016x}", data_hash(&train, &val)),
            train_frames: train.len(),
            validation_frames: val.len(),
        },
        commit: commit(),
        seed: a.seed,
        epoch: outcome.best_epoch,
        epochs_run: outcome.log.len(),
        train_seconds: outcome.log.iter().map(|e| e.seconds).sum(),
        validation: serde_json::to_value(outcome.best)?,
    };
    manifest.save(&Manifest::path_for(&weights))?;
    println!(
        "wrote {} (epoch {}: validation presence {:.3}, lateral {:.2} mm mean / {:.2} mm p95, bifurcation F1 {:.3})",
        weights.display(),
        outcome.best_epoch,
        outcome.best.presence_accuracy,
        outcome.best.lateral_error_mean * width_mm,
        outcome.best.lateral_error_p95 * width_mm,
        outcome.best.bifurcation_f1
    );
    Ok(())
}

pub(crate) fn bar(quiet: bool, len: u64, what: &str) -> ProgressBar {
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
fn commit() -> String {
    std::process::Command::new("git")
        .args(["describe", "--always", "--dirty"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}
