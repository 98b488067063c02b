//! The UltraDP hybrid force-impedance controller (shared/papers/interpretation.md):
//!
//! `tau = J^T F + N tau_null`, `F` in the base frame:
//! - Cartesian impedance `K e - D v` on the axes the selection matrix gives to motion, with `K`, `D`
//!   diagonal in the probe frame and rotated to the base frame (`R K R^T`);
//! - along probe z in force mode, PI force control with feed-forward of the desired force:
//!   `F_z = F_d + k_p e_f + k_i int(e_f) - d_z v_z`, `e_f = F_d - F_measured` (the integral frozen while
//!   the command saturates, and bounded);
//! - `N = I - J^T (J^#)^T`, `J^# = M^-1 J^T (J M^-1 J^T)^-1`: the dynamically consistent null-space
//!   projector, so the null-space joint impedance toward the rest posture does not push the probe;
//! - targets arriving at about 10 Hz are low-pass filtered (position and force) and rate-limited
//!   (orientation) before the 1 kHz loop uses them.
//!
//! Coriolis and centrifugal torques are not fed forward: at scanning speeds (below 0.1 m/s) they are
//! under 0.1 N m on every joint; the joint impedance absorbs them.
//!
//! [`ForceImpedanceGains::assist`] is the zero-stiffness assist mode of the paper's demonstrations: every
//! stiffness and damping zero, the force loop along probe z alone.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, SMatrix, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use sono_sim::error::{SimError, read_toml};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::{JointVector, NDOF};
use sono_sim::validate::{Checker, Validate};

use crate::filters::{LowPass, PoseFilter};
use crate::kinematics::ArmKinematics;
use crate::wrench::pressing_force_n;

/// Gains of [`ForceImpedanceController`]; the shipped defaults are in `assets/controllers/force_impedance.toml`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ForceImpedanceGains {
    /// Translational stiffness along probe x, y, z (N/m).
    pub translational_stiffness_n_per_m: [f64; 3],
    pub translational_damping_ns_per_m: [f64; 3],
    /// Rotational stiffness about probe x, y, z (N m/rad).
    pub rotational_stiffness_nm_per_rad: [f64; 3],
    pub rotational_damping_nms_per_rad: [f64; 3],
    /// Force loop along probe z: proportional gain (N/N), integral gain (1/s), damping (N s/m).
    pub force_kp: f64,
    pub force_ki_per_s: f64,
    pub force_damping_ns_per_m: f64,
    /// Largest force the loop may command along z, and the largest integral (N).
    pub force_command_max_n: f64,
    pub force_integral_max_n: f64,
    /// Null-space joint impedance toward the rest posture.
    pub nullspace_stiffness_nm_per_rad: f64,
    pub nullspace_damping_nms_per_rad: f64,
    /// Low-pass cutoff for incoming targets (Hz).
    pub target_cutoff_hz: f64,
    /// Largest rate at which the filtered target orientation turns (rad/s).
    pub target_max_angular_rate_rad_per_s: f64,
}

impl Default for ForceImpedanceGains {
    fn default() -> Self {
        Self {
            translational_stiffness_n_per_m: [800.0; 3],
            translational_damping_ns_per_m: [60.0; 3],
            rotational_stiffness_nm_per_rad: [40.0; 3],
            rotational_damping_nms_per_rad: [2.0; 3],
            force_kp: 0.25,
            force_ki_per_s: 2.0,
            force_damping_ns_per_m: 100.0,
            force_command_max_n: 30.0,
            force_integral_max_n: 15.0,
            nullspace_stiffness_nm_per_rad: 10.0,
            nullspace_damping_nms_per_rad: 1.0,
            target_cutoff_hz: 5.0,
            target_max_angular_rate_rad_per_s: 1.0,
        }
    }
}

