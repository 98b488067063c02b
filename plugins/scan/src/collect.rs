//! `collect`: demonstrations by the scripted sonographer, one MCAP episode each. An episode runs the
//! demo scenario's calibration, approach and contact ramp, then the sonographer in assist mode
//! ([`crate::demo`]); recording starts at the hand-over. The episodes are a data set's
//! ([`Detail::Dataset`]: the decisions' frames, sensors at 100 Hz, compact PNG) unless told otherwise.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use bevy::app::App;
use serde::{Deserialize, Serialize};
use sono_imaging::plugin::ImagingPlugin;
use sono_record::plugin::{Detail, RecordPlugin, Recording, Sink};
use sono_record::prelude::*;
use sono_sim::subject::{Split, Subject};

use crate::decide::{ActiveDecider, set_decider};
use crate::demo::{Demonstrator, scripted_sonographer};
use crate::liver::{LiverConfig, PlaneVisit};
use crate::metrics::TaskScore;
use crate::scan::{RunLimits, ScanApp};
use crate::scenario::{Landmark, Scenario};
use crate::shard::{Shard, check_complete};
use crate::sonographer::SonographerConfig;
use crate::status::Ending;
use crate::task::{Task, demo_scenario};

/// The outcome of one demonstration.
#[derive(Clone, Debug, Serialize, Deserialize)]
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
    let sonographer = scripted_sonographer(task, &subject, seed)?;
    let max_demo_s = match task {
        Task::Carotid => SonographerConfig::default().max_duration_s,
        Task::Liver => 8.0 * LiverConfig::default().plane_timeout_s,
    };
    let demo = Demonstration {
        task,
        scenario,
        subject_seed,
        seed,
        demonstrator: sonographer,
        who: ("scripted-sonographer", "scripted"),
        max_demo_s,
    };
    record_demonstration(demo, subject, path, detail)
}

/// A demonstrator's episode to record: who (`(operator, device)`) does the task from the
/// scenario's hand-over on, for at most `max_demo_s` simulated seconds.
pub struct Demonstration<'a> {
    pub task: Task,
    pub scenario: Scenario,
    pub subject_seed: Option<u64>,
    pub seed: u64,
    pub demonstrator: Box<dyn Demonstrator>,
    pub who: (&'a str, &'a str),
    pub max_demo_s: f64,
}

impl std::fmt::Debug for Demonstration<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Demonstration")
            .field("task", &self.task)
            .field("demonstrator", &self.demonstrator.name())
            .field("who", &self.who)
            .field("max_demo_s", &self.max_demo_s)
            .finish_non_exhaustive()
    }
}

/// Records `demo` on `subject` to `path`, keeping `detail`: the scenario's calibration, approach and
/// contact, then the demonstrator in assist mode until it finishes (or the time runs out).
pub fn record_demonstration(
    demo: Demonstration<'_>,
    subject: Subject,
    path: &Path,
    detail: Detail,
) -> Result<EpisodeOutcome> {
    let Demonstration {
        task,
        scenario,
        subject_seed,
        seed,
        demonstrator,
        who,
        max_demo_s,
    } = demo;
    let meta = episode_meta(task, &subject, subject_seed, seed, who, &scenario);
    let active = ActiveDecider::demonstrator(demonstrator, subject.id.clone(), seed);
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
    /// The episodes this run takes: episode k (subject `first_subject_seed + k`) is shard
    /// `k % N`'s. Shards can share one folder: the episodes' names differ, and each shard writes its
    /// own summary ([`summary_name`]) for [`merge_collection`].
    pub shard: Shard,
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
            shard: Shard::WHOLE,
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
    for k in (0..c.episodes as u64).filter(|k| c.shard.holds(*k)) {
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
    write_summary(&out.join(summary_name(c.shard)), &outcomes)?;
    Ok(outcomes)
}

/// The summary a collection writes: `collect.json`, or `collect-shard-I-of-N.json` for shard I/N.
pub fn summary_name(shard: Shard) -> String {
    if shard.is_whole() {
        "collect.json".into()
    } else {
        format!("collect-shard-{}-of-{}.json", shard.index, shard.count)
    }
}

fn write_summary(path: &Path, outcomes: &[EpisodeOutcome]) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(outcomes)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The shards' summaries in `dir` (`collect-shard-I-of-N.json`, every shard once) into the
/// `collect.json` one unsharded collection writes there, in episode order.
pub fn merge_collection(dir: &Path) -> Result<Vec<EpisodeOutcome>> {
    let mut shards = Vec::new();
    let mut outcomes: Vec<EpisodeOutcome> = Vec::new();
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name
            .strip_prefix("collect-shard-")
            .and_then(|r| r.strip_suffix(".json"))
        else {
            continue;
        };
        let shard: Shard = rest
            .replacen("-of-", "/", 1)
            .parse()
            .map_err(|e| anyhow::anyhow!("{}: {e}", entry.path().display()))?;
        let text = std::fs::read_to_string(entry.path())
            .with_context(|| format!("cannot read {}", entry.path().display()))?;
        let mine: Vec<EpisodeOutcome> = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a collection's summary", entry.path().display()))?;
        shards.push(shard);
        outcomes.extend(mine);
    }
    if shards.is_empty() {
        bail!("{}: no collect-shard-I-of-N.json to merge", dir.display());
    }
    check_complete(&shards).map_err(|e| anyhow::anyhow!("{}: cannot merge: {e}", dir.display()))?;
    outcomes.sort_by_key(|o| (o.subject_seed, o.seed));
    write_summary(&dir.join("collect.json"), &outcomes)?;
    Ok(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_of_a_collection_share_a_folder_and_merge_into_the_unsharded_summary() {
        let dir = tempfile::tempdir().unwrap();
        let (whole_dir, shard_dir) = (dir.path().join("whole"), dir.path().join("shards"));
        let collection = |out: &Path, shard: Shard| Collection {
            shard,
            ..Collection::new(Task::Carotid, Split::Val, 2, out).seeds(30, 0)
        };
        let whole = collect(&collection(&whole_dir, Shard::WHOLE), |_| {}).unwrap();
        for s in Shard::all(2) {
            let mine = collect(&collection(&shard_dir, s), |_| {}).unwrap();
            assert_eq!(mine.len(), 1);
            assert!(shard_dir.join(summary_name(s)).is_file());
        }
        assert!(!shard_dir.join("collect.json").exists());
        let merged = merge_collection(&shard_dir).unwrap();
        // The same episodes, file for file (only their folder differs).
        let as_json = |o: &[EpisodeOutcome], folder: &Path| {
            let mut v = serde_json::to_value(o).unwrap();
            for e in v.as_array_mut().unwrap() {
                let p = e["path"]
                    .as_str()
                    .unwrap()
                    .replace(&*folder.to_string_lossy(), "");
                e["path"] = p.into();
            }
            v
        };
        assert_eq!(as_json(&merged, &shard_dir), as_json(&whole, &whole_dir));
        let file: Vec<EpisodeOutcome> =
            serde_json::from_str(&std::fs::read_to_string(shard_dir.join("collect.json")).unwrap())
                .unwrap();
        assert_eq!(as_json(&file, &shard_dir), as_json(&whole, &whole_dir));
        for o in &merged {
            assert!(o.path.is_file(), "{}", o.path.display());
        }
        // A missing shard is named.
        std::fs::remove_file(shard_dir.join(summary_name(Shard::new(1, 2).unwrap()))).unwrap();
        let e = merge_collection(&shard_dir).unwrap_err();
        assert!(e.to_string().contains("1/2 is missing"), "{e}");
    }
}
