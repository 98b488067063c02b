//! `eval`: the evaluations over subjects nobody trained on, written as JSON and a markdown table.
//! - `--task carotid`: decision makers of the registry (`--methods`), UltraDP's success criterion
//!   and metrics (`sono_scan::eval`);
//! - `--task landmarks`: the shipped landmark encoder on frames at random neck poses (presence
//!   accuracy, lateral error in mm, bifurcation F1);
//! - `--task body`: the shipped body-keypoint detector on overhead frames, each keypoint lifted to 3-D
//!   with the depth there and compared with the subject's truth (error in mm by BMI bin);
//! - `--task liver-perception`: the shipped liver perception (standard plane, intercostal, organ
//!   segmentation) on curvilinear frames, with the paper's scores and bootstrap intervals ([`liver`]);
//! - `--task liver`: the learned liver protocol under the full controller and its ablations: plane
//!   acquisition, scan duration and intercostal recognition against BMI ([`protocol`]).

mod liver;
mod protocol;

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
    /// What to evaluate: decision makers on the carotid scan, the landmark encoder, the body-keypoint
    /// detector, or the liver perception.
    #[arg(long, value_parser = ["carotid", "landmarks", "body", "liver-perception", "liver"])]
    task: String,
    /// Decision makers (registered names, comma separated) for `--task carotid`.
    #[arg(long, value_delimiter = ',', default_value = "vs")]
    methods: Vec<String>,
    #[arg(long, value_parser = ["train", "val", "unseen"], default_value = "unseen")]
    split: String,
    /// Trials per method (carotid), or subjects (landmarks: 100 frames each; body: 4 each;
    /// liver-perception: 40 each).
    #[arg(long, default_value_t = 100)]
    trials: u64,
    /// Trial i uses subject S + i of the split.
    #[arg(long, default_value_t = 0)]
    first_subject_seed: u64,
    /// Work run at once: for the sweeps (`--task carotid`, `liver`), processes, each running a
    /// shard of the trials, merged as `merge` does; for the model evaluations, threads.
    #[arg(long, default_value_t = 1, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    jobs: usize,
    /// Longest a method drives before its episode ends unfinished (simulated s; default 40 for the
    /// carotid, 600 for the liver protocol).
    #[arg(long, value_parser = crate::bounded(1.0, 3600.0, "s"))]
    max_s: Option<f64>,
    /// `--task liver`: the conditions to run (comma separated; default all): `full`,
    /// `no_normal_alignment`, `no_force_increase`, `neither` (both off).
    #[arg(long, value_delimiter = ',')]
    conditions: Vec<String>,
    /// Weights of the encoder (`--task landmarks`), the body-keypoint detector (`--task body`) or
    /// the liver perception (`--task liver-perception`); default: the shipped ones.
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Record every carotid trial's episode to MCAP under OUT/episodes (the verdict in its result):
    /// a failure can be opened in the app's replay or in Foxglove.
    #[arg(long)]
    record: bool,
    /// Where --record writes the episodes (default OUT/episodes; a `--jobs` run's shards write
    /// into the run's).
    #[arg(long, hide = true)]
    episodes_dir: Option<PathBuf>,
    /// Run shard I of N of the trials (`--task carotid` and `liver`): trial t (subject seed S + t) is
    /// shard t % N's, with every method or condition. `merge` puts the shards' outputs together
    /// into the unsharded run's.
    #[arg(long, default_value = "0/1")]
    shard: sono_scan::shard::Shard,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

impl EvalArgs {
    /// Where --record writes the episodes.
    fn episodes_dir(&self) -> PathBuf {
        self.episodes_dir
            .clone()
            .unwrap_or_else(|| self.out.join("episodes"))
    }

    /// `--weights`, or the shipped weights of `model`.
    fn weights_or_shipped(&self, model: &str) -> PathBuf {
        self.weights
            .clone()
            .unwrap_or_else(|| sono_policies::weights::path(model))
    }
}

/// The evaluations that are sweeps of trials, and split into shards.
pub const SHARDED_TASKS: [&str; 2] = ["carotid", "liver"];

pub fn run(a: &EvalArgs, command_line: &str) -> Result<()> {
    let split: Split = a.split.parse()?;
    if !a.shard.is_whole() && !SHARDED_TASKS.contains(&a.task.as_str()) {
        anyhow::bail!(
            "--shard {}: --task {} is one model over frames (a minute's work, not a sweep) and runs \
             whole; the sweeps --task {} shard",
            a.shard,
            a.task,
            SHARDED_TASKS.join(" and --task ")
        );
    }
    let start = std::time::Instant::now();
    if a.jobs > 1 && SHARDED_TASKS.contains(&a.task.as_str()) {
        return in_processes(a, command_line, start);
    }
    let (json, table) = match a.task.as_str() {
        "carotid" => carotid(a, split)?,
        "body" => body(a, split)?,
        "liver-perception" => liver::perception(a, split)?,
        "liver" => protocol::evaluate(a, split, a.max_s.unwrap_or(600.0))?,
        _ => landmarks(a, split)?,
    };
    write(
        &a.out,
        &a.task,
        command_line,
        start.elapsed().as_secs_f64(),
        json,
        &table,
    )
}