impl Validate for ForceImpedanceGains {
    fn check(&self, c: &mut Checker) {
        // libfranka's own Cartesian impedance uses 3000 N/m and 300 N m/rad; past 5000 N/m and 500 N m/rad
        // a 1 kHz loop on the Panda goes unstable. Zero stiffness is assist mode.
        let (k, d) = (
            &self.translational_stiffness_n_per_m,
            &self.translational_damping_ns_per_m,
        );
        c.each(
            "translational_stiffness_n_per_m",
            k,
            0.0,
            5000.0,
            "Cartesian stiffness",
        );
        c.each(
            "translational_damping_ns_per_m",
            d,
            0.0,
            500.0,
            "Cartesian damping",
        );
        // libfranka damps with 2 sqrt(K) (critical for a unit mass); under half of that the arm rings
        // and overshoots into the tissue after every step of the target.
        for axis in 0..3 {
            let (k, d) = (k[axis].max(0.0), d[axis]);
            c.require(
                !(d < k.sqrt()),
                &format!("translational_damping_ns_per_m[{axis}]"),
                format_args!("= {d}: must be at least sqrt(stiffness) = {:.1}", k.sqrt()),
            );
        }
        let (k, d) = (
            &self.rotational_stiffness_nm_per_rad,
            &self.rotational_damping_nms_per_rad,
        );
        c.each(
            "rotational_stiffness_nm_per_rad",
            k,
            0.0,
            500.0,
            "rotational stiffness",
        );
        c.each(
            "rotational_damping_nms_per_rad",
            d,
            0.0,
            50.0,
            "rotational damping",
        );
        c.range(
            "force_kp",
            self.force_kp,
            0.0,
            5.0,
            "force loop gain, N per N of error",
        );
        c.range(
            "force_ki_per_s",
            self.force_ki_per_s,
            0.0,
            50.0,
            "force loop integral",
        );
        let d = self.force_damping_ns_per_m;
        c.range(
            "force_damping_ns_per_m",
            d,
            0.0,
            1000.0,
            "damping along the force axis",
        );
        let f = self.force_command_max_n;
        c.above(
            "force_command_max_n",
            f,
            0.0,
            60.0,
            "largest commanded force",
        );
        let f = self.force_integral_max_n;
        c.range("force_integral_max_n", f, 0.0, 60.0, "integral bound");
        let (k, d) = (
            self.nullspace_stiffness_nm_per_rad,
            self.nullspace_damping_nms_per_rad,
        );
        c.range(
            "nullspace_stiffness_nm_per_rad",
            k,
            0.0,
            200.0,
            "null-space posture",
        );
        c.range(
            "nullspace_damping_nms_per_rad",
            d,
            0.0,
            50.0,
            "null-space damping",
        );
        // A filter faster than half the 1 kHz loop does nothing; one under 0.1 Hz never arrives.
        c.range(
            "target_cutoff_hz",
            self.target_cutoff_hz,
            0.1,
            500.0,
            "target low-pass",
        );
        let w = self.target_max_angular_rate_rad_per_s;
        c.above(
            "target_max_angular_rate_rad_per_s",
            w,
            0.0,
            2.5,
            "Franka's 2.5 rad/s",
        );
    }
}

