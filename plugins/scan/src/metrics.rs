//! One definition of each score, for the scan summary, the demonstrations, the evaluations and the app:
//! force statistics and tracking, UltraDP's smoothness metric, breathing-detection agreement, and the
//! carotid task's centring criterion (UltraDP: the artery horizontally centred for most of the scan,
//! the scan stopping at the bifurcation). Pure Rust, fed step by step or frame by frame.

use std::collections::BTreeSet;

use serde::Serialize;
use sono_imaging::truth::FrameTruth;

use crate::task::Task;

/// Running mean, max and population standard deviation of a scalar.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub max: f64,
    pub std: f64,
    #[serde(skip)]
    n: u64,
    #[serde(skip)]
    m2: f64,
}

impl Stats {
    pub fn push(&mut self, x: f64) {
        if self.n == 0 {
            self.max = x;
        }
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
        self.max = self.max.max(x);
        self.std = if self.n > 1 {
            (self.m2 / self.n as f64).sqrt()
        } else {
            0.0
        };
    }

    pub fn count(&self) -> u64 {
        self.n
    }
}

/// Window of the smoothness metric: the policy's 10 Hz decision rate.
pub const DFDT_WINDOW_S: f64 = 0.1;

/// Mean |dF/dt| of a force signal over consecutive window means (N/s), the UltraDP smoothness metric
/// computed on 100 ms means so the sensor's noise does not dominate it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SmoothnessMeter {
    window_sum: f64,
    window_n: u32,
    window_s: f64,
    last_mean: Option<f64>,
    abs_rate_sum: f64,
    windows: u32,
}

impl SmoothnessMeter {
    pub fn push(&mut self, force_n: f64, dt_s: f64) {
        self.window_sum += force_n;
        self.window_n += 1;
        self.window_s += dt_s;
        if self.window_s >= DFDT_WINDOW_S - 1e-9 {
            let mean = self.window_sum / f64::from(self.window_n);
            if let Some(prev) = self.last_mean {
                self.abs_rate_sum += (mean - prev).abs() / self.window_s;
                self.windows += 1;
            }
            self.last_mean = Some(mean);
            self.window_sum = 0.0;
            self.window_n = 0;
            self.window_s = 0.0;
        }
    }

    pub fn mean_abs_dfdt_n_per_s(&self) -> f64 {
        if self.windows == 0 {
            0.0
        } else {
            self.abs_rate_sum / f64::from(self.windows)
        }
    }
}

pub use sono_decide::score::DetectionScore;

/// Wilson's 95 % score interval of a success rate (`successes` of `trials`): the interval evaluations
/// report beside each rate (it stays inside [0, 1] and is honest at 0 and n successes).
pub fn wilson_95(successes: u64, trials: u64) -> (f64, f64) {
    if trials == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n = trials as f64;
    let p = successes as f64 / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The artery counts as centred when its centre lies within this distance of the image's vertical
/// centre line (m). UltraDP gives no figure; 2.5 mm is about a third of a common carotid's diameter, so
/// a centred artery's lumen always covers the centre line.
pub const CENTRED_TOLERANCE_M: f64 = 0.0025;

/// Running score of a carotid scan, fed once per ultrasound frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CentringScore {
    pub frames: u64,
    pub centred_frames: u64,
    /// Frames where the artery was not in the image at all.
    pub lost_frames: u64,
    sum_abs_offset_m: f64,
    sum_abs_offset_px: f64,
    offset_frames: u64,
}

impl CentringScore {
    /// One frame: the artery's lateral offset from the centre line (m and px), or `None` when absent.
    pub fn push(&mut self, offset: Option<(f64, f64)>) {
        self.frames += 1;
        match offset {
            Some((m, px)) => {
                self.offset_frames += 1;
                self.sum_abs_offset_m += m.abs();
                self.sum_abs_offset_px += px.abs();
                if m.abs() <= CENTRED_TOLERANCE_M {
                    self.centred_frames += 1;
                }
            }
            None => self.lost_frames += 1,
        }
    }

    /// Share of frames with the artery centred.
    pub fn centred_share(&self) -> f64 {
        self.centred_frames as f64 / self.frames.max(1) as f64
    }

    /// Mean distance of the artery from the centre line over frames that show it (mm and px; UltraDP
    /// reports px).
    pub fn mean_offset_mm(&self) -> f64 {
        1e3 * self.sum_abs_offset_m / self.offset_frames.max(1) as f64
    }

    pub fn mean_offset_px(&self) -> f64 {
        self.sum_abs_offset_px / self.offset_frames.max(1) as f64
    }
}

/// Below this share of coupled array elements a frame shows nothing (the probe is off the skin): it
/// counts as a frame with the artery lost, and shows no liver plane.
pub const MIN_COUPLED_FRACTION: f64 = 0.5;

