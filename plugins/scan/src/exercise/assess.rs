//! An attempt judged against its exercise: the metrics (with the evaluations' own definitions from
//! [`crate::metrics`]: UltraDP's centring and smoothness, contact losses, planes seen), one verdict per
//! threshold with the reason, a score, the moments that cost points, and the timelines the debrief
//! draws.

use serde::{Deserialize, Serialize};

use super::spec::{Exercise, Thresholds};
use super::trace::{Trace, TraceFrame};
use crate::metrics::{CENTRED_TOLERANCE_M, MIN_COUPLED_FRACTION, SmoothnessMeter, TaskScore};
use crate::task::Task;

/// Reads a liver frame's standard-plane probabilities (class 0: none; the shipped classifier).
pub trait PlaneReader {
    fn plane_probabilities(&self, pixels: &[u8], width: usize, height: usize) -> Vec<f64>;
}

impl PlaneReader for sono_policies::liver::LiverPerception {
    fn plane_probabilities(&self, pixels: &[u8], width: usize, height: usize) -> Vec<f64> {
        self.read(pixels, width, height)
            .plane_probabilities
            .to_vec()
    }
}

/// The classifier reads frames at most this often (s).
pub const CLASSIFIER_PERIOD_S: f64 = 0.1;

/// What an attempt measured.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// From the hand-over to the end (simulated s).
    pub time_s: f64,
    pub frames: u64,
    /// Carotid.
    pub centred_share: Option<f64>,
    pub mean_offset_mm: Option<f64>,
    pub bifurcation_reached: Option<bool>,
    pub force_mean_n: f64,
    /// The share of force samples in the exercise's range.
    pub force_in_range: Option<f64>,
    /// Mean |dF/dt| on 100 ms means (N/s).
    pub force_steadiness_n_per_s: f64,
    pub contact_losses: u64,
    /// Liver: the goal's planes shown in contact, and the classifier's best confidence in each.
    pub planes_found: Vec<u8>,
    pub plane_confidence: Vec<(u8, f64)>,
    pub path_length_m: f64,
    /// RMS jerk of the probe on 100 ms means (m/s^3).
    pub path_jerk_m_per_s3: f64,
    pub safety_events: u64,
}

/// One threshold's verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The threshold's key in the exercise file (`centred_share_min`).
    pub key: String,
    pub passed: bool,
    /// Towards the score: 1 when passed, less the further from the threshold.
    pub credit: f64,
    /// One line for the trainee: what was measured against what was asked.
    pub line: String,
}

/// A stretch of the attempt that cost points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Moment {
    pub from_s: f64,
    pub to_s: f64,
    /// The threshold it counts against.
    pub key: String,
    pub what: String,
}

/// The attempt, judged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    pub metrics: Metrics,
    pub verdicts: Vec<Verdict>,
    /// 0-100: the verdicts' mean credit.
    pub score: f64,
    /// Every verdict passed.
    pub passed: bool,
    pub moments: Vec<Moment>,
}

/// Per frame, what the debrief plots: time, the artery's lateral offset (mm; `None` lost), the share
/// of the probe face coupled (the image's quality), the goal plane's confidence (liver, where read).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameLine {
    pub time_s: f64,
    pub offset_mm: Option<f64>,
    pub coupled: f64,
    pub plane_confidence: Option<f64>,
}

/// The attempt's timelines, beside its assessment.
#[derive(Clone, Debug, Default)]
pub struct Timelines {
    pub frames: Vec<FrameLine>,
}

/// Judges `trace` against `exercise`; `reader` reads liver frames (none: no confidence).
pub fn assess(
    exercise: &Exercise,
    trace: &Trace,
    reader: Option<&dyn PlaneReader>,
) -> (Assessment, Timelines) {
    let mut a = Assessor::new(exercise, reader);
    // The episode's span, from every sample it holds (frames without their truth too).
    a.cover(trace.start_s);
    a.cover(trace.end_s);
    for f in &trace.frames {
        a.push_frame(f);
    }
    for &(t, f) in &trace.force_n {
        a.push_force(t, f);
    }
    for &(t, p) in &trace.world_from_probe {
        a.push_position(t, p.translation.vector);
    }
    for (t, what) in &trace.safety {
        a.push_safety(*t, what);
    }
    a.finish()
}

