//! Joint-space impedance: `tau = K (q_d - q) - D qd`, gravity-free (the robot adds gravity itself).

use serde::{Deserialize, Serialize};
use sono_sim::robot::model::{JointVector, NDOF};
use sono_sim::validate::{Checker, Validate};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct JointImpedanceGains {
    pub stiffness_nm_per_rad: [f64; NDOF],
    pub damping_nms_per_rad: [f64; NDOF],
}

impl Default for JointImpedanceGains {
    /// franka_ros joint impedance example gains, damping scaled to the lighter distal links.
    fn default() -> Self {
        Self {
            stiffness_nm_per_rad: [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0],
            damping_nms_per_rad: [50.0, 50.0, 50.0, 20.0, 10.0, 6.0, 1.5],
        }
    }
}

impl Validate for JointImpedanceGains {
    fn check(&self, c: &mut Checker) {
        // franka_ros examples use 600 N m/rad on the proximal joints; 3000 is past any stable setting.
        let (k, d) = (&self.stiffness_nm_per_rad, &self.damping_nms_per_rad);
        c.each("stiffness_nm_per_rad", k, 0.0, 3000.0, "joint stiffness");
        c.each("damping_nms_per_rad", d, 0.0, 200.0, "joint damping");
    }
}

/// Joint torques toward `q_target_rad`.
pub fn joint_impedance(
    gains: &JointImpedanceGains,
    q_rad: &JointVector,
    qd_rad_per_s: &JointVector,
    q_target_rad: &JointVector,
) -> JointVector {
    JointVector::from_fn(|i, _| {
        gains.stiffness_nm_per_rad[i] * (q_target_rad[i] - q_rad[i])
            - gains.damping_nms_per_rad[i] * qd_rad_per_s[i]
    })
}
