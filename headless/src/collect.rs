//! `collect`: demonstrations by the scripted sonographer, one MCAP episode each, and `replay`: an
//! episode's recorded operator input re-driving the simulation open loop.
//!
//! An episode runs the demo scenario's calibration, approach and contact ramp; at the first step of the
//! hold the force-impedance controller switches to assist mode (zero stiffness and damping, force loop
//! along the probe axis), imaging starts, and the sonographer pushes on the probe until it ends the
//! episode. Recording starts there too.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use bevy::app::{App, FixedUpdate};
use bevy::ecs::prelude::*;
use nalgebra::Isometry3;
use serde::Serialize;
use sono_control::plugin::{ActiveRoutine, Controllers, OperatorCommand, run_routine};
use sono_control::routine::Phase;
use sono_control::target::{DriveMode, OperatorInput};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig};
use sono_imaging::plugin::{ImagingPlugin, LatestUltrasound, UltrasoundImager};
use sono_imaging::speckle::ScatterField;
use sono_record::messages::Sample;
use sono_record::plugin::{Marks, RecordPlugin, Recording, Sink, step_ns};
use sono_record::prelude::*;
use sono_scan::liver::{LiverConfig, LiverPerception, LiverSonographer, PlaneGoal, PlaneVisit};
use sono_scan::metrics::CentringScore;
use sono_scan::sonographer::{
    ArteryInView, Perception, ProbeState, ScriptedSonographer, SonographerConfig, SonographerPhase,
};
use sono_sim::plugin::{Sim, SimSystems};
use sono_sim::subject::{Split, Subject};

use crate::scan::{RunLimits, ScanApp};
use crate::scenario::{Landmark, Scenario, resolve_subject};
use sono_scan::status::{Ending, RunStatus};

/// The scenario every carotid demonstration starts from.
pub const CAROTID_DEMO_SCENARIO: &str = "carotid_demo";

/// The scripted sonographer of a task.
pub(crate) enum Demonstrator {
    Carotid(Box<ScriptedSonographer>),
    Liver(Box<LiverSonographer>),
}

impl Demonstrator {
    fn take_marks(&mut self) -> Vec<(f64, String)> {
        match self {
            Demonstrator::Carotid(s) => s.take_marks(),
            Demonstrator::Liver(s) => s.take_marks(),
        }
    }

    fn reaction_delay_s(&self) -> f64 {
        match self {
            Demonstrator::Carotid(s) => s.reaction_delay_s(),
            Demonstrator::Liver(s) => s.reaction_delay_s(),
        }
    }
}

/// The demonstrator in the app: the sonographer, when it started and how it scores.
#[derive(Resource)]
pub(crate) struct Demo {
    sonographer: Demonstrator,
    /// Step at which assist mode began.
    started_step: Option<u64>,
    frames_seen: u64,
    centring: CentringScore,
    seed: u64,
    /// Set when the sonographer ends the episode: (success, reason, sim time s).
    ended: Option<(bool, String, f64)>,
}

impl Demo {
    pub(crate) fn new(sonographer: Demonstrator, seed: u64) -> Self {
        Self {
            sonographer,
            started_step: None,
            frames_seen: 0,
            centring: CentringScore::default(),
            seed,
            ended: None,
        }
    }
}