/// An attempt assessed as its samples come in (the app's live verdicts); [`assess`] feeds it a whole
/// trace. Each kind of sample comes in time order; the kinds may interleave.
pub struct Assessor<'a> {
    exercise: &'a Exercise,
    reader: Option<&'a dyn PlaneReader>,
    goal_planes: Vec<u8>,
    score: TaskScore,
    lines: Vec<FrameLine>,
    /// Per goal plane, the classifier's best confidence while that plane showed in contact.
    confidence: Vec<(u8, f64)>,
    last_read_s: f64,
    steadiness: SmoothnessMeter,
    previous_force_s: Option<f64>,
    force_sum_n: f64,
    force_n: Vec<(f64, f64)>,
    path_m: Vec<(f64, nalgebra::Vector3<f64>)>,
    safety: Vec<(f64, String)>,
    start_s: f64,
    end_s: f64,
}

impl std::fmt::Debug for Assessor<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Assessor")
            .field("exercise", &self.exercise.name)
            .field("frames", &self.lines.len())
            .field("force_samples", &self.force_n.len())
            .field("span_s", &(self.start_s, self.end_s))
            .finish_non_exhaustive()
    }
}

impl<'a> Assessor<'a> {
    /// `reader` reads liver frames (none: no confidence).
    pub fn new(exercise: &'a Exercise, reader: Option<&'a dyn PlaneReader>) -> Self {
        let goal_planes = exercise.goal.planes();
        Self {
            exercise,
            reader: reader.filter(|_| exercise.task == Task::Liver),
            confidence: goal_planes.iter().map(|p| (*p, 0.0)).collect(),
            goal_planes,
            score: TaskScore::new(exercise.task),
            lines: Vec::new(),
            last_read_s: f64::NEG_INFINITY,
            steadiness: SmoothnessMeter::default(),
            previous_force_s: None,
            force_sum_n: 0.0,
            force_n: Vec::new(),
            path_m: Vec::new(),
            safety: Vec::new(),
            start_s: f64::INFINITY,
            end_s: f64::NEG_INFINITY,
        }
    }

    /// Widens the attempt's span to `t`.
    pub fn cover(&mut self, t: f64) {
        self.start_s = self.start_s.min(t);
        self.end_s = self.end_s.max(t);
    }

    /// From the first sample to the newest (s).
    pub fn duration_s(&self) -> f64 {
        (self.end_s - self.start_s).max(0.0)
    }

    /// The attempt's first sample (s of the episode's clock), if any came.
    pub fn start_s(&self) -> Option<f64> {
        self.start_s.is_finite().then_some(self.start_s)
    }

    pub fn push_frame(&mut self, f: &TraceFrame) {
        self.cover(f.time_s);
        let task = self.exercise.task;
        self.score.push(&f.truth, f.width, f.time_s);
        let coupled = f.truth.coupled_fraction >= MIN_COUPLED_FRACTION;
        let offset_mm = (task == Task::Carotid)
            .then(|| f.truth.artery_offset(f.width))
            .flatten()
            .filter(|_| coupled)
            .map(|a| a.lateral_m * 1e3);
        let mut plane_confidence = None;
        if let Some(reader) = self.reader
            && f.time_s >= self.last_read_s + CLASSIFIER_PERIOD_S - 1e-9
        {
            self.last_read_s = f.time_s;
            let p = reader.plane_probabilities(&f.pixels, f.width, f.height);
            for (plane, best) in &mut self.confidence {
                let c = p.get(usize::from(*plane)).copied().unwrap_or(0.0);
                if coupled && f.truth.liver_plane == *plane {
                    *best = best.max(c);
                }
            }
            plane_confidence = self
                .goal_planes
                .iter()
                .map(|g| p.get(usize::from(*g)).copied().unwrap_or(0.0))
                .reduce(f64::max);
        }
        self.lines.push(FrameLine {
            time_s: f.time_s,
            offset_mm,
            coupled: f.truth.coupled_fraction,
            plane_confidence,
        });
    }

    /// The pressing force along the probe (N) at `t`.
    pub fn push_force(&mut self, t: f64, force_n: f64) {
        self.cover(t);
        let dt = self
            .previous_force_s
            .map_or(0.01, |p: f64| (t - p).max(1e-6));
        self.previous_force_s = Some(t);
        self.steadiness.push(force_n, dt);
        self.force_sum_n += force_n;
        self.force_n.push((t, force_n));
    }

