//! `teleop`: a person demonstrates with a gamepad, SpaceMouse or haptic device while the sim runs in
//! real time; the device's buttons start, stop, discard and mark episodes (one MCAP file each).
//!
//! The demo scenario's calibration, approach and contact ramp run first (as fast as the CPU allows);
//! from the first hold step the devices drive the probe in assist mode (the mode button switches to
//! teleop and back). Imaging runs from the start (see [`crate::live`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use sono_record::plugin::{Recording, Sink};
use sono_record::prelude::*;
use sono_sim::subject::Subject;
use sono_teleop::plugin::{Teleop, TeleopPlugin};

use crate::collect::Task;
use crate::live::{Decider, LiveOptions, SessionLog, Started, live_app};
use crate::scan::ScanApp;

#[derive(Clone, Debug)]
pub struct TeleopOptions {
    pub task: Task,
    pub subject: Subject,
    pub subject_seed: Option<u64>,
    pub seed: u64,
    pub out: PathBuf,
    pub operator: String,
    /// Which devices to open.
    pub devices: TeleopPlugin,
    /// Wall-clock pacing (off only for tests).
    pub real_time: bool,
}

/// The teleoperation app, before it runs (tests drive it step by step).
pub fn teleop_app(o: &TeleopOptions) -> Result<ScanApp> {
    live_app(&LiveOptions {
        task: o.task,
        subject: o.subject.clone(),
        subject_seed: o.subject_seed,
        seed: o.seed,
        decider: Decider::Operator,
        out: o.out.clone(),
        operator: o.operator.clone(),
        devices: o.devices.clone(),
    })
}

/// Runs a teleoperation session for `duration_s` of simulated time after contact; returns the saved
/// episodes. `on_line` gets the device status and the session's messages as they happen.
pub fn run_teleop(
    o: &TeleopOptions,
    duration_s: f64,
    mut on_line: impl FnMut(&str),
) -> Result<Vec<PathBuf>> {
    let mut scan = teleop_app(o)?;
    for (name, status) in &scan.app.world().resource::<Teleop>().status {
        on_line(&format!("{name:>10}: {status}"));
    }
    let mut printed = 0;
    let mut contact_at: Option<(f64, Instant)> = None;
    loop {
        scan.update()?;
        let t = scan.sim().state().time_s;
        let log = &scan.app.world().resource::<SessionLog>().0;
        for line in &log[printed..] {
            on_line(line);
        }
        printed = log.len();
        if contact_at.is_none() && scan.app.world().resource::<Started>().0 {
            contact_at = Some((t, Instant::now()));
        }
        if let Some((t0, wall0)) = contact_at {
            if t - t0 >= duration_s {
                break;
            }
            if o.real_time {
                let ahead =
                    Duration::from_secs_f64((t - t0).max(0.0)).saturating_sub(wall0.elapsed());
                std::thread::sleep(ahead);
            }
        }
    }
    let t_ns = ns_from_s(scan.sim().state().time_s);
    let mut rec = scan.app.world_mut().resource_mut::<Recording>();
    let Sink::Session(session) = &mut rec.sink else {
        return Ok(Vec::new());
    };
    if let Some(p) = session.close(t_ns)? {
        on_line(&format!("saved {} (session ended)", p.display()));
    }
    Ok(session.saved.clone())
}
