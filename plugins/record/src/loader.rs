//! Training windows from a folder of episodes: each decision (action) of an episode with the
//! observations last seen before it, `history` decisions back and `horizon` actions ahead, split into
//! training and validation by episode (never by window, so no episode leaks into both), by a seeded hash
//! of the file names.
//!
//! An observation is the one a live policy gets, [`sono_decide::Observation`], built by the same
//! constructor ([`Observation::new`]) from the recorded samples: at each action's start, the latest
//! sample of each kind at or before it (see [`crate::plugin`] for what is recorded when). The ground
//! truth of its ultrasound frame is kept beside it ([`Step::truth`]), never in it.
//!
//! Missing channels are explicit: an episode with actions that lacks a topic the observation needs
//! (a recording made before the raw F/T, kinematic pose, contact and breathing channels existed) is
//! refused with an error naming the file and the topics; within an episode, an action before the
//! first sample of each needed topic is left out and counted ([`EpisodeSteps::skipped`]). Options
//! stay options: the compensated wrench is `None` before its first sample (the recorder writes it
//! once the payload is calibrated), the contact and breathing estimates are `None` where their
//! samples say so, and an observation has no frame before the first one.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Isometry3;
use serde_json::Value;
use sono_control::target::Action;
use sono_decide::observation::Sensed;
use sono_decide::{ContactGuess, Observation, RgbdImage, UltrasoundImage};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::{JointVector, NDOF};

use crate::error::RecordError;
use crate::messages::{Image, Pixels, Sample, TimeNs, ns_from_s, s_from_ns};
use crate::reader::{Episode, ReadStatus};
use crate::schema::{self, TopicSpec};

/// One decision step: the observation a policy had and the action taken after it.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// As a live policy sees it; its `time_s` is the action's start.
    pub observation: Observation,
    /// Ground truth of the observation's ultrasound frame (for pretraining labels and metrics, never
    /// for policies); `None` without a frame.
    pub truth: Option<Arc<Value>>,
    pub action: Action,
}

/// `history` observations up to a decision and the `horizon` actions from it on.
#[derive(Clone, Debug, PartialEq)]
pub struct Window<'a> {
    pub episode: &'a Path,
    pub observations: Vec<&'a Observation>,
    /// The truth of each observation's ultrasound frame, in the same order.
    pub truths: Vec<Option<&'a Value>>,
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
    /// Actions left out because they came before the first sample of a topic the observation needs.
    pub skipped: usize,
    pub part: Part,
}

/// The decision steps of one episode, and the actions left out.
#[derive(Clone, Debug, PartialEq)]
pub struct Steps {
    pub steps: Vec<Step>,
    /// Actions before the first sample of each topic the observation needs.
    pub skipped: usize,
}

impl Steps {
    /// What differs between these decisions and `other`'s, first (`None`: the same): the count, each
    /// action, what was sensed, the frames (the wrist's depth bit for bit, so that NaN, no depth,
    /// equals itself) and their truth. A frame's `index` counts the frames its file holds, so only the
    /// order it gives is compared: two recordings of one episode at different
    /// [`crate::plugin::Detail`]s have the same decisions.
    pub fn first_difference(&self, other: &Steps) -> Option<String> {
        let (n, m) = (self.steps.len(), other.steps.len());
        if (n, self.skipped) != (m, other.skipped) {
            return Some(format!(
                "{n} decisions ({} skipped) against {m} ({} skipped)",
                self.skipped, other.skipped
            ));
        }
        let mut last = (None, None);
        for (i, (a, b)) in self.steps.iter().zip(&other.steps).enumerate() {
            let (oa, ob) = (&a.observation, &b.observation);
            let what = match (&oa.ultrasound, &ob.ultrasound) {
                _ if a.action != b.action => Some("the action"),
                _ if oa.sensed != ob.sensed => Some("what was sensed"),
                _ if a.truth != b.truth => Some("the frame's truth"),
                (Some(x), Some(y)) => {
                    let new = (last.0 != Some(x.index), last.1 != Some(y.index));
                    last = (Some(x.index), Some(y.index));
                    let same = x.time_s.to_bits() == y.time_s.to_bits()
                        && (x.width, x.height) == (y.width, y.height)
                        && x.pixels == y.pixels;
                    (new.0 != new.1 || !same).then_some("the ultrasound frame")
                }
                (None, None) => None,
                _ => Some("whether there is an ultrasound frame"),
            }
            .or_else(|| match (&oa.wrist, &ob.wrist) {
                (Some(x), Some(y)) => {
                    let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    let same = x.time_s.to_bits() == y.time_s.to_bits()
                        && (x.width, x.height, &x.rgb) == (y.width, y.height, &y.rgb)
                        && bits(&x.depth_m) == bits(&y.depth_m);
                    (!same).then_some("the wrist frame")
                }
                (None, None) => None,
                _ => Some("whether there is a wrist frame"),
            });
            if let Some(what) = what {
                return Some(format!(
                    "decision {i} (at {:.3} s): {what}",
                    oa.sensed.time_s
                ));
            }
        }
        None
    }
}

