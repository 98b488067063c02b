//! Training windows from a folder of episodes: each decision (action) of an episode with the
//! observations last seen before it, `history` decisions back and `horizon` actions ahead, split into
//! training and validation by episode (never by window, so no episode leaks into both), by a seeded hash
//! of the file names.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use sono_control::target::Action;
use sono_sim::ft_sensor::Wrench;

use crate::error::RecordError;
use crate::messages::{Image, Sample, TimeNs};
use crate::reader::{Episode, ReadStatus};

/// What the policy sees at one decision.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub t_ns: TimeNs,
    pub ultrasound: Option<Image>,
    /// Ground truth of that ultrasound frame (for pretraining labels and metrics, never for policies).
    pub ultrasound_truth: Option<serde_json::Value>,
    pub wrist_colour: Option<Image>,
    pub wrist_depth: Option<Image>,
    pub world_from_probe: Option<Isometry3<f64>>,
    /// Compensated contact wrench (probe frame).
    pub wrench: Option<Wrench>,
}

/// One decision step: the observation and the action taken after it.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub observation: Observation,
    pub action: Action,
}

/// `history` observations up to a decision and the `horizon` actions from it on.
#[derive(Clone, Debug, PartialEq)]
pub struct Window<'a> {
    pub episode: &'a Path,
    pub observations: Vec<&'a Observation>,
    pub actions: Vec<&'a Action>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoaderConfig {
    /// Observations per window, ending at the decision.
    pub history: usize,
    /// Actions per window, starting at the decision.
    pub horizon: usize,
    /// Share of episodes held out for validation.
    pub validation_fraction: f64,
    /// Seeds the episode split.
    pub seed: u64,
}

impl Default for LoaderConfig {
    /// UltraDP-like: two observations, sixteen actions ahead; a fifth of the episodes for validation.
    fn default() -> Self {
        Self {
            history: 2,
            horizon: 16,
            validation_fraction: 0.2,
            seed: 0,
        }
    }
}

/// Which episodes a window comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    Train,
    Validation,
}

/// One episode as decision steps.
#[derive(Clone, Debug)]
pub struct EpisodeSteps {
    pub path: PathBuf,
    pub success: Option<bool>,
    /// Complete, or cut short (and where): the steps go as far as the file does.
    pub status: ReadStatus,
    pub steps: Vec<Step>,
    pub part: Part,
}

/// Decision steps of one episode: every action with the latest observation of each kind at or before
/// its time (an action is logged with the time its increment began).
pub fn episode_steps(episode: &Episode) -> Vec<Step> {
    let mut obs = Observation {
        t_ns: 0,
        ultrasound: None,
        ultrasound_truth: None,
        wrist_colour: None,
        wrist_depth: None,
        world_from_probe: None,
        wrench: None,
    };
    let mut steps = Vec::new();
    for (t, s) in episode.in_time_order() {
        match s {
            Sample::Ultrasound(im) => obs.ultrasound = Some(im.clone()),
            Sample::UltrasoundTruth(v) => obs.ultrasound_truth = Some(v.clone()),
            Sample::WristColour(im) => obs.wrist_colour = Some(im.clone()),
            Sample::WristDepth(im) => obs.wrist_depth = Some(im.clone()),
            Sample::ProbePose(p) => obs.world_from_probe = Some(*p),
            Sample::Wrench(w) => obs.wrench = Some(*w),
            Sample::Action(a) => {
                obs.t_ns = *t;
                steps.push(Step {
                    observation: obs.clone(),
                    action: *a,
                });
            }
            _ => {}
        }
    }
    steps
}

/// FNV-1a of the file name and the seed: a split that does not depend on folder order or machine.
fn split_hash(name: &str, seed: u64) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The episodes of a folder as training data.
#[derive(Clone, Debug)]
pub struct DataLoader {
    pub config: LoaderConfig,
    pub episodes: Vec<EpisodeSteps>,
}

impl DataLoader {
    /// Reads every `*.mcap` in `dir` (sorted by name). Files that cannot be read, and corrupt files,
    /// are errors naming them (and the corrupt chunk); an episode cut short is used as far as it goes.
    pub fn open(dir: &Path, config: LoaderConfig) -> Result<Self, RecordError> {
        let entries = std::fs::read_dir(dir).map_err(|e| RecordError::io(dir, e))?;
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        paths.sort();
        if paths.is_empty() {
            return Err(RecordError::invalid(
                dir,
                "no .mcap episodes in this folder",
            ));
        }
        // The episodes with the lowest hashes of their names go to validation: round(fraction x n) of
        // them, at least one when there are two or more and the fraction is above zero.
        let n = paths.len();
        let mut n_val = (config.validation_fraction.clamp(0.0, 1.0) * n as f64).round() as usize;
        if n >= 2 && config.validation_fraction > 0.0 {
            n_val = n_val.clamp(1, n - 1);
        }
        let mut ranked: Vec<(u64, usize)> = paths
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let name = p
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().into());
                (split_hash(&name, config.seed), i)
            })
            .collect();
        ranked.sort_unstable();
        let mut part = vec![Part::Train; n];
        for &(_, i) in ranked.iter().take(n_val) {
            part[i] = Part::Validation;
        }
        let mut episodes = Vec::with_capacity(n);
        for (path, part) in paths.into_iter().zip(part) {
            let episode = Episode::open(&path)?;
            episodes.push(EpisodeSteps {
                steps: episode_steps(&episode),
                success: episode.result.as_ref().map(|r| r.success),
                status: episode.status,
                path,
                part,
            });
        }
        Ok(Self { config, episodes })
    }

    /// Every window of the episodes in `part`, in episode then time order.
    pub fn windows(&self, part: Part) -> impl Iterator<Item = Window<'_>> + '_ {
        let (h, k) = (self.config.history.max(1), self.config.horizon.max(1));
        self.episodes
            .iter()
            .filter(move |e| e.part == part)
            .flat_map(move |e| {
                let n = e.steps.len();
                (h - 1..n.saturating_sub(k - 1)).map(move |i| Window {
                    episode: &e.path,
                    observations: e.steps[i + 1 - h..=i]
                        .iter()
                        .map(|s| &s.observation)
                        .collect(),
                    actions: e.steps[i..i + k].iter().map(|s| &s.action).collect(),
                })
            })
    }

    pub fn episode_count(&self, part: Part) -> usize {
        self.episodes.iter().filter(|e| e.part == part).count()
    }
}
