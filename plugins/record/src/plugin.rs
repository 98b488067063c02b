//! The Bevy side of recording: [`RecordPlugin`] writes the episode's samples in the pipeline's
//! `Record` set from the sim, the controllers, the imaging and the operator's command, into a single
//! episode or an operator's [`RecordingSession`]. It records while the probe is driven by a person or a
//! demonstrator (assist or teleop mode).

use std::path::PathBuf;

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use nalgebra::Isometry3;
use sono_control::plugin::{ControlStatus, OperatorCommand, Safety};
use sono_control::safety::SafetyKind;
use sono_control::target::{Action, DriveMode};
use sono_imaging::plugin::{LatestUltrasound, LatestWristCamera};
use sono_sim::ft_sensor::Wrench;
use sono_sim::plugin::{JointTorqueCommand, Sensors, Sim, SimSystems, require};

use crate::messages::{
    ControllerMode, FrameTransform, Image, JointState, LogLevel, LogLine, Pixels, Sample,
};
use crate::session::RecordingSession;
use crate::writer::{EpisodeRecorder, RecorderStatus};

/// Probe pose samples per second (joint states, wrench and operator input go at 1 kHz).
pub const POSE_RATE_HZ: u64 = 100;
/// Decisions (actions) per second, as the policies act.
pub const ACTION_RATE_HZ: u64 = 10;

/// Time of step `n` (ns).
pub fn step_ns(step: u64, dt_s: f64) -> u64 {
    step * (dt_s * 1e9).round() as u64
}

/// Events to mark in the episode (simulated time s, label): a demonstrator or the UI pushes them.
#[derive(Resource, Debug, Default)]
pub struct Marks(pub Vec<(f64, String)>);

/// Adds [`record_samples`] to `Record`. The app inserts a [`Recording`] before `App::finish`.
#[derive(Debug, Default, Clone)]
pub struct RecordPlugin;

/// This crate's systems, for the other crates to order against.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RecordSystems {
    /// `Record`: the episode's samples of this step.
    Samples,
}

impl Plugin for RecordPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<Marks>()
            .configure_sets(
                FixedUpdate,
                RecordSystems::Samples.in_set(SimSystems::Record),
            )
            .add_systems(FixedUpdate, record_samples.in_set(RecordSystems::Samples));
    }

    fn finish(&self, app: &mut App) {
        require::<Recording>(app, "RecordPlugin");
        require::<Sim>(app, "RecordPlugin");
    }
}

/// The episode being written, and what the recorder needs to remember between steps.
#[derive(Resource, Debug)]
pub struct Recording {
    pub sink: Sink,
    /// The file whose first sample (the controller mode) has been written.
    started: Option<PathBuf>,
    frames_written: u64,
    safety_written: usize,
    /// Probe pose at the last decision time (ns) for the next action.
    decision: Option<(u64, Isometry3<f64>)>,
    controller: String,
}

/// Where the samples go: one episode (collection), or the operator's session (teleoperation).
#[derive(Debug)]
pub enum Sink {
    Episode(Option<EpisodeRecorder>),
    Session(Box<RecordingSession>),
}

impl Sink {
    /// The episode being recorded, if any.
    pub fn recorder(&self) -> Option<&EpisodeRecorder> {
        match self {
            Sink::Episode(r) => r.as_ref(),
            Sink::Session(s) => s.recorder(),
        }
    }

    /// How the episode being recorded stands: a failed write (a full disk: the file is readable up
    /// to its last closed chunk) or an early stop (the size ceiling) shows here while the pipeline
    /// runs; `None` when nothing is being recorded.
    pub fn status(&self) -> Option<RecorderStatus> {
        self.recorder().map(EpisodeRecorder::status)
    }
}

impl Recording {
    pub fn new(sink: Sink, controller: String) -> Self {
        Self {
            sink,
            started: None,
            frames_written: 0,
            safety_written: 0,
            decision: None,
            controller,
        }
    }

    pub fn recorder(&self) -> Option<&EpisodeRecorder> {
        self.sink.recorder()
    }

    /// See [`Sink::status`].
    pub fn status(&self) -> Option<RecorderStatus> {
        self.sink.status()
    }
}

