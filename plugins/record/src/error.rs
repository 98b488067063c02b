use std::path::PathBuf;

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
