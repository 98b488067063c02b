//! The abdominal system's hybrid force-position controller (shared/papers/abdominal-rl.txt, "Force-position
//! hybrid control"):
//!
//! 1. Limiting and smoothing of the upper-level target, exactly as published: if the measured force is
//!    below 1 N and the target above 5 N the target becomes 5 N; the smoothed target force moves at
//!    1.25 N/s; the target position is kept within x in [-250, 250] mm and y in [200, 500] mm of the scan
//!    frame and moves at most 50 mm/s; the orientation goes through a smooth nonlinear filter (ours:
//!    slerp low-pass with an angular-rate cap, as the paper names no formula).
//! 2. Force: a PID along probe z (or a configured direction: the measured force is projected on it)
//!    outputs a velocity along it, integral frozen at saturation, derivative low-passed at 20 Hz; lateral
//!    force PIDs act only above a force threshold.
//! 3. Position: the current position is low-passed, and P = 1 (1/s) on (smoothed target - filtered
//!    position) gives a velocity, here in the plane normal to the force direction so the loops do not
//!    fight along it (our reading: the paper sums both without saying how they share an axis).
//! 4. The summed velocity integrates the commanded position; with the filtered orientation it goes
//!    through damped-least-squares IK with joint limits to joint targets, which a joint impedance loop
//!    tracks (as Franka's internal controller does).

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use sono_sim::error::{SimError, read_toml};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::JointVector;
use sono_sim::validate::{Checker, Validate};

use crate::filters::{LowPass, PoseFilter, rate_limit, rate_limit_vec};
use crate::ik::{IkConfig, solve_ik};
use crate::joint::{JointImpedanceGains, joint_impedance};
use crate::kinematics::ArmKinematics;
use crate::pid::Pid;
use crate::target::ProbeTarget;

/// The published limiting numbers and our gains; shipped defaults in `assets/controllers/force_position.toml`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ForcePositionConfig {
    /// Below this measured force (N) a target above `force_clamp_n` is clamped to it.
    pub low_force_threshold_n: f64,
    pub force_clamp_n: f64,
    /// Rate of the smoothed target force (N/s).
    pub force_rate_n_per_s: f64,
    /// Target position limits in the scan frame (m).
    pub scan_x_range_m: [f64; 2],
    pub scan_y_range_m: [f64; 2],
    /// Largest rate of change of the target position (m/s).
    pub max_position_rate_m_per_s: f64,
    /// Scan frame in the world: origin (m) and yaw about world z (rad). The default puts the published
    /// box over the right abdomen (scan x = toward the feet, scan y = from the robot's side across).
    pub scan_origin_world_m: [f64; 3],
    pub scan_yaw_rad: f64,
    pub orientation_cutoff_hz: f64,
    pub orientation_max_rate_rad_per_s: f64,
    /// Force PID along the force direction: m/s per N, m/s per N s, m s per N... (velocity output).
    pub force_kp: f64,
    pub force_ki: f64,
    pub force_kd: f64,
    pub force_derivative_cutoff_hz: f64,
    pub force_velocity_max_m_per_s: f64,
    /// Lateral force PIDs engage above this lateral force (N).
    pub lateral_force_threshold_n: f64,
    pub lateral_kp: f64,
    pub lateral_ki: f64,
    /// P gain of the position loop (1/s) and the cutoff of the current-position filter (Hz).
    pub position_gain_per_s: f64,
    pub position_filter_cutoff_hz: f64,
    /// Force direction in the world instead of probe z (unit vector into the tissue), if set.
    pub force_direction_world: Option<[f64; 3]>,
    pub joint_gains: JointImpedanceGains,
}

