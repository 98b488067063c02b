//! Errors of the simulation core. Each names the file (when there is one) and what was wrong.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    InFile { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl SimError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.to_owned(),
            source,
        }
    }

    pub fn invalid(message: impl Into<String>) -> Self {
        SimError::Invalid(message.into())
    }

    /// Attaches the file this error came from (keeps an existing one).
    pub fn in_file(self, path: &Path) -> Self {
        match self {
            SimError::Invalid(message) => SimError::InFile {
                path: path.to_owned(),
                message,
            },
            other => other,
        }
    }
}

/// Reads and parses a TOML file into `T`; errors name the file, the key and what was expected.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    toml::from_str(&text).map_err(|e| SimError::InFile {
        path: path.to_owned(),
        message: e.to_string(),
    })
}
