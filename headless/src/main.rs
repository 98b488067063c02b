//! `sonodojo-headless`: runs scans without a window, as fast as the CPU allows.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod eval;
mod image;
mod jobs;
mod merge;
mod reconstruct;
mod region;
mod train;
use sono_scan::scan::{RunLimits, ScanOptions, run_scan};
use sono_scan::scenario::{Scenario, SubjectChoice};
use sono_sim::subject::Split;

#[derive(Parser, Debug)]
#[command(
    name = "sonodojo-headless",
    version,
    about = "Headless robotic ultrasound scans"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a scenario from assets/scenarios/ (by name) or a scenario file; writes summary.json and trace.csv.
    Scan {
        /// Scenario name or path.
        #[arg(default_value = "default")]
        scenario: String,
        /// Output folder.
        #[arg(long, default_value = "out/scan")]
        out: PathBuf,
        /// Episode seed (sensor noise and bias); overrides the scenario's.
        #[arg(long)]
        seed: Option<u64>,
        /// Use a generated subject from this split instead of the scenario's subject.
        #[arg(long, value_parser = ["train", "val", "unseen"], requires = "subject_seed")]
        split: Option<String>,
        /// Seed of the generated subject (with --split).
        #[arg(long, requires = "split")]
        subject_seed: Option<u64>,
        /// Hold duration (s, at most 3600); overrides the scenario's.
        #[arg(long, value_parser = bounded(0.0, 3600.0, "s"))]
        hold_s: Option<f64>,
        /// Simulated-time ceiling (s); default twice the routine's nominal duration plus 10 s.
        #[arg(long, value_parser = bounded(1.0, 86400.0, "s"))]
        max_sim_s: Option<f64>,
        /// Wall-clock ceiling (s).
        #[arg(long, default_value_t = 3600.0, value_parser = bounded(1.0, 86400.0, "s"))]
        max_wall_s: f64,
        /// Size ceiling of trace.csv (MB): past it the trace stops and the summary says when.
        #[arg(long, default_value_t = 1024.0, value_parser = bounded(0.001, 1e6, "MB"))]
        max_trace_mb: f64,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Render still images of a named view, of every view, or of a probe pose given with --at: B-mode,
    /// label map and truth, and the wrist and overhead RGB-D cameras (colour and depth PNGs).
    Image {
        /// View name (carotid-low, carotid-bifurcation, carotid-poor-contact, liver-plane-1 to 8) or
        /// "all"; with --at, the file name stem (default "pose").
        view: Option<String>,
        /// Probe position on the skin, world X,Y in metres (x along the body, head toward +x; y toward
        /// the patient's right), instead of a named view.
        #[arg(long, value_name = "X,Y", value_parser = parse_xy, allow_hyphen_values = true)]
        at: Option<(f64, f64)>,
        /// With --at: array direction, degrees from the world y axis toward +x (0 transverse, 90
        /// sagittal).
        #[arg(
            long,
            default_value_t = 0.0,
            requires = "at",
            allow_hyphen_values = true,
            value_parser = bounded(-360.0, 360.0, "degrees")
        )]
        heading_deg: f64,
        /// With --at: rocking tilt about the elevation axis (degrees; lifts one end of the array).
        #[arg(
            long,
            default_value_t = 0.0,
            requires = "at",
            allow_hyphen_values = true,
            value_parser = bounded(-60.0, 60.0, "degrees")
        )]
        tilt_deg: f64,
        /// With --at: fanning tilt about the array axis (degrees; aims the beam toward +-elevation).
        #[arg(
            long,
            default_value_t = 0.0,
            requires = "at",
            allow_hyphen_values = true,
            value_parser = bounded(-60.0, 60.0, "degrees")
        )]
        fan_deg: f64,
        /// With --at: pressing force (N).
        #[arg(long, default_value_t = 5.0, requires = "at", value_parser = bounded(0.0, 35.0, "N"))]
        force_n: f64,
        /// With --at: probe (linear or curvilinear).
        #[arg(long, default_value = "linear", value_parser = ["linear", "curvilinear"], requires = "at")]
        probe: String,
        #[command(flatten)]
        who: SubjectArgs,
        /// Scatterer-field seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "out/images")]
        out: PathBuf,
    },
    /// Record demonstrations of the scripted sonographer, one MCAP episode per subject of the split.
    Collect {
        /// Task: carotid (lower neck to the bifurcation) or liver (the eight standard planes).
        #[arg(long, value_parser = ["carotid", "liver"], default_value = "carotid")]
        task: String,
        #[arg(long, value_parser = ["train", "val", "unseen"], default_value = "train")]
        split: String,
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        episodes: u64,
        /// Seed of the first generated subject (the next episodes take the following seeds).
        #[arg(long, default_value_t = 0)]
        subject_seed: u64,
        /// Seed of the first episode (sensor noise, speckle, the sonographer's style and tremor).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "out/demos")]
        out: PathBuf,
        /// What each episode keeps: `dataset` (what training and replay need: the images where a
        /// decision sees them, the joint states and wrenches at 100 Hz, about a third of the size) or
        /// `full` (every sample at its own rate, as a teleoperation session records).
        #[arg(long, value_parser = ["dataset", "full"], default_value = "dataset")]
        detail: String,
        /// Collect shard I of N of the episodes: episode k is shard k % N's. Shards may write into
        /// one folder; `merge OUT` then writes the collect.json one unsharded run writes.
        #[arg(long, default_value = "0/1")]
        shard: sono_scan::shard::Shard,
        /// Episodes collected at once: N processes, each collecting shard j/N into --out, then
        /// their collect.json as one run's.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
        jobs: u64,
    },
    /// Run one episode of a registered decision maker (see README, "The decision door"): the routine
    /// makes contact, the policy drives; prints the outcome (status, the task's score) as JSON.
    Policy {
        /// A registered policy's name (`hold` and `vs` ship).
        name: String,
        #[arg(long, value_parser = ["carotid", "liver"], default_value = "carotid")]
        task: String,
        #[command(flatten)]
        who: SubjectArgs,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Longest the policy drives before the episode ends unfinished (simulated s).
        #[arg(long, default_value_t = 40.0, value_parser = bounded(0.1, 3600.0, "s"))]
        max_s: f64,
        /// Form each frame in the step it is due, as a recorded episode does, instead of while the
        /// simulation steps on: the same episode in more wall time (to compare).
        #[arg(long)]
        immediate_frames: bool,
    },
    /// Plan the liver scan region (the costal, parallel and medial lines and the planes' start points)
    /// from the overhead camera on a subject; writes region.json and region.png (the plan drawn on the
    /// camera's image). The landmarks are the shipped body-keypoint detector's (or the true ones, --true-landmarks).
    Region {
        #[command(flatten)]
        who: SubjectArgs,
        /// Camera noise seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Plan from the subject's true xiphoid and navel instead of the shipped body-keypoint
        /// detector's (to see the planning alone).
        #[arg(long)]
        true_landmarks: bool,
        /// Output folder.
        #[arg(long, default_value = "out/region")]
        out: PathBuf,
    },
    /// Re-drive the simulation open loop with an episode's recorded operator input and compare the
    /// probe trajectory with the recorded one.
    Replay { episode: PathBuf },
    /// Reconstruct an episode in 3-D: its frames through the tracked probe pose into a voxel grid; the
    /// liver (or the common carotid) with its cavities filled and its surface smoothed; its coverage of
    /// the subject's true structure. Writes intensity.nrrd and structure.nrrd (they open in 3D Slicer),
    /// surface.ply, metrics.json and slices.png (three orthogonal slices and the surface from above).
    Reconstruct {
        episode: PathBuf,
        #[arg(long, default_value = "out/reconstruct")]
        out: PathBuf,
        /// Voxel size (mm).
        #[arg(long, default_value_t = 3.0, value_parser = bounded(0.5, 20.0, "mm"))]
        voxel_mm: f64,
        /// A pixel to its voxel (`nearest`) or shared among the eight around it (`trilinear`).
        #[arg(long, default_value = "nearest")]
        compounding: sono_imaging::reconstruct::Compounding,
        /// The structure's labels: the subject's true anatomy (`truth`), or the shipped liver
        /// segmentation model's reading of each recorded frame (`model`, liver episodes).
        #[arg(long, default_value = "truth")]
        labels: sono_scan::reconstruct::LabelSource,
        /// Taubin smoothing pairs on the surface.
        #[arg(long, default_value_t = 10)]
        smoothing: usize,
    },
    /// Export recorded episodes to another format.
    Export {
        #[command(subcommand)]
        format: ExportFormat,
    },
    /// Rewrite an episode cut short (recorder killed) as a valid, indexed MCAP with all it holds.
    Recover { input: PathBuf, output: PathBuf },
    /// Demonstrate with a gamepad, SpaceMouse or haptic device in real time; the device's buttons start,
    /// stop, discard and mark episodes (MCAP files in --out).
    Teleop {
        #[arg(long, value_parser = ["carotid", "liver"], default_value = "carotid")]
        task: String,
        #[command(flatten)]
        who: SubjectArgs,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Who demonstrates (goes into each episode's metadata and file name).
        #[arg(long, default_value = "operator")]
        operator: String,
        /// Simulated seconds to run after contact (the session then ends, saving an episode in progress).
        #[arg(long, default_value_t = 600.0, value_parser = bounded(1.0, 86400.0, "s"))]
        duration_s: f64,
        /// Address of the haptic bridge (loopback by default).
        #[arg(long, default_value = sono_teleop::haptic::DEFAULT_ADDRESS)]
        haptic: String,
        #[arg(long, default_value = "out/teleop")]
        out: PathBuf,
        /// Do a trainer exercise: its task, subject and seed (instead of --task, --subject and
        /// --seed); each saved episode is judged against it, its debrief beside it, and the attempt
        /// appended to the operator's history in --history.
        #[arg(long)]
        exercise: Option<String>,
        #[arg(long, default_value = "out/trainees")]
        history: PathBuf,
    },
    /// List the teleoperation devices: which are connected, and why the others are not usable.
    Devices,
    /// Train a model (`train encoder`): data from the simulation, checkpoints, loss.csv, the weights
    /// and their manifest in --out; a run started again with the same arguments resumes.
    Train {
        #[command(subcommand)]
        model: train::TrainModel,
    },
    /// Evaluate decision makers (`--task carotid --methods vs,hold`) or the landmark encoder
    /// (`--task landmarks`) on a split's subjects; writes JSON and a markdown table to --out.
    Eval(eval::EvalArgs),
    /// Put the shards of a sharded run together, as one unsharded run writes its output: of
    /// `eval --task carotid|liver --shard I/N`, each shard's output folder's carotid.json or
    /// liver.json into OUT's JSON, table (and plot); of `export lerobot --shard I/N`, the shards' data
    /// sets into the data set OUT; of `collect --shard I/N`, the one folder the shards collected
    /// into, whose collect-shard-I-of-N.json become its collect.json.
    Merge {
        /// The shards' output folders (every shard of the split once, in any order), or a
        /// collection's one folder.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Where the merged output goes (default out/eval for evaluations, out/lerobot for data
        /// sets; a collection's is its folder).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Do a trainer exercise (`assets/exercises/`) without a window, with a headless trainee: the
    /// scripted sonographer, or a deliberately bad operator (`drifting`, `pressing`). Writes the
    /// recorded episode (attempt.mcap), its debrief (debrief.html, debrief.png, best.png, worst.png)
    /// and assessment.json to --out, prints the verdicts, and with --trainee appends the attempt to
    /// that trainee's history.
    Exercise {
        /// A shipped exercise (`exercises` lists them), or a path to an exercise file.
        name: String,
        /// Who does it: scripted, drifting, pressing, or policy:NAME (a registered policy, as
        /// `policy` runs it: vs, ultradp, bc, hold).
        #[arg(long, default_value = "scripted")]
        decider: sono_scan::exercise::trainee::Trainee,
        #[command(flatten)]
        judge: JudgeArgs,
    },
    /// Judge a recorded attempt (a `teleop --exercise` session's episode, or an `exercise` run's)
    /// against an exercise: prints the verdicts, writes the debrief and assessment.json (default
    /// beside the episode, in EPISODE.debrief/), and with --trainee appends it to that trainee's
    /// history.
    Assess {
        episode: PathBuf,
        /// The exercise it was an attempt at (`exercises` lists them), or a path to its file.
        #[arg(long)]
        exercise: String,
        #[command(flatten)]
        judge: JudgeArgs,
    },
    /// List the shipped exercises, in the series' order.
    Exercises,
    /// A trainee's progress: their attempts per exercise, and report.png (the scores over attempts)
    /// beside their history.
    Report {
        #[arg(long)]
        trainee: String,
        #[arg(long, default_value = "out/trainees")]
        history: PathBuf,
    },
    /// Print a generated subject as a preset TOML (save it under assets/subjects/ to reuse it).
    Subject {
        #[arg(long, value_parser = ["train", "val", "unseen"], default_value = "train")]
        split: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Subcommand, Debug)]
enum ExportFormat {
    /// A LeRobot v3.0 data set (meta/info.json, tasks, episodes, stats, Parquet data with inline PNG
    /// images): one row per decision, the observation a policy had (ultrasound, wrist camera, probe
    /// pose, wrench, joints) and the action it took. LeRobot loads it with
    /// `LeRobotDataset(repo_id, root=DATASET_DIR)`.
    Lerobot {
        /// A folder of episodes (`.mcap`, by name): `collect`'s or `eval --record`'s.
        episodes: PathBuf,
        #[arg(long, default_value = "out/lerobot")]
        out: PathBuf,
        /// Rows per second: a row per decision (10), or per ultrasound frame (30: episodes
        /// recorded with every frame, `collect --detail full`; each row's action is the decision in
        /// effect, its move a third of the decision's).
        #[arg(long, default_value_t = 10, value_parser = parse_fps)]
        fps: u32,
        /// Export shard I of N of the folder's episodes (by name: episode k is shard k % N's);
        /// `merge` puts the shards' data sets together into the unsharded export.
        #[arg(long, default_value = "0/1")]
        shard: sono_scan::shard::Shard,
        /// Episodes exported at once: N processes, each exporting shard j/N beside --out, then
        /// merged into it.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
        jobs: u64,
    },
}

/// Writes to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
fn out(text: &str) {
    use std::io::Write;
    let _ = std::io::stdout().write_all(text.as_bytes());
}

macro_rules! outln {
    ($($arg:tt)*) => { out(&(format!($($arg)*) + "\n")) };
}

/// Where an attempt's judgement goes (`exercise`, `assess`).
#[derive(clap::Args, Debug)]
struct JudgeArgs {
    /// Append the attempt to this trainee's history.
    #[arg(long)]
    trainee: Option<String>,
    /// Also run an expert on the same subject and compare (SSIM at matched positions, the path's
    /// distance from the expert's): the scripted sonographer (`--ghost` alone), or a policy
    /// (`--ghost policy:NAME`).
    #[arg(long, value_name = "EXPERT", num_args = 0..=1, default_missing_value = "scripted")]
    ghost: Option<sono_scan::exercise::trainee::Trainee>,
    /// The attempt's folder (`exercise`: default out/exercises/NAME/DECIDER; `assess`: default
    /// beside the episode, EPISODE.debrief/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The trainees' histories (TRAINEE/history.jsonl).
    #[arg(long, default_value = "out/trainees")]
    history: PathBuf,
}

impl JudgeArgs {
    /// The run's options, the folder `default_out` unless --out says.
    fn options(
        self,
        default_out: impl FnOnce() -> PathBuf,
    ) -> sono_scan::exercise::run::RunOptions {
        sono_scan::exercise::run::RunOptions {
            out: self.out.unwrap_or_else(default_out),
            ghost: self.ghost,
            trainee: self.trainee,
            history_dir: self.history,
        }
    }
}

/// Which patient: a preset, or a generated subject of a split.
#[derive(clap::Args, Debug)]
struct SubjectArgs {
    /// Subject preset name.
    #[arg(long, default_value = "default")]
    subject: String,
    /// Use a generated subject from this split instead of the preset.
    #[arg(long, value_parser = ["train", "val", "unseen"], requires = "subject_seed")]
    split: Option<String>,
    #[arg(long, requires = "split")]
    subject_seed: Option<u64>,
}

impl SubjectArgs {
    fn resolve(&self) -> anyhow::Result<sono_sim::subject::Subject> {
        sono_scan::scenario::resolve_subject(
            &self.subject,
            self.split.as_deref(),
            self.subject_seed,
        )
    }
}

/// The command as typed, for manifests and reports.
fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// A command-line number: finite and in `[lo, hi]`, or a message naming the range and its unit.
fn bounded(lo: f64, hi: f64, unit: &'static str) -> impl Fn(&str) -> Result<f64, String> + Clone {
    move |text: &str| match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (lo..=hi).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is outside [{lo}, {hi}] {unit}")),
        Err(_) => Err(format!("`{text}` is not a number ({unit})")),
    }
}

