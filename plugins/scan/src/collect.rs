//! `collect`: demonstrations by the scripted sonographer, one MCAP episode each. An episode runs the
//! demo scenario's calibration, approach and contact ramp, then the sonographer in assist mode
//! ([`crate::demo`]); recording starts at the hand-over. The episodes are a data set's
//! ([`Detail::Dataset`]: the decisions' frames, sensors at 100 Hz, compact PNG) unless told otherwise.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use bevy::app::App;
use serde::Serialize;
use sono_imaging::plugin::ImagingPlugin;
use sono_record::plugin::{Detail, RecordPlugin, Recording, Sink};
use sono_record::prelude::*;
use sono_sim::subject::{Split, Subject};

use crate::decide::{ActiveDecider, set_decider};
use crate::demo::scripted_sonographer;
use crate::liver::{LiverConfig, PlaneVisit};
use crate::metrics::TaskScore;
use crate::scan::{RunLimits, ScanApp};
use crate::scenario::{Landmark, Scenario};
use crate::sonographer::SonographerConfig;
use crate::status::Ending;
use crate::task::{Task, demo_scenario};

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
    /// (`crate::metrics::CENTRED_TOLERANCE_M`).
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

/// An episode's metadata from its scenario: the task, the subject, the seeds, who drove it and with what
/// (`(operator, device)`), the probe and controller, and under `extra` the scenario's name and, for a
/// start given as a skin point, its coordinates (what `replay` rebuilds the scene from).
pub fn episode_meta(
    task: Task,
    subject: &Subject,
    subject_seed: Option<u64>,
    seed: u64,
    (operator, device): (&str, &str),
    scenario: &Scenario,
) -> EpisodeMeta {
    let mut meta = EpisodeMeta {
        task: task.as_str().into(),
        subject: subject.id.clone(),
        split: subject.split.as_str().into(),
        subject_seed,
        seed,
        operator: operator.into(),
        device: device.into(),
        probe: scenario.probe.clone(),
        controller: scenario.controller.as_str().into(),
        extra: [("scenario".to_string(), scenario.name.clone())].into(),
    };
    if let Landmark::SkinAbove { x_m, y_m } = scenario.landmark {
        meta.extra.insert("landmark_x_m".into(), format!("{x_m:?}"));
        meta.extra.insert("landmark_y_m".into(), format!("{y_m:?}"));
    }
    meta
}

/// Records one demonstration of the scripted sonographer on `task` to `path`, keeping `detail`.
pub fn collect_episode(
    task: Task,
    subject: Subject,
    subject_seed: Option<u64>,
    seed: u64,
    path: &Path,
    detail: Detail,
) -> Result<EpisodeOutcome> {
    let scenario = demo_scenario(task, &subject, seed)?;
    let meta = episode_meta(
        task,
        &subject,
        subject_seed,
        seed,
        ("scripted-sonographer", "scripted"),
        &scenario,
    );
    let sonographer = scripted_sonographer(task, &subject, seed)?;
    let active = ActiveDecider::demonstrator(sonographer, subject.id.clone(), seed);
    let max_demo_s = match task {
        Task::Carotid => SonographerConfig::default().max_duration_s,
        Task::Liver => 8.0 * LiverConfig::default().plane_timeout_s,
    };
    let config = RecorderConfig {
        png: detail.png_effort(),
        ..RecorderConfig::default()
    };
    let recorder = EpisodeRecorder::create(path, &meta, config)?;
    let controller = scenario.controller.as_str().to_string();
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app: &mut App| {
        app.add_plugins((ImagingPlugin::default(), RecordPlugin))
            .insert_resource(
                Recording::new(Sink::Episode(Some(recorder)), controller).with_detail(detail),
            );
        set_decider(app, active);
    })?;
    let limits = RunLimits {
        max_sim_s: Some(scan.expected_duration_s() + max_demo_s + 10.0),
        ..RunLimits::default()
    };
    let mut demo_end = None;
    scan.run_until(
        &limits,
        |scan| {
            let (ok, reason, at_s) = scan.app.world().resource::<ActiveDecider>().finished()?;
            let ending = if ok {
                Ending::Completed
            } else {
                Ending::GaveUp {
                    reason: reason.to_string(),
                }
            };
            demo_end = Some((ok, reason.to_string(), at_s));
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
    let demo = world.resource::<ActiveDecider>();
    let start_s = demo.started_step.map_or(0.0, |n| n as f64 * dt_s);
    let score = (demo.score.clone()).unwrap_or_else(|| TaskScore::new(task));
    let centring = score.centring;
    let report = demo.demo_report().unwrap_or_default();
    let (delay_s, scanned_m, planes) = (report.reaction_delay_s, report.scanned_m, report.planes);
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
        frames: score.frames,
        scan_duration_s: end_s - start_s,
        scanned_mm: scanned_m * 1e3,
        planes,
        reaction_delay_s: delay_s,
        messages: stats.messages,
        safety_events,
    })
}

/// Records one carotid demonstration as a data set's episode (see [`collect_episode`]).
pub fn collect_carotid_episode(
    subject: Subject,
    subject_seed: Option<u64>,
    seed: u64,
    path: &Path,
) -> Result<EpisodeOutcome> {
    collect_episode(
        Task::Carotid,
        subject,
        subject_seed,
        seed,
        path,
        Detail::Dataset,
    )
}

/// A `collect` run: subjects `first_subject_seed ..` of the split, one episode each, episode seeds
/// `seed ..`, written to `out`.
#[derive(Clone, Debug)]
pub struct Collection {
    pub task: Task,
    pub split: Split,
    pub episodes: usize,
    pub first_subject_seed: u64,
    pub seed: u64,
    pub out: PathBuf,
    /// What the episodes keep ([`Detail::Dataset`] unless told).
    pub detail: Detail,
}

impl Collection {
    /// Data-set episodes of `task` on `split`.
    pub fn new(task: Task, split: Split, episodes: usize, out: &Path) -> Self {
        Self {
            task,
            split,
            episodes,
            first_subject_seed: 0,
            seed: 0,
            out: out.to_path_buf(),
            detail: Detail::Dataset,
        }
    }

    /// The same from subject `first_subject_seed` and episode seed `seed` on.
    pub fn seeds(self, first_subject_seed: u64, seed: u64) -> Self {
        Self {
            first_subject_seed,
            seed,
            ..self
        }
    }
}

/// Runs `c`, calling `on_episode` after each episode; writes `collect.json` with every outcome.
pub fn collect(
    c: &Collection,
    mut on_episode: impl FnMut(&EpisodeOutcome),
) -> Result<Vec<EpisodeOutcome>> {
    let out = &c.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut outcomes = Vec::with_capacity(c.episodes);
    for k in 0..c.episodes as u64 {
        let subject_seed = c.first_subject_seed + k;
        let subject = Subject::generate(c.split, subject_seed);
        let seed = c.seed + k;
        let path = out.join(format!(
            "{}-{}-{subject_seed:04}-seed{seed}.mcap",
            c.task.as_str(),
            c.split.as_str(),
        ));
        let outcome = collect_episode(c.task, subject, Some(subject_seed), seed, &path, c.detail)?;
        on_episode(&outcome);
        outcomes.push(outcome);
    }
    let summary = out.join("collect.json");
    std::fs::write(&summary, serde_json::to_string_pretty(&outcomes)? + "\n")
        .with_context(|| format!("cannot write {}", summary.display()))?;
    Ok(outcomes)
}
