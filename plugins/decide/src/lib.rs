//! # sono_decide: the one door for every decision maker
//!
//! A decision maker (a learned policy, a baseline, a scripted demonstrator) sees an [`Observation`]
//! (what the robot itself has: the ultrasound frame, the wrist RGB-D frame, the probe pose from its
//! kinematics, the compensated contact wrench, the contact and breathing estimates, the time; never the
//! simulation's ground truth) and returns a [`Decision`]: one [`Action`] or a chunk of them with the
//! time each lasts, executed receding-horizon by the session library's decision plugin
//! (`sono_scan::decide`). An [`Action`] is UltraDP's: a pose increment in the probe frame and the
//! desired contact wrench. A decision maker can explain itself ([`Explanation`]: what it sees, the
//! path it plans, where it is guided, why it stopped) for the trainee's overlay.
//!
//! Nothing here knows Bevy: a policy is plain Rust, tested and evaluated without an App.

pub mod action;
pub mod explain;
pub mod observation;
pub mod policy;
pub mod score;

pub use action::Action;
pub use explain::{
    BodyPlan, ClassReading, Explanation, LabelMap, PartState, PlannedPath, Progress, ScanPart,
    SeenLandmark, Thumbnail,
};
pub use observation::{ContactGuess, Observation, RgbdImage, Sensed, UltrasoundImage};
pub use policy::{DECISION_PERIOD_S, Decision, EpisodeContext, Policy, Task};
