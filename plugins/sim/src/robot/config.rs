//! `assets/robots/*.toml`: which URDF, where tools mount, friction and limits that URDF cannot hold.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::actuation::GazFriction;
use super::model::{JointVector, NDOF, RobotModel};
use crate::error::{SimError, read_toml};

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF path, relative to this file.
    pub urdf: PathBuf,
    /// Frame of the URDF where tools (probe + holder) are mounted: the F/T sensor's measuring frame.
    pub mount_frame: String,
    /// Joint positions the arm starts at (rad).
    pub home_q_rad: [f64; NDOF],
    pub torque_rate_limit_nm_per_s: f64,
    pub friction: GazFriction,
}

/// A robot configuration with its URDF loaded.
#[derive(Clone, Debug)]
pub struct LoadedRobot {
    pub config: RobotConfig,
    pub model: RobotModel,
}

impl LoadedRobot {
    pub fn home_q(&self) -> JointVector {
        JointVector::from_row_slice(&self.config.home_q_rad)
    }
}

impl RobotConfig {
    /// Reads the robot TOML and the URDF it names.
    pub fn load(path: &Path) -> Result<LoadedRobot, SimError> {
        let config: RobotConfig = read_toml(path)?;
        let urdf = path.parent().unwrap_or(Path::new(".")).join(&config.urdf);
        let model = RobotModel::from_urdf_file(&urdf)?;
        model
            .frame(&config.mount_frame)
            .map_err(|e| e.in_file(path))?;
        if !(config.torque_rate_limit_nm_per_s > 0.0) {
            return Err(SimError::InFile {
                path: path.to_owned(),
                message: "torque_rate_limit_nm_per_s must be positive".into(),
            });
        }
        let (lo, hi) = model.position_limits();
        for i in 0..NDOF {
            if !(lo[i]..=hi[i]).contains(&config.home_q_rad[i]) {
                return Err(SimError::InFile {
                    path: path.to_owned(),
                    message: format!(
                        "home_q_rad[{i}] = {} is outside the joint limits [{}, {}] of {}",
                        config.home_q_rad[i],
                        lo[i],
                        hi[i],
                        urdf.display()
                    ),
                });
            }
        }
        Ok(LoadedRobot { config, model })
    }
}
