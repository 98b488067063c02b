//! What every learned or rule-based carotid scanner watches while it drives: the landmark encoder's
//! reading of each new frame (nothing from the simulation's truth), and the three ways a scan ends:
//! the bifurcation seen in a few frames running (success, as UltraDP stops), the artery out of view
//! too long, or the probe too far up the neck (world +x, the patient's head-to-foot axis on the bed).

use nalgebra::Isometry3;
use sono_decide::{EpisodeContext, Observation, SeenLandmark};

use crate::encoder::{Detector, Landmarks};

/// When a scan ends.
#[derive(Clone, Debug, PartialEq)]
pub struct WatchConfig {
    /// The artery counts as detected above this probability; the bifurcation likewise.
    pub presence_threshold: f64,
    pub bifurcation_threshold: f64,
    /// Consecutive frames with the bifurcation detected before the scan stops.
    pub confirm_frames: usize,
    /// Give up after this long without the artery (s) or this far up the neck (m).
    pub lost_timeout_s: f64,
    pub max_scan_length_m: f64,
}

impl Default for WatchConfig {
    /// The scripted sonographer's limits (sono_scan's `SonographerConfig`).
    fn default() -> Self {
        Self {
            presence_threshold: 0.5,
            bifurcation_threshold: 0.5,
            confirm_frames: 3,
            lost_timeout_s: 3.0,
            max_scan_length_m: 0.10,
        }
    }
}

/// The encoder's view of the newest frame and the scan's end.
#[derive(Clone, Debug, Default)]
pub struct ScanWatch {
    pub config: WatchConfig,
    frame_index: Option<u64>,
    seen: Option<Landmarks>,
    features: Vec<f32>,
    bifurcation_frames: usize,
    start_x_m: f64,
    last_artery_s: f64,
    finished: Option<String>,
}

impl ScanWatch {
    pub fn new(config: WatchConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    pub fn reset(&mut self, context: &EpisodeContext) {
        *self = Self {
            config: self.config.clone(),
            start_x_m: context.world_from_probe.translation.vector.x,
            last_artery_s: context.start_s,
            ..Self::default()
        };
    }

    /// Runs the encoder on the observation's frame if it is new; `true` when it was.
    pub fn look(&mut self, detector: &Detector, observation: &Observation) -> bool {
        let Some(us) = observation.unseen_ultrasound(&mut self.frame_index) else {
            return false;
        };
        let (seen, features) = detector.detect(&us.pixels, us.width, us.height);
        self.seen = Some(seen);
        self.features = features;
        if seen.artery_probability > self.config.presence_threshold {
            self.last_artery_s = observation.time_s();
        }
        if seen.bifurcation_probability > self.config.bifurcation_threshold {
            self.bifurcation_frames += 1;
        } else {
            self.bifurcation_frames = 0;
        }
        true
    }

    /// What the encoder saw in the newest frame.
    pub fn seen(&self) -> Option<Landmarks> {
        self.seen
    }

    /// The newest frame's encoder features (empty before the first frame).
    pub fn features(&self) -> &[f32] {
        &self.features
    }

    /// The artery, when the encoder detects it in the newest frame.
    pub fn artery(&self) -> Option<Landmarks> {
        self.seen
            .filter(|s| s.artery_probability > self.config.presence_threshold)
    }

    /// Decides, at `now_s` with the probe at `world_from_probe`, whether the scan is over; once it
    /// is, it stays over.
    pub fn check(&mut self, now_s: f64, world_from_probe: &Isometry3<f64>) -> Option<&str> {
        let c = &self.config;
        if self.finished.is_none() {
            if self.bifurcation_frames >= c.confirm_frames {
                self.finished = Some("bifurcation detected".into());
            } else if now_s - self.last_artery_s > c.lost_timeout_s {
                self.finished = Some(format!("artery not detected for {:.1} s", c.lost_timeout_s));
            } else if world_from_probe.translation.vector.x - self.start_x_m > c.max_scan_length_m {
                self.finished = Some(format!(
                    "no bifurcation within {:.0} mm",
                    c.max_scan_length_m * 1e3
                ));
            }
        }
        self.finished.as_deref()
    }

    pub fn finished(&self) -> Option<String> {
        self.finished.clone()
    }

    /// The newest frame's reading as the trainee overlay shows it: the common carotid with its
    /// confidence, and the bifurcation's confidence (at the artery, where the carotid divides).
    pub fn seen_landmarks(&self) -> Vec<SeenLandmark> {
        let Some(s) = self.seen else {
            return Vec::new();
        };
        let landmark = |name: &str, confidence: f64, threshold: f64| SeenLandmark {
            name: name.into(),
            lateral_share: s.lateral_share,
            depth_share: s.depth_share,
            confidence,
            detected: confidence > threshold,
        };
        vec![
            landmark(
                "common carotid",
                s.artery_probability,
                self.config.presence_threshold,
            ),
            landmark(
                "bifurcation",
                s.bifurcation_probability,
                self.config.bifurcation_threshold,
            ),
        ]
    }
}
