//! What the panels and the scene show at one instant: filled by the live simulation thread
//! ([`crate::link`]) or by a recorded episode ([`crate::replay`]), so both go through the same panels.

use std::sync::Arc;

use nalgebra::Isometry3;
use sono_control::target::DriveMode;
use sono_decide::{Explanation, PlannedPath};
use sono_imaging::bmode::FrameTruth;
use sono_imaging::raster::Solid;
use sono_policies::encoder::Landmarks;
use sono_sim::ft_sensor::Wrench;
use sono_sim::patient::body::PatientBody;

/// A grey ultrasound image and its ground truth.
#[derive(Clone, Debug)]
pub struct UltrasoundImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
    pub truth: Option<FrameTruth>,
    /// What the shipped landmark encoder sees in the frame (carotid scans; live only), or why it
    /// cannot look.
    pub detection: Option<Result<Landmarks, String>>,
    /// Simulated time of the frame (s).
    pub time_s: f64,
}

/// An RGB image (the wrist camera).
#[derive(Clone, Debug)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// One sample of the contact wrench history (compensated, probe frame, patient on probe).
#[derive(Clone, Copy, Debug)]
pub struct WrenchSample {
    pub time_s: f64,
    pub wrench: Wrench,
    /// The pressing force the controller aimed at (N, its inspiration increase included), where known.
    pub force_target_n: Option<f64>,
    /// Whether breathing detection saw inspiration under the probe, when detection runs.
    pub inspiration: Option<bool>,
}

/// The spans of `history` during which inspiration was detected (start, end simulated s; a span still
/// open ends at the last sample).
pub fn inspiration_spans(history: &[WrenchSample]) -> Vec<(f64, f64)> {
    let mut spans = Vec::new();
    let mut open: Option<f64> = None;
    for s in history {
        match (open, s.inspiration == Some(true)) {
            (None, true) => open = Some(s.time_s),
            (Some(from), false) => {
                spans.push((from, s.time_s));
                open = None;
            }
            _ => {}
        }
    }
    if let (Some(from), Some(last)) = (open, history.last()) {
        spans.push((from, last.time_s));
    }
    spans
}

/// The recording session as the operator sees it.
#[derive(Clone, Debug, Default)]
pub struct SessionView {
    /// The file being written.
    pub recording: Option<String>,
    pub saved: usize,
    pub discarded: usize,
    /// Session messages, oldest first.
    pub log: Vec<String>,
    /// The episode saved last.
    pub last_saved: Option<std::path::PathBuf>,
}

/// Where the view comes from.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Source {
    #[default]
    Starting,
    Live,
    Replay {
        path: String,
    },
}

/// Everything the UI shows at one instant.
#[derive(Clone, Debug, Default)]
pub struct View {
    pub source: Source,
    pub time_s: f64,
    pub step: u64,
    pub phase: String,
    pub task: String,
    pub subject: String,
    pub split: String,
    pub bmi: Option<f64>,
    pub decider: String,
    pub probe: String,
    pub controller: String,
    pub drive_mode: DriveMode,
    /// Controller gains as (name, value with unit), for the controller panel.
    pub gains: Vec<(String, String)>,
    pub force_target_n: f64,
    pub world_from_probe: Isometry3<f64>,
    /// The arm and probe as primitives, world frame.
    pub solids: Vec<Solid>,
    /// The patient's body surfaces (shared: they change only with the subject).
    pub body: Option<Arc<PatientBody>>,
    /// The compensated contact wrench the controller sees, once calibrated.
    pub wrench: Option<Wrench>,
    /// The last 10 s of that wrench.
    pub history: Arc<Vec<WrenchSample>>,
    pub in_contact: bool,
    /// The decision maker has the probe in contact (the live session's `Started`); recording opens then.
    pub started: bool,
    pub safety: String,
    pub safety_events: usize,
    /// Why the run is no success, once known (the same status as `scan` and `collect` report).
    pub run_failure: Option<String>,
    pub ultrasound: Option<Arc<UltrasoundImage>>,
    /// Counts ultrasound frames: a new value means a new image.
    pub ultrasound_index: u64,
    pub wrist: Option<Arc<RgbImage>>,
    pub wrist_index: u64,
    pub session: SessionView,
    /// Device name and status.
    pub devices: Vec<(String, String)>,
    /// Simulated seconds per wall second over the last second (live), or the playback speed.
    pub real_time_factor: f64,
    pub running: bool,
    /// Views the simulation thread has published (it keeps publishing while paused; 0 in a replay): a
    /// test waits on it instead of sleeping.
    pub published: u64,
    /// A failure that stopped the simulation (shown in the status bar).
    pub error: Option<String>,
    /// The driving policy's account of itself (live only): what it sees, its plan, its guidance.
    pub explanation: Option<Explanation>,
    /// The plan as the trainee sees it on the image: where the artery the policy sees would sit
    /// (shares of the width) after each planned pose.
    pub plan_track_shares: Vec<f64>,
    /// The guidance's push over the executed part of the plan, as the artery's move in the image
    /// (share of the width; the probe moving +x moves the artery left).
    pub guidance_shift_share: Option<f64>,
    /// Other plans drawn on demand from the same observation (the diffusion's spread).
    pub sampled_plans: Arc<Vec<PlannedPath>>,
    /// A policy drives, so the operator can take over; and whether the operator has the probe.
    pub can_take_over: bool,
    pub operator_has_probe: bool,
    /// The task's structure reconstructed from the frames so far (live: every frame formed; replay:
    /// the frames up to the playhead), and its coverage of the truth.
    pub reconstruction: Option<Arc<crate::reconstruction::Published>>,
    /// When the decider took the probe in contact (s; live): the trainee's clock, and the ghost's.
    pub started_at_s: Option<f64>,
    /// The trainer's verdicts so far and hints now, while an exercise is coached (live).
    pub coach: Option<Arc<sono_scan::exercise::coach::CoachView>>,
    pub coach_error: Option<String>,
}

impl View {
    /// The pressing force (N), positive pushing into the patient.
    pub fn pressing_force_n(&self) -> Option<f64> {
        self.wrench.map(|w| -w.force_n.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(time_s: f64, inspiration: Option<bool>) -> WrenchSample {
        WrenchSample {
            time_s,
            wrench: Wrench::default(),
            force_target_n: Some(8.0),
            inspiration,
        }
    }

    #[test]
    fn inspiration_spans_run_from_the_first_to_the_first_after() {
        let marks = [
            None,
            Some(false),
            Some(true),
            Some(true),
            Some(false),
            Some(true),
        ];
        let h: Vec<WrenchSample> = marks
            .iter()
            .enumerate()
            .map(|(k, m)| sample(k as f64 * 0.1, *m))
            .collect();
        let spans = inspiration_spans(&h);
        assert_eq!(spans.len(), 2, "{spans:?}");
        assert!((spans[0].0 - 0.2).abs() < 1e-12 && (spans[0].1 - 0.4).abs() < 1e-12);
        // Still open at the end: up to the last sample.
        assert!((spans[1].0 - 0.5).abs() < 1e-12 && (spans[1].1 - 0.5).abs() < 1e-12);
        assert!(inspiration_spans(&h[..2]).is_empty());
    }
}
