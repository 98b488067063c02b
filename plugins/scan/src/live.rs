//! A live session: one task, one subject, one decision maker, with imaging from the first step, the
//! devices, and an operator's recording session (record, stop, discard, mark from device buttons or the
//! app's controls). `headless teleop` runs one with the operator deciding; the app runs every kind.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Result, bail};
use bevy::app::{App, FixedUpdate, Update};
use bevy::ecs::message::MessageReader;
use bevy::ecs::prelude::*;
use serde::Serialize;
use sono_control::plugin::{ActiveRoutine, OperatorCommand};
use sono_control::routine::Phase;
use sono_control::target::DriveMode;
use sono_imaging::plugin::ImagingPlugin;
use sono_record::prelude::*;
use sono_record::session::{RecordingSession, SessionAction, SessionEvent};
use sono_sim::plugin::Sim;
use sono_sim::subject::Subject;
use sono_teleop::mapping::DeviceAction;
use sono_teleop::plugin::{DeviceActionMessage, Teleop, TeleopPlugin};

use sono_record::plugin::{RecordPlugin, Recording, Sink};

use crate::decide::{ActiveDecider, DECISION_PERIOD_S, DecisionSystems, set_decider};
use crate::demo::{imager_for, scripted_sonographer};
use crate::liver_protocol::{ControlSwitches, prepare_protocol};
use crate::policies::PolicyRegistry;
use crate::scan::{ScanApp, ScanSystems};
use crate::scenario::Scenario;
use crate::task::{Task, demo_scenario, routine_scenario};

/// Who drives the probe.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decider {
    /// The task's autonomous routine: approach, contact, sweep and hold under the hybrid controller.
    Routine,
    /// The scripted sonographer (privileged truth, human-like delay and tremor) in assist mode.
    ScriptedSonographer,
    /// A person with the devices (gamepad, keyboard, SpaceMouse, haptic bridge), assist or teleop mode.
    Operator,
    /// The learned liver protocol ([`crate::liver_protocol`]): the scan region planned from the
    /// overhead camera, the eight planes' SAC policies and the plane classifier, under the hybrid
    /// force-position controller; it takes over from the contact routine at plane 1's start.
    LiverProtocol,
    /// A policy of the [`PolicyRegistry`], by name: it takes over from the routine in contact.
    Policy(String),
}

impl Decider {
    /// Every decision maker a session can run: the routine, the scripted sonographer, the operator,
    /// the liver protocol, then each policy of the built-in registry.
    pub fn all() -> Vec<Decider> {
        let mut out = vec![
            Decider::Routine,
            Decider::ScriptedSonographer,
            Decider::Operator,
            Decider::LiverProtocol,
        ];
        let registry = PolicyRegistry::builtin();
        out.extend(
            registry
                .names()
                .into_iter()
                .map(|n| Decider::Policy(n.to_string())),
        );
        out
    }

    pub fn as_str(&self) -> &str {
        match self {
            Decider::Routine => "routine",
            Decider::ScriptedSonographer => "scripted",
            Decider::Operator => "operator",
            Decider::LiverProtocol => "liver_protocol",
            Decider::Policy(name) => name,
        }
    }

    pub fn label(&self) -> String {
        match self {
            Decider::Routine => "autonomous routine".into(),
            Decider::ScriptedSonographer => "scripted sonographer".into(),
            Decider::Operator => "operator (devices)".into(),
            Decider::LiverProtocol => "learned liver protocol".into(),
            Decider::Policy(name) => format!("policy `{name}`"),
        }
    }

    /// Why it cannot run here, without loading anything: the shipped weights (or manifests) it needs
    /// that are missing, by path.
    pub fn missing_weights(&self) -> Option<String> {
        match self {
            Decider::Policy(name) => crate::policies::missing_weights(name),
            Decider::LiverProtocol => {
                let mut models: Vec<String> =
                    (1..=8).map(sono_policies::sac::plane_model).collect();
                models.extend(
                    [
                        sono_policies::liver::LIVER_MODEL,
                        sono_policies::body::BODY_MODEL,
                    ]
                    .map(String::from),
                );
                crate::policies::missing_models(&models)
            }
            Decider::Routine | Decider::ScriptedSonographer | Decider::Operator => None,
        }
    }

    /// Whether the recorder records it: demonstrations (assist or teleop mode) and policy episodes
    /// (with the decisions taken); the routine alone is not recorded.
    pub fn records(&self) -> bool {
        *self != Decider::Routine
    }
}

