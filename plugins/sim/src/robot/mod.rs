//! The arm: its description from URDF, the torque interface, and the robot configuration file.

pub mod actuation;
pub mod config;
pub mod model;