impl Default for ForcePositionConfig {
    fn default() -> Self {
        Self {
            low_force_threshold_n: 1.0,
            force_clamp_n: 5.0,
            force_rate_n_per_s: 1.25,
            scan_x_range_m: [-0.25, 0.25],
            scan_y_range_m: [0.2, 0.5],
            max_position_rate_m_per_s: 0.05,
            scan_origin_world_m: [0.25, 0.50, 0.0],
            scan_yaw_rad: std::f64::consts::PI,
            orientation_cutoff_hz: 2.0,
            orientation_max_rate_rad_per_s: 0.5,
            force_kp: 0.02,
            force_ki: 0.04,
            force_kd: 0.0001,
            force_derivative_cutoff_hz: 20.0,
            force_velocity_max_m_per_s: 0.03,
            lateral_force_threshold_n: 3.0,
            lateral_kp: 0.002,
            lateral_ki: 0.0,
            position_gain_per_s: 1.0,
            position_filter_cutoff_hz: 20.0,
            force_direction_world: None,
            joint_gains: JointImpedanceGains {
                stiffness_nm_per_rad: [1500.0, 1500.0, 1500.0, 1500.0, 600.0, 400.0, 150.0],
                damping_nms_per_rad: [60.0, 60.0, 60.0, 30.0, 12.0, 8.0, 2.0],
            },
        }
    }
}

impl Validate for ForcePositionConfig {
    fn check(&self, c: &mut Checker) {
        let f = self.low_force_threshold_n;
        c.range(
            "low_force_threshold_n",
            f,
            0.0,
            20.0,
            "force that counts as touching",
        );
        c.range(
            "force_clamp_n",
            self.force_clamp_n,
            0.0,
            40.0,
            "first-contact clamp",
        );
        let r = self.force_rate_n_per_s;
        c.above("force_rate_n_per_s", r, 0.0, 50.0, "target force rate");
        for (key, range) in [
            ("scan_x_range_m", self.scan_x_range_m),
            ("scan_y_range_m", self.scan_y_range_m),
        ] {
            c.each(key, &range, -1.5, 1.5, "scan box, m");
            c.require(
                !(range[0] >= range[1]),
                key,
                "lower bound must be below the upper",
            );
        }
        let v = self.max_position_rate_m_per_s;
        c.above("max_position_rate_m_per_s", v, 0.0, 0.25, "target speed");
        c.each(
            "scan_origin_world_m",
            &self.scan_origin_world_m,
            -2.0,
            2.0,
            "scan frame origin",
        );
        let tau = 2.0 * std::f64::consts::PI;
        c.range(
            "scan_yaw_rad",
            self.scan_yaw_rad,
            -tau,
            tau,
            "scan frame heading",
        );
        let hz = self.orientation_cutoff_hz;
        c.range(
            "orientation_cutoff_hz",
            hz,
            0.1,
            500.0,
            "orientation low-pass",
        );
        let w = self.orientation_max_rate_rad_per_s;
        c.above(
            "orientation_max_rate_rad_per_s",
            w,
            0.0,
            2.5,
            "Franka's 2.5 rad/s",
        );
        // Velocity-output PID: m/s per N of force error.
        c.range("force_kp", self.force_kp, 0.0, 0.2, "m/s per N");
        c.range("force_ki", self.force_ki, 0.0, 1.0, "m/s per N s");
        c.range("force_kd", self.force_kd, 0.0, 0.01, "m s per N");
        let hz = self.force_derivative_cutoff_hz;
        c.range(
            "force_derivative_cutoff_hz",
            hz,
            0.1,
            500.0,
            "derivative low-pass",
        );
        let v = self.force_velocity_max_m_per_s;
        c.above(
            "force_velocity_max_m_per_s",
            v,
            0.0,
            0.1,
            "probe speed along the force",
        );
        let f = self.lateral_force_threshold_n;
        c.range(
            "lateral_force_threshold_n",
            f,
            0.0,
            40.0,
            "lateral loops engage",
        );
        c.range("lateral_kp", self.lateral_kp, 0.0, 0.1, "m/s per N");
        c.range("lateral_ki", self.lateral_ki, 0.0, 1.0, "m/s per N s");
        let k = self.position_gain_per_s;
        c.range(
            "position_gain_per_s",
            k,
            0.0,
            50.0,
            "P gain of the position loop",
        );
        let hz = self.position_filter_cutoff_hz;
        c.range(
            "position_filter_cutoff_hz",
            hz,
            0.1,
            500.0,
            "position low-pass",
        );
        if let Some(d) = &self.force_direction_world {
            c.each("force_direction_world", d, -1.0, 1.0, "unit vector");
            let n = nalgebra::Vector3::from(*d).norm();
            c.require(
                (n - 1.0).abs() < 1e-3,
                "force_direction_world",
                "must be a unit vector",
            );
        }
        c.section("joint_gains", &self.joint_gains);
    }
}