    /// The probe's position (world, m) at `t`.
    pub fn push_position(&mut self, t: f64, position_m: nalgebra::Vector3<f64>) {
        self.cover(t);
        self.path_m.push((t, position_m));
    }

    pub fn push_safety(&mut self, t: f64, what: &str) {
        self.cover(t);
        self.safety.push((t, what.to_string()));
    }

    /// The frames' lines so far.
    pub fn lines(&self) -> &[FrameLine] {
        &self.lines
    }

    /// The force samples so far: time, N.
    pub fn force_n(&self) -> &[(f64, f64)] {
        &self.force_n
    }

    /// The safety events so far: time, what.
    pub fn safety(&self) -> &[(f64, String)] {
        &self.safety
    }

    /// The liver planes seen in contact so far.
    pub fn planes_seen(&self) -> &std::collections::BTreeSet<u8> {
        &self.score.planes_seen
    }

    /// The attempt judged on what came so far.
    pub fn assessment(&self) -> Assessment {
        let p = &self.exercise.pass;
        let force_in_range = p.force_range_n.map(|[lo, hi]| {
            let n = self.force_n.len().max(1) as f64;
            self.force_n
                .iter()
                .filter(|(_, f)| (lo..=hi).contains(f))
                .count() as f64
                / n
        });
        let task = self.exercise.task;
        let score = &self.score;
        let planes_found: Vec<u8> = self
            .goal_planes
            .iter()
            .copied()
            .filter(|g| score.planes_seen.contains(g))
            .collect();
        let metrics = Metrics {
            time_s: self.duration_s(),
            frames: score.frames,
            centred_share: (task == Task::Carotid).then(|| score.centring.centred_share()),
            mean_offset_mm: (task == Task::Carotid).then(|| score.centring.mean_offset_mm()),
            bifurcation_reached: (task == Task::Carotid)
                .then_some(score.bifurcation_at_s.is_some()),
            force_mean_n: self.force_sum_n / self.force_n.len().max(1) as f64,
            force_in_range,
            force_steadiness_n_per_s: self.steadiness.mean_abs_dfdt_n_per_s(),
            contact_losses: score.contact_losses,
            plane_confidence: if self.reader.is_some() {
                self.confidence
                    .iter()
                    .copied()
                    .filter(|(g, _)| planes_found.contains(g))
                    .collect()
            } else {
                Vec::new()
            },
            planes_found,
            path_length_m: path_length_m(&self.path_m),
            path_jerk_m_per_s3: rms_jerk(&self.path_m),
            safety_events: self.safety.len() as u64,
        };
        let verdicts = verdicts(p, &metrics, self.goal_planes.len());
        let moments = moments(p, &self.force_n, &self.safety, &self.lines);
        let score =
            100.0 * verdicts.iter().map(|v| v.credit).sum::<f64>() / verdicts.len().max(1) as f64;
        let passed = verdicts.iter().all(|v| v.passed);
        Assessment {
            metrics,
            verdicts,
            score,
            passed,
            moments,
        }
    }

    /// The attempt judged, with its timelines.
    pub fn finish(self) -> (Assessment, Timelines) {
        let assessment = self.assessment();
        (assessment, Timelines { frames: self.lines })
    }
}

/// The probe's path length (m).
pub fn path_length_m(path: &[(f64, nalgebra::Vector3<f64>)]) -> f64 {
    path.windows(2).map(|w| (w[1].1 - w[0].1).norm()).sum()
}

/// RMS jerk (m/s^3) of the probe's position averaged over 100 ms windows: third differences of the
/// window means, so that the pose's sampling noise does not dominate it.
pub fn rms_jerk(path: &[(f64, nalgebra::Vector3<f64>)]) -> f64 {
    const WINDOW_S: f64 = 0.1;
    let Some(&(t0, _)) = path.first() else {
        return 0.0;
    };
    let mut means: Vec<nalgebra::Vector3<f64>> = Vec::new();
    let (mut sum, mut n, mut edge) = (nalgebra::Vector3::zeros(), 0.0, t0 + WINDOW_S);
    for (t, p) in path {
        while *t >= edge - 1e-9 {
            if n > 0.0 {
                means.push(sum / n);
            }
            sum = nalgebra::Vector3::zeros();
            n = 0.0;
            edge += WINDOW_S;
        }
        sum += p;
        n += 1.0;
    }
    let jerks: Vec<f64> = means
        .windows(4)
        .map(|w| ((w[3] - 3.0 * w[2] + 3.0 * w[1] - w[0]) / WINDOW_S.powi(3)).norm())
        .collect();
    if jerks.is_empty() {
        return 0.0;
    }
    (jerks.iter().map(|j| j * j).sum::<f64>() / jerks.len() as f64).sqrt()
}

