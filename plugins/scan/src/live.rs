//! A live session: one task, one subject, one decision maker, with imaging from the first step, the
//! devices, and an operator's recording session (record, stop, discard, mark from device buttons or the
//! app's controls). `headless teleop` runs one with the operator deciding; the app runs every kind.

use std::path::PathBuf;

use anyhow::Result;
use bevy::app::{App, FixedUpdate, Update};
use bevy::ecs::message::MessageReader;
use bevy::ecs::prelude::*;
use serde::Serialize;
use sono_control::plugin::{ActiveRoutine, OperatorCommand};
use sono_control::routine::Phase;
use sono_imaging::plugin::ImagingPlugin;
use sono_record::prelude::*;
use sono_record::session::{RecordingSession, SessionAction, SessionEvent};
use sono_sim::plugin::Sim;
use sono_sim::subject::Subject;
use sono_teleop::mapping::DeviceAction;
use sono_teleop::plugin::{DeviceActionMessage, Teleop, TeleopPlugin};

use sono_record::plugin::{RecordPlugin, Recording, Sink};

use crate::decide::{ActiveDecider, DecisionSystems, add_decider};
use crate::demo::{imager_for, scripted_sonographer, start_assist};
use crate::scan::{ScanApp, ScanSystems};
use crate::scenario::Scenario;
use crate::task::{Task, demo_scenario, routine_scenario};

/// Who drives the probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decider {
    /// The task's autonomous routine: approach, contact, sweep and hold under the hybrid controller.
    Routine,
    /// The scripted sonographer (privileged truth, human-like delay and tremor) in assist mode.
    ScriptedSonographer,
    /// A person with the devices (gamepad, keyboard, SpaceMouse, haptic bridge), assist or teleop mode.
    Operator,
}

impl Decider {
    pub const ALL: [Decider; 3] = [
        Decider::Routine,
        Decider::ScriptedSonographer,
        Decider::Operator,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Decider::Routine => "routine",
            Decider::ScriptedSonographer => "scripted",
            Decider::Operator => "operator",
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Decider::Routine => "autonomous routine",
            Decider::ScriptedSonographer => "scripted sonographer",
            Decider::Operator => "operator (devices)",
        }
    }

    /// Whether the recorder records it: demonstrations are driven in assist or teleop mode.
    pub fn records(self) -> bool {
        self != Decider::Routine
    }
}

impl std::str::FromStr for Decider {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Decider::ALL
            .into_iter()
            .find(|d| d.as_str() == s)
            .ok_or_else(|| {
                anyhow::anyhow!("unknown decision maker `{s}` (known: routine, scripted, operator)")
            })
    }
}

#[derive(Clone, Debug)]
pub struct LiveOptions {
    pub task: Task,
    pub subject: Subject,
    pub subject_seed: Option<u64>,
    pub seed: u64,
    pub decider: Decider,
    /// Folder of the recording session's episodes.
    pub out: PathBuf,
    pub operator: String,
    /// Which devices to open.
    pub devices: TeleopPlugin,
}

/// What the session reported, newest last (the CLI prints them, the app shows them).
#[derive(Resource, Debug, Default)]
pub struct SessionLog(pub Vec<String>);

/// Set once the probe is in contact and the decider has taken over.
#[derive(Resource, Debug, Default)]
pub struct Started(pub bool);

/// `Decide` (operator): at the first hold step the devices take over in assist mode.
fn hand_over(
    mut started: ResMut<Started>,
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    mut teleop: ResMut<Teleop>,
    mut operator: ResMut<OperatorCommand>,
    mut log: ResMut<SessionLog>,
) {
    if started.0 || routine.routine.phase() != Phase::Hold {
        return;
    }
    started.0 = true;
    start_assist(&mut operator);
    teleop.enabled = true;
    log.0.push(format!(
        "{:.1} s: in contact; the devices drive the probe (assist mode)",
        sim.0.state().time_s
    ));
}