/// `Decide` (after the routine): at the first hold step switch to assist, then let the sonographer act.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
pub(crate) fn drive_sonographer(
    mut commands: Commands,
    mut demo: ResMut<Demo>,
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    latest: Option<Res<LatestUltrasound>>,
    mut controllers: ResMut<Controllers>,
    mut operator: ResMut<OperatorCommand>,
    mut marks: ResMut<Marks>,
) {
    if demo.ended.is_some() {
        return;
    }
    let s = sim.0.state();
    if demo.started_step.is_none() {
        if routine.routine.phase() != Phase::Hold {
            return;
        }
        demo.started_step = Some(s.step);
        start_assist(&mut controllers, &mut operator);
        commands.insert_resource(imager_for(&sim.0, demo.seed));
    }
    if let Some(latest) = latest
        && latest.frames_rendered > demo.frames_seen
        && let Some(frame) = &latest.frame
    {
        demo.frames_seen = latest.frames_rendered;
        let t = &frame.truth;
        let demo = &mut *demo;
        match &mut demo.sonographer {
            Demonstrator::Carotid(sonographer) => {
                let offset = t.artery_offset(frame.width);
                demo.centring
                    .push(offset.map(|a| (a.lateral_m, a.lateral_px)));
                let artery = offset.map(|a| ArteryInView {
                    lateral_offset_m: a.lateral_m,
                    depth_m: a.depth_m,
                });
                sonographer.perceive(Perception {
                    time_s: latest.time_s,
                    artery,
                    bifurcation_visible: t.bifurcation_visible,
                    coupled_fraction: t.coupled_fraction,
                });
            }
            Demonstrator::Liver(sonographer) => {
                demo.centring.push(None);
                sonographer.perceive(LiverPerception {
                    time_s: latest.time_s,
                    liver_plane: t.liver_plane,
                    coupled_fraction: t.coupled_fraction,
                });
            }
        }
    }
    let probe = ProbeState {
        time_s: s.time_s,
        world_from_probe: s.world_from_probe,
    };
    let dt_s = sim.0.config.dt_s;
    let (input, ended) = match &mut demo.sonographer {
        Demonstrator::Carotid(sonographer) => {
            let input = sonographer.act(&probe, dt_s);
            let ended = match sonographer.phase() {
                SonographerPhase::Done { success, reason } => Some((success, reason.to_string())),
                _ => None,
            };
            (input, ended)
        }
        Demonstrator::Liver(sonographer) => {
            let input = sonographer.act(&probe, dt_s);
            let ended = sonographer.done().then(|| {
                let found = sonographer.visits().iter().filter(|v| v.found).count();
                let total = sonographer.visits().len();
                (found == total, format!("{found} of {total} planes found"))
            });
            (input, ended)
        }
    };
    operator.input = input;
    marks.0.extend(demo.sonographer.take_marks());
    if let Some((success, reason)) = ended {
        demo.ended = Some((success, reason, s.time_s));
    }
}

/// The ultrasound imager of the sim's probe and subject (imaging starts when it is inserted).
pub fn imager_for(world: &sono_sim::world::SimWorld, scatter_seed: u64) -> UltrasoundImager {
    UltrasoundImager {
        renderer: BmodeRenderer::new(ImagingConfig::for_probe(&world.probe)),
        anatomy: PatientAnatomy::new(&world.subject),
        scatter: ScatterField { seed: scatter_seed },
    }
}

/// Assist mode: the force-impedance controller with every stiffness and damping zero but the force loop.
pub(crate) fn start_assist(controllers: &mut Controllers, operator: &mut OperatorCommand) {
    let assist = controllers.force_impedance.gains.assist();
    controllers.force_impedance.set_gains(assist);
    operator.mode = DriveMode::Assist;
}

/// The demonstration tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Transverse carotid scan from the lower neck to the bifurcation (UltraDP).
    Carotid,
    /// The eight liver standard planes (the abdominal system).
    Liver,
}

impl Task {
    pub fn as_str(self) -> &'static str {
        match self {
            Task::Carotid => "carotid",
            Task::Liver => "liver",
        }
    }
}

impl std::str::FromStr for Task {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "carotid" => Ok(Task::Carotid),
            "liver" => Ok(Task::Liver),
            other => bail!("unknown task `{other}` (known: carotid, liver)"),
        }
    }
}

/// The outcome of one demonstration.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeOutcome {
    pub task: Task,
    pub path: PathBuf,
    pub subject: String,
    pub split: String,
    pub subject_seed: Option<u64>,
    pub seed: u64,
    pub success: bool,
    pub reason: String,
    /// Carotid: share of the ultrasound frames during the scan with the artery centred
    /// (`sono_scan::metrics::CENTRED_TOLERANCE_M`).
    pub centred_share: f64,
    pub mean_offset_mm: f64,
    pub mean_offset_px: f64,
    pub frames: u64,
    pub scan_duration_s: f64,
    pub scanned_mm: f64,
    /// Liver: each plane, found or not, and how long its search took.
    pub planes: Vec<PlaneVisit>,
    pub reaction_delay_s: f64,
    pub messages: u64,
    pub safety_events: usize,
}

/// The scenario a task's demonstrations start from.
pub const LIVER_DEMO_SCENARIO: &str = "liver_demo";