/// What a liver frame truly showed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct LiverFrameTruth {
    /// Standard plane 1-8, or 0.
    pub plane: u8,
    pub intercostal: bool,
    pub coupled: bool,
}

/// A scan's score by its task's criteria, fed every ultrasound frame from the start of the scan (the
/// hand-over in contact) on: the one definition for the demonstrations' outcome, the evaluations and
/// the app's live and replay score.
/// - Carotid (UltraDP): the share of frames with the artery centred ([`CENTRED_TOLERANCE_M`]) and when
///   the bifurcation first showed.
/// - Liver: which of the eight standard planes have shown.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskScore {
    pub task: Task,
    /// Frames scored.
    pub frames: u64,
    pub centring: CentringScore,
    /// Simulated time the bifurcation first and last showed (s).
    pub bifurcation_at_s: Option<f64>,
    pub bifurcation_last_s: Option<f64>,
    /// Liver standard planes seen (1-8).
    pub planes_seen: BTreeSet<u8>,
    /// Each liver frame's truth by frame index (what an evaluation checks a kept frame against).
    #[serde(skip)]
    pub liver_frames: std::collections::BTreeMap<u64, LiverFrameTruth>,
    /// Frames with the probe off the skin (counted in `centring` as lost).
    pub uncoupled_frames: u64,
    /// Contact losses: a coupled frame followed by one off the skin.
    pub contact_losses: u64,
    /// The sensed pressing force over the scan (UltraDP's smoothness: mean |dF/dt|).
    #[serde(skip)]
    pub force: SmoothnessMeter,
    #[serde(skip)]
    was_coupled: bool,
}

impl TaskScore {
    pub fn new(task: Task) -> Self {
        Self {
            task,
            frames: 0,
            centring: CentringScore::default(),
            bifurcation_at_s: None,
            bifurcation_last_s: None,
            planes_seen: BTreeSet::new(),
            liver_frames: std::collections::BTreeMap::new(),
            uncoupled_frames: 0,
            contact_losses: 0,
            force: SmoothnessMeter::default(),
            was_coupled: false,
        }
    }

    /// One controller step's sensed pressing force (N) over `dt_s`.
    pub fn push_force(&mut self, pressing_force_n: f64, dt_s: f64) {
        self.force.push(pressing_force_n, dt_s);
    }

    /// A liver frame's truth under its index (liver scores only).
    pub fn label_frame(&mut self, index: u64, truth: &FrameTruth) {
        if self.task == Task::Liver {
            self.liver_frames.insert(
                index,
                LiverFrameTruth {
                    plane: truth.liver_plane,
                    intercostal: truth.intercostal,
                    coupled: truth.coupled_fraction >= MIN_COUPLED_FRACTION,
                },
            );
        }
    }

    /// One ultrasound frame's truth (`width_px` wide) at `time_s`.
    pub fn push(&mut self, truth: &FrameTruth, width_px: usize, time_s: f64) {
        self.frames += 1;
        let coupled = truth.coupled_fraction >= MIN_COUPLED_FRACTION;
        if !coupled {
            self.uncoupled_frames += 1;
            if self.was_coupled {
                self.contact_losses += 1;
            }
        }
        self.was_coupled = coupled;
        if self.task == Task::Carotid {
            let offset = truth
                .artery_offset(width_px)
                .filter(|_| coupled)
                .map(|a| (a.lateral_m, a.lateral_px));
            self.centring.push(offset);
        }
        if !coupled {
            return;
        }
        if truth.bifurcation_visible {
            self.bifurcation_at_s.get_or_insert(time_s);
            self.bifurcation_last_s = Some(time_s);
        }
        if truth.liver_plane > 0 {
            self.planes_seen.insert(truth.liver_plane);
        }
    }