/// An attempt's verdicts, score and debrief, for a person.
fn print_attempt(
    exercise: &sono_scan::exercise::Exercise,
    o: &sono_scan::exercise::run::AttemptOutcome,
) {
    let a = &o.attempt.assessment;
    outln!(
        "{} ({}): {}",
        exercise.title,
        exercise.name,
        exercise.goal.describe()
    );
    outln!("the attempt ended: {}", o.ended);
    for v in &a.verdicts {
        outln!("  {}", v.line);
    }
    outln!(
        "{}: score {:.0} / 100; debrief {}",
        if a.passed { "PASSED" } else { "NOT PASSED" },
        a.score,
        o.debrief.html.display()
    );
}

/// `--fps`: one of the rates an export writes.
fn parse_fps(text: &str) -> Result<u32, String> {
    let rates = sono_scan::lerobot::EXPORT_FPS;
    text.trim()
        .parse::<u32>()
        .ok()
        .filter(|f| rates.contains(f))
        .ok_or_else(|| {
            format!(
                "`{text}`: an export writes {} rows a second",
                rates.map(|r| r.to_string()).join(" or ")
            )
        })
}

/// `X,Y` in metres, both finite.
fn parse_xy(text: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts.as_slice() else {
        return Err(format!("expected X,Y in metres, got `{text}`"));
    };
    let num = |v: &str| match v.parse::<f64>() {
        Ok(n) if n.is_finite() => Ok(n),
        _ => Err(format!(
            "`{v}` in `{text}` is not a finite number of metres"
        )),
    };
    Ok((num(x)?, num(y)?))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Scan {
            scenario,
            out,
            seed,
            split,
            subject_seed,
            hold_s,
            max_sim_s,
            max_wall_s,
            max_trace_mb,
            quiet,
        } => {
            let mut scenario = Scenario::find(&scenario)?;
            if let Some(seed) = seed {
                scenario.seed = seed;
            }
            if let (Some(split), Some(subject_seed)) = (split, subject_seed) {
                let split: Split = split.parse()?;
                scenario.subject = SubjectChoice::Generated {
                    split,
                    seed: subject_seed,
                };
            }
            if let Some(h) = hold_s {
                scenario.routine.hold_s = h;
            }
            let options = ScanOptions {
                out_dir: Some(out.clone()),
                progress: !quiet && std::io::IsTerminal::is_terminal(&std::io::stderr()),
                limits: RunLimits {
                    max_sim_s,
                    max_wall_s,
                    max_trace_bytes: (max_trace_mb * 1e6) as u64,
                },
            };
            let s = run_scan(&scenario, &options)?;
            outln!(
                "scan {}: subject {} seed {}: {:.1} s simulated in {:.2} s (x{:.1} real time); \
                 hold force {:.2} +- {:.2} N (max {:.2}, target {:.1}); max penetration {:.1} mm",
                s.scenario,
                s.subject,
                s.seed,
                s.sim_time_s,
                s.wall_time_s,
                s.real_time_factor,
                s.contact_force_n.mean,
                s.contact_force_n.std,
                s.contact_force_n.max,
                s.target_force_n,
                s.max_penetration_mm
            );
            outln!(
                "wrote {}/summary.json and {}/trace.csv",
                out.display(),
                out.display()
            );
            if let Some(why) = &s.status.failure {
                anyhow::bail!("scan {} failed: {why}", s.scenario);
            }
            Ok(())
        }
        Command::Image {
            view,
            at,
            heading_deg,
            tilt_deg,
            fan_deg,
            force_n,
            probe,
            who,
            seed,
            out,
        } => {
            let subject = who.resolve()?;
            let views: Vec<(String, sono_imaging::views::ViewSpec)> = if let Some((x_m, y_m)) = at {
                let pose = sono_imaging::views::SkinPose {
                    x_m,
                    y_m,
                    heading_deg,
                    tilt_deg,
                    fan_deg,
                    force_n,
                    probe: if probe == "linear" {
                        sono_imaging::views::LINEAR_PROBE
                    } else {
                        sono_imaging::views::CURVILINEAR_PROBE
                    },
                };
                let name = view.unwrap_or_else(|| "pose".into());
                vec![(name, sono_scan::views::pose_spec(&subject, &pose)?)]
            } else {
                let names: Vec<String> = match view.as_deref() {
                    None | Some("all") => sono_imaging::views::VIEW_NAMES
                        .iter()
                        .map(|v| v.to_string())
                        .collect(),
                    Some(v) => vec![v.to_string()],
                };
                names
                    .into_iter()
                    .map(|v| sono_scan::views::view_spec(&subject, &v).map(|s| (v, s)))
                    .collect::<anyhow::Result<_>>()?
            };
            for (v, spec) in views {
                let mut written = image::write_view(&subject, &v, &spec, seed, &out)?;
                written.extend(image::write_cameras(&subject, &v, &spec, seed, &out)?);
                outln!("{v}: wrote {}", written.join(", "));
            }
            Ok(())
        }
        Command::Collect {
            task,
            split,
            episodes,
            subject_seed,
            seed,
            out,
            detail,
            shard,
            jobs,
        } => {
            jobs::check_whole(jobs, shard)?;
            let mut collection = sono_scan::collect::Collection::new(
                task.parse()?,
                split.parse()?,
                episodes as usize,
                &out,
            )
            .seeds(subject_seed, seed);
            if detail == "full" {
                collection.detail = sono_record::plugin::Detail::Full;
            }
            collection.shard = shard;
            let outcomes = if jobs > 1 {
                // A shard whose demonstrations failed still wrote its summary; one that did not
                // finish did not, and the merge names it.
                let ran = jobs::run_children(jobs, "episodes", true, true, |s| {
                    let mut args = jobs::own_args_without(&["--jobs", "--shard"]);
                    args.extend(["--shard".into(), s.to_string().into()]);
                    args
                });
                match sono_scan::collect::merge_collection(&out) {
                    Ok(outcomes) => outcomes,
                    Err(e) => return Err(ran.err().unwrap_or(e)),
                }
            } else {
                sono_scan::collect::collect(&collection, |o| {
                    if o.task == sono_scan::task::Task::Liver {
                        let found: Vec<String> = o
                            .planes
                            .iter()
                            .map(|p| format!("{}{}", p.plane, if p.found { "" } else { "?" }))
                            .collect();
                        outln!(
                            "{}: {} ({}), planes {} in {:.1} s",
                            o.path.display(),
                            if o.success { "success" } else { "failure" },
                            o.reason,
                            found.join(" "),
                            o.scan_duration_s
                        );
                        return;
                    }
                    outln!(
                        "{}: {} ({}), artery centred {:.1} % of {} frames (mean offset {:.2} mm), {:.1} s, {:.0} mm scanned",
                        o.path.display(),
                        if o.success { "success" } else { "failure" },
                        o.reason,
                        100.0 * o.centred_share,
                        o.frames,
                        o.mean_offset_mm,
                        o.scan_duration_s,
                        o.scanned_mm
                    );
                })?
            };
            let ok = outcomes.iter().filter(|o| o.success).count();
            outln!(
                "{ok}/{} demonstrations succeeded; summary in {}",
                outcomes.len(),
                out.join(sono_scan::collect::summary_name(shard)).display()
            );
            if let Some(failed) = outcomes.iter().find(|o| !o.success) {
                anyhow::bail!(
                    "{} of {} demonstrations failed; the first, {}: {}",
                    outcomes.len() - ok,
                    outcomes.len(),
                    failed.path.display(),
                    failed.reason
                );
            }
            Ok(())
        }
        Command::Region {
            who,
            seed,
            true_landmarks,
            out,
        } => {
            outln!(
                "{}",
                region::run(who.resolve()?, seed, true_landmarks, &out)?
            );
            Ok(())
        }
        Command::Policy {
            name,
            task,
            who,
            seed,
            max_s,
            immediate_frames,
        } => {
            use sono_scan::decide::{ActiveDecider, DECISION_PERIOD_S, run_decider};
            let task = task.parse()?;
            let policy = sono_scan::policies::PolicyRegistry::builtin().make(&name, task)?;
            let subject = who.resolve()?;
            let mut active =
                ActiveDecider::policy(policy, task, subject.id.clone(), seed, DECISION_PERIOD_S);
            if immediate_frames {
                active = active.immediate_frames();
            }
            let outcome = run_decider(task, subject, seed, active, max_s)?;
            out(&serde_json::to_string_pretty(&outcome)?);
            Ok(())
        }
        Command::Export {
            format:
                ExportFormat::Lerobot {
                    episodes,
                    out,
                    fps,
                    shard,
                    jobs,
                },
        } => {
            jobs::check_whole(jobs, shard)?;
            if jobs > 1 {
                let parts = jobs::parts_dir(&out);
                let dirs: Vec<PathBuf> = sono_scan::shard::Shard::all(jobs)
                    .map(|s| parts.join(format!("shard-{}-of-{jobs}", s.index)))
                    .collect();
                jobs::run_children(jobs, "episodes", false, false, |s| {
                    let mut args = jobs::own_args_without(&["--jobs", "--shard", "--out"]);
                    args.extend([
                        "--shard".into(),
                        s.to_string().into(),
                        "--out".into(),
                        dirs[s.index as usize].clone().into(),
                    ]);
                    args
                })?;
                outln!("{}", sono_scan::lerobot::merge(&dirs, &out)?);
                jobs::remove_parts(&parts)?;
            } else {
                outln!(
                    "{}",
                    sono_scan::lerobot::export(&episodes, &out, fps, shard)?
                );
            }
            Ok(())
        }
        Command::Reconstruct {
            episode,
            out,
            voxel_mm,
            compounding,
            labels,
            smoothing,
        } => {
            let options = sono_scan::reconstruct::ReconstructOptions {
                voxel_m: voxel_mm * 1e-3,
                compounding,
                labels,
                smoothing_iterations: smoothing,
            };
            outln!("{}", reconstruct::run(&episode, &options, &out)?);
            Ok(())
        }
        Command::Replay { episode } => {
            let r = sono_scan::replay::replay_episode(&episode)?;
            outln!(
                "{}: replayed {} inputs; probe pose vs recording over {} samples: max {:.3e} m, {:.3e} rad",
                r.path.display(),
                r.inputs_applied,
                r.compared_poses,
                r.max_position_error_m,
                r.max_rotation_error_rad
            );
            if let Some(why) = &r.status.failure {
                anyhow::bail!("{}: the replayed run failed: {why}", r.path.display());
            }
            Ok(())
        }
        Command::Recover { input, output } => {
            let r = sono_record::recover::recover(&input, &output)?;
            outln!("{} -> {}: {r}", input.display(), output.display());
            Ok(())
        }
        Command::Teleop {
            task,
            who,
            seed,
            operator,
            duration_s,
            haptic,
            out,
            exercise,
            history,
        } => {
            let exercise = exercise
                .map(|e| sono_scan::exercise::Exercise::find(&e))
                .transpose()?;
            let (task, subject, subject_seed, seed) = match &exercise {
                Some(e) => {
                    let (subject, subject_seed) = e.subject.resolve()?;
                    (e.task, subject, subject_seed, e.setup.seed)
                }
                None => (task.parse()?, who.resolve()?, who.subject_seed, seed),
            };
            let trainee = operator.clone();
            if exercise.is_some() {
                // The history's name, checked before the session rather than after it.
                sono_scan::exercise::history::history_path(&history, &trainee)?;
            }
            let options = sono_scan::teleop::TeleopOptions {
                task,
                subject,
                subject_seed,
                seed,
                out,
                operator,
                devices: sono_teleop::plugin::TeleopPlugin {
                    gamepad: true,
                    keyboard: false,
                    spacemouse: true,
                    haptic_address: Some(haptic),
                },
                real_time: true,
            };
            let saved = sono_scan::teleop::run_teleop(&options, duration_s, |l| outln!("{l}"))?;
            outln!("{} episodes saved", saved.len());
            if let Some(exercise) = &exercise {
                for episode in &saved {
                    let options = sono_scan::exercise::run::RunOptions {
                        out: episode.with_extension("debrief"),
                        ghost: None,
                        trainee: Some(trainee.clone()),
                        history_dir: history.clone(),
                    };
                    let o = sono_scan::exercise::run::judge(exercise, episode, "teleop", &options)?;
                    print_attempt(exercise, &o);
                }
            }
            Ok(())
        }
        Command::Train { model } => train::run(model, &command_line()),
        Command::Eval(args) => eval::run(&args, &command_line()),
        Command::Merge { shards, out } => merge::run(&shards, out, &command_line()),
        Command::Exercise {
            name,
            decider,
            judge,
        } => {
            use sono_scan::exercise::{Exercise, run};
            let exercise = Exercise::find(&name)?;
            let options = judge.options(|| {
                PathBuf::from("out/exercises")
                    .join(&exercise.name)
                    .join(decider.as_str().replace(':', "-"))
            });
            print_attempt(&exercise, &run::run(&exercise, &decider, &options)?);
            Ok(())
        }
        Command::Assess {
            episode,
            exercise,
            judge,
        } => {
            use sono_scan::exercise::{Exercise, run};
            let exercise = Exercise::find(&exercise)?;
            let options = judge.options(|| episode.with_extension("debrief"));
            print_attempt(
                &exercise,
                &run::judge(&exercise, &episode, "recorded", &options)?,
            );
            Ok(())
        }
        Command::Exercises => {
            for e in sono_scan::exercise::shipped()? {
                outln!(
                    "{:>2} {:<28} {} ({}; {})",
                    e.level,
                    e.name,
                    e.title,
                    e.goal.describe(),
                    e.setup.probe
                );
            }
            Ok(())
        }
        Command::Report { trainee, history } => {
            use sono_scan::exercise::history as h;
            let path = h::history_path(&history, &trainee)?;
            let read = h::read(&path)?;
            if read.attempts.is_empty() {
                anyhow::bail!("{}: no attempts of {trainee} yet", path.display());
            }
            if read.torn_bytes > 0 {
                outln!(
                    "({}: {} bytes of an attempt cut short by a crash are not read)",
                    path.display(),
                    read.torn_bytes
                );
            }
            let progress = h::progress(&read.attempts);
            out(&h::progress_table(&trainee, &progress));
            let png = path.with_file_name("report.png");
            h::plot_progress(&png, &trainee, &progress)?;
            outln!("wrote {}", png.display());
            Ok(())
        }
        Command::Devices => {
            use sono_teleop::plugin::{TeleopDevices, TeleopPlugin};
            let (mut devices, mut teleop) = TeleopDevices::open(&TeleopPlugin::default());
            devices.poll(&mut teleop, &Default::default());
            for (name, status) in &teleop.status {
                outln!("{name:>10}: {status}");
            }
            Ok(())
        }
        Command::Subject { split, seed } => {
            let subject = sono_sim::subject::Subject::generate(split.parse()?, seed);
            out(&toml::to_string(&subject)?);
            Ok(())
        }
    }
}