/// `Record`: every step the wrench, joint states and the operator's input (stamped with the time the
/// step began, when the input was applied); poses at 100 Hz; images, truth, wrist camera and the
/// kinematic tree with each ultrasound frame; the action each 100 ms; mode changes, safety events and
/// the demonstrator's marks as they happen.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
pub fn record_samples(
    mut rec: ResMut<Recording>,
    sim: Res<Sim>,
    operator: Res<OperatorCommand>,
    sensors: Res<Sensors>,
    torque: Res<JointTorqueCommand>,
    status: Res<ControlStatus>,
    safety: Res<Safety>,
    latest: Option<Res<LatestUltrasound>>,
    wrist: Option<Res<LatestWristCamera>>,
    mut marks: ResMut<Marks>,
) {
    if operator.mode == DriveMode::Autonomous {
        return;
    }
    let world = &sim.0;
    let s = world.state();
    let dt_s = world.config.dt_s;
    // This step began at step - 1: that is when the input acted.
    let t_input = step_ns(s.step - 1, dt_s);
    let t_now = step_ns(s.step, dt_s);
    let Some(path) = rec.recorder().map(|r| r.path().to_path_buf()) else {
        // Not recording: marks have nowhere to go.
        rec.started = None;
        marks.0.clear();
        return;
    };
    let rec = &mut *rec;
    let new_episode = rec.started.as_ref() != Some(&path);
    if new_episode {
        // A new episode: its first sample says how the probe is driven; decisions start afresh.
        rec.started = Some(path);
        rec.decision = None;
        rec.safety_written = safety.log.len();
    }
    // The sink alone, so that the other fields stay free to update below.
    let Some(r) = rec.sink.recorder() else {
        return;
    };
    if new_episode {
        r.record(
            t_input,
            Sample::Mode(ControllerMode {
                controller: rec.controller.clone(),
                mode: operator.mode,
                force_target_n: operator.input.force_target_n,
            }),
        );
    }
    r.record(t_input, Sample::Operator(operator.input));
    r.record(
        t_now,
        Sample::Wrench(sensors.contact_wrench_probe.unwrap_or_default()),
    );
    r.record(
        t_now,
        Sample::Joints(JointState {
            names: (1..=7).map(|j| format!("panda_joint{j}")).collect(),
            position_rad: s.q_rad.iter().copied().collect(),
            velocity_rad_per_s: s.qd_rad_per_s.iter().copied().collect(),
            effort_nm: torque.0.iter().copied().collect(),
        }),
    );
    let steps_per = |hz: u64| ((1.0 / dt_s).round() as u64 / hz).max(1);
    if s.step.is_multiple_of(steps_per(POSE_RATE_HZ)) {
        r.record(t_now, Sample::ProbePose(s.world_from_probe));
    }
    if s.step.is_multiple_of(steps_per(ACTION_RATE_HZ)) {
        // The action that was taken: the increment since the last decision, with the force asked for.
        if let Some((t0, pose0)) = rec.decision {
            let delta = pose0.inverse() * s.world_from_probe;
            r.record(
                t0,
                Sample::Action(Action {
                    probe_delta: delta,
                    desired_wrench_probe: Wrench {
                        force_n: nalgebra::Vector3::new(0.0, 0.0, -status.force_target_n),
                        torque_nm: nalgebra::Vector3::zeros(),
                    },
                }),
            );
        }
        rec.decision = Some((t_now, s.world_from_probe));
    }
    if let Some(latest) = latest
        && latest.frames_rendered > rec.frames_written
        && let Some(f) = &latest.frame
    {
        rec.frames_written = latest.frames_rendered;
        r.record(
            t_now,
            Sample::Ultrasound(Image {
                width: f.width as u32,
                height: f.height as u32,
                pixels: Pixels::Mono8(f.pixels.clone()),
            }),
        );
        r.record(
            t_now,
            Sample::UltrasoundTruth(serde_json::to_value(&f.truth).unwrap_or_default()),
        );
        // The wrist camera's frame of the same instant (absent when imaging runs without it).
        let cam = wrist
            .as_ref()
            .filter(|w| w.frame_index == latest.frames_rendered)
            .and_then(|w| w.frame.clone());
        if let Some(cam) = cam {
            let (w, h) = (cam.width as u32, cam.height as u32);
            r.record(
                t_now,
                Sample::WristColour(Image {
                    width: w,
                    height: h,
                    pixels: Pixels::Rgb8(cam.rgb),
                }),
            );
            r.record(
                t_now,
                Sample::WristDepth(Image {
                    width: w,
                    height: h,
                    pixels: Pixels::Depth32F(cam.depth_m),
                }),
            );
        }
        let mut tf = vec![FrameTransform {
            parent: "world".into(),
            child: "panda_link0".into(),
            parent_from_child: *world.world_from_base(),
        }];
        for (i, pose) in world.rapier_link_poses().iter().enumerate().skip(1) {
            tf.push(FrameTransform {
                parent: "world".into(),
                child: format!("panda_link{i}"),
                parent_from_child: *pose,
            });
        }
        tf.push(FrameTransform {
            parent: "world".into(),
            child: "probe".into(),
            parent_from_child: s.world_from_probe,
        });
        r.record(t_now, Sample::Transforms(tf));
    }
    for e in &safety.log[rec.safety_written..] {
        let level = match e.kind {
            SafetyKind::ForceWarning | SafetyKind::StaleTarget => LogLevel::Warning,
            _ => LogLevel::Error,
        };
        r.record(
            step_ns((e.time_s / dt_s).round() as u64, dt_s),
            Sample::Safety(LogLine {
                level,
                name: "safety".into(),
                message: format!("{:?}: {}", e.kind, e.message),
            }),
        );
    }
    rec.safety_written = safety.log.len();
    for (t, label) in marks.0.drain(..) {
        r.record(
            step_ns((t / dt_s).round() as u64, dt_s),
            Sample::Mark(LogLine {
                level: LogLevel::Info,
                name: "operator".into(),
                message: label,
            }),
        );
        r.flush();
    }
}
