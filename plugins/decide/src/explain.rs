//! What a decision maker shows a trainee about its decisions: what its own perception sees in the
//! newest frame, the probe path it plans, where its guidance pushes, and why it stopped. Built from the
//! policy's inputs only (never the simulation's truth), so the overlay shows what the policy knows.

use nalgebra::{Isometry3, Point3, Vector3};

/// A landmark as the policy's perception reads it in the ultrasound frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SeenLandmark {
    /// What it is ("common carotid").
    pub name: String,
    /// Its centre as shares of the image's width (0 left, 1 right) and height (0 at the face).
    pub lateral_share: f64,
    pub depth_share: f64,
    /// The perception's confidence that it is in view (0 to 1).
    pub confidence: f64,
    /// Whether the policy counts it as detected (its confidence above the policy's threshold).
    pub detected: bool,
}

/// A probe path the policy plans: world poses one action apart, from the probe's pose when planned.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedPath {
    /// Simulated time of the plan (s).
    pub planned_at_s: f64,
    /// The probe's pose when the plan was made, then after each planned action.
    pub world_from_probe: Vec<Isometry3<f64>>,
    /// How many of the planned actions run before the policy plans again (receding horizon).
    pub executed: usize,
}

impl PlannedPath {
    /// The path's probe positions (world frame, m).
    pub fn positions_world_m(&self) -> Vec<Point3<f64>> {
        self.world_from_probe
            .iter()
            .map(|p| Point3::from(p.translation.vector))
            .collect()
    }

    /// Where a landmark seen at `lateral_share` of an image `image_width_m` wide (the image's lateral
    /// axis is probe x) would appear after each planned pose, as shares of the width: the planned
    /// path as the trainee sees it on the image. A probe moved along +x moves the landmark left.
    pub fn lateral_shares(&self, lateral_share: f64, image_width_m: f64) -> Vec<f64> {
        let Some(start) = self.world_from_probe.first() else {
            return Vec::new();
        };
        self.world_from_probe
            .iter()
            .map(|p| {
                let moved_probe_m = (start.inverse() * p).translation.vector.x;
                lateral_share - moved_probe_m / image_width_m
            })
            .collect()
    }
}

/// A decision maker's account of itself at one moment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Explanation {
    /// What the perception reads in the newest frame (the artery, and the bifurcation as a
    /// confidence-only landmark where the task has one).
    pub seen: Vec<SeenLandmark>,
    /// The plan being executed.
    pub plan: Option<PlannedPath>,
    /// The push of the policy's guidance on each action (probe frame, m), when it guides.
    pub guidance_probe_m: Option<Vector3<f64>>,
    /// One line on what it is doing now.
    pub activity: String,
    /// Why it ended the scan, once it has.
    pub finished: Option<String>,
}
