//! The manifest beside every weights file (`NAME.bpk` + `NAME.json`): what the model is, how it was
//! trained (the command, the data set's hash and size, the commit, the seed) and what it measured on
//! validation. Shipped weights are loaded only through it, so a file that does not fit its model is an
//! error naming the file, not a panic.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::PolicyError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Which model (`landmark_encoder`, ...).
    pub model: String,
    /// The model's configuration, as its `Config` serialises.
    pub config: serde_json::Value,
    pub params: usize,
    /// The command that trained it, as typed.
    pub command: String,
    pub data: DataSummary,
    /// `git describe --always --dirty` of the tree that trained it.
    pub commit: String,
    pub seed: u64,
    /// The epoch whose weights these are (the best on validation) and how many ran.
    pub epoch: usize,
    pub epochs_run: usize,
    pub train_seconds: f64,
    /// The validation figures of these weights.
    pub validation: serde_json::Value,
}

/// The data a model was trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSummary {
    /// What the frames are and where they came from (splits, subjects, poses).
    pub description: String,
    /// FNV-1a of the training and validation sets' bytes, hexadecimal.
    pub hash: String,
    pub train_frames: usize,
    pub validation_frames: usize,
}

impl Manifest {
    /// A manifest for weights no training run made (tests, weights made by hand): `model` with
    /// `config`, no data, no command or commit, zero figures. Set what a caller knows over it.
    pub fn untrained(model: impl Into<String>, config: serde_json::Value) -> Self {
        Self {
            model: model.into(),
            config,
            params: 0,
            command: "untrained".into(),
            data: DataSummary {
                description: "none".into(),
                hash: "0".into(),
                train_frames: 0,
                validation_frames: 0,
            },
            commit: "untrained".into(),
            seed: 0,
            epoch: 0,
            epochs_run: 0,
            train_seconds: 0.0,
            validation: serde_json::Value::Null,
        }
    }

    /// The manifest's path beside a weights file.
    pub fn path_for(weights: &Path) -> PathBuf {
        weights.with_extension("json")
    }

    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let err = |reason: String| PolicyError::Manifest {
            path: path.to_path_buf(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| err(e.to_string()))
    }

    /// Writes the manifest (to a temporary file first, then renamed: never half a manifest).
    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        let err = |reason: String| PolicyError::Manifest {
            path: path.to_path_buf(),
            reason,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text + "\n").map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// The configuration, checked to be of `model`.
    pub fn config_of<C: serde::de::DeserializeOwned>(
        &self,
        model: &str,
        path: &Path,
    ) -> Result<C, PolicyError> {
        let err = |reason: String| PolicyError::Manifest {
            path: path.to_path_buf(),
            reason,
        };
        if self.model != model {
            return Err(err(format!(
                "describes a {:?}, not a {model:?}",
                self.model
            )));
        }
        serde_json::from_value(self.config.clone()).map_err(|e| err(format!("config: {e}")))
    }
}

/// FNV-1a (64 bit) of some byte slices, in order: the data sets' fingerprint.
pub fn fingerprint(parts: &[&[u8]]) -> u64 {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    for part in parts {
        h.write(part);
    }
    h.finish()
}
