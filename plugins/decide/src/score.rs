//! How well a binary detector agrees with the truth: shared by the scan's breathing detection
//! (`sono_scan`) and the landmark encoder's evaluation (`sono_policies`).

use serde::Serialize;

/// Agreement of a binary detector with the truth, step by step.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct DetectionScore {
    pub true_positive: u64,
    pub false_positive: u64,
    pub false_negative: u64,
    pub true_negative: u64,
}

impl DetectionScore {
    pub fn push(&mut self, detected: bool, truth: bool) {
        match (detected, truth) {
            (true, true) => self.true_positive += 1,
            (true, false) => self.false_positive += 1,
            (false, true) => self.false_negative += 1,
            (false, false) => self.true_negative += 1,
        }
    }

    pub fn precision(&self) -> f64 {
        let d = self.true_positive + self.false_positive;
        if d == 0 {
            0.0
        } else {
            self.true_positive as f64 / d as f64
        }
    }

    /// F1 of the detections (0 when there is no true positive).
    pub fn f1(&self) -> f64 {
        if self.true_positive == 0 {
            return 0.0;
        }
        let tp = self.true_positive as f64;
        2.0 * tp / (2.0 * tp + (self.false_positive + self.false_negative) as f64)
    }

    pub fn recall(&self) -> f64 {
        let d = self.true_positive + self.false_negative;
        if d == 0 {
            0.0
        } else {
            self.true_positive as f64 / d as f64
        }
    }
}