impl ForceImpedanceGains {
    /// Reads and checks the file; errors name it and the key.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let value: Self = read_toml(path)?;
        sono_sim::validate::validate(&value).map_err(|e| e.in_file(path))?;
        Ok(value)
    }

    /// Zero-stiffness assist mode: the probe is free in every direction but probe z, where it holds the
    /// set contact force; an operator's hand moves it.
    pub fn assist(&self) -> Self {
        Self {
            translational_stiffness_n_per_m: [0.0; 3],
            translational_damping_ns_per_m: [0.0; 3],
            rotational_stiffness_nm_per_rad: [0.0; 3],
            rotational_damping_nms_per_rad: [0.0; 3],
            nullspace_stiffness_nm_per_rad: 0.0,
            nullspace_damping_nms_per_rad: 0.0,
            ..self.clone()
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

/// What the controller tracks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImpedanceTarget {
    pub world_from_probe: Isometry3<f64>,
    pub z_mode: AxisMode,
}

impl ImpedanceTarget {
    /// Pose and force all finite (as [`crate::target::ProbeTarget::is_finite`]).
    pub fn is_finite(&self) -> bool {
        crate::target::pose_is_finite(&self.world_from_probe)
            && match self.z_mode {
                AxisMode::Force { pressing_force_n } => pressing_force_n.is_finite(),
                AxisMode::Position => true,
            }
    }

    /// Whether z is position- or force-controlled, ignoring the force value.
    pub fn z_mode_kind(&self) -> u8 {
        match self.z_mode {
            AxisMode::Position => 0,
            AxisMode::Force { .. } => 1,
        }
    }
}

/// Controller state: target filters and the force integral.
#[derive(Clone, Debug)]
pub struct ForceImpedanceController {
    pub gains: ForceImpedanceGains,
    pub q_rest_rad: JointVector,
    force_integral_n: f64,
    pose_filter: PoseFilter,
    force_filter: LowPass,
}

/// Orientation error as a rotation vector (rad): the rotation taking `current` to `target`.
pub fn orientation_error(
    target: &UnitQuaternion<f64>,
    current: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    (target * current.inverse()).scaled_axis()
}

/// `R diag(d) R^T`.
fn rotated_diagonal(r: &Matrix3<f64>, d: [f64; 3]) -> Matrix3<f64> {
    r * Matrix3::from_diagonal(&Vector3::from(d)) * r.transpose()
}

impl ForceImpedanceController {
    pub fn new(gains: ForceImpedanceGains, q_rest_rad: JointVector) -> Self {
        let pose_filter = PoseFilter::new(
            gains.target_cutoff_hz,
            gains.target_max_angular_rate_rad_per_s,
        );
        let force_filter = LowPass::new(gains.target_cutoff_hz);
        Self {
            gains,
            q_rest_rad,
            force_integral_n: 0.0,
            pose_filter,
            force_filter,
        }
    }

    /// Forgets the filters and the integral (on a mode change or a reset).
    pub fn reset(&mut self) {
        self.force_integral_n = 0.0;
        self.pose_filter.reset();
        self.force_filter.reset();
    }

    /// Switches gains (for example into or out of assist mode) keeping the filter state.
    pub fn set_gains(&mut self, gains: ForceImpedanceGains) {
        self.pose_filter.cutoff_hz = gains.target_cutoff_hz;
        self.pose_filter.max_angular_rate_rad_per_s = gains.target_max_angular_rate_rad_per_s;
        self.force_filter.cutoff_hz = gains.target_cutoff_hz;
        self.gains = gains;
    }

    /// The filtered target pose the loop tracks, once it has one.
    pub fn filtered_target(&self) -> Option<&Isometry3<f64>> {
        self.pose_filter.value()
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
        let world_from_target = self.pose_filter.update(&target.world_from_probe, dt_s);
        let g = &self.gains;
        let base_from_probe = kin.base_from_probe(q);
        let base_from_target = kin.world_from_base.inverse() * world_from_target;
        let jac = kin.probe_jacobian(q);
        let twist = jac * qd;
        let v = twist.fixed_rows::<3>(0).into_owned();
        let w = twist.fixed_rows::<3>(3).into_owned();
        let e_pos = base_from_target.translation.vector - base_from_probe.translation.vector;
        let e_rot = orientation_error(&base_from_target.rotation, &base_from_probe.rotation);
        let rot = base_from_probe.rotation.to_rotation_matrix().into_inner();
        let z = rot.column(2).into_owned();

        let mut k_t = g.translational_stiffness_n_per_m;
        let mut d_t = g.translational_damping_ns_per_m;
        let mut force_z = 0.0;
        if let AxisMode::Force {
            pressing_force_n: desired,
        } = target.z_mode
        {
            let desired = self.force_filter.update(desired, dt_s);
            // Selection: probe z is force-controlled, the other five axes keep their impedance.
            k_t[2] = 0.0;
            d_t[2] = 0.0;
            let error = desired - pressing_force_n(contact_probe);
            let unsat = desired + g.force_kp * error + self.force_integral_n
                - g.force_damping_ns_per_m * v.dot(&z);
            if unsat.abs() <= g.force_command_max_n {
                self.force_integral_n = (self.force_integral_n + g.force_ki_per_s * error * dt_s)
                    .clamp(-g.force_integral_max_n, g.force_integral_max_n);
            }
            force_z = unsat.clamp(-g.force_command_max_n, g.force_command_max_n);
        } else {
            self.force_integral_n = 0.0;
            self.force_filter.reset();
        }
        let force =
            rotated_diagonal(&rot, k_t) * e_pos - rotated_diagonal(&rot, d_t) * v + z * force_z;
        let moment = rotated_diagonal(&rot, g.rotational_stiffness_nm_per_rad) * e_rot
            - rotated_diagonal(&rot, g.rotational_damping_nms_per_rad) * w;
        let wrench = Vector6::new(force.x, force.y, force.z, moment.x, moment.y, moment.z);
        let tau_task = jac.transpose() * wrench;

        let tau_rest = (self.q_rest_rad - q) * g.nullspace_stiffness_nm_per_rad
            - qd * g.nullspace_damping_nms_per_rad;
        tau_task + nullspace_projector(kin, q, &jac) * tau_rest
    }
}

/// The dynamically consistent null-space projector `N = I - J^T (J^#)^T` (identity-free zero where the
/// Jacobian is singular).
pub fn nullspace_projector(
    kin: &ArmKinematics,
    q: &JointVector,
    jac: &sono_sim::robot::model::Jacobian,
) -> SMatrix<f64, NDOF, NDOF> {
    let Some(m_inv) = kin.model.mass_matrix(q).try_inverse() else {
        return SMatrix::zeros();
    };
    let Some(lambda) = (jac * m_inv * jac.transpose()).try_inverse() else {
        return SMatrix::zeros();
    };
    let j_sharp = m_inv * jac.transpose() * lambda;
    SMatrix::identity() - jac.transpose() * j_sharp.transpose()
}
