//! Small signal filters for the 1 kHz loop: first-order low-pass, rate limiter, and a pose filter that
//! smooths 10 Hz targets (low-pass on position, slerp with a rate cap on orientation).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Smoothing factor of a first-order low-pass with cutoff `cutoff_hz` sampled every `dt_s`.
pub fn lowpass_alpha(cutoff_hz: f64, dt_s: f64) -> f64 {
    if cutoff_hz <= 0.0 {
        return 1.0;
    }
    let rc = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
    dt_s / (rc + dt_s)
}

/// First-order low-pass on a scalar; the first sample passes through.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LowPass {
    pub cutoff_hz: f64,
    state: Option<f64>,
}

impl LowPass {
    pub fn new(cutoff_hz: f64) -> Self {
        Self {
            cutoff_hz,
            state: None,
        }
    }

    pub fn update(&mut self, x: f64, dt_s: f64) -> f64 {
        let a = lowpass_alpha(self.cutoff_hz, dt_s);
        let y = match self.state {
            Some(prev) => prev + a * (x - prev),
            None => x,
        };
        self.state = Some(y);
        y
    }

    pub fn value(&self) -> Option<f64> {
        self.state
    }

    pub fn reset(&mut self) {
        self.state = None;
    }
}

/// Moves `current` toward `target` by at most `max_rate * dt_s`.
pub fn rate_limit(current: f64, target: f64, max_rate: f64, dt_s: f64) -> f64 {
    let step = max_rate * dt_s;
    current + (target - current).clamp(-step, step)
}

/// Moves a point toward a target at most `max_speed * dt_s` (straight line).
pub fn rate_limit_vec(
    current: &Vector3<f64>,
    target: &Vector3<f64>,
    max_speed: f64,
    dt_s: f64,
) -> Vector3<f64> {
    let d = target - current;
    let step = max_speed * dt_s;
    if d.norm() <= step {
        *target
    } else {
        current + d * (step / d.norm())
    }
}

/// Smooths a stream of pose targets: position low-passed at `cutoff_hz`, orientation slerped by the same
/// factor but never faster than `max_angular_rate_rad_per_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseFilter {
    pub cutoff_hz: f64,
    pub max_angular_rate_rad_per_s: f64,
    state: Option<Isometry3<f64>>,
}

impl PoseFilter {
    pub fn new(cutoff_hz: f64, max_angular_rate_rad_per_s: f64) -> Self {
        Self {
            cutoff_hz,
            max_angular_rate_rad_per_s,
            state: None,
        }
    }

    pub fn reset(&mut self) {
        self.state = None;
    }

    pub fn reset_to(&mut self, pose: Isometry3<f64>) {
        self.state = Some(pose);
    }

    pub fn value(&self) -> Option<&Isometry3<f64>> {
        self.state.as_ref()
    }

    pub fn update(&mut self, target: &Isometry3<f64>, dt_s: f64) -> Isometry3<f64> {
        let a = lowpass_alpha(self.cutoff_hz, dt_s);
        let out = match self.state {
            None => *target,
            Some(prev) => {
                let p = prev.translation.vector
                    + a * (target.translation.vector - prev.translation.vector);
                Isometry3::from_parts(
                    Translation3::from(p),
                    slerp_limited(
                        &prev.rotation,
                        &target.rotation,
                        a,
                        self.max_angular_rate_rad_per_s * dt_s,
                    ),
                )
            }
        };
        self.state = Some(out);
        out
    }
}

/// Slerp from `from` toward `to` by `fraction`, turning at most `max_angle_rad`.
pub fn slerp_limited(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    fraction: f64,
    max_angle_rad: f64,
) -> UnitQuaternion<f64> {
    let angle = from.angle_to(to);
    if angle < 1e-12 {
        return *to;
    }
    let t = fraction.min(max_angle_rad / angle).clamp(0.0, 1.0);
    from.try_slerp(to, t, 1e-9).unwrap_or(*to)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowpass_reaches_63_percent_after_one_time_constant() {
        let mut f = LowPass::new(1.0);
        f.update(0.0, 1e-3);
        let tau_steps = (1.0 / (2.0 * std::f64::consts::PI) / 1e-3).round() as usize;
        let mut y = 0.0;
        for _ in 0..tau_steps {
            y = f.update(1.0, 1e-3);
        }
        assert!((y - 0.632).abs() < 0.01, "{y}");
    }

    #[test]
    fn pose_filter_caps_angular_rate() {
        let mut f = PoseFilter::new(100.0, 0.5);
        f.update(&Isometry3::identity(), 1e-3);
        let target = Isometry3::rotation(Vector3::z() * 1.0);
        let mut out = Isometry3::identity();
        for _ in 0..1000 {
            out = f.update(&target, 1e-3);
        }
        assert!(
            (out.rotation.angle() - 0.5).abs() < 1e-6,
            "0.5 rad/s for 1 s: {}",
            out.rotation.angle()
        );
        assert!((rate_limit(0.0, 10.0, 1.25, 1.0) - 1.25).abs() < 1e-12);
    }
}

/// The probe's velocity as a hand feels it: finite differences of successive poses, low-passed over
/// `time_constant_s`. Linear velocity in the world frame, angular velocity in the probe frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeMotion {
    pub time_constant_s: f64,
    last: Option<(f64, Isometry3<f64>)>,
    pub velocity_world: Vector3<f64>,
    pub omega_probe: Vector3<f64>,
}

impl ProbeMotion {
    pub fn new(time_constant_s: f64) -> Self {
        Self {
            time_constant_s,
            last: None,
            velocity_world: Vector3::zeros(),
            omega_probe: Vector3::zeros(),
        }
    }

    /// A new pose at `time_s`; steps shorter than `min_dt_s` count as `min_dt_s`.
    pub fn update(&mut self, time_s: f64, world_from_probe: &Isometry3<f64>, min_dt_s: f64) {
        if let Some((t0, last)) = self.last {
            let dt = (time_s - t0).max(min_dt_s).max(1e-6);
            let v = (world_from_probe.translation.vector - last.translation.vector) / dt;
            let w = (last.rotation.inverse() * world_from_probe.rotation).scaled_axis() / dt;
            let a = 1.0 - (-dt / self.time_constant_s).exp();
            self.velocity_world += a * (v - self.velocity_world);
            self.omega_probe += a * (w - self.omega_probe);
        }
        self.last = Some((time_s, *world_from_probe));
    }
}