/// `--jobs N` of a sweep: N processes of shards `j/N` writing beside `OUT` (their episodes into
/// the run's), merged into `OUT` with the run's wall time.
fn in_processes(a: &EvalArgs, command_line: &str, start: std::time::Instant) -> Result<()> {
    let jobs = a.jobs as u64;
    crate::jobs::check_whole(jobs, a.shard)?;
    let parts = crate::jobs::parts_dir(&a.out);
    let dirs: Vec<PathBuf> = sono_scan::shard::Shard::all(jobs)
        .map(|s| parts.join(format!("shard-{}-of-{jobs}", s.index)))
        .collect();
    let episodes = a.episodes_dir();
    let what = if a.task == "liver" { "runs" } else { "trials" };
    crate::jobs::run_children(jobs, what, a.quiet, false, |s| {
        let mut args =
            crate::jobs::own_args_without(&["--jobs", "--shard", "--out", "--episodes-dir"]);
        args.extend([
            "--shard".into(),
            s.to_string().into(),
            "--out".into(),
            dirs[s.index as usize].clone().into(),
            "--episodes-dir".into(),
            episodes.clone().into(),
        ]);
        args
    })?;
    merge(
        &a.out,
        &a.task,
        &dirs,
        command_line,
        Some(start.elapsed().as_secs_f64()),
    )?;
    crate::jobs::remove_parts(&parts)
}

