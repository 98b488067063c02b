use std::path::PathBuf;

/// Device and mapping errors; each says which file or device, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{device}: {message}")]
    Device { device: String, message: String },
    #[error("haptic bridge on {address}: {message}")]
    Bridge { address: String, message: String },
}

impl TeleopError {
    pub fn config(path: &std::path::Path, message: impl Into<String>) -> Self {
        TeleopError::Config {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    pub fn device(device: impl Into<String>, message: impl Into<String>) -> Self {
        TeleopError::Device {
            device: device.into(),
            message: message.into(),
        }
    }
}
