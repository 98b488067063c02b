//! What a decision maker sees: what the robot itself has, never the simulation's ground truth.
//!
//! There is deliberately no field for the truth (the artery's position, the liver plane in view, the
//! true contact force): a learned policy cannot read it by accident. The scripted demonstrators get it
//! as a separate, explicitly typed input of their own (`sono_scan::decide::Privileged`). This does not
//! compile:
//!
//! ```compile_fail
//! fn peek(obs: &sono_decide::Observation) -> bool {
//!     obs.truth.is_some()
//! }
//! ```

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::JointVector;

/// One B-mode frame as the scanner shows it (no labels, no truth).
#[derive(Clone, Debug, PartialEq)]
pub struct UltrasoundImage {
    /// Simulated time the frame was formed (s).
    pub time_s: f64,
    /// Counts frames: a new value is a new image.
    pub index: u64,
    pub width: usize,
    pub height: usize,
    /// Grey levels, row-major (`v * width + u`; u along the array, v into the tissue).
    pub pixels: Vec<u8>,
}

/// One frame of the wrist RGB-D camera.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdImage {
    pub time_s: f64,
    pub width: usize,
    pub height: usize,
    /// RGB, row-major.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis (m); NaN where invalid.
    pub depth_m: Vec<f32>,
}

/// Where the contact is, as the robot estimates it from the F/T wrench (probe frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactGuess {
    pub point_probe: Point3<f64>,
    /// The skin's inward normal at the contact (probe frame).
    pub normal_probe: Vector3<f64>,
}

/// What the robot measured and estimated at one instant: everything an [`Observation`] holds but the
/// camera frames, with the same field names and meanings.
///
/// The one way to an observation: the live decision door fills this from `Sense` (`Sensors`,
/// `ContactSense`) and the training loader (`sono_record::loader`) from the recorded topics, and both
/// call [`Observation::new`], so that a policy sees in training the fields, frames and units it sees
/// live.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensed {
    /// Simulated time the values were sensed (s).
    pub time_s: f64,
    /// The arm's joint positions (rad).
    pub q_rad: JointVector,
    /// The probe pose from the arm's own kinematics (world frame).
    pub world_from_probe: Isometry3<f64>,
    /// The raw F/T reading (sensor frame, about the sensor origin, payload and bias included).
    pub ft_raw_sensor: Wrench,
    /// The compensated contact wrench (probe frame, patient on probe, about the face centre), once the
    /// payload is calibrated.
    pub wrench_probe: Option<Wrench>,
    /// The contact point and normal estimated from the wrench, when normal alignment runs.
    pub contact: Option<ContactGuess>,
    /// Breathing detection: inspiration under the probe, when detection runs.
    pub inspiration: Option<bool>,
}

/// What a decision maker sees at one decision. Built with [`Observation::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The robot's own values this step: time, joints, kinematic pose, wrenches, contact, breathing.
    pub sensed: Sensed,
    /// The newest ultrasound frame (shared, not copied, between decisions).
    pub ultrasound: Option<Arc<UltrasoundImage>>,
    /// The wrist camera's frame taken with it.
    pub wrist: Option<Arc<RgbdImage>>,
}

impl Observation {
    /// The observation of `sensed` with the newest frames.
    pub fn new(
        sensed: Sensed,
        ultrasound: Option<Arc<UltrasoundImage>>,
        wrist: Option<Arc<RgbdImage>>,
    ) -> Self {
        Self {
            sensed,
            ultrasound,
            wrist,
        }
    }

    /// Simulated time of the sensed values (s).
    pub fn time_s(&self) -> f64 {
        self.sensed.time_s
    }

    /// The ultrasound frame, if it is not the one `last` names (a decision maker reads each frame
    /// once, while decisions may come faster than frames); `last` then names it.
    pub fn unseen_ultrasound(&self, last: &mut Option<u64>) -> Option<&UltrasoundImage> {
        let us = self.ultrasound.as_deref()?;
        if *last == Some(us.index) {
            return None;
        }
        *last = Some(us.index);
        Some(us)
    }

    /// Pressing force along probe z from the compensated wrench (N, positive into the tissue), 0 before
    /// calibration.
    pub fn pressing_force_n(&self) -> f64 {
        self.sensed.wrench_probe.map_or(0.0, |w| -w.force_n.z)
    }
}
