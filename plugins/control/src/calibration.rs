//! F/T payload calibration as on the real robot: hold the probe still, out of contact, in several wrist
//! orientations; average the readings; fit bias, mass and centre of mass
//! ([`estimate_payload`](sono_sim::ft_sensor::estimate_payload)).

use nalgebra::Vector3;
use sono_sim::error::SimError;
use sono_sim::ft_sensor::{PayloadEstimate, Wrench, estimate_payload};
use sono_sim::robot::model::JointVector;

/// Wrist offsets (joints 5, 6, 7; rad) from the start posture, one per calibration pose.
pub const CALIBRATION_WRIST_OFFSETS_RAD: [[f64; 3]; 6] = [
    [0.0, 0.0, 0.0],
    [0.0, -0.6, 0.0],
    [0.0, 0.5, 1.2],
    [0.7, 0.0, -1.0],
    [-0.7, -0.3, 0.6],
    [0.5, 0.4, 2.0],
];

/// Seconds to settle in each pose, then seconds to average.
pub const SETTLE_S: f64 = 0.8;
pub const AVERAGE_S: f64 = 0.2;

/// Where the calibration stands.
#[derive(Clone, Debug)]
pub struct PayloadCalibration {
    start_q: JointVector,
    pose: usize,
    t_in_pose_s: f64,
    sum: Wrench,
    gravity_sum: Vector3<f64>,
    count: u32,
    samples: Vec<(Vector3<f64>, Wrench)>,
}

impl PayloadCalibration {
    pub fn new(start_q: JointVector) -> Self {
        Self {
            start_q,
            pose: 0,
            t_in_pose_s: 0.0,
            sum: Wrench::ZERO,
            gravity_sum: Vector3::zeros(),
            count: 0,
            samples: Vec::new(),
        }
    }

    /// Total duration (s).
    pub fn duration_s() -> f64 {
        CALIBRATION_WRIST_OFFSETS_RAD.len() as f64 * (SETTLE_S + AVERAGE_S)
    }

    /// Joint target for the current pose (the start posture again when done).
    pub fn joint_target(&self) -> JointVector {
        let mut q = self.start_q;
        if let Some(off) = CALIBRATION_WRIST_OFFSETS_RAD.get(self.pose) {
            q[4] += off[0];
            q[5] += off[1];
            q[6] += off[2];
        }
        q
    }

    pub fn is_collecting(&self) -> bool {
        self.pose < CALIBRATION_WRIST_OFFSETS_RAD.len()
    }

    /// Feeds one step's reading and the gravity direction in the sensor frame (from the arm's kinematics).
    /// Returns the estimate once every pose is measured.
    pub fn update(
        &mut self,
        dt_s: f64,
        raw: &Wrench,
        gravity_sensor: &Vector3<f64>,
    ) -> Option<Result<PayloadEstimate, SimError>> {
        if !self.is_collecting() {
            return None;
        }
        self.t_in_pose_s += dt_s;
        if self.t_in_pose_s > SETTLE_S {
            self.sum = self.sum + *raw;
            self.gravity_sum += gravity_sensor;
            self.count += 1;
        }
        if self.t_in_pose_s >= SETTLE_S + AVERAGE_S - 1e-9 {
            let n = f64::from(self.count.max(1));
            self.samples.push((
                self.gravity_sum / n,
                Wrench {
                    force_n: self.sum.force_n / n,
                    torque_nm: self.sum.torque_nm / n,
                },
            ));
            self.pose += 1;
            self.t_in_pose_s = 0.0;
            self.sum = Wrench::ZERO;
            self.gravity_sum = Vector3::zeros();
            self.count = 0;
            if !self.is_collecting() {
                return Some(estimate_payload(&self.samples));
            }
        }
        None
    }
}