impl ForcePositionConfig {
    /// Reads and checks the file; errors name it and the key.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let value: Self = read_toml(path)?;
        sono_sim::validate::validate(&value).map_err(|e| e.in_file(path))?;
        Ok(value)
    }

    pub fn world_from_scan(&self) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::from(self.scan_origin_world_m),
            Vector3::z() * self.scan_yaw_rad,
        )
    }
}

/// Step 1: the published target limiting and smoothing.
#[derive(Clone, Debug)]
pub struct TargetLimiter {
    smoothed_force_n: f64,
    position_world: Option<Vector3<f64>>,
    orientation: PoseFilter,
}

/// What the limiter lets through this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitedTarget {
    pub world_from_probe: Isometry3<f64>,
    pub pressing_force_n: f64,
}

impl TargetLimiter {
    pub fn new(config: &ForcePositionConfig) -> Self {
        Self {
            smoothed_force_n: 0.0,
            position_world: None,
            orientation: PoseFilter::new(
                config.orientation_cutoff_hz,
                config.orientation_max_rate_rad_per_s,
            ),
        }
    }

    pub fn reset(&mut self, smoothed_force_n: f64, pose: Option<Isometry3<f64>>) {
        self.smoothed_force_n = smoothed_force_n;
        self.position_world = pose.map(|p| p.translation.vector);
        match pose {
            Some(p) => self.orientation.reset_to(p),
            None => self.orientation.reset(),
        }
    }

    pub fn update(
        &mut self,
        c: &ForcePositionConfig,
        target: &ProbeTarget,
        measured_force_n: f64,
        dt_s: f64,
    ) -> LimitedTarget {
        let mut force_target = target.pressing_force_n;
        if measured_force_n < c.low_force_threshold_n && force_target > c.force_clamp_n {
            force_target = c.force_clamp_n;
        }
        self.smoothed_force_n = rate_limit(
            self.smoothed_force_n,
            force_target,
            c.force_rate_n_per_s,
            dt_s,
        );

        let world_from_scan = c.world_from_scan();
        let mut in_scan = world_from_scan
            .inverse_transform_point(&Point3::from(target.world_from_probe.translation.vector));
        in_scan.x = in_scan.x.clamp(c.scan_x_range_m[0], c.scan_x_range_m[1]);
        in_scan.y = in_scan.y.clamp(c.scan_y_range_m[0], c.scan_y_range_m[1]);
        let clamped = (world_from_scan * in_scan).coords;
        let position = match self.position_world {
            Some(p) => rate_limit_vec(&p, &clamped, c.max_position_rate_m_per_s, dt_s),
            None => clamped,
        };
        self.position_world = Some(position);
        let rotation = self
            .orientation
            .update(&target.world_from_probe, dt_s)
            .rotation;
        LimitedTarget {
            world_from_probe: Isometry3::from_parts(Translation3::from(position), rotation),
            pressing_force_n: self.smoothed_force_n,
        }
    }
}