/// The topics without which no observation can be built (each is recorded from an episode's first
/// step on). The compensated wrench, the frames and the truth are optional.
pub const OBSERVATION_TOPICS: [TopicSpec; 5] = [
    schema::JOINTS,
    schema::PROBE_POSE_KINEMATIC,
    schema::FT_RAW,
    schema::CONTACT,
    schema::BREATHING,
];

/// The latest sample of each kind, as the episode is played in time order.
#[derive(Default)]
struct Latest {
    q_rad: Option<JointVector>,
    world_from_probe: Option<Isometry3<f64>>,
    ft_raw_sensor: Option<Wrench>,
    wrench_probe: Option<Wrench>,
    contact: Option<Option<ContactGuess>>,
    inspiration: Option<Option<bool>>,
    /// Frames so far: the [`UltrasoundImage::index`] of the episode's frames (1 for its first).
    frames: u64,
    ultrasound: Option<(TimeNs, Arc<UltrasoundImage>)>,
    truth: Option<(TimeNs, Arc<Value>)>,
    colour: Option<(TimeNs, Image)>,
    depth: Option<(TimeNs, Image)>,
    wrist: Option<(TimeNs, Arc<RgbdImage>)>,
}

impl Latest {
    /// What was sensed at `t_ns`, once every needed kind has been seen.
    fn sensed(&self, t_ns: TimeNs) -> Option<Sensed> {
        Some(Sensed {
            time_s: s_from_ns(t_ns),
            q_rad: self.q_rad?,
            world_from_probe: self.world_from_probe?,
            ft_raw_sensor: self.ft_raw_sensor?,
            wrench_probe: self.wrench_probe,
            contact: self.contact?,
            inspiration: self.inspiration?,
        })
    }

    /// The wrist frame of a colour and a depth frame of the same instant.
    fn pair_wrist(&mut self, path: &Path) -> Result<(), RecordError> {
        let (Some((tc, colour)), Some((td, depth))) = (&self.colour, &self.depth) else {
            return Ok(());
        };
        if tc != td {
            return Ok(());
        }
        let t = *tc;
        let (Pixels::Rgb8(rgb), Pixels::Depth32F(depth_m)) = (&colour.pixels, &depth.pixels) else {
            return Err(RecordError::invalid(
                path,
                format!(
                    "the wrist frames at {:.3} s are not rgb8 colour and 32FC1 depth",
                    s_from_ns(t)
                ),
            ));
        };
        if (colour.width, colour.height) != (depth.width, depth.height) {
            return Err(RecordError::invalid(
                path,
                format!(
                    "the wrist frames at {:.3} s differ in size: colour {}x{}, depth {}x{}",
                    s_from_ns(t),
                    colour.width,
                    colour.height,
                    depth.width,
                    depth.height
                ),
            ));
        }
        self.wrist = Some((
            t,
            Arc::new(RgbdImage {
                time_s: s_from_ns(t),
                width: colour.width as usize,
                height: colour.height as usize,
                rgb: rgb.clone(),
                depth_m: depth_m.clone(),
            }),
        ));
        self.colour = None;
        self.depth = None;
        Ok(())
    }