/// `Decide` (routine, scripted sonographer): note when the decider has the probe in contact.
fn note_contact(
    mut started: ResMut<Started>,
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    mut log: ResMut<SessionLog>,
) {
    if started.0 || !matches!(routine.routine.phase(), Phase::Hold | Phase::Sweep) {
        return;
    }
    started.0 = true;
    log.0
        .push(format!("{:.1} s: in contact", sim.0.state().time_s));
}

/// `Update`: record, stop, discard and mark from the device buttons (and the app, which sends the same
/// messages).
fn session_buttons(
    mut actions: MessageReader<DeviceActionMessage>,
    mut rec: ResMut<Recording>,
    sim: Res<Sim>,
    started: Res<Started>,
    operator: Res<OperatorCommand>,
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
                .push("not in contact yet: recording starts once the probe is driven".into());
            continue;
        }
        if operator.mode == sono_control::target::DriveMode::Autonomous {
            log.0.push(
                "the autonomous routine is not recorded: demonstrations are (assist or teleop)"
                    .into(),
            );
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

/// The scenario a live session of `task` with `decider` runs.
pub fn live_scenario(
    task: Task,
    decider: Decider,
    subject: &Subject,
    seed: u64,
) -> Result<Scenario> {
    match decider {
        Decider::Routine => {
            let mut scenario = Scenario::find(routine_scenario(task))?;
            scenario.seed = seed;
            Ok(scenario)
        }
        Decider::ScriptedSonographer | Decider::Operator => demo_scenario(task, subject, seed),
    }
}

/// The live session's app, before it runs (the caller steps it: in real time, or as fast as it can).
pub fn live_app(o: &LiveOptions) -> Result<ScanApp> {
    let scenario = live_scenario(o.task, o.decider, &o.subject, o.seed)?;
    let (operator, device) = match o.decider {
        Decider::Routine => ("routine".to_string(), "autonomous"),
        Decider::ScriptedSonographer => ("scripted-sonographer".to_string(), "scripted"),
        Decider::Operator => (o.operator.clone(), "teleop"),
    };
    let meta = EpisodeMeta {
        task: o.task.as_str().into(),
        subject: o.subject.id.clone(),
        split: o.subject.split.as_str().into(),
        subject_seed: o.subject_seed,
        seed: o.seed,
        operator,
        device: device.into(),
        probe: scenario.probe.clone(),
        controller: scenario.controller.as_str().into(),
        extra: [("scenario".to_string(), scenario.name.clone())].into(),
    };
    let session = RecordingSession::new(&o.out, meta, RecorderConfig::default())?;
    let controller = scenario.controller.as_str().to_string();
    let devices = o.devices.clone();
    let demo = match o.decider {
        Decider::ScriptedSonographer => Some(ActiveDecider::demonstrator(
            scripted_sonographer(o.task, &o.subject, o.seed)?,
            o.subject.id.clone(),
            o.seed,
        )),
        _ => None,
    };
    let (decider, seed) = (o.decider, o.seed);
    ScanApp::with_extras(&scenario, o.subject.clone(), None, move |app: &mut App| {
        // The probe images from the first step: out of contact it shows what a probe in air shows.
        let imager = imager_for(&app.world().resource::<Sim>().0, seed);
        app.add_plugins((ImagingPlugin::default(), RecordPlugin, devices))
            .init_resource::<SessionLog>()
            .init_resource::<Started>()
            .insert_resource(imager)
            .insert_resource(Recording::new(Sink::Session(Box::new(session)), controller))
            .add_systems(Update, session_buttons);
        match decider {
            Decider::Operator => {
                app.add_systems(FixedUpdate, hand_over.in_set(ScanSystems::Deciders));
            }
            Decider::ScriptedSonographer => {
                if let Some(demo) = demo {
                    add_decider(app, demo);
                }
                app.add_systems(
                    FixedUpdate,
                    note_contact
                        .in_set(ScanSystems::Deciders)
                        .after(DecisionSystems::Drive),
                );
            }
            Decider::Routine => {
                app.add_systems(FixedUpdate, note_contact.in_set(ScanSystems::Deciders));
            }
        }
    })
}