/// Steps 2-4: force PID, position P, velocity integration, IK, joint impedance.
#[derive(Clone, Debug)]
pub struct ForcePositionController {
    pub config: ForcePositionConfig,
    pub ik: IkConfig,
    pub q_rest_rad: JointVector,
    pub limiter: TargetLimiter,
    force_pid: Pid,
    lateral_pid: [Pid; 2],
    position_filter: [LowPass; 3],
    commanded_position: Option<Vector3<f64>>,
    q_command: Option<JointVector>,
    last_limited: Option<LimitedTarget>,
}

impl ForcePositionController {
    pub fn new(config: ForcePositionConfig, q_rest_rad: JointVector) -> Self {
        let c = &config;
        let pid = || {
            Pid::new(
                c.force_kp,
                c.force_ki,
                c.force_kd,
                c.force_velocity_max_m_per_s,
                c.force_derivative_cutoff_hz,
            )
        };
        let lateral = || {
            Pid::new(
                c.lateral_kp,
                c.lateral_ki,
                0.0,
                c.force_velocity_max_m_per_s,
                c.force_derivative_cutoff_hz,
            )
        };
        Self {
            limiter: TargetLimiter::new(c),
            force_pid: pid(),
            lateral_pid: [lateral(), lateral()],
            position_filter: [LowPass::new(c.position_filter_cutoff_hz); 3],
            commanded_position: None,
            q_command: None,
            last_limited: None,
            ik: IkConfig::default(),
            q_rest_rad,
            config,
        }
    }

    pub fn reset(&mut self) {
        self.limiter.reset(0.0, None);
        self.force_pid.reset();
        for p in &mut self.lateral_pid {
            p.reset();
        }
        for f in &mut self.position_filter {
            f.reset();
        }
        self.commanded_position = None;
        self.q_command = None;
        self.last_limited = None;
    }

    /// The limited target of the last step.
    pub fn limited_target(&self) -> Option<&LimitedTarget> {
        self.last_limited.as_ref()
    }

    /// Gravity-free joint torques for one step toward `target` (pressing force 0: position control only).
    pub fn torque(
        &mut self,
        kin: &ArmKinematics,
        q: &JointVector,
        qd: &JointVector,
        contact_probe: &Wrench,
        target: &ProbeTarget,
        dt_s: f64,
    ) -> JointVector {
        let c = self.config.clone();
        let world_from_probe = kin.world_from_probe(q);
        if self.q_command.is_none() {
            self.limiter.reset(0.0, Some(world_from_probe));
        }
        let contact_world = world_from_probe.rotation * contact_probe.force_n;
        let direction = match c.force_direction_world {
            Some(d) => Vector3::from(d).normalize(),
            None => world_from_probe.rotation * Vector3::z(),
        };
        // Pressing force along the direction: the tissue pushes back against it.
        let measured = -contact_world.dot(&direction);
        let limited = self.limiter.update(&c, target, measured, dt_s);
        self.last_limited = Some(limited);

        let p_now = world_from_probe.translation.vector;
        let p_filtered = Vector3::from_fn(|i, _| self.position_filter[i].update(p_now[i], dt_s));
        let commanded = *self.commanded_position.get_or_insert(p_now);

        let mut velocity = Vector3::zeros();
        let in_plane = |v: Vector3<f64>| v - direction * v.dot(&direction);
        if limited.pressing_force_n > 0.0 {
            let v_force = self
                .force_pid
                .update(limited.pressing_force_n - measured, dt_s);
            velocity += direction * v_force;
            // Lateral compliance above the threshold: move with the lateral push to relieve it.
            let lateral = in_plane(contact_world);
            let (e1, e2) = tangent_basis(&direction);
            if lateral.norm() > c.lateral_force_threshold_n {
                velocity += e1 * self.lateral_pid[0].update(lateral.dot(&e1), dt_s);
                velocity += e2 * self.lateral_pid[1].update(lateral.dot(&e2), dt_s);
            } else {
                self.lateral_pid.iter_mut().for_each(Pid::reset);
            }
            velocity += in_plane(limited.world_from_probe.translation.vector - p_filtered)
                * c.position_gain_per_s;
        } else {
            self.force_pid.reset();
            velocity +=
                (limited.world_from_probe.translation.vector - p_filtered) * c.position_gain_per_s;
        }
        let commanded = commanded + velocity * dt_s;
        self.commanded_position = Some(commanded);

        let pose = Isometry3::from_parts(
            Translation3::from(commanded),
            limited.world_from_probe.rotation,
        );
        let q_start = self.q_command.unwrap_or(*q);
        let (q_ik, _) = solve_ik(kin, &self.ik, &q_start, &self.q_rest_rad, &pose);
        self.q_command = Some(q_ik);
        joint_impedance(&c.joint_gains, q, qd, &q_ik)
    }
}

