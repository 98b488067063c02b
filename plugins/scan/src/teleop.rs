//! `teleop`: a person demonstrates with a gamepad, SpaceMouse or haptic device while the sim runs in
//! real time; the device's buttons start, stop, discard and mark episodes (one MCAP file each).
//!
//! The demo scenario's calibration, approach and contact ramp run first (as fast as the CPU allows);
//! from the first hold step the devices drive the probe in assist mode (the mode button switches to
//! teleop and back). Imaging runs from the start (see [`crate::live`]).
//!
//! While it runs it prints the session's messages, the devices' log (a device lost mid-push, the haptic
//! session pinned or restarted) and every safety event as it happens; at the end, a summary: the
//! haptic bridge's datagrams accepted and dropped by reason, the devices lost, and the safety events.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use sono_control::plugin::Safety;
use sono_control::safety::SafetyEvent;
use sono_record::plugin::{Recording, Sink};
use sono_record::prelude::*;
use sono_sim::subject::Subject;
use sono_teleop::plugin::{Teleop, TeleopPlugin};

use crate::live::{Decider, LiveOptions, SessionLog, Started, live_app};
use crate::scan::ScanApp;
use crate::task::Task;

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
    let mut printed_devices = 0;
    let mut printed_safety = 0;
    let mut contact_at: Option<(f64, Instant)> = None;
    loop {
        scan.update()?;
        let t = scan.sim().state().time_s;
        let world = scan.app.world();
        let log = &world.resource::<SessionLog>().0;
        for line in log.get(printed..).unwrap_or(&[]) {
            on_line(line);
        }
        printed = log.len();
        if let Some(teleop) = world.get_resource::<Teleop>() {
            for line in teleop.log_since(printed_devices) {
                on_line(line);
            }
            printed_devices = teleop.log_total();
        }
        if let Some(safety) = world.get_resource::<Safety>() {
            for e in safety.log.get(printed_safety..).unwrap_or(&[]) {
                on_line(&safety_line(e));
            }
            printed_safety = safety.log.len();
        }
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
    for line in summary(&scan) {
        on_line(&line);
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

/// One safety event, for the console.
pub fn safety_line(e: &SafetyEvent) -> String {
    format!("{:.2} s: safety: {:?}: {}", e.time_s, e.kind, e.message)
}

/// The end-of-session report: the haptic bridge's counters by reason, the devices lost, the safety
/// events.
pub fn summary(scan: &ScanApp) -> Vec<String> {
    let world = scan.app.world();
    let mut out = vec!["session summary:".to_string()];
    if let Some(teleop) = world.get_resource::<Teleop>() {
        match &teleop.haptic {
            Some(h) => {
                let s = &h.stats;
                out.push(format!(
                    "  haptic bridge on {} ({}): {} datagrams accepted, {} dropped; {} sessions, {} restarts, {} lost, {} e-stops",
                    h.address,
                    if h.keyed { "keyed" } else { "no key" },
                    s.accepted,
                    s.dropped(),
                    s.sessions,
                    s.restarts,
                    s.lost,
                    s.e_stops
                ));
                let reasons: Vec<String> = s
                    .by_reason()
                    .iter()
                    .map(|(reason, n)| format!("{reason} {n}"))
                    .collect();
                out.push(format!("    dropped by reason: {}", reasons.join(", ")));
                if let Some(e) = h.last_error {
                    out.push(format!("    last dropped: {e}"));
                }
            }
            None => out.push("  haptic bridge: not open".into()),
        }
        out.push(format!("  devices lost: {}", teleop.lost.len()));
        for l in &teleop.lost {
            out.push(format!("    {l}"));
        }
    }
    match world.get_resource::<Safety>() {
        Some(safety) => {
            out.push(format!("  safety events: {}", safety.log.len()));
            for e in &safety.log {
                out.push(format!("    {}", safety_line(e)));
            }
        }
        None => out.push("  safety events: no supervisor".into()),
    }
    out
}