    /// Takes in one sample of the episode at `path` (in time order); an action is handed back.
    fn apply<'s>(
        &mut self,
        path: &Path,
        t: TimeNs,
        s: &'s Sample,
    ) -> Result<Option<&'s Action>, RecordError> {
        match s {
            Sample::Joints(j) => {
                if j.position_rad.len() != NDOF {
                    return Err(RecordError::invalid(
                        path,
                        format!(
                            "{} at {:.3} s has {} joint positions, the arm has {NDOF}",
                            schema::JOINTS.topic,
                            s_from_ns(t),
                            j.position_rad.len()
                        ),
                    ));
                }
                self.q_rad = Some(JointVector::from_column_slice(&j.position_rad));
            }
            Sample::ProbePoseKinematic(p) => self.world_from_probe = Some(*p),
            Sample::FtRaw(w) => self.ft_raw_sensor = Some(*w),
            Sample::Wrench(w) => self.wrench_probe = Some(*w),
            Sample::Contact(c) => self.contact = Some(*c),
            Sample::Breathing(b) => self.inspiration = Some(*b),
            Sample::Ultrasound(im) => {
                let Pixels::Mono8(pixels) = &im.pixels else {
                    return Err(RecordError::invalid(
                        path,
                        format!(
                            "{} at {:.3} s is not mono8",
                            schema::ULTRASOUND.topic,
                            s_from_ns(t)
                        ),
                    ));
                };
                self.frames += 1;
                self.ultrasound = Some((
                    t,
                    Arc::new(UltrasoundImage {
                        time_s: s_from_ns(t),
                        index: self.frames,
                        width: im.width as usize,
                        height: im.height as usize,
                        pixels: pixels.clone(),
                    }),
                ));
            }
            Sample::UltrasoundTruth(v) => self.truth = Some((t, Arc::new(v.clone()))),
            Sample::WristColour(im) => {
                self.colour = Some((t, im.clone()));
                self.pair_wrist(path)?;
            }
            Sample::WristDepth(im) => {
                self.depth = Some((t, im.clone()));
                self.pair_wrist(path)?;
            }
            Sample::Action(a) => return Ok(Some(a)),
            _ => {}
        }
        Ok(None)
    }

    /// The observation at `t_ns`: the newest frame, with the wrist frame and the truth of its instant.
    fn step(&self, t_ns: TimeNs, action: Action) -> Option<Step> {
        let sensed = self.sensed(t_ns)?;
        let frame_ns = self.ultrasound.as_ref().map(|(t, _)| *t);
        let of_frame = |t: &TimeNs| Some(*t) == frame_ns;
        let wrist = self
            .wrist
            .as_ref()
            .filter(|(t, _)| of_frame(t))
            .map(|(_, w)| w.clone());
        let truth = self
            .truth
            .as_ref()
            .filter(|(t, _)| of_frame(t))
            .map(|(_, v)| v.clone());
        let ultrasound = self.ultrasound.as_ref().map(|(_, u)| u.clone());
        Some(Step {
            observation: Observation::new(sensed, ultrasound, wrist),
            truth,
            action,
        })
    }
}

/// Decision steps of one episode: every action with the observation of its start (the latest sample
/// of each kind at or before it). An episode with actions but without one of the
/// [`OBSERVATION_TOPICS`], or with a sample that does not fit the observation (joint count, image
/// encoding or sizes), is an error naming the file and the problem.
pub fn episode_steps(episode: &Episode) -> Result<Steps, RecordError> {
    let path = episode.path.as_path();
    if episode.topic(schema::ACTION.topic).next().is_some() {
        let missing: Vec<&str> = OBSERVATION_TOPICS
            .iter()
            .filter(|t| episode.topic(t.topic).next().is_none())
            .map(|t| t.topic)
            .collect();
        if !missing.is_empty() {
            return Err(RecordError::invalid(
                path,
                format!(
                    "no {} recorded: the observation a policy sees cannot be rebuilt (a recording \
                     older than these topics?)",
                    missing.join(", ")
                ),
            ));
        }
    }
    let mut latest = Latest::default();
    let mut steps = Vec::new();
    let mut skipped = 0;
    for (t, s) in episode.in_time_order() {
        if let Some(a) = latest.apply(path, *t, s)? {
            match latest.step(*t, *a) {
                Some(step) => steps.push(step),
                None => skipped += 1,
            }
        }
    }
    Ok(Steps { steps, skipped })
}

