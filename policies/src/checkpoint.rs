//! A training run's small files, written so that a run killed at any moment leaves the last good
//! copy: its state as JSON (written to a temporary file, then renamed into place) and its log as CSV.
//! Every error names the file.

use std::path::{Path, PathBuf};

use burn::module::Module;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::PolicyError;

/// The files of a run in its directory: the last checkpoint (model, the EMA copy where a run keeps
/// one, optimiser, state), the best weights so far, and the log.
#[derive(Clone, Debug)]
pub struct RunFiles {
    pub dir: PathBuf,
}

impl RunFiles {
    pub fn model(&self) -> PathBuf {
        self.dir.join("checkpoint-model.bpk")
    }
    pub fn ema(&self) -> PathBuf {
        self.dir.join("checkpoint-ema.bpk")
    }
    pub fn optimiser(&self) -> PathBuf {
        self.dir.join("checkpoint-optimiser.bpk")
    }
    pub fn state(&self) -> PathBuf {
        self.dir.join("checkpoint.json")
    }
    /// The best weights on validation so far.
    pub fn best(&self) -> PathBuf {
        self.dir.join("best.bpk")
    }
    /// One row per validation.
    pub fn log_csv(&self) -> PathBuf {
        self.dir.join("loss.csv")
    }
    /// The log drawn (written by the command line, which owns the plotting).
    pub fn curves_png(&self) -> PathBuf {
        self.dir.join("loss.png")
    }
}

/// The error of a file of a run: `file_error(path)(reason)`.
pub fn file_error(path: &Path) -> impl Fn(String) -> PolicyError + '_ {
    move |reason| PolicyError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    }
}

/// Saves a module's parameters in burn's format at `path`.
pub fn save_module<M: Module>(module: &M, path: &Path) -> Result<(), PolicyError> {
    module
        .clone()
        .save_file(path)
        .map_err(|e| file_error(path)(e.to_string()))
}

/// Reads a JSON checkpoint file.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, PolicyError> {
    let err = file_error(path);
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| err(e.to_string()))
}

/// Writes `value` as JSON, atomically (temporary file, then rename).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), PolicyError> {
    let err = file_error(path);
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(value).map_err(|e| err(e.to_string()))?;
    std::fs::write(&tmp, text).map_err(|e| err(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
}

/// Writes a log as CSV: the `header`, then one row of numbers per entry.
pub fn write_csv<R: AsRef<[f64]>>(
    path: &Path,
    header: &[&str],
    rows: impl IntoIterator<Item = R>,
) -> Result<(), PolicyError> {
    let err = file_error(path);
    let mut w = csv::Writer::from_path(path).map_err(|e| err(e.to_string()))?;
    w.write_record(header).map_err(|e| err(e.to_string()))?;
    for row in rows {
        w.write_record(row.as_ref().iter().map(|x| x.to_string()))
            .map_err(|e| err(e.to_string()))?;
    }
    w.flush().map_err(|e| err(e.to_string()))
}

/// Writes a data file: `header` as one JSON line, then the bytes of `body`, one part after another.
/// Written to a temporary file and renamed, so the file is whole or absent.
pub fn write_blob<H: Serialize>(
    path: &Path,
    header: &H,
    body: &[&[u8]],
) -> Result<(), PolicyError> {
    let err = file_error(path);
    let mut bytes = serde_json::to_vec(header).map_err(|e| err(e.to_string()))?;
    bytes.push(b'\n');
    for part in body {
        bytes.extend_from_slice(part);
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| err(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
}

/// Reads a file [`write_blob`] wrote: its header and the bytes after it.
pub fn read_blob<H: DeserializeOwned>(path: &Path) -> Result<(H, Vec<u8>), PolicyError> {
    let err = file_error(path);
    let mut bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let split = bytes
        .iter()
        .position(|b| *b == b'\n')
        .ok_or_else(|| err("no header line".into()))?;
    let header = serde_json::from_slice(&bytes[..split]).map_err(|e| err(e.to_string()))?;
    Ok((header, bytes.split_off(split + 1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_and_csv_round_trip_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().join("state.json");
        write_json(&state, &vec![1u32, 2, 3]).unwrap();
        assert_eq!(read_json::<Vec<u32>>(&state).unwrap(), vec![1, 2, 3]);
        std::fs::write(&state, "{ not json").unwrap();
        let e = read_json::<Vec<u32>>(&state).unwrap_err().to_string();
        assert!(e.contains("state.json"), "{e}");
        let log = dir.path().join("loss.csv");
        write_csv(&log, &["step", "loss"], [[1.0, 0.5], [2.0, 0.25]]).unwrap();
        assert_eq!(
            std::fs::read_to_string(&log).unwrap(),
            "step,loss\n1,0.5\n2,0.25\n"
        );
    }
}
