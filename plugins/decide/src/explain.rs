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
    /// Whether it can draw other plans from the same observation ([`crate::Policy::sample_plans`]).
    pub samples_plans: bool,
    /// The push of the policy's guidance on each action (probe frame, m), when it guides.
    pub guidance_probe_m: Option<Vector3<f64>>,
    /// One line on what it is doing now.
    pub activity: String,
    /// Why it ended the scan, once it has.
    pub finished: Option<String>,
    /// A classifier's reading of the newest frame, class by class (empty: it has none).
    pub classes: Vec<ClassReading>,
    /// Its segmentation of the newest frame.
    pub segmentation: Option<LabelMap>,
    /// How far a scan of several parts has come.
    pub progress: Option<Progress>,
    /// What it planned on the body before the scan (world frame).
    pub body_plan: Option<BodyPlan>,
}

/// One class of a classifier and its probability for the newest frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassReading {
    pub name: String,
    pub probability: f64,
}

/// A segmentation over the whole image: `side x side` cells, row-major from the image's top left, each
/// an index into `names` (0 the background).
#[derive(Clone, Debug, PartialEq)]
pub struct LabelMap {
    pub side: usize,
    pub labels: Vec<u8>,
    pub names: Vec<String>,
}

impl LabelMap {
    /// The label of the cell holding the image point at `u_share` of the width and `v_share` of the
    /// height (0 to 1).
    pub fn at(&self, u_share: f64, v_share: f64) -> Option<u8> {
        let cell = |s: f64| ((s * self.side as f64).floor().max(0.0) as usize).min(self.side - 1);
        if self.side == 0 || !(0.0..=1.0).contains(&u_share) || !(0.0..=1.0).contains(&v_share) {
            return None;
        }
        self.labels
            .get(cell(v_share) * self.side + cell(u_share))
            .copied()
    }
}

/// A small grey copy of a frame (row-major, `width x height`), with the frame's index.
#[derive(Clone, Debug, PartialEq)]
pub struct Thumbnail {
    pub frame: u64,
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// Where a part of a scan stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PartState {
    Pending,
    Running,
    /// Its goal reached (a plane found above the classifier's confidence).
    Found,
    /// Ended without reaching it; the best frame kept.
    Kept,
    /// Could not be tried (no start for it).
    Missed,
    /// Ended (a part with no goal to reach: a sweep).
    Done,
}

/// One part of a scan of several parts.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanPart {
    pub name: String,
    /// Whether it has a goal to reach (a plane to find); a sweep has none.
    pub goal: bool,
    pub state: PartState,
    /// The kept frame's probability of the part's class, when it keeps one.
    pub probability: Option<f64>,
    /// The kept frame (the best so far while running).
    pub thumbnail: Option<std::sync::Arc<Thumbnail>>,
}

/// How far a scan of several parts has come.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Progress {
    pub parts: Vec<ScanPart>,
    /// The policy's moves in the running part, and the most it may make there.
    pub moves: usize,
    pub moves_limit: Option<usize>,
    /// The policy's moves in the whole scan so far.
    pub total_moves: usize,
}

/// What a decision maker planned on the body before the scan: the scan region's outline (a closed
/// loop on the skin) and named points on it (world frame, m).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BodyPlan {
    pub outline_world_m: Vec<Point3<f64>>,
    pub points_world_m: Vec<(String, Point3<f64>)>,
}
