//! What a controller knows about the arm: the robot model with the probe mounted, and where its base
//! stands in the world. Poses and Jacobians come from measured joint positions, as on the real robot.

use nalgebra::{Isometry3, Vector3};
use sono_sim::robot::model::{GRAVITY_M_PER_S2, Jacobian, JointVector, RobotModel, ToolFrame};
use sono_sim::world::SimWorld;

/// Kinematics of the arm as the controller sees it.
#[derive(Clone, Debug)]
pub struct ArmKinematics {
    pub model: RobotModel,
    pub world_from_base: Isometry3<f64>,
    pub probe: ToolFrame,
    pub mount: ToolFrame,
}

impl ArmKinematics {
    /// The kinematics of a simulated arm (the controller gets the same description the sim uses).
    pub fn of(world: &SimWorld) -> Self {
        Self {
            model: world.model.clone(),
            world_from_base: *world.world_from_base(),
            probe: world.probe_frame().clone(),
            mount: world.mount_frame().clone(),
        }
    }

    pub fn base_from_probe(&self, q: &JointVector) -> Isometry3<f64> {
        self.model.frame_pose(q, &self.probe)
    }

    pub fn world_from_probe(&self, q: &JointVector) -> Isometry3<f64> {
        self.world_from_base * self.base_from_probe(q)
    }

    /// Jacobian of the probe-face origin in the base frame, rows (v; omega).
    pub fn probe_jacobian(&self, q: &JointVector) -> Jacobian {
        self.model.frame_jacobian(q, &self.probe)
    }

    /// Gravity in the F/T sensor frame at `q`.
    pub fn gravity_in_sensor(&self, q: &JointVector) -> Vector3<f64> {
        let world_from_sensor = self.world_from_base * self.model.frame_pose(q, &self.mount);
        world_from_sensor.rotation.inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_PER_S2)
    }

    /// Probe-face origin as seen from the sensor frame (m).
    pub fn probe_in_sensor(&self) -> Isometry3<f64> {
        self.mount.link_from_frame.inverse() * self.probe.link_from_frame
    }
}