/// The most a failed threshold gives towards the score (by how near it came), so that an attempt
/// that misses one threshold narrowly still shows the miss in its score.
pub const FAILED_CREDIT: f64 = 0.5;

/// A verdict on a value that must be at least `min`.
fn at_least(key: &str, what: &str, value: f64, min: f64, unit: Unit) -> Verdict {
    bound(
        key,
        what,
        (value, min),
        value >= min,
        value / min,
        ("at least", "asked"),
        unit,
    )
}

/// A verdict on a value that must be at most `max`.
fn at_most(key: &str, what: &str, value: f64, max: f64, unit: Unit) -> Verdict {
    bound(
        key,
        what,
        (value, max),
        value <= max,
        max / value,
        ("at most", "allowed"),
        unit,
    )
}

/// The verdict on `value` against `limit`: passed or not, its credit from how near it came (`ratio`,
/// 1 at the limit), and its line.
/// How a verdict's line writes its numbers.
#[derive(Clone, Copy, Debug)]
enum Unit {
    /// A share: two decimals.
    Share,
    /// A count: a whole number.
    Count,
    /// Two decimals and the unit.
    Of(&'static str),
}

impl Unit {
    fn show(self, x: f64) -> String {
        match self {
            Unit::Share => format!("{x:.2}"),
            Unit::Count => format!("{x:.0}"),
            Unit::Of(unit) => format!("{x:.2}{unit}"),
        }
    }
}

fn bound(
    key: &str,
    what: &str,
    (value, limit): (f64, f64),
    passed: bool,
    ratio: f64,
    (bound, verb): (&str, &str),
    unit: Unit,
) -> Verdict {
    Verdict {
        key: key.into(),
        passed,
        credit: if passed {
            1.0
        } else {
            FAILED_CREDIT * ratio.clamp(0.0, 1.0)
        },
        line: format!(
            "{what}: {}, {bound} {} {verb}: {}",
            unit.show(value),
            unit.show(limit),
            if passed { "pass" } else { "FAIL" }
        ),
    }
}

fn verdicts(p: &Thresholds, m: &Metrics, goal_planes: usize) -> Vec<Verdict> {
    let mut v = Vec::new();
    if let (Some(min), Some(share)) = (p.centred_share_min, m.centred_share) {
        v.push(at_least(
            "centred_share_min",
            "artery centred",
            share,
            min,
            Unit::Share,
        ));
    }
    if let (Some(max), Some(mm)) = (p.mean_offset_mm_max, m.mean_offset_mm) {
        v.push(at_most(
            "mean_offset_mm_max",
            "mean offset of the artery",
            mm,
            max,
            Unit::Of(" mm"),
        ));
    }
    if p.bifurcation_required {
        let reached = m.bifurcation_reached == Some(true);
        v.push(Verdict {
            key: "bifurcation_required".into(),
            passed: reached,
            credit: if reached { 1.0 } else { 0.0 },
            line: format!(
                "bifurcation: {}: {}",
                if reached { "reached" } else { "not reached" },
                if reached { "pass" } else { "FAIL" }
            ),
        });
    }
    if let (Some(min), Some(share), Some([lo, hi])) =
        (p.force_in_range_min, m.force_in_range, p.force_range_n)
    {
        v.push(at_least(
            "force_in_range_min",
            &format!("force in {lo:.0}-{hi:.0} N (mean {:.1} N)", m.force_mean_n),
            share,
            min,
            Unit::Share,
        ));
    }
    if let Some(max) = p.force_steadiness_max_n_per_s {
        v.push(at_most(
            "force_steadiness_max_n_per_s",
            "force steadiness (mean |dF/dt|)",
            m.force_steadiness_n_per_s,
            max,
            Unit::Of(" N/s"),
        ));
    }
    if let Some(max) = p.contact_losses_max {
        v.push(at_most(
            "contact_losses_max",
            "contact losses",
            m.contact_losses as f64,
            f64::from(max),
            Unit::Count,
        ));
    }
    if let Some(min) = p.planes_found_min {
        let line = format!(
            "planes found{}",
            if goal_planes > 1 {
                format!(" ({:?} of {goal_planes})", m.planes_found)
            } else {
                String::new()
            }
        );
        v.push(at_least(
            "planes_found_min",
            &line,
            m.planes_found.len() as f64,
            f64::from(min),
            Unit::Count,
        ));
    }
    if let Some(min) = p.plane_confidence_min {
        let worst = m
            .plane_confidence
            .iter()
            .map(|(_, c)| *c)
            .reduce(f64::min)
            .unwrap_or(0.0);
        v.push(at_least(
            "plane_confidence_min",
            "classifier confidence in the planes found (lowest)",
            worst,
            min,
            Unit::Share,
        ));
    }
    if let Some(max) = p.time_max_s {
        v.push(at_most("time_max_s", "time", m.time_s, max, Unit::Of(" s")));
    }
    if let Some(max) = p.path_length_max_m {
        v.push(at_most(
            "path_length_max_m",
            "path length",
            m.path_length_m,
            max,
            Unit::Of(" m"),
        ));
    }
    if let Some(max) = p.path_jerk_max_m_per_s3 {
        v.push(at_most(
            "path_jerk_max_m_per_s3",
            "path smoothness (RMS jerk)",
            m.path_jerk_m_per_s3,
            max,
            Unit::Of(" m/s^3"),
        ));
    }
    if let Some(max) = p.safety_events_max {
        v.push(at_most(
            "safety_events_max",
            "safety events",
            m.safety_events as f64,
            f64::from(max),
            Unit::Count,
        ));
    }
    v
}

/// Runs of at least `min_s` where `bad` holds, over time-stamped samples.
fn runs<T>(
    samples: &[T],
    time: impl Fn(&T) -> f64,
    bad: impl Fn(&T) -> bool,
    min_s: f64,
) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start: Option<f64> = None;
    let mut last = 0.0;
    for s in samples {
        let t = time(s);
        match (bad(s), start) {
            (true, None) => start = Some(t),
            (false, Some(a)) => {
                if last - a >= min_s {
                    out.push((a, last));
                }
                start = None;
            }
            _ => {}
        }
        last = t;
    }
    if let Some(a) = start.filter(|a| last - a >= min_s) {
        out.push((a, last));
    }
    out
}