impl std::str::FromStr for Decider {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        Decider::all()
            .into_iter()
            .find(|d| d.as_str() == s)
            .ok_or_else(|| {
                let known: Vec<String> = Decider::all()
                    .iter()
                    .map(|d| d.as_str().to_string())
                    .collect();
                anyhow::anyhow!("unknown decision maker `{s}` (known: {})", known.join(", "))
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

/// `Decide` (operator), after the door: once it has handed over (assist mode, at the first hold step),
/// the devices drive.
fn enable_devices(
    mut started: ResMut<Started>,
    sim: Res<Sim>,
    active: Res<ActiveDecider>,
    mut teleop: ResMut<Teleop>,
    mut log: ResMut<SessionLog>,
) {
    if started.0 || !active.handed_over() {
        return;
    }
    started.0 = true;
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
    active: Res<ActiveDecider>,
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
        if !active.handed_over() {
            log.0.push(
                "the autonomous routine is not recorded: demonstrations and policy episodes are"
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

/// An operator takes the probe from the policy that drives (`take`: assist mode, the devices enabled
/// at the policy's force) or hands it back (the devices off; the policy continues from where the
/// probe is). Returns the session's log line, or why it cannot.
pub fn take_over(world: &mut World, take: bool) -> Result<String, String> {
    let t = world.resource::<Sim>().0.state().time_s;
    let active = world.resource::<ActiveDecider>();
    if !active.is_policy() {
        return Err("only a policy's scan can be taken over".into());
    }
    if !active.handed_over() {
        return Err("the routine is still making contact: take over once the policy drives".into());
    }
    // The request shows at once in the operator's mode (the door acts on it at the next step).
    let operator_has_probe = world.resource::<OperatorCommand>().mode != DriveMode::Autonomous;
    if operator_has_probe == take {
        return Err(if take {
            "the operator has the probe already".into()
        } else {
            "the policy has the probe already".into()
        });
    }
    let force_n = world
        .resource::<ActiveDecider>()
        .target()
        .map(|t| t.pressing_force_n);
    if let Some(mut teleop) = world.get_resource_mut::<Teleop>() {
        teleop.enabled = take;
        if take {
            teleop.mode = DriveMode::Assist;
            if let Some(f) = force_n {
                teleop.force_target_n = f;
            }
        }
    }
    let mut operator = world.resource_mut::<OperatorCommand>();
    if take {
        operator.mode = DriveMode::Assist;
        operator.input.force_target_n = force_n.unwrap_or(operator.input.force_target_n);
    } else {
        *operator = OperatorCommand::default();
    }
    let line = if take {
        format!("{t:.1} s: the operator takes the probe (assist mode)")
    } else {
        format!("{t:.1} s: handed back to the policy")
    };
    if let Some(mut log) = world.get_resource_mut::<SessionLog>() {
        log.0.push(line.clone());
    }
    Ok(line)
}

/// The scenario a live session runs and the decision maker behind its door.
fn session_decider(o: &LiveOptions) -> Result<(Scenario, ActiveDecider)> {
    let subject = || o.subject.id.clone();
    Ok(match &o.decider {
        Decider::Routine => {
            let mut scenario = Scenario::find(routine_scenario(o.task))?;
            scenario.seed = o.seed;
            (scenario, ActiveDecider::routine())
        }
        Decider::ScriptedSonographer => (
            demo_scenario(o.task, &o.subject, o.seed)?,
            ActiveDecider::demonstrator(
                scripted_sonographer(o.task, &o.subject, o.seed)?,
                subject(),
                o.seed,
            ),
        ),
        Decider::Operator => (
            demo_scenario(o.task, &o.subject, o.seed)?,
            ActiveDecider::operator(o.task, subject(), o.seed),
        ),
        Decider::Policy(name) => {
            // Real time: the policy must not stall the loop (the app).
            let mut policy = PolicyRegistry::builtin().make(name, o.task)?;
            policy.decide_off_loop();
            (
                demo_scenario(o.task, &o.subject, o.seed)?,
                ActiveDecider::policy(policy, o.task, subject(), o.seed, DECISION_PERIOD_S),
            )
        }
        Decider::LiverProtocol => {
            if o.task != Task::Liver {
                bail!(
                    "the learned liver protocol scans the liver only, not the task `{}`",
                    o.task.as_str()
                );
            }
            let detector = sono_policies::body::BodyDetector::shipped()?;
            let perception = Arc::new(sono_policies::liver::LiverPerception::shipped()?);
            let setup = prepare_protocol(
                &o.subject,
                o.seed,
                &detector,
                perception,
                ControlSwitches::default(),
            )?;
            let active = ActiveDecider::policy(
                Box::new(setup.protocol),
                o.task,
                subject(),
                o.seed,
                DECISION_PERIOD_S,
            );
            (setup.scenario, active)
        }
    })
}

/// The live session's app, before it runs (the caller steps it: in real time, or as fast as it can).
pub fn live_app(o: &LiveOptions) -> Result<ScanApp> {
    let (scenario, active) = session_decider(o)?;
    let (operator, device) = match &o.decider {
        Decider::Routine => ("routine".to_string(), "autonomous"),
        Decider::ScriptedSonographer => ("scripted-sonographer".to_string(), "scripted"),
        Decider::Operator => (o.operator.clone(), "teleop"),
        Decider::Policy(name) => (name.clone(), "policy"),
        Decider::LiverProtocol => ("liver_protocol".to_string(), "policy"),
    };
    let meta = crate::collect::episode_meta(
        o.task,
        &o.subject,
        o.subject_seed,
        o.seed,
        (&operator, device),
        &scenario,
    );
    let session = RecordingSession::new(&o.out, meta, RecorderConfig::default())?;
    let controller = scenario.controller.as_str().to_string();
    let devices = o.devices.clone();
    let (decider, seed) = (o.decider.clone(), o.seed);
    ScanApp::with_extras(&scenario, o.subject.clone(), None, move |app: &mut App| {
        // The probe images from the first step: out of contact it shows what a probe in air shows.
        let imager = imager_for(&app.world().resource::<Sim>().0, seed);
        app.add_plugins((ImagingPlugin::default(), RecordPlugin, devices))
            .init_resource::<SessionLog>()
            .init_resource::<Started>()
            .insert_resource(imager)
            .insert_resource(Recording::new(Sink::Session(Box::new(session)), controller))
            .add_systems(Update, session_buttons);
        set_decider(app, active);
        let after_door = ScanSystems::Deciders;
        match decider {
            Decider::Operator => {
                app.add_systems(
                    FixedUpdate,
                    enable_devices
                        .in_set(after_door)
                        .after(DecisionSystems::Drive),
                );
            }
            Decider::ScriptedSonographer
            | Decider::Routine
            | Decider::Policy(_)
            | Decider::LiverProtocol => {
                app.add_systems(
                    FixedUpdate,
                    note_contact
                        .in_set(after_door)
                        .after(DecisionSystems::Drive),
                );
            }
        }
    })
}
