//! A PID loop as the abdominal paper runs it: integral frozen while the output saturates, derivative
//! low-passed (20 Hz there).

use crate::filters::LowPass;

#[derive(Clone, Debug)]
pub struct Pid {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Output saturation (symmetric).
    pub output_max: f64,
    integral: f64,
    last_error: Option<f64>,
    derivative: LowPass,
}

impl Pid {
    pub fn new(kp: f64, ki: f64, kd: f64, output_max: f64, derivative_cutoff_hz: f64) -> Self {
        Self {
            kp,
            ki,
            kd,
            output_max,
            integral: 0.0,
            last_error: None,
            derivative: LowPass::new(derivative_cutoff_hz),
        }
    }

    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.last_error = None;
        self.derivative.reset();
    }

    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// One step on `error`; returns the saturated output.
    pub fn update(&mut self, error: f64, dt_s: f64) -> f64 {
        let raw_d = self.last_error.map_or(0.0, |e0| (error - e0) / dt_s);
        self.last_error = Some(error);
        let d = self.derivative.update(raw_d, dt_s);
        let candidate = self.integral + self.ki * error * dt_s;
        let unsat = self.kp * error + candidate + self.kd * d;
        if unsat.abs() <= self.output_max {
            // Freeze the integral while saturated (no wind-up).
            self.integral = candidate;
        }
        (self.kp * error + self.integral + self.kd * d).clamp(-self.output_max, self.output_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integral_freezes_at_saturation() {
        let mut pid = Pid::new(1.0, 10.0, 0.0, 2.0, 20.0);
        for _ in 0..1000 {
            assert!(pid.update(5.0, 1e-3) <= 2.0);
        }
        assert!(
            pid.integral() < 1e-9,
            "saturated from the start: no integral, got {}",
            pid.integral()
        );
        let mut pid = Pid::new(0.1, 1.0, 0.0, 2.0, 20.0);
        for _ in 0..1000 {
            pid.update(1.0, 1e-3);
        }
        assert!((pid.integral() - 1.0).abs() < 1e-9);
    }
}
