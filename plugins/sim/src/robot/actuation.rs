//! A Franka-like torque interface: what a controller may command and what the joints then feel.
//!
//! As on the real robot (libfranka), the commanded torque excludes gravity: the robot adds `g(q)` itself.
//! The command is checked for finite values, limited in magnitude and in rate, and the joints feel Gaz et
//! al. (2019) friction on top.

use serde::Deserialize;

use super::model::{JointVector, NDOF};

/// Joint friction identified by Gaz et al. 2019:
/// `tau_f = p1 / (1 + exp(-p2 (qd + p3))) - p1 / (1 + exp(-p2 p3))`, the torque the motor must add to
/// overcome friction (so the joint feels `-tau_f`). Zero at rest, saturating at about `p1 / 2`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
pub struct GazFriction {
    pub p1: [f64; NDOF],
    pub p2: [f64; NDOF],
    pub p3: [f64; NDOF],
}

impl GazFriction {
    /// `tau_f(qd)` per joint (N m).
    pub fn torque(&self, qd_rad_per_s: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| {
            let (p1, p2, p3) = (self.p1[i], self.p2[i], self.p3[i]);
            p1 / (1.0 + (-p2 * (qd_rad_per_s[i] + p3)).exp()) - p1 / (1.0 + (-p2 * p3).exp())
        })
    }
}

/// Why a command was altered on its way to the joints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ActuationFlags {
    pub non_finite_rejected: bool,
    pub torque_limited: bool,
    pub rate_limited: bool,
}

/// Magnitude and rate limits on the commanded (gravity-free) torque, with the last sent command as state.
#[derive(Clone, Debug)]
pub struct TorqueInterface {
    pub tau_max_nm: JointVector,
    pub tau_rate_max_nm_per_s: f64,
    last_nm: JointVector,
}

impl TorqueInterface {
    pub fn new(tau_max_nm: JointVector, tau_rate_max_nm_per_s: f64) -> Self {
        Self {
            tau_max_nm,
            tau_rate_max_nm_per_s,
            last_nm: JointVector::zeros(),
        }
    }

    /// The last command that reached the joints.
    pub fn last_command_nm(&self) -> &JointVector {
        &self.last_nm
    }

    /// Limits `desired` for one step of `dt_s`; a non-finite command is replaced by the last one.
    #[expect(
        clippy::float_cmp,
        reason = "a clamp either returns its input unchanged or not: exact by design"
    )]
    pub fn limit(&mut self, desired_nm: &JointVector, dt_s: f64) -> (JointVector, ActuationFlags) {
        let mut flags = ActuationFlags::default();
        let mut out = *desired_nm;
        if out.iter().any(|t| !t.is_finite()) {
            flags.non_finite_rejected = true;
            out = self.last_nm;
        }
        let max_step = self.tau_rate_max_nm_per_s * dt_s;
        for i in 0..NDOF {
            let clamped = out[i].clamp(-self.tau_max_nm[i], self.tau_max_nm[i]);
            flags.torque_limited |= clamped != out[i];
            let stepped = clamped.clamp(self.last_nm[i] - max_step, self.last_nm[i] + max_step);
            flags.rate_limited |= stepped != clamped;
            out[i] = stepped;
        }
        self.last_nm = out;
        (out, flags)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panda_friction() -> GazFriction {
        GazFriction {
            p1: [0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489],
            p2: [5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336],
            p3: [
                0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526,
            ],
        }
    }

    #[test]
    fn friction_is_zero_at_rest_and_opposes_motion() {
        let f = panda_friction();
        assert!(f.torque(&JointVector::zeros()).norm() < 1e-12);
        let fast = f.torque(&JointVector::repeat(2.0));
        let back = f.torque(&JointVector::repeat(-2.0));
        for i in 0..NDOF {
            assert!(fast[i] > 0.0 && back[i] < 0.0, "joint {i}: {fast} {back}");
            assert!(fast[i] < f.p1[i], "saturates below p1");
        }
    }

    #[test]
    fn torque_and_rate_limits_hold() {
        let mut t = TorqueInterface::new(JointVector::repeat(12.0), 1000.0);
        let (out, flags) = t.limit(&JointVector::repeat(50.0), 1e-3);
        assert!(flags.rate_limited && !flags.non_finite_rejected);
        assert!((out[0] - 1.0).abs() < 1e-12, "1000 N m/s for 1 ms is 1 N m");
        for _ in 0..100 {
            t.limit(&JointVector::repeat(50.0), 1e-3);
        }
        let (out, flags) = t.limit(&JointVector::repeat(50.0), 1e-3);
        assert!(flags.torque_limited);
        assert!((out[3] - 12.0).abs() < 1e-12);
        let mut bad = JointVector::repeat(1.0);
        bad[2] = f64::NAN;
        let (out, flags) = t.limit(&bad, 1e-3);
        assert!(flags.non_finite_rejected && out.iter().all(|v| v.is_finite()));
    }
}