fn moments(
    p: &Thresholds,
    force_n: &[(f64, f64)],
    safety: &[(f64, String)],
    lines: &[FrameLine],
) -> Vec<Moment> {
    let mut out = Vec::new();
    if p.centred_share_min.is_some() || p.mean_offset_mm_max.is_some() {
        let tolerance_mm = CENTRED_TOLERANCE_M * 1e3;
        for (a, b) in runs(
            lines,
            |l| l.time_s,
            |l| l.offset_mm.is_none_or(|o| o.abs() > tolerance_mm),
            0.3,
        ) {
            out.push(Moment {
                from_s: a,
                to_s: b,
                key: "centred_share_min".into(),
                what: format!("artery off-centre (beyond {tolerance_mm:.1} mm) or lost"),
            });
        }
    }
    if let Some([lo, hi]) = p.force_range_n {
        for (a, b) in runs(force_n, |(t, _)| *t, |(_, f)| !(lo..=hi).contains(f), 0.2) {
            out.push(Moment {
                from_s: a,
                to_s: b,
                key: "force_in_range_min".into(),
                what: format!("force outside {lo:.0}-{hi:.0} N"),
            });
        }
    }
    for w in lines.windows(2) {
        if w[0].coupled >= MIN_COUPLED_FRACTION && w[1].coupled < MIN_COUPLED_FRACTION {
            out.push(Moment {
                from_s: w[1].time_s,
                to_s: w[1].time_s,
                key: "contact_losses_max".into(),
                what: "contact lost".into(),
            });
        }
    }
    for (t, what) in safety {
        out.push(Moment {
            from_s: *t,
            to_s: *t,
            key: "safety_events_max".into(),
            what: what.clone(),
        });
    }
    out.sort_by(|a, b| a.from_s.total_cmp(&b.from_s));
    out
}
