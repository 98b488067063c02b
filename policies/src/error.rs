//! Errors of the learning stack: each names the file and what is wrong with it.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A weights file that is missing, corrupt, or does not fit the model its manifest describes.
    #[error("weights {path}: {reason}")]
    Weights { path: PathBuf, reason: String },
    /// A manifest that cannot be read or does not describe the model asked for.
    #[error("manifest {path}: {reason}")]
    Manifest { path: PathBuf, reason: String },
    /// A training checkpoint or log that cannot be written or read back.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    /// A data set that cannot be used as given.
    #[error("data: {0}")]
    Data(String),
}
