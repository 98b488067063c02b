//! A Cartesian impedance controller with optional force control along the probe's z axis: the simple
//! controller the simulation core uses to approach the skin and hold contact.
//!
//! `tau = J^T F + N (K_n (q_rest - q) - D_n qd)`, with `F` in the base frame:
//! - impedance `K e - D v` on every axis that is position-controlled,
//! - along probe z in force mode: `F_z = F_d + k_p e_f + k_i int(e_f) - d_z v_z`, `e_f = F_d - F_measured`,
//!   the integral frozen while the command saturates;
//! - `N = I - J^T (J J^T)^-1 J`, the static null-space projector of the redundant seventh joint.
//!
//! Gains live in [`ImpedanceGains`] (documented defaults; TOML-readable).

use nalgebra::{Isometry3, Matrix3, Matrix6, SMatrix, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::{JointVector, NDOF};

use crate::kinematics::ArmKinematics;
use crate::wrench::pressing_force_n;

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ImpedanceGains {
    /// Translational stiffness (N/m); franka_ros uses 200 (0-400), libfranka's own 3000.
    pub translational_stiffness_n_per_m: f64,
    /// Translational damping (N s/m).
    pub translational_damping_ns_per_m: f64,
    pub rotational_stiffness_nm_per_rad: f64,
    pub rotational_damping_nms_per_rad: f64,
    /// Force loop along probe z: proportional gain (N/N).
    pub force_kp: f64,
    /// Force loop integral gain (1/s).
    pub force_ki_per_s: f64,
    /// Damping along probe z in force mode (N s/m): what keeps the contact from ringing.
    pub force_damping_ns_per_m: f64,
    /// Largest force the loop may command along z (N).
    pub force_command_max_n: f64,
    /// Null-space joint stiffness toward the rest posture (N m/rad) and damping (N m s/rad).
    pub nullspace_stiffness_nm_per_rad: f64,
    pub nullspace_damping_nms_per_rad: f64,
}

impl Default for ImpedanceGains {
    fn default() -> Self {
        Self {
            translational_stiffness_n_per_m: 800.0,
            translational_damping_ns_per_m: 60.0,
            rotational_stiffness_nm_per_rad: 40.0,
            rotational_damping_nms_per_rad: 2.0,
            force_kp: 0.3,
            force_ki_per_s: 6.0,
            force_damping_ns_per_m: 60.0,
            force_command_max_n: 30.0,
            nullspace_stiffness_nm_per_rad: 10.0,
            nullspace_damping_nms_per_rad: 1.0,
        }
    }
}

/// How the probe's z axis is controlled.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum AxisMode {
    /// Impedance toward the target pose.
    Position,
    /// Regulate the pressing force to this value (N).
    Force { pressing_force_n: f64 },
}

/// What the controller tracks this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImpedanceTarget {
    pub world_from_probe: Isometry3<f64>,
    pub z_mode: AxisMode,
}

/// Controller state: the force integral.
#[derive(Clone, Debug)]
pub struct ImpedanceController {
    pub gains: ImpedanceGains,
    pub q_rest_rad: JointVector,
    force_integral_n: f64,
}

/// Orientation error as a rotation vector (rad): the rotation taking `current` to `target`.
pub fn orientation_error(
    target: &UnitQuaternion<f64>,
    current: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    (target * current.inverse()).scaled_axis()
}

impl ImpedanceController {
    pub fn new(gains: ImpedanceGains, q_rest_rad: JointVector) -> Self {
        Self {
            gains,
            q_rest_rad,
            force_integral_n: 0.0,
        }
    }

    pub fn reset(&mut self) {
        self.force_integral_n = 0.0;
    }

    /// Gravity-free joint torques for one step.
    pub fn torque(
        &mut self,
        kin: &ArmKinematics,
        q: &JointVector,
        qd: &JointVector,
        contact_probe: &Wrench,
        target: &ImpedanceTarget,
        dt_s: f64,
    ) -> JointVector {
        let g = &self.gains;
        let base_from_probe = kin.base_from_probe(q);
        let base_from_target = kin.world_from_base.inverse() * target.world_from_probe;
        let jac = kin.probe_jacobian(q);
        let twist = jac * qd;
        let v = twist.fixed_rows::<3>(0).into_owned();
        let w = twist.fixed_rows::<3>(3).into_owned();
        let e_pos = base_from_target.translation.vector - base_from_probe.translation.vector;
        let e_rot = orientation_error(&base_from_target.rotation, &base_from_probe.rotation);

        let rot = base_from_probe.rotation.to_rotation_matrix().into_inner();
        let z = rot.column(2).into_owned();
        let mut force =
            e_pos * g.translational_stiffness_n_per_m - v * g.translational_damping_ns_per_m;
        if let AxisMode::Force {
            pressing_force_n: desired_n,
        } = target.z_mode
        {
            // Remove the impedance along z; regulate the pressing force there instead.
            let select_xy: Matrix3<f64> =
                rot * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * rot.transpose();
            force = select_xy * force;
            let error = desired_n - pressing_force_n(contact_probe);
            let unsat = desired_n + g.force_kp * error + self.force_integral_n
                - g.force_damping_ns_per_m * v.dot(&z);
            let limited = unsat.clamp(-g.force_command_max_n, g.force_command_max_n);
            if unsat.abs() <= g.force_command_max_n {
                self.force_integral_n += g.force_ki_per_s * error * dt_s;
            }
            force += z * limited;
        } else {
            self.force_integral_n = 0.0;
        }
        let moment =
            e_rot * g.rotational_stiffness_nm_per_rad - w * g.rotational_damping_nms_per_rad;
        let wrench = Vector6::new(force.x, force.y, force.z, moment.x, moment.y, moment.z);
        let tau_task = jac.transpose() * wrench;

        let jjt: Matrix6<f64> = jac * jac.transpose();
        let tau_rest = (self.q_rest_rad - q) * g.nullspace_stiffness_nm_per_rad
            - qd * g.nullspace_damping_nms_per_rad;
        let tau_null = match jjt.try_inverse() {
            Some(inv) => {
                let n: SMatrix<f64, NDOF, NDOF> = SMatrix::identity() - jac.transpose() * inv * jac;
                n * tau_rest
            }
            None => JointVector::zeros(),
        };
        tau_task + tau_null
    }
}
