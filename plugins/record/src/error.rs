use std::path::PathBuf;

use crate::status::Corruption;
use crate::writer::StopReason;

/// What went wrong with an episode file; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP file: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: the recorder thread stopped: {message}")]
    Recorder { path: PathBuf, message: String },
    /// A check failed (see [`crate::stream`]): one line naming the file and the record (for a chunk,
    /// its index, offset and claimed log times).
    #[error("{path}: corrupt: {corruption} (`recover` keeps them)")]
    Corrupt {
        path: PathBuf,
        corruption: Corruption,
    },
    /// The recorder stopped early and closed the file properly, with a result saying why.
    #[error("{path}: recording stopped early: {reason}")]
    Stopped { path: PathBuf, reason: StopReason },
}

impl RecordError {
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        RecordError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub fn mcap(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        RecordError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    }

    pub fn invalid(path: &std::path::Path, message: impl Into<String>) -> Self {
        RecordError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
