//! Damped-least-squares inverse kinematics with joint limits, as the abdominal system's position loop
//! needs: `dq = J^T (J J^T + lambda^2 I)^-1 e`, clamped to the limits, plus a small pull toward a rest
//! posture in the Jacobian's null space.

use nalgebra::{Isometry3, Matrix6, SMatrix, Vector6};
use sono_sim::robot::model::{JointVector, NDOF};

use crate::force_impedance::orientation_error;
use crate::kinematics::ArmKinematics;

#[derive(Clone, Debug, PartialEq)]
pub struct IkConfig {
    pub damping: f64,
    pub iterations: usize,
    /// Largest joint step per iteration (rad).
    pub max_step_rad: f64,
    /// Gain of the null-space pull toward the rest posture (per iteration).
    pub rest_gain: f64,
    /// Keep this far inside each joint limit (rad).
    pub limit_margin_rad: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            damping: 0.02,
            iterations: 3,
            max_step_rad: 0.05,
            rest_gain: 0.02,
            limit_margin_rad: 0.05,
        }
    }
}

/// Iterates from `q_start` toward the world pose `target`; returns the joint solution and the remaining
/// position error (m).
pub fn solve_ik(
    kin: &ArmKinematics,
    config: &IkConfig,
    q_start: &JointVector,
    q_rest: &JointVector,
    world_from_target: &Isometry3<f64>,
) -> (JointVector, f64) {
    let (lo, hi) = kin.model.position_limits();
    let base_from_target = kin.world_from_base.inverse() * world_from_target;
    let mut q = *q_start;
    let mut err_m = f64::INFINITY;
    for _ in 0..config.iterations.max(1) {
        let x = kin.base_from_probe(&q);
        let e_p = base_from_target.translation.vector - x.translation.vector;
        let e_r = orientation_error(&base_from_target.rotation, &x.rotation);
        err_m = e_p.norm();
        let e = Vector6::new(e_p.x, e_p.y, e_p.z, e_r.x, e_r.y, e_r.z);
        let jac = kin.probe_jacobian(&q);
        let jjt: Matrix6<f64> =
            jac * jac.transpose() + Matrix6::identity() * config.damping.powi(2);
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = jac.transpose() * inv;
        let null: SMatrix<f64, NDOF, NDOF> = SMatrix::identity() - pinv * jac;
        let mut dq = pinv * e + null * (q_rest - q) * config.rest_gain;
        let amax = dq.amax();
        if amax > config.max_step_rad {
            dq *= config.max_step_rad / amax;
        }
        q += dq;
        for i in 0..NDOF {
            q[i] = q[i].clamp(
                lo[i] + config.limit_margin_rad,
                hi[i] - config.limit_margin_rad,
            );
        }
    }
    (q, err_m)
}