/// The scenario of `task` with episode `seed`, its start placed for `subject`: the liver protocol
/// starts over plane 1's skin site.
pub(crate) fn demo_scenario(task: Task, subject: &Subject, seed: u64) -> Result<Scenario> {
    let mut scenario = Scenario::find(match task {
        Task::Carotid => CAROTID_DEMO_SCENARIO,
        Task::Liver => LIVER_DEMO_SCENARIO,
    })?;
    scenario.seed = seed;
    if task == Task::Liver {
        let goals = liver_goals(subject)?;
        let p = goals[0].world_from_probe.translation.vector;
        scenario.landmark = Landmark::SkinAbove { x_m: p.x, y_m: p.y };
    }
    Ok(scenario)
}

/// The liver planes of `subject` in the paper's order (1-6, 7, 8), as target poses.
pub(crate) fn liver_goals(subject: &Subject) -> Result<Vec<PlaneGoal>> {
    use sono_imaging::planes::LiverPlanes;
    use sono_imaging::torso::TorsoAnatomy;
    let body = sono_sim::patient::body::PatientBody::from_subject(subject);
    let planes = LiverPlanes::new(subject, &body, &TorsoAnatomy::new(subject));
    (1..=8)
        .map(|n| {
            let t = planes
                .target(n)
                .with_context(|| format!("subject `{}` has no target for plane {n}", subject.id))?;
            Ok(PlaneGoal {
                plane: n,
                world_from_probe: t.world_from_probe(),
            })
        })
        .collect()
}

/// Records one demonstration of the scripted sonographer on `task` to `path`.
pub fn collect_episode(
    task: Task,
    subject: Subject,
    subject_seed: Option<u64>,
    seed: u64,
    path: &Path,
) -> Result<EpisodeOutcome> {
    let scenario = demo_scenario(task, &subject, seed)?;
    let mut extra: std::collections::BTreeMap<String, String> =
        [("scenario".to_string(), scenario.name.clone())].into();
    if let Landmark::SkinAbove { x_m, y_m } = scenario.landmark {
        extra.insert("landmark_x_m".into(), format!("{x_m:?}"));
        extra.insert("landmark_y_m".into(), format!("{y_m:?}"));
    }
    let meta = EpisodeMeta {
        task: task.as_str().into(),
        subject: subject.id.clone(),
        split: subject.split.as_str().into(),
        subject_seed,
        seed,
        operator: "scripted-sonographer".into(),
        device: "scripted".into(),
        probe: scenario.probe.clone(),
        controller: scenario.controller.as_str().into(),
        extra,
    };
    let sonographer = match task {
        Task::Carotid => Demonstrator::Carotid(Box::new(ScriptedSonographer::new(
            SonographerConfig::default(),
            seed,
        ))),
        Task::Liver => Demonstrator::Liver(Box::new(LiverSonographer::new(
            liver_goals(&subject)?,
            LiverConfig::default(),
            seed,
        ))),
    };
    let max_demo_s = match task {
        Task::Carotid => SonographerConfig::default().max_duration_s,
        Task::Liver => 8.0 * LiverConfig::default().plane_timeout_s,
    };
    let recorder = EpisodeRecorder::create(path, &meta, RecorderConfig::default())?;
    let controller = scenario.controller.as_str().to_string();
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app: &mut App| {
        app.add_plugins((ImagingPlugin::default(), RecordPlugin))
            .insert_resource(Demo::new(sonographer, seed))
            .insert_resource(Recording::new(Sink::Episode(Some(recorder)), controller))
            .add_systems(
                FixedUpdate,
                drive_sonographer
                    .in_set(SimSystems::Decide)
                    .after(run_routine),
            );
    })?;
    let limits = RunLimits {
        max_sim_s: Some(scan.expected_duration_s() + max_demo_s + 10.0),
        ..RunLimits::default()
    };
    let mut demo_end = None;
    scan.run_until(
        &limits,
        |scan| {
            let e = scan.app.world().resource::<Demo>().ended.clone()?;
            let ending = if e.0 {
                Ending::Completed
            } else {
                Ending::GaveUp {
                    reason: e.1.clone(),
                }
            };
            demo_end = Some(e);
            Some(ending)
        },
        |_| {},
    )?;
    // One verdict for every run: the demonstration's own, unless safety, no contact or a ceiling
    // overrules it.
    let status = scan.run_status();
    let end_now_s = scan.sim().state().time_s;
    let (success, reason, end_s) = match (demo_end, &status.failure) {
        (Some((ok, reason, end_s)), None) => (ok, reason, end_s),
        (Some((_, _, end_s)), Some(why)) => (false, why.clone(), end_s),
        (None, why) => (false, why.clone().unwrap_or_default(), end_now_s),
    };
    let safety_events = scan.safety().log.len();
    let dt_s = scan.sim().config.dt_s;
    let world = scan.app.world_mut();
    let demo = world.resource::<Demo>();
    let start_s = demo.started_step.map_or(0.0, |n| n as f64 * dt_s);
    let centring = demo.centring;
    let delay_s = demo.sonographer.reaction_delay_s();
    let (scanned_m, planes) = match &demo.sonographer {
        Demonstrator::Carotid(s) => (s.scanned_m(), Vec::new()),
        Demonstrator::Liver(s) => (0.0, s.visits().to_vec()),
    };
    let recorder = match &mut world.resource_mut::<Recording>().sink {
        Sink::Episode(r) => r.take(),
        Sink::Session(_) => None,
    }
    .context("the recorder was already closed")?;
    let stats = recorder.finish(EpisodeResult {
        success,
        duration_s: end_s - start_s,
        notes: reason.clone(),
    })?;
    let subject = &scan.sim().subject;
    Ok(EpisodeOutcome {
        task,
        path: path.to_path_buf(),
        subject: subject.id.clone(),
        split: subject.split.as_str().into(),
        subject_seed,
        seed,
        success,
        reason,
        centred_share: centring.centred_share(),
        mean_offset_mm: centring.mean_offset_mm(),
        mean_offset_px: centring.mean_offset_px(),
        frames: centring.frames,
        scan_duration_s: end_s - start_s,
        scanned_mm: scanned_m * 1e3,
        planes,
        reaction_delay_s: delay_s,
        messages: stats.messages,
        safety_events,
    })
}

