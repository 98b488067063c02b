//! # sono_scan: the session library
//!
//! Everything a front door (the headless CLI, the app, the tests, the coming policies) needs to run a
//! scan, with the Bevy app assembled and stepped by hand:
//! - [`scenario`]: scenario files, subjects and landmarks; [`task`]: the scan tasks;
//! - [`scan`]: one episode ([`scan::ScanApp`]): the plugins, controllers and supervisor, the trace and
//!   the summary; [`status`]: how a run ended and whether it succeeded;
//! - [`decide`]: the decision door's plugin (the clock, the live observation, chunk execution, the
//!   target Control tracks) and a headless policy episode; [`policies`]: decision makers by name;
//! - the scripted sonographers ([`sonographer`] for the carotid, [`liver`] for the
//!   eight liver planes, both pushing through a [`hand::Hand`] on privileged truth with a human's
//!   reaction delay) in a running scan ([`demo`]);
//! - [`collect`]: demonstrations to MCAP; [`demo_chunks`]: recorded demonstrations as the chunk
//!   models' training data; [`replay`]: a recording re-driving the simulation;
//!   [`live`]: an operator's session with devices and recording; [`teleop`]: one in real time;
//! - [`eval`]: decision makers over unseen subjects, scored by the truth, with Wilson intervals;
//!   [`album`]: a scan's frames along the neck and their similarity to the expert's;
//! - [`metrics`]: one definition of each score; [`views`]: still views for the `image` command;
//! - [`region`]: the liver scan region and the planes' start points from body landmarks and the
//!   overhead point cloud; [`body_frames`]: overhead frames labelled with the body keypoints, the
//!   detector's training and evaluation data.

pub mod album;
pub mod body_frames;
pub mod collect;
pub mod decide;
pub mod demo;
pub mod demo_chunks;
pub mod eval;
pub mod exercise;
pub mod hand;
pub mod landmark_frames;
pub mod lerobot;
pub mod live;
pub mod liver;
pub mod liver_frames;
pub mod liver_protocol;
pub mod metrics;
pub mod plane_search;
pub mod plot;
pub mod policies;
pub mod reconstruct;
pub mod region;
pub mod replay;
pub mod scan;
pub mod scenario;
pub mod shard;
pub mod sonographer;
pub mod status;
pub mod task;
pub mod teleop;
pub mod views;

// The README's examples are compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
pub struct ReadmeDoctests;

/// What the independent reader `tests/python/SCRIPT` prints (JSON) about `file`, run by the Python
/// that imports `modules`: `SONODOJO_PYTHON` (the README's test command sets it to the virtual
/// environment it installs them into), else `python3`. `packages` names them for the error.
#[cfg(test)]
pub(crate) fn read_with_python(
    script: &str,
    modules: &str,
    packages: &str,
    file: &std::path::Path,
) -> serde_json::Value {
    let python = std::env::var("SONODOJO_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = std::process::Command::new(&python)
        .args(["-c", &format!("import {modules}")])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "`{python}` cannot import {modules}: run the README's test command (.ci/test installs \
         {packages}), or `pip install {packages}` and set SONODOJO_PYTHON"
    );
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/python")
        .join(script);
    let run = std::process::Command::new(&python)
        .arg(&script)
        .arg(file)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}: {}",
        script.display(),
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&run.stdout).unwrap()
}
