//! `replay`: an episode's recorded operator input re-driving the simulation open loop, compared with
//! the recorded probe trajectory.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use bevy::app::{App, FixedUpdate};
use bevy::ecs::prelude::*;
use nalgebra::Isometry3;
use serde::Serialize;
use sono_control::plugin::OperatorCommand;
use sono_control::target::OperatorInput;
use sono_record::messages::Sample;
use sono_record::plugin::step_ns;
use sono_record::prelude::*;
use sono_sim::plugin::Sim;
use sono_sim::subject::Subject;

use crate::demo::start_assist;
use crate::scan::{ScanApp, ScanSystems};
use crate::scenario::{Landmark, Scenario, resolve_subject};
use crate::status::{Ending, RunStatus};
use crate::task::CAROTID_DEMO_SCENARIO;

/// Recorded operator input, applied at the steps it was recorded for.
#[derive(Resource)]
struct ReplayInputs {
    inputs: VecDeque<(u64, OperatorInput)>,
    assist_from_ns: u64,
    started: bool,
}

/// `Decide` (after the routine): the recorded input of this step, and assist mode from when it began.
fn replay_inputs(
    mut replay: ResMut<ReplayInputs>,
    sim: Res<Sim>,
    mut operator: ResMut<OperatorCommand>,
) {
    let t = step_ns(sim.0.state().step, sim.0.config.dt_s);
    if !replay.started && t >= replay.assist_from_ns {
        replay.started = true;
        start_assist(&mut operator);
    }
    while let Some(&(ti, input)) = replay.inputs.front() {
        if ti > t {
            break;
        }
        replay.inputs.pop_front();
        if ti == t {
            operator.input = input;
        }
    }
}

/// How closely a replay followed the recording.
#[derive(Clone, Debug, Serialize)]
pub struct ReplayReport {
    pub path: PathBuf,
    pub compared_poses: usize,
    pub max_position_error_m: f64,
    pub max_rotation_error_rad: f64,
    pub inputs_applied: usize,
    /// The replayed run's own status (a replay that the supervisor stopped is no success).
    pub status: RunStatus,
}

/// Re-drives the simulation with `path`'s recorded operator input (open loop) and compares the probe
/// trajectory with the recorded one.
/// The scenario and subject an episode was recorded with (from its metadata).
pub fn episode_scenario(episode: &Episode) -> Result<(Scenario, Subject)> {
    let (meta, path) = (&episode.meta, &episode.path);
    let subject = resolve_subject(&meta.subject, Some(&meta.split), meta.subject_seed)
        .with_context(|| format!("{}: subject `{}`", path.display(), meta.subject))?;
    let scenario_name = meta
        .extra
        .get("scenario")
        .cloned()
        .unwrap_or_else(|| CAROTID_DEMO_SCENARIO.into());
    let mut scenario = Scenario::find(&scenario_name)?;
    scenario.seed = meta.seed;
    let coordinate = |k: &str| {
        meta.extra.get(k).map(|v| {
            v.parse::<f64>().with_context(|| {
                format!("{}: metadata `{k}` = `{v}` is not a number", path.display())
            })
        })
    };
    if let (Some(x), Some(y)) = (coordinate("landmark_x_m"), coordinate("landmark_y_m")) {
        scenario.landmark = Landmark::SkinAbove { x_m: x?, y_m: y? };
    }
    Ok((scenario, subject))
}

pub fn replay_episode(path: &Path) -> Result<ReplayReport> {
    let episode = Episode::open(path)?;
    let (scenario, subject) = episode_scenario(&episode)?;
    let inputs: VecDeque<(u64, OperatorInput)> = episode
        .samples
        .iter()
        .filter_map(|(t, s)| match s {
            Sample::Operator(i) => Some((*t, *i)),
            _ => None,
        })
        .collect();
    let Some(&(assist_from_ns, _)) = inputs.front() else {
        bail!("{}: no operator input recorded", path.display());
    };
    let recorded: Vec<(u64, Isometry3<f64>)> = episode
        .samples
        .iter()
        .filter_map(|(t, s)| match s {
            Sample::ProbePose(p) => Some((*t, *p)),
            _ => None,
        })
        .collect();
    let n_inputs = inputs.len();
    let end_ns = inputs.back().map_or(0, |(t, _)| *t);
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app: &mut App| {
        app.insert_resource(ReplayInputs {
            inputs,
            assist_from_ns,
            started: false,
        })
        .add_systems(FixedUpdate, replay_inputs.in_set(ScanSystems::Deciders));
    })?;
    let mut report = ReplayReport {
        path: path.to_path_buf(),
        compared_poses: 0,
        max_position_error_m: 0.0,
        max_rotation_error_rad: 0.0,
        inputs_applied: n_inputs,
        status: scan.run_status(),
    };
    let mut next = 0;
    while step_ns(scan.sim().state().step, scan.sim().config.dt_s) <= end_ns {
        scan.update()?;
        // Compare every recorded pose whose time this update passed (the app steps 10 ms at a time,
        // poses are every 10 ms: compare at equal times only).
        let s = scan.sim().state();
        let now = step_ns(s.step, scan.sim().config.dt_s);
        while next < recorded.len() && recorded[next].0 < now {
            next += 1;
        }
        if next < recorded.len() && recorded[next].0 == now {
            let p = &recorded[next].1;
            report.compared_poses += 1;
            report.max_position_error_m = report
                .max_position_error_m
                .max((p.translation.vector - s.world_from_probe.translation.vector).norm());
            report.max_rotation_error_rad = report
                .max_rotation_error_rad
                .max(p.rotation.angle_to(&s.world_from_probe.rotation));
            next += 1;
        }
    }
    if report.compared_poses == 0 {
        bail!("{}: no recorded probe pose to compare with", path.display());
    }
    scan.end(Ending::Completed);
    report.status = scan.run_status();
    Ok(report)
}
