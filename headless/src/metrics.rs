//! Scan metrics, accumulated step by step: force tracking, the UltraDP smoothness metric, sweep path
//! error, breathing-detection agreement. Pure Rust; the scan's `Record` system feeds it.

use serde::Serialize;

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
#[derive(Clone, Debug, Default)]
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

    pub fn recall(&self) -> f64 {
        let d = self.true_positive + self.false_negative;
        if d == 0 {
            0.0
        } else {
            self.true_positive as f64 / d as f64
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
}