/// The episode resampled on a clock of `hz` from its first decision on: at each instant `t0 + i / hz`,
/// the latest sample of each kind at or before it (the newest frame, with its wrist frame and truth)
/// and the decision in effect (the latest action, begun less than one decision period before; its
/// `time_s` is the instant, the action as taken). Instants after the last action's period end it;
/// those before the first sample of a needed topic are left out and counted. At the decision rate this
/// is [`episode_steps`] when the decisions fall on the clock; at a frame rate it gives a row per
/// frame, which is how a 30 fps data set is cut from a full recording.
pub fn episode_on_clock(episode: &Episode, hz: f64) -> Result<Steps, RecordError> {
    let path = episode.path.as_path();
    if !(hz.is_finite() && hz > 0.0) {
        return Err(RecordError::invalid(
            path,
            format!("a clock of {hz} Hz: the rate must be positive"),
        ));
    }
    let mut r = Resampler {
        hz,
        period_ns: ns_from_s(sono_decide::DECISION_PERIOD_S),
        latest: Latest::default(),
        action: None,
        clock: None,
        steps: Steps {
            steps: Vec::new(),
            skipped: 0,
        },
    };
    for (t, s) in episode.in_time_order() {
        // Every instant before this sample sees the samples so far.
        r.emit(Some(*t));
        if let Some(a) = r.latest.apply(path, *t, s)? {
            r.action = Some((*t, *a));
            r.clock.get_or_insert((*t, 0));
        }
    }
    r.emit(None);
    Ok(r.steps)
}

/// [`episode_on_clock`]'s state: the samples so far, the decision in effect, the clock's start and
/// next instant.
struct Resampler {
    hz: f64,
    period_ns: TimeNs,
    latest: Latest,
    action: Option<(TimeNs, Action)>,
    clock: Option<(TimeNs, u64)>,
    steps: Steps,
}

impl Resampler {
    /// The steps of the instants before `before` (all that are left: `None`) while a decision is
    /// in effect.
    fn emit(&mut self, before: Option<TimeNs>) {
        let (Some((t0, i)), Some((ta, a))) = (self.clock.as_mut(), &self.action) else {
            return;
        };
        loop {
            let g = *t0 + ns_from_s(*i as f64 / self.hz);
            if before.is_some_and(|t| g >= t) || g >= ta + self.period_ns {
                return;
            }
            *i += 1;
            if g < *ta {
                // A gap between decisions: no action in effect.
                continue;
            }
            match self.latest.step(g, *a) {
                Some(step) => self.steps.steps.push(step),
                None => self.steps.skipped += 1,
            }
        }
    }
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
    /// Reads every `*.mcap` in `dir` (sorted by name). Files that cannot be read, corrupt files and
    /// episodes whose observations cannot be rebuilt ([`episode_steps`]) are errors naming them (and
    /// the corrupt chunk, or what is missing); an episode cut short is used as far as it goes.
    pub fn open(dir: &Path, config: LoaderConfig) -> Result<Self, RecordError> {
        let paths = crate::reader::episode_paths(dir)?;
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
            let Steps { steps, skipped } = episode_steps(&episode)?;
            episodes.push(EpisodeSteps {
                steps,
                skipped,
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
                    truths: e.steps[i + 1 - h..=i]
                        .iter()
                        .map(|s| s.truth.as_deref())
                        .collect(),
                    actions: e.steps[i..i + k].iter().map(|s| &s.action).collect(),
                })
            })
    }

    pub fn episode_count(&self, part: Part) -> usize {
        self.episodes.iter().filter(|e| e.part == part).count()
    }
}