/// Records one carotid demonstration (see [`collect_episode`]).
pub fn collect_carotid_episode(
    subject: Subject,
    subject_seed: Option<u64>,
    seed: u64,
    path: &Path,
) -> Result<EpisodeOutcome> {
    collect_episode(Task::Carotid, subject, subject_seed, seed, path)
}

/// `collect --task T --split S --episodes N`: subjects `first_subject_seed ..` of the split, one
/// episode each, episode seeds `seed ..`.
pub fn collect(
    task: Task,
    split: Split,
    episodes: usize,
    first_subject_seed: u64,
    seed: u64,
    out: &Path,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut outcomes = Vec::with_capacity(episodes);
    for k in 0..episodes as u64 {
        let subject_seed = first_subject_seed + k;
        let subject = Subject::generate(split, subject_seed);
        let path = out.join(format!(
            "{}-{}-{subject_seed:04}-seed{}.mcap",
            task.as_str(),
            split.as_str(),
            seed + k
        ));
        let outcome = collect_episode(task, subject, Some(subject_seed), seed + k, &path)?;
        on_episode(&outcome);
        outcomes.push(outcome);
    }
    let summary = out.join("collect.json");
    std::fs::write(&summary, serde_json::to_string_pretty(&outcomes)? + "\n")
        .with_context(|| format!("cannot write {}", summary.display()))?;
    Ok(outcomes)
}

/// Carotid demonstrations (see [`collect`]).
pub fn collect_carotid(
    split: Split,
    episodes: usize,
    first_subject_seed: u64,
    seed: u64,
    out: &Path,
    on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>> {
    collect(
        Task::Carotid,
        split,
        episodes,
        first_subject_seed,
        seed,
        out,
        on_episode,
    )
}

/// Recorded operator input, applied at the steps it was recorded for.
#[derive(Resource)]
struct ReplayInputs {
    inputs: VecDeque<(u64, OperatorInput)>,
    assist_from_ns: u64,
    started: bool,
}

/// `Decide` (after the routine): the recorded input of this step, and assist mode from when it began.
fn replay_inputs(
    mut replay: ResMut<ReplayInputs>,
    sim: Res<Sim>,
    mut controllers: ResMut<Controllers>,
    mut operator: ResMut<OperatorCommand>,
) {
    let t = step_ns(sim.0.state().step, sim.0.config.dt_s);
    if !replay.started && t >= replay.assist_from_ns {
        replay.started = true;
        start_assist(&mut controllers, &mut operator);
    }
    while let Some(&(ti, input)) = replay.inputs.front() {
        if ti > t {
            break;
        }
        replay.inputs.pop_front();
        if ti == t {
            operator.input = input;
        }
    }
}

/// How closely a replay followed the recording.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayReport {
    pub path: PathBuf,
    pub compared_poses: usize,
    pub max_position_error_m: f64,
    pub max_rotation_error_rad: f64,
    pub inputs_applied: usize,
    /// The replayed run's own status (a replay that the supervisor stopped is no success).
    pub status: RunStatus,
}