    /// One line for a person: the task's criterion so far.
    pub fn summary(&self) -> String {
        match self.task {
            Task::Carotid => format!(
                "centred {:.1} % of {} frames (within {:.1} mm), mean offset {:.2} mm, bifurcation {}",
                100.0 * self.centring.centred_share(),
                self.centring.frames,
                CENTRED_TOLERANCE_M * 1e3,
                self.centring.mean_offset_mm(),
                self.bifurcation_at_s
                    .map_or("not yet".to_string(), |t| format!("reached at {t:.1} s"))
            ),
            Task::Liver => {
                let seen: Vec<String> = self.planes_seen.iter().map(u8::to_string).collect();
                format!(
                    "{} of 8 liver standard planes seen{}",
                    self.planes_seen.len(),
                    if seen.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", seen.join(", "))
                    }
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothness_of_a_ramp_is_its_slope() {
        let mut m = SmoothnessMeter::default();
        for k in 0..5000 {
            m.push(0.5 * k as f64 * 1e-3, 1e-3);
        }
        assert!(
            (m.mean_abs_dfdt_n_per_s() - 0.5).abs() < 1e-6,
            "{}",
            m.mean_abs_dfdt_n_per_s()
        );
    }

    #[test]
    fn stats_and_detection_scores() {
        let mut s = Stats::default();
        for x in [1.0, 2.0, 3.0] {
            s.push(x);
        }
        assert!((s.mean - 2.0).abs() < 1e-12 && (s.max - 3.0).abs() < 1e-12);
        assert!((s.std - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let mut d = DetectionScore::default();
        d.push(true, true);
        d.push(true, false);
        d.push(false, true);
        d.push(false, true);
        assert!((d.precision() - 0.5).abs() < 1e-12 && (d.recall() - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn wilson_intervals_match_published_values() {
        // Newcombe (1998), table I: 81 of 263 gives 0.2553 to 0.3662; 0 of 10 gives 0 to 0.2775.
        let (lo, hi) = wilson_95(81, 263);
        assert!(
            (lo - 0.2553).abs() < 5e-4 && (hi - 0.3662).abs() < 5e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_95(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 5e-4, "{lo} {hi}");
        let (lo, hi) = wilson_95(10, 10);
        assert!(
            (lo - 0.7225).abs() < 5e-4 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
    }

    #[test]
    fn centring_counts_frames_inside_the_tolerance() {
        let mut s = CentringScore::default();
        s.push(Some((0.001, 6.7)));
        s.push(Some((-0.004, -26.8)));
        s.push(None);
        s.push(Some((0.0025, 16.75)));
        assert_eq!((s.frames, s.centred_frames, s.lost_frames), (4, 2, 1));
        assert!((s.centred_share() - 0.5).abs() < 1e-12);
        assert!((s.mean_offset_mm() - 2.5).abs() < 1e-9);
    }

    fn truth(artery_u_px: Option<f64>, coupled: f64, bifurcation: bool, plane: u8) -> FrameTruth {
        use sono_imaging::tissue::Label;
        use sono_imaging::truth::LumenTruth;
        FrameTruth {
            px_per_mm: [5.0, 5.0],
            lumens: artery_u_px
                .map(|u| LumenTruth {
                    label: Label::CommonCarotid,
                    centre_px: [u, 100.0],
                    radius_px: [15.0, 15.0],
                })
                .into_iter()
                .collect(),
            artery_present: artery_u_px.is_some(),
            bifurcation_visible: bifurcation,
            coupled_fraction: coupled,
            label_share: vec![],
            visible: vec![],
            liver_plane: plane,
            intercostal: false,
        }
    }

    #[test]
    fn the_carotid_score_counts_an_uncoupled_frame_as_lost() {
        let mut s = TaskScore::new(Task::Carotid);
        // 256 px wide at 5 px/mm: the centre line is u = 128; 2.5 mm is 12.5 px.
        s.push(&truth(Some(130.0), 1.0, false, 0), 256, 0.0);
        s.push(&truth(Some(150.0), 1.0, false, 0), 256, 0.1);
        s.push(&truth(None, 1.0, false, 0), 256, 0.2);
        // Off the skin: the geometry would be centred, the image shows nothing.
        s.push(&truth(Some(128.0), 0.1, true, 0), 256, 0.3);
        s.push(&truth(Some(120.0), 1.0, true, 3), 256, 0.4);
        assert_eq!(s.centring.frames, 5);
        assert_eq!(s.centring.centred_frames, 2);
        assert_eq!(s.centring.lost_frames, 2);
        assert_eq!((s.uncoupled_frames, s.contact_losses), (1, 1));
        assert_eq!(
            (s.bifurcation_at_s, s.bifurcation_last_s),
            (Some(0.4), Some(0.4))
        );
        assert!(
            s.summary().starts_with("centred 40.0 % of 5 frames"),
            "{}",
            s.summary()
        );
    }

    #[test]
    fn the_liver_score_is_the_planes_seen_in_contact() {
        let mut s = TaskScore::new(Task::Liver);
        s.push(&truth(None, 1.0, false, 3), 256, 0.0);
        s.push(&truth(None, 0.2, false, 5), 256, 0.1);
        s.push(&truth(None, 1.0, false, 1), 256, 0.2);
        s.push(&truth(None, 1.0, false, 3), 256, 0.3);
        assert_eq!(
            s.planes_seen.iter().copied().collect::<Vec<_>>(),
            vec![1, 3]
        );
        assert_eq!(s.centring.frames, 0, "no centring criterion on the liver");
        assert_eq!(s.frames, 4);
        assert_eq!(s.summary(), "2 of 8 liver standard planes seen (1, 3)");
    }
}
