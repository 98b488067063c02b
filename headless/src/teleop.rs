//! `teleop`: a person demonstrates with a gamepad, SpaceMouse or haptic device while the sim runs in
//! real time; the device's buttons start, stop, discard and mark episodes (one MCAP file each).
//!
//! The demo scenario's calibration, approach and contact ramp run first (as fast as the CPU allows);
//! from the first hold step the devices drive the probe in assist mode (the mode button switches to
//! teleop and back) and imaging runs.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Result;
use bevy::app::{App, FixedUpdate, Update};
use bevy::ecs::message::MessageReader;
use bevy::ecs::prelude::*;
use sono_control::plugin::{ActiveRoutine, Controllers, OperatorCommand, run_routine};
use sono_control::routine::Phase;
use sono_imaging::plugin::ImagingPlugin;
use sono_record::prelude::*;
use sono_record::session::{RecordingSession, SessionAction, SessionEvent};
use sono_sim::plugin::{Sim, SimSystems};
use sono_sim::subject::Subject;
use sono_teleop::mapping::DeviceAction;
use sono_teleop::plugin::{DeviceActionMessage, Teleop, TeleopPlugin};

use sono_record::plugin::{RecordPlugin, Recording, Sink};

use crate::collect::{Task, demo_scenario, imager_for, start_assist};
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

/// What the session reported, newest last (the CLI prints them as they come).
#[derive(Resource, Debug, Default)]
pub struct SessionLog(pub Vec<String>);

#[derive(Resource, Debug, Default)]
struct Started(bool);

/// `Decide`: at the first hold step the devices take over in assist mode and imaging starts.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn hand_over(
    mut commands: Commands,
    mut started: ResMut<Started>,
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    mut teleop: ResMut<Teleop>,
    mut controllers: ResMut<Controllers>,
    mut operator: ResMut<OperatorCommand>,
    mut log: ResMut<SessionLog>,
) {
    if started.0 || routine.routine.phase() != Phase::Hold {
        return;
    }
    started.0 = true;
    start_assist(&mut controllers, &mut operator);
    teleop.enabled = true;
    commands.insert_resource(imager_for(&sim.0, 0));
    log.0.push(format!(
        "{:.1} s: in contact; the devices drive the probe (assist mode)",
        sim.0.state().time_s
    ));
}

/// `Update`: record, stop, discard and mark from the device buttons.
fn session_buttons(
    mut actions: MessageReader<DeviceActionMessage>,
    mut rec: ResMut<Recording>,
    sim: Res<Sim>,
    started: Res<Started>,
    mut log: ResMut<SessionLog>,
) {
    let t_ns = ns_from_s(sim.0.state().time_s);
    for m in actions.read() {
        let action = match m.action {
            DeviceAction::RecordToggle => SessionAction::Toggle,
            DeviceAction::Discard => SessionAction::Discard,
            DeviceAction::Mark => SessionAction::Mark,
            DeviceAction::EStop => {
                log.0.push("e-stop pressed: the arm stops".into());
                continue;
            }
            _ => continue,
        };
        if !started.0 {
            log.0
                .push("not in contact yet: recording starts once the devices drive".into());
            continue;
        }
        let Sink::Session(session) = &mut rec.sink else {
            continue;
        };
        match session.act(action, t_ns) {
            Ok(SessionEvent::Started(p)) => log.0.push(format!("recording {}", p.display())),
            Ok(SessionEvent::Saved(p)) => log.0.push(format!("saved {}", p.display())),
            Ok(SessionEvent::Discarded(p)) => log.0.push(format!("discarded {}", p.display())),
            Ok(SessionEvent::Marked(_)) => log.0.push("marked".into()),
            Ok(SessionEvent::Ignored(a)) => log.0.push(format!("{a:?}: not recording")),
            Err(e) => log.0.push(format!("recording error: {e}")),
        }
    }
}

/// The teleoperation app, before it runs (tests drive it step by step).
pub fn teleop_app(o: &TeleopOptions) -> Result<ScanApp> {
    let scenario = demo_scenario(o.task, &o.subject, o.seed)?;
    let meta = EpisodeMeta {
        task: o.task.as_str().into(),
        subject: o.subject.id.clone(),
        split: o.subject.split.as_str().into(),
        subject_seed: o.subject_seed,
        seed: o.seed,
        operator: o.operator.clone(),
        device: "teleop".into(),
        probe: scenario.probe.clone(),
        controller: scenario.controller.as_str().into(),
        extra: [("scenario".to_string(), scenario.name.clone())].into(),
    };
    let session = RecordingSession::new(&o.out, meta, RecorderConfig::default())?;
    let controller = scenario.controller.as_str().to_string();
    let devices = o.devices.clone();
    ScanApp::with_extras(&scenario, o.subject.clone(), None, move |app: &mut App| {
        app.add_plugins((ImagingPlugin::default(), RecordPlugin, devices))
            .init_resource::<SessionLog>()
            .init_resource::<Started>()
            .insert_resource(Recording::new(
                Sink::Session(Box::new(session)),
                0,
                controller,
            ))
            .add_systems(
                FixedUpdate,
                hand_over.in_set(SimSystems::Decide).after(run_routine),
            )
            .add_systems(Update, session_buttons);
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