/// Two unit vectors completing `n` to an orthonormal basis.
fn tangent_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = n.cross(&helper).normalize();
    (e1, n.cross(&e1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target(x: f64, y: f64, force: f64, c: &ForcePositionConfig) -> ProbeTarget {
        let p = c.world_from_scan() * Point3::new(x, y, 0.1);
        ProbeTarget {
            world_from_probe: Isometry3::translation(p.x, p.y, p.z),
            pressing_force_n: force,
            stamp_s: 0.0,
        }
    }

    #[test]
    fn target_limiting_reproduces_the_published_numbers() {
        let c = ForcePositionConfig::default();
        let mut lim = TargetLimiter::new(&c);
        let dt = 1e-3;
        // Measured force below 1 N, target 8 N: clamp to 5 N, approached at 1.25 N/s.
        let t = target(0.0, 0.3, 8.0, &c);
        let mut out = lim.update(&c, &t, 0.5, dt);
        for _ in 1..2000 {
            out = lim.update(&c, &t, 0.5, dt);
        }
        assert!(
            (out.pressing_force_n - 2.5).abs() < 1e-9,
            "2 s at 1.25 N/s: {}",
            out.pressing_force_n
        );
        for _ in 0..4000 {
            out = lim.update(&c, &t, 0.5, dt);
        }
        assert!(
            (out.pressing_force_n - 5.0).abs() < 1e-9,
            "held at the 5 N clamp: {}",
            out.pressing_force_n
        );
        // Once the measured force reaches 1 N the full target applies, still at 1.25 N/s.
        for _ in 0..1000 {
            out = lim.update(&c, &t, 1.0, dt);
        }
        assert!(
            (out.pressing_force_n - 6.25).abs() < 1e-9,
            "{}",
            out.pressing_force_n
        );

        // Position box: x in [-250, 250] mm, y in [200, 500] mm, and 50 mm/s.
        let mut lim = TargetLimiter::new(&c);
        lim.update(&c, &target(0.0, 0.3, 0.0, &c), 0.0, dt);
        let far = target(0.4, 0.9, 0.0, &c);
        let mut out = lim.update(&c, &far, 0.0, dt);
        for _ in 1..20_000 {
            out = lim.update(&c, &far, 0.0, dt);
        }
        let in_scan = c
            .world_from_scan()
            .inverse_transform_point(&Point3::from(out.world_from_probe.translation.vector));
        assert!(
            (in_scan.x - 0.25).abs() < 1e-9 && (in_scan.y - 0.5).abs() < 1e-9,
            "{in_scan}"
        );
        let mut lim = TargetLimiter::new(&c);
        lim.update(&c, &target(0.0, 0.3, 0.0, &c), 0.0, dt);
        let step = target(0.1, 0.3, 0.0, &c);
        let mut out = lim.update(&c, &step, 0.0, dt);
        for _ in 1..1000 {
            out = lim.update(&c, &step, 0.0, dt);
        }
        let in_scan = c
            .world_from_scan()
            .inverse_transform_point(&Point3::from(out.world_from_probe.translation.vector));
        assert!(
            (in_scan.x - 0.05).abs() < 1e-9,
            "1 s at 50 mm/s: {}",
            in_scan.x
        );
    }
}
