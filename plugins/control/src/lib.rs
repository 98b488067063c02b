//! # sono_control
//!
//! Controllers for the probe, as plain Rust with explicit state, and the Bevy systems that feed them
//! sensor values and take their joint torques. The simulation core's scan uses a Cartesian impedance
//! controller with force control along the probe axis ([`impedance`]), preceded by an F/T payload
//! calibration ([`calibration`]) and driven by a scripted contact routine ([`routine`]).

pub mod calibration;
pub mod impedance;
pub mod joint;
pub mod kinematics;
pub mod plugin;
pub mod routine;
pub mod wrench;

pub mod prelude {
    pub use crate::impedance::{AxisMode, ImpedanceController, ImpedanceGains, ImpedanceTarget};
    pub use crate::joint::JointImpedanceGains;
    pub use crate::kinematics::ArmKinematics;
    pub use crate::plugin::{ActiveRoutine, ContactEstimate, ControlPlugin, Controllers};
    pub use crate::routine::{ContactRoutine, ContactRoutineConfig, ControlCommand, Phase};
}
