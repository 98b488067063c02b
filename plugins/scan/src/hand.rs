//! A sonographer's hand on the probe, shared by the scripted demonstrators: it feels the probe's motion
//! over about 20 ms and pushes it toward a velocity along the skin (a PI loop) and an orientation (a PD
//! loop), with physiological tremor; force and torque are limited like a hand's.

use nalgebra::{UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sono_control::filters::ProbeMotion;
use sono_sim::ft_sensor::Wrench;

use crate::sonographer::ProbeState;

/// What a person sees, a reaction delay late: frames queue up and the newest one old enough is the one
/// acted on.
#[derive(Clone, Debug)]
pub struct Delayed<T> {
    pub delay_s: f64,
    queue: std::collections::VecDeque<(f64, T)>,
}

impl<T: Copy> Delayed<T> {
    pub fn new(delay_s: f64) -> Self {
        Self {
            delay_s,
            queue: std::collections::VecDeque::new(),
        }
    }

    /// A frame of simulated time `time_s`.
    pub fn push(&mut self, time_s: f64, frame: T) {
        self.queue.push_back((time_s, frame));
    }

    /// The newest frame at least `delay_s` old at `now_s` (older ones are dropped).
    pub fn seen(&mut self, now_s: f64) -> Option<T> {
        while self.queue.len() > 1 && self.queue[1].0 <= now_s - self.delay_s {
            self.queue.pop_front();
        }
        self.queue
            .front()
            .filter(|(t, _)| *t <= now_s - self.delay_s)
            .map(|(_, f)| *f)
    }
}

/// The hand's loops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandConfig {
    /// Velocity loop: proportional (N s/m) and integral (N/m) gains, force limit (N).
    pub velocity_p_n_s_per_m: f64,
    pub velocity_i_n_per_m: f64,
    pub max_hand_force_n: f64,
    /// Orientation loop about the probe axes (N m/rad, N m s/rad), torque limit (N m).
    pub orientation_stiffness_nm_per_rad: f64,
    pub orientation_damping_nm_s_per_rad: f64,
    pub max_hand_torque_nm: f64,
    /// Tremor: band-limited noise on the force (N rms) and torque (N m rms) around 9 Hz.
    pub tremor_force_n: f64,
    pub tremor_torque_nm: f64,
}

/// Band-limited noise: white noise through two first-order low-passes minus a slower one (a band
/// around a person's physiological tremor, 8-12 Hz).
#[derive(Clone, Debug)]
pub(crate) struct Tremor {
    fast: [Vector3<f64>; 2],
    slow: Vector3<f64>,
}

impl Tremor {
    pub(crate) fn new() -> Self {
        Self {
            fast: [Vector3::zeros(); 2],
            slow: Vector3::zeros(),
        }
    }

    /// Next value for unit-variance white input `w`, scaled to about `rms`.
    pub(crate) fn step(&mut self, w: Vector3<f64>, dt_s: f64, rms: f64) -> Vector3<f64> {
        let a = |fc: f64| 1.0 - (-2.0 * std::f64::consts::PI * fc * dt_s).exp();
        let (af, asl) = (a(12.0), a(6.0));
        self.fast[0] += af * (w - self.fast[0]);
        self.fast[1] += af * (self.fast[0] - self.fast[1]);
        self.slow += asl * (self.fast[1] - self.slow);
        // The band's gain for white noise at 1 kHz is about 0.09: rescale to the asked rms.
        (self.fast[1] - self.slow) * (rms / 0.09)
    }
}

/// The hand's state.
#[derive(Clone, Debug)]
pub struct Hand {
    pub config: HandConfig,
    /// What the hand feels of the probe's motion (over some 20 ms).
    motion: ProbeMotion,
    velocity_integral: Vector3<f64>,
    tremor_force: Tremor,
    tremor_torque: Tremor,
}

impl Hand {
    pub fn new(config: HandConfig) -> Self {
        Self {
            config,
            motion: ProbeMotion::new(0.02),
            velocity_integral: Vector3::zeros(),
            tremor_force: Tremor::new(),
            tremor_torque: Tremor::new(),
        }
    }

    /// Feels the probe's motion since the last step.
    pub fn feel(&mut self, probe: &ProbeState, dt_s: f64) {
        self.motion
            .update(probe.time_s, &probe.world_from_probe, dt_s);
    }

    /// The push toward `v_des_world` (along the skin: the probe-axis part is left to the force loop)
    /// and `target` orientation (world from probe); tremor drawn from `rng`.
    pub fn push(
        &mut self,
        rng: &mut ChaCha8Rng,
        probe: &ProbeState,
        v_des_world: Vector3<f64>,
        target: &UnitQuaternion<f64>,
        dt_s: f64,
    ) -> Wrench {
        let c = self.config;
        let r = probe.world_from_probe.rotation;
        let z_probe = r * Vector3::z();
        let tangent = |v: Vector3<f64>| v - z_probe * z_probe.dot(&v);
        let e = tangent(v_des_world - self.motion.velocity_world);
        self.velocity_integral += e * dt_s;
        let i_max = c.max_hand_force_n / c.velocity_i_n_per_m.max(1e-9);
        self.velocity_integral = self.velocity_integral.map(|v| v.clamp(-i_max, i_max));
        let w = |rng: &mut ChaCha8Rng| {
            let n = Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!("unit normal"));
            Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng))
        };
        let tremor_f = {
            let white = w(rng);
            self.tremor_force.step(white, dt_s, c.tremor_force_n)
        };
        let tremor_t = {
            let white = w(rng);
            self.tremor_torque.step(white, dt_s, c.tremor_torque_nm)
        };
        let mut force = c.velocity_p_n_s_per_m * e
            + c.velocity_i_n_per_m * self.velocity_integral
            + tangent(tremor_f);
        if force.norm() > c.max_hand_force_n {
            force *= c.max_hand_force_n / force.norm();
        }
        let error_probe = (r.inverse() * target).scaled_axis();
        let mut torque_probe = c.orientation_stiffness_nm_per_rad * error_probe
            - c.orientation_damping_nm_s_per_rad * self.motion.omega_probe
            + tremor_t;
        if torque_probe.norm() > c.max_hand_torque_nm {
            torque_probe *= c.max_hand_torque_nm / torque_probe.norm();
        }
        Wrench {
            force_n: force,
            torque_nm: r * torque_probe,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn tremor_has_about_the_asked_rms_and_no_offset() {
        let mut t = Tremor::new();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = Normal::new(0.0, 1.0).unwrap();
        let (mut sum, mut sq) = (0.0, 0.0);
        let steps = 200_000;
        for _ in 0..steps {
            let w = Vector3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng));
            let v = t.step(w, 1e-3, 0.1).x;
            sum += v;
            sq += v * v;
        }
        let mean = sum / steps as f64;
        let rms = (sq / steps as f64 - mean * mean).sqrt();
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((0.05..0.2).contains(&rms), "rms {rms}");
    }
}
