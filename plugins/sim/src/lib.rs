//! # sono_sim
//!
//! The simulation core of sonodojo: a Franka Panda read from URDF into a Rapier multibody, a probe on a
//! 6-axis force/torque sensor, and a breathing virtual patient whose soft tissue answers the probe through
//! a Hunt-Crossley contact model.
//!
//! Everything here is plain Rust with explicit state ([`world::SimWorld`]); [`plugin::SimPlugin`] wraps it
//! for Bevy and defines the fixed-rate pipeline ([`plugin::SimSystems`]) that the rest of the workspace
//! slots into. SI units inside; frames in names (`world_from_probe`).

pub mod contact;
pub mod convert;
pub mod error;
pub mod ft_sensor;
pub mod patient;
pub mod plugin;
pub mod probe;
pub mod robot;
pub mod subject;
pub mod validate;
pub mod world;

/// Paths of the shipped assets, relative to the workspace root.
pub mod assets {
    use std::path::PathBuf;

    /// The workspace's `assets/` folder: `SONODOJO_ASSETS` if set, else found from this crate's location.
    pub fn dir() -> PathBuf {
        if let Some(dir) = std::env::var_os("SONODOJO_ASSETS") {
            return PathBuf::from(dir);
        }
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
    }

    pub fn robot() -> PathBuf {
        dir().join("robots/panda.toml")
    }

    pub fn probe(name: &str) -> PathBuf {
        dir().join("probes").join(format!("{name}.toml"))
    }

    pub fn subject(name: &str) -> PathBuf {
        dir().join("subjects").join(format!("{name}.toml"))
    }
}

pub mod prelude {
    pub use crate::contact::{ContactConfig, ContactField, ElementContact};
    pub use crate::error::SimError;
    pub use crate::ft_sensor::{PayloadEstimate, Wrench, estimate_payload};
    pub use crate::patient::body::{PatientBody, Region};
    pub use crate::plugin::{JointTorqueCommand, Sensors, Sim, SimPlugin, SimSystems};
    pub use crate::probe::ProbeSpec;
    pub use crate::robot::config::{LoadedRobot, RobotConfig};
    pub use crate::robot::model::{Jacobian, JointVector, NDOF, RobotModel};
    pub use crate::subject::{Split, Subject};
    pub use crate::world::{PROBE_FRAME, SimConfig, SimState, SimWorld};
}
