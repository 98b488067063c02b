//! Where the shipped weights are: `policies/weights/NAME.bpk`, each with its manifest `NAME.json`
//! ([`crate::manifest`]). `SONODOJO_WEIGHTS` points elsewhere (an installed copy, a user's own run).

use std::path::PathBuf;

/// The folder of the shipped weights: `SONODOJO_WEIGHTS` if set, else this crate's `weights/`.
pub fn dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SONODOJO_WEIGHTS") {
        return PathBuf::from(dir);
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("weights")
}

/// The shipped weights of `model` (its manifest lies beside them).
pub fn path(model: &str) -> PathBuf {
    dir().join(format!("{model}.bpk"))
}
