//! `eval`: the evaluations over subjects nobody trained on, written as JSON and a markdown table.
//! - `--task carotid`: decision makers of the registry (`--methods`), UltraDP's success criterion
//!   and metrics (`sono_scan::eval`);
//! - `--task landmarks`: the shipped landmark encoder on frames at random neck poses (presence
//!   accuracy, lateral error in mm, bifurcation F1).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use sono_policies::encoder::{EncoderMetrics, evaluate};
use sono_policies::train::{ENCODER_MODEL, load_encoder};
use sono_scan::eval::{EvalPlan, evaluate as evaluate_policies};
use sono_scan::landmark_frames::landmark_frames;
use sono_scan::policies::{PolicyRegistry, carotid_image_width_m};
use sono_scan::task::Task;
use sono_sim::subject::Split;

use crate::train::bar;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// What to evaluate: decision makers on the carotid scan, or the landmark encoder.
    #[arg(long, value_parser = ["carotid", "landmarks"])]
    task: String,
    /// Decision makers (registered names, comma separated) for `--task carotid`.
    #[arg(long, value_delimiter = ',', default_value = "vs")]
    methods: Vec<String>,
    #[arg(long, value_parser = ["train", "val", "unseen"], default_value = "unseen")]
    split: String,
    /// Trials per method (carotid), or subjects (landmarks, 100 frames each).
    #[arg(long, default_value_t = 100)]
    trials: u64,
    /// Trial i uses subject S + i of the split.
    #[arg(long, default_value_t = 0)]
    first_subject_seed: u64,
    /// Trials run at once (threads).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Longest a method drives before its episode ends unfinished (simulated s).
    #[arg(long, default_value_t = 40.0, value_parser = crate::bounded(1.0, 3600.0, "s"))]
    max_s: f64,
    /// Weights of the encoder (`--task landmarks`; default: the shipped ones).
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Record every carotid trial's episode to MCAP under OUT/episodes (the verdict in its result):
    /// a failure can be opened in the app's replay or in Foxglove.
    #[arg(long)]
    record: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(a: &EvalArgs, command_line: &str) -> Result<()> {
    let split: Split = a.split.parse()?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let start = std::time::Instant::now();
    let (json, table) = match a.task.as_str() {
        "carotid" => carotid(a, split)?,
        _ => landmarks(a, split)?,
    };
    let report = Report {
        command: command_line.to_string(),
        wall_s: start.elapsed().as_secs_f64(),
        result: json,
    };
    let json_path = a.out.join(format!("{}.json", a.task));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let table_path = a.out.join(format!("{}.md", a.task));
    std::fs::write(&table_path, &table)
        .with_context(|| format!("cannot write {}", table_path.display()))?;
    println!("{table}");
    println!(
        "wrote {} and {} ({:.0} s)",
        json_path.display(),
        table_path.display(),
        report.wall_s
    );
    Ok(())
}

#[derive(Serialize)]
struct Report {
    command: String,
    wall_s: f64,
    result: serde_json::Value,
}

fn carotid(a: &EvalArgs, split: Split) -> Result<(serde_json::Value, String)> {
    let plan = EvalPlan {
        task: Task::Carotid,
        methods: a.methods.clone(),
        split,
        trials: a.trials,
        first_subject_seed: a.first_subject_seed,
        max_driven_s: a.max_s,
        record: a.record.then(|| a.out.join("episodes")),
    };
    if let Some(dir) = &plan.record {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let bar = bar(a.quiet, a.trials * a.methods.len() as u64, "trials");
    let evaluation = evaluate_policies(&plan, &PolicyRegistry::builtin(), a.jobs, |done| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    for m in &evaluation.methods {
        for (why, count) in &m.failures {
            println!("{}: {count} x {why}", m.method);
        }
    }
    Ok((serde_json::to_value(&evaluation)?, evaluation.table()))
}

/// The encoder's figures on one split, with the lateral error in mm.
#[derive(Serialize)]
struct LandmarkReport {
    weights: PathBuf,
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    frames_per_subject: usize,
    metrics: EncoderMetrics,
    lateral_error_mean_mm: f64,
    lateral_error_p95_mm: f64,
}

/// Frames per subject of the encoder's evaluation.
const LANDMARK_FRAMES_PER_SUBJECT: usize = 100;

fn landmarks(a: &EvalArgs, split: Split) -> Result<(serde_json::Value, String)> {
    sono_policies::set_threads(a.jobs);
    let weights = a
        .weights
        .clone()
        .unwrap_or_else(|| sono_policies::weights::path(ENCODER_MODEL));
    let device = sono_policies::cpu(0);
    let (model, config, _) = load_encoder(&weights, &device)?;
    let bar = bar(a.quiet, a.trials, "subjects");
    // A seed of its own, so the frames differ from training's even on a split it saw.
    let set = landmark_frames(
        split,
        a.first_subject_seed..a.first_subject_seed + a.trials,
        LANDMARK_FRAMES_PER_SUBJECT,
        config.input_px,
        0x5eed_e7a1,
        |_| bar.inc(1),
    )?;
    bar.finish_and_clear();
    let metrics = evaluate(&model, &set, 256, &device);
    let width_mm = carotid_image_width_m()? * 1e3;
    let report = LandmarkReport {
        weights,
        split,
        subjects: a.trials,
        first_subject_seed: a.first_subject_seed,
        frames_per_subject: LANDMARK_FRAMES_PER_SUBJECT,
        metrics,
        lateral_error_mean_mm: metrics.lateral_error_mean * width_mm,
        lateral_error_p95_mm: metrics.lateral_error_p95 * width_mm,
    };
    let table = format!(
        "| split | frames | artery present: accuracy | lateral error mean / p95 (mm) | bifurcation F1 |\n\
         |---|---|---|---|---|\n\
         | {} ({} subjects) | {} | {:.3} | {:.2} / {:.2} | {:.3} |\n",
        split.as_str(),
        a.trials,
        metrics.frames,
        metrics.presence_accuracy,
        report.lateral_error_mean_mm,
        report.lateral_error_p95_mm,
        metrics.bifurcation_f1
    );
    Ok((serde_json::to_value(&report)?, table))
}