/// Re-drives the simulation with `path`'s recorded operator input (open loop) and compares the probe
/// trajectory with the recorded one.
/// The scenario and subject an episode was recorded with (from its metadata).
pub fn episode_scenario(episode: &Episode) -> Result<(Scenario, Subject)> {
    let (meta, path) = (&episode.meta, &episode.path);
    let subject = resolve_subject(&meta.subject, Some(&meta.split), meta.subject_seed)
        .with_context(|| format!("{}: subject `{}`", path.display(), meta.subject))?;
    let scenario_name = meta
        .extra
        .get("scenario")
        .cloned()
        .unwrap_or_else(|| CAROTID_DEMO_SCENARIO.into());
    let mut scenario = Scenario::find(&scenario_name)?;
    scenario.seed = meta.seed;
    let coordinate = |k: &str| {
        meta.extra.get(k).map(|v| {
            v.parse::<f64>().with_context(|| {
                format!("{}: metadata `{k}` = `{v}` is not a number", path.display())
            })
        })
    };
    if let (Some(x), Some(y)) = (coordinate("landmark_x_m"), coordinate("landmark_y_m")) {
        scenario.landmark = Landmark::SkinAbove { x_m: x?, y_m: y? };
    }
    Ok((scenario, subject))
}

pub fn replay_episode(path: &Path) -> Result<ReplayReport> {
    let episode = Episode::open(path)?;
    let (scenario, subject) = episode_scenario(&episode)?;
    let inputs: VecDeque<(u64, OperatorInput)> = episode
        .samples
        .iter()
        .filter_map(|(t, s)| match s {
            Sample::Operator(i) => Some((*t, *i)),
            _ => None,
        })
        .collect();
    let Some(&(assist_from_ns, _)) = inputs.front() else {
        bail!("{}: no operator input recorded", path.display());
    };
    let recorded: Vec<(u64, Isometry3<f64>)> = episode
        .samples
        .iter()
        .filter_map(|(t, s)| match s {
            Sample::ProbePose(p) => Some((*t, *p)),
            _ => None,
        })
        .collect();
    let n_inputs = inputs.len();
    let end_ns = inputs.back().map_or(0, |(t, _)| *t);
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app: &mut App| {
        app.insert_resource(ReplayInputs {
            inputs,
            assist_from_ns,
            started: false,
        })
        .add_systems(
            FixedUpdate,
            replay_inputs.in_set(SimSystems::Decide).after(run_routine),
        );
    })?;
    let mut report = ReplayReport {
        path: path.to_path_buf(),
        compared_poses: 0,
        max_position_error_m: 0.0,
        max_rotation_error_rad: 0.0,
        inputs_applied: n_inputs,
        status: scan.run_status(),
    };
    let mut next = 0;
    while step_ns(scan.sim().state().step, scan.sim().config.dt_s) <= end_ns {
        scan.update()?;
        // Compare every recorded pose whose time this update passed (the app steps 10 ms at a time,
        // poses are every 10 ms: compare at equal times only).
        let s = scan.sim().state();
        let now = step_ns(s.step, scan.sim().config.dt_s);
        while next < recorded.len() && recorded[next].0 < now {
            next += 1;
        }
        if next < recorded.len() && recorded[next].0 == now {
            let p = &recorded[next].1;
            report.compared_poses += 1;
            report.max_position_error_m = report
                .max_position_error_m
                .max((p.translation.vector - s.world_from_probe.translation.vector).norm());
            report.max_rotation_error_rad = report
                .max_rotation_error_rad
                .max(p.rotation.angle_to(&s.world_from_probe.rotation));
            next += 1;
        }
    }
    if report.compared_poses == 0 {
        bail!("{}: no recorded probe pose to compare with", path.display());
    }
    scan.end(Ending::Completed);
    report.status = scan.run_status();
    Ok(report)
}