/// Writes `OUT/TASK.json` (the command, its wall time and the result) and `OUT/TASK.md` (the table),
/// and prints the table.
fn write(
    out: &std::path::Path,
    task: &str,
    command_line: &str,
    wall_s: f64,
    result: serde_json::Value,
    table: &str,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let report = Report {
        command: command_line.to_string(),
        wall_s,
        result,
    };
    let json_path = out.join(format!("{task}.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let table_path = out.join(format!("{task}.md"));
    std::fs::write(&table_path, table)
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

/// `merge SHARD_DIR... --out OUT`: the shards' evaluations of `task` (each `SHARD_DIR/TASK.json`)
/// into the unsharded run's JSON and table (and the liver's plot) in `OUT`; its wall time is the
/// shards' summed, or `wall_s` where the caller timed the whole.
pub fn merge(
    out: &std::path::Path,
    task: &str,
    shards: &[PathBuf],
    command_line: &str,
    wall_s: Option<f64>,
) -> Result<()> {
    let mut results = Vec::new();
    let mut summed_s = 0.0;
    for dir in shards {
        let path = dir.join(format!("{task}.json"));
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (a shard's `eval --task {task}` output)",
                path.display()
            )
        })?;
        let report: Report = serde_json::from_str(&text)
            .with_context(|| format!("{}: not an evaluation's output", path.display()))?;
        summed_s += report.wall_s;
        results.push((path, report.result));
    }
    let (json, table) = if task == "liver" {
        protocol::merge(out, results.into_iter().map(|(_, r)| r).collect())?
    } else {
        let parts = results
            .into_iter()
            .map(|(path, r)| {
                serde_json::from_value::<sono_scan::eval::Evaluation>(r)
                    .with_context(|| format!("{}: not a carotid evaluation", path.display()))
            })
            .collect::<Result<Vec<_>>>()?;
        let merged = sono_scan::eval::Evaluation::merge(parts)?;
        let table = merged.table();
        (serde_json::to_value(&merged)?, table)
    };
    write(
        out,
        task,
        command_line,
        wall_s.unwrap_or(summed_s),
        json,
        &table,
    )
}

#[derive(Serialize, serde::Deserialize)]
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
        max_driven_s: a.max_s.unwrap_or(40.0),
        record: a.record.then(|| a.episodes_dir()),
        shard: a.shard,
    };
    if let Some(dir) = &plan.record {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mine = (0..a.trials).filter(|t| a.shard.holds(*t)).count() as u64;
    let bar = bar(a.quiet, mine * a.methods.len() as u64, "trials");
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
    let weights = a.weights_or_shipped(ENCODER_MODEL);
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

/// Frames per subject of the body-keypoint evaluation (spread over the breath).
const BODY_FRAMES_PER_SUBJECT: usize = 4;

/// BMI bins of the body-keypoint table: lower edges (the paper's normal-vector threshold is 24).
const BMI_EDGES: [f64; 4] = [0.0, 24.0, 28.0, 32.0];

/// A BMI bin as the tables write it: `< 24`, `24-28`, `>= 32`.
fn bmi_label(from: f64, to: Option<f64>) -> String {
    match to {
        Some(to) if from == 0.0 => format!("< {to:.0}"),
        Some(to) => format!("{from:.0}-{to:.0}"),
        None => format!(">= {from:.0}"),
    }
}

/// One keypoint's errors in one BMI bin.
#[derive(Debug, Default, Serialize)]
struct KeypointErrors {
    keypoint: &'static str,
    bmi_from: f64,
    bmi_to: Option<f64>,
    frames: usize,
    /// Detections whose pixel had no valid depth around it.
    not_lifted: usize,
    error_mean_mm: f64,
    error_p95_mm: f64,
    pixel_error_mean: f64,
    #[serde(skip)]
    errors_mm: Vec<f64>,
    #[serde(skip)]
    pixel_sum: f64,
}

#[derive(Serialize)]
struct BodyReport {
    weights: PathBuf,
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    frames_per_subject: usize,
    bins: Vec<KeypointErrors>,
}

fn body(a: &EvalArgs, split: Split) -> Result<(serde_json::Value, String)> {
    use sono_policies::body::{BODY_MODEL, BodyDetector, KEYPOINTS};
    use sono_scan::body_frames::for_each_body_frame;
    use sono_scan::region::LIFT_RADIUS_PX;
    use sono_sim::patient::landmarks::BodyKeypoints;
    sono_policies::set_threads(a.jobs);
    let weights = a.weights_or_shipped(BODY_MODEL);
    let detector = BodyDetector::load(&weights)?;
    let bin_of = |bmi: f64| BMI_EDGES.iter().rposition(|e| bmi >= *e).unwrap_or(0);
    let mut bins: Vec<KeypointErrors> = (0..BMI_EDGES.len() * KEYPOINTS)
        .map(|i| {
            let (b, k) = (i / KEYPOINTS, i % KEYPOINTS);
            KeypointErrors {
                keypoint: BodyKeypoints::NAMES[k],
                bmi_from: BMI_EDGES[b],
                bmi_to: BMI_EDGES.get(b + 1).copied(),
                ..KeypointErrors::default()
            }
        })
        .collect();
    let bar = bar(a.quiet, a.trials, "subjects");
    let mut failure = None;
    // A seed of its own, so the frames differ from training's even on a split it saw.
    for_each_body_frame(
        split,
        a.first_subject_seed..a.first_subject_seed + a.trials,
        BODY_FRAMES_PER_SUBJECT,
        0x5eed_b0d7,
        |f| {
            let pixels = match detector.detect(
                &f.frame.rgb,
                &f.frame.depth_m,
                f.frame.width,
                f.frame.height,
            ) {
                Ok(p) => p,
                Err(e) => {
                    failure.get_or_insert(e);
                    return;
                }
            };
            let truth = sono_scan::body_frames::body_target(&f.frame, f.keypoints);
            let b = bin_of(f.subject.bmi);
            for (k, [u, v]) in pixels.into_iter().enumerate() {
                let cell = &mut bins[b * KEYPOINTS + k];
                cell.frames += 1;
                let [tu, tv] = truth.pixel[k].map(f64::from);
                cell.pixel_sum += (u - tu).hypot(v - tv);
                match f.frame.lift(u, v, LIFT_RADIUS_PX) {
                    Some(p) => cell
                        .errors_mm
                        .push((p - f.keypoints.points[k].position_m).norm() * 1e3),
                    None => cell.not_lifted += 1,
                }
            }
        },
        |_| bar.inc(1),
    )?;
    bar.finish_and_clear();
    if let Some(e) = failure {
        return Err(e.into());
    }
    for cell in &mut bins {
        let mut e = std::mem::take(&mut cell.errors_mm);
        e.sort_by(f64::total_cmp);
        if !e.is_empty() {
            cell.error_mean_mm = e.iter().sum::<f64>() / e.len() as f64;
            cell.error_p95_mm = sono_policies::p95(&e);
        }
        cell.pixel_error_mean = cell.pixel_sum / cell.frames.max(1) as f64;
    }
    let mut table = String::from(
        "| keypoint | BMI | frames | error mean / p95 (mm) | pixel error | not lifted |\n|---|---|---|---|---|---|\n",
    );
    for c in bins.iter().filter(|c| c.frames > 0) {
        table += &format!(
            "| {} | {} | {} | {:.1} / {:.1} | {:.2} | {} |\n",
            c.keypoint,
            bmi_label(c.bmi_from, c.bmi_to),
            c.frames,
            c.error_mean_mm,
            c.error_p95_mm,
            c.pixel_error_mean,
            c.not_lifted
        );
    }
    let report = BodyReport {
        weights,
        split,
        subjects: a.trials,
        first_subject_seed: a.first_subject_seed,
        frames_per_subject: BODY_FRAMES_PER_SUBJECT,
        bins,
    };
    Ok((serde_json::to_value(&report)?, table))
}
