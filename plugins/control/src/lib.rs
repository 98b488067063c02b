//! # sono_control
//!
//! Controllers for the probe, as plain Rust with explicit state, and the Bevy systems that feed them
//! sensor values and take their joint torques:
//! - [`force_impedance`]: UltraDP's hybrid force-impedance controller (and its zero-stiffness assist mode);
//! - [`force_position`]: the abdominal system's hybrid force-position controller (published target
//!   limiting, PID force loop, P position loop, DLS IK, joint impedance);
//! - [`normal`]: contact point and normal from the F/T wrench; [`breathing`]: inspiration detection;
//! - [`safety`]: the supervisor; [`calibration`]: F/T payload calibration; [`routine`]: the scripted
//!   contact routine of the headless scans.

pub mod breathing;
pub mod calibration;
pub mod filters;
pub mod force_impedance;
pub mod force_position;
pub mod ik;
pub mod joint;
pub mod kinematics;
pub mod normal;
pub mod pid;
pub mod plugin;
pub mod routine;
pub mod safety;
pub mod target;
pub mod wrench;

pub mod prelude {
    pub use crate::force_impedance::{
        AxisMode, ForceImpedanceController, ForceImpedanceGains, ImpedanceTarget,
    };
    pub use crate::force_position::{ForcePositionConfig, ForcePositionController};
    pub use crate::joint::JointImpedanceGains;
    pub use crate::kinematics::ArmKinematics;
    pub use crate::plugin::{
        ActiveRoutine, ContactSense, ControlPlugin, ControlStatus, ControllerKind, Controllers,
        Safety,
    };
    pub use crate::routine::{ContactRoutine, ContactRoutineConfig, ControlCommand, Phase};
    pub use crate::safety::{SafetyConfig, SafetyEvent, SafetyKind, SafetySupervisor};
    pub use crate::target::{Action, ProbeTarget};
}
