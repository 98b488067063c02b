//! The Bevy side of recording: [`RecordPlugin`] writes the episode's samples in the pipeline's
//! `Record` set from the sim, the controllers, the imaging, the operator's command and the decision
//! door, into a single episode or an operator's [`RecordingSession`]. The rules are in
//! [`Recording::record_step`], plain Rust that [`record_samples`] feeds from the ECS.
//!
//! **When.** It records while a person or a demonstrator drives the probe (assist or teleop mode), and
//! while a policy does: from the first step the decision door begins one of its actions
//! ([`DecisionTaken`]) to the end of that episode, in autonomous mode too. The routine's own
//! autonomous steps before it (calibration, approach, contact) are not recorded.
//!
//! **The action.** When the door executed an action this step, `/action` holds exactly that action,
//! stamped with the time it began. When a hand drives (no door action in the episode), the action is
//! derived from the motion, as UltraDP labels its demonstrations from the trajectory: every 100 ms, the
//! probe's pose increment since the last such decision (in the probe frame at its start, the
//! simulation's pose) with the force target the controller had, stamped at the decision's start.
//!
//! **The observation.** What a policy is given ([`sono_decide::Observation`]) is recorded so that the
//! training loader ([`crate::loader`]) rebuilds it: what `Sense` read and estimated is stamped with
//! the time it was sensed (the step's start), the images with the time they were formed (the step's
//! end). Rates:
//! - every step (1 kHz): joint states (from `Sensors`, with this step's commanded torque), the raw F/T
//!   reading `/ft_sensor/raw` (the sensor's native rate, like the compensated `/probe/wrench` derived
//!   from it, so that a trainer can filter, window or re-compensate it; 76 bytes of CDR a step, which
//!   zstd hardly shrinks: 1.4 MB, 2.9 %, of an 18 s carotid demonstration's 51 MB, whose images are
//!   most of it), and the compensated wrench once the payload is calibrated (nothing before: no silent
//!   zero);
//! - the kinematic probe pose `/probe/pose_kinematic` and the contact estimate `/probe/contact`
//!   (`null` when there is none) at 100 Hz of sensed time, at the episode's first step and at every
//!   step the door begins an action, so that the latest sample at a decision is the one the policy
//!   saw, a hand's decisions (at 100 ms multiples) falling on the 100 Hz grid (the kinematic pose is
//!   the f64 forward kinematics a policy gets; it differs from the simulation's f32 pose by about
//!   1e-7 m);
//! - breathing detection `/probe/breathing` at the episode's first step and when it changes (a state
//!   that holds for many steps, so the latest sample is exact);
//! - the simulation's probe pose `/probe/pose` at 100 Hz (stamped at the step's end, for replay);
//! - each new ultrasound frame, its truth and the wrist frames taken with it, stamped with the time
//!   they were formed (the frame an episode starts with may predate its first step, as the frame a
//!   policy is handed over with does), and `/tf` with them;
//! - mode changes, safety events and marks as they happen.
//!
//! **How much** ([`Detail`]). All of the above is [`Detail::Full`], what a session keeps. A data set's
//! episode ([`Detail::Dataset`], what `collect` writes) keeps what learning from it and replaying it
//! need, at about a third of the size: the images (with their truth, wrist frames and `/tf`) only
//! where a decision sees them, the joint states and both wrenches on the pose's schedule (100 Hz and
//! every door step), everything else as in full, the 1 kHz operator input included (replay re-drives
//! with it). Its decisions, as the loader rebuilds them, are the full recording's, sample for sample:
//! a frame is kept when an action begins with it the newest (the door's action is written as it
//! begins; a hand's decision begins at the step whose frame it sees, see the action above), and a
//! frame no action begins with is the newest for none.

use std::path::PathBuf;

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use nalgebra::Isometry3;
use sono_control::plugin::{ContactSense, ControlStatus, DecisionTaken, OperatorCommand, Safety};
use sono_control::safety::{SafetyEvent, SafetyKind};
use sono_control::target::{Action, DriveMode, OperatorInput};
use sono_decide::ContactGuess;
use sono_imaging::plugin::{LatestUltrasound, LatestWristCamera};
use sono_sim::ft_sensor::Wrench;
use sono_sim::plugin::{JointTorqueCommand, Sensors, Sim, SimSystems, require};
use sono_sim::robot::model::JointVector;

use crate::messages::{
    ControllerMode, FrameTransform, Image, JointState, LogLevel, LogLine, Pixels, Sample,
};
use crate::png_codec::PngEffort;
use crate::session::RecordingSession;
use crate::writer::{EpisodeRecorder, RecorderStatus};

/// Probe pose and contact estimate samples per second (joint states, wrenches and operator input go
/// at 1 kHz).
pub const POSE_RATE_HZ: u64 = 100;
/// Decisions (actions) per second derived from a hand's motion, as the policies act.
pub const ACTION_RATE_HZ: u64 = 10;

/// Time of step `n` (ns).
pub fn step_ns(step: u64, dt_s: f64) -> u64 {
    step * (dt_s * 1e9).round() as u64
}

/// A time (s) on the step grid (ns): the step nearest to it.
fn grid_ns(t_s: f64, dt_s: f64) -> u64 {
    step_ns((t_s / dt_s).round() as u64, dt_s)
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

/// How much of each step a recording keeps (module doc, "How much").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Detail {
    /// Every sample at its own rate.
    #[default]
    Full,
    /// A data set's episode: the images at the decisions that see them, the joint states and
    /// wrenches at 100 Hz.
    Dataset,
}

impl Detail {
    /// The PNG effort that suits it: a data set is written once and read many times, so its frames
    /// are compressed harder (8 % smaller, 2.3 ms a frame on the recorder's thread instead of 0.14).
    pub fn png_effort(self) -> PngEffort {
        match self {
            Detail::Full => PngEffort::Fast,
            Detail::Dataset => PngEffort::Compact,
        }
    }
}

/// The episode being written, and what the recorder needs to remember between steps.
#[derive(Resource, Debug)]
pub struct Recording {
    pub sink: Sink,
    pub detail: Detail,
    /// [`Detail::Dataset`]: the newest frame not yet written (with the time of the step that formed
    /// it), kept until a decision begins with it or a newer frame replaces it.
    held_frame: Option<(u64, NewFrame)>,
    /// The file whose first sample (the controller mode) has been written.
    started: Option<PathBuf>,
    frames_written: u64,
    safety_written: usize,
    /// Probe pose at the last decision time (ns) for the next motion-derived action.
    decision: Option<(u64, Isometry3<f64>)>,
    /// The decision door has begun an action in the episode being written: its steps are recorded
    /// in autonomous mode too, and its actions are the ones recorded.
    door_drives: bool,
    /// Start (ns) of the last door action written, so that one action is written once.
    door_action_ns: Option<u64>,
    /// The breathing state last written in this episode.
    breathing: Option<Option<bool>>,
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

/// What the recorder reads from one step of the pipeline (after `Step`): plain data, so that the
/// recording rules run, and are tested, without an App.
#[derive(Clone, Copy, Debug)]
pub struct StepInputs<'a> {
    /// The world's step count after this step (the step began at `step - 1`).
    pub step: u64,
    pub dt_s: f64,
    pub mode: DriveMode,
    /// The operator's input this step (a person or a demonstrator).
    pub operator: &'a OperatorInput,
    /// What `Sense` read and estimated at the step's start.
    pub sensors: &'a Sensors,
    pub sense: &'a ContactSense,
    /// The action the decision door began this step, with its start (s) ([`DecisionTaken`]).
    pub decision: Option<(f64, Action)>,
    /// The pressing force the controller aimed at (N).
    pub force_target_n: f64,
    /// This step's commanded joint torques (N m).
    pub torque_nm: &'a JointVector,
    /// The simulation's probe pose at the step's end.
    pub world_from_probe: Isometry3<f64>,
    /// Ultrasound frames formed so far ([`LatestUltrasound::frames_rendered`]).
    pub frames_rendered: u64,
    /// The safety log so far.
    pub safety_log: &'a [SafetyEvent],
}

/// A new ultrasound frame, as it is recorded.
#[derive(Clone, Debug, PartialEq)]
pub struct NewFrame {
    /// When it was formed (s): the step's end, or earlier for the frame an episode starts with.
    pub time_s: f64,
    pub ultrasound: Image,
    /// Its ground truth (JSON of `FrameTruth`).
    pub truth: serde_json::Value,
    /// The wrist camera's colour and depth frames of the same instant, when the camera runs.
    pub wrist: Option<(Image, Image)>,
    /// The kinematic tree now (at the step's end).
    pub transforms: Vec<FrameTransform>,
}

impl Recording {
    pub fn new(sink: Sink, controller: String) -> Self {
        Self {
            sink,
            detail: Detail::Full,
            held_frame: None,
            started: None,
            frames_written: 0,
            safety_written: 0,
            decision: None,
            door_drives: false,
            door_action_ns: None,
            breathing: None,
            controller,
        }
    }

    /// The same, keeping `detail`.
    pub fn with_detail(self, detail: Detail) -> Self {
        Self { detail, ..self }
    }

    pub fn recorder(&self) -> Option<&EpisodeRecorder> {
        self.sink.recorder()
    }

    /// See [`Sink::status`].
    pub fn status(&self) -> Option<RecorderStatus> {
        self.sink.status()
    }

    /// Records one step (see the module doc for what, when and at which times). `frame` makes the
    /// newest ultrasound frame's samples; it is called only when `step.frames_rendered` counts a
    /// frame not yet written and the step is recorded. `marks` are drained into the episode (or
    /// dropped when nothing is being recorded).
    pub fn record_step(
        &mut self,
        step: &StepInputs<'_>,
        frame: impl FnOnce() -> Option<NewFrame>,
        marks: &mut Vec<(f64, String)>,
    ) {
        let dt_s = step.dt_s;
        let path = self.recorder().map(|r| r.path().to_path_buf());
        let same_episode = path.is_some() && self.started == path;
        let door_drives = step.decision.is_some() || (same_episode && self.door_drives);
        if step.mode == DriveMode::Autonomous && !door_drives {
            return;
        }
        let Some(path) = path else {
            // Not recording: marks have nowhere to go.
            self.started = None;
            marks.clear();
            return;
        };
        // What `Sense` read was read when this step began, at step - 1: that is also when the input
        // acted.
        let t_sensed = step_ns(step.step.saturating_sub(1), dt_s);
        let t_now = step_ns(step.step, dt_s);
        let new_episode = !same_episode;
        if new_episode {
            // A new episode: its first sample says how the probe is driven; decisions start afresh.
            self.started = Some(path);
            self.decision = None;
            self.door_action_ns = None;
            self.breathing = None;
            self.held_frame = None;
            self.safety_written = step.safety_log.len();
        }
        self.door_drives = door_drives;
        // The sink alone, so that the other fields stay free to update below.
        let Some(r) = self.sink.recorder() else {
            return;
        };
        if new_episode {
            r.record(
                t_sensed,
                Sample::Mode(ControllerMode {
                    controller: self.controller.clone(),
                    mode: step.mode,
                    force_target_n: step.operator.force_target_n,
                }),
            );
        }
        if step.mode != DriveMode::Autonomous {
            r.record(t_sensed, Sample::Operator(*step.operator));
        }
        // The observation's channels, at the time they were sensed, before an action of the same time.
        let sensors = step.sensors;
        let steps_per = |hz: u64| ((1.0 / dt_s).round() as u64 / hz).max(1);
        let pose_step = step
            .step
            .saturating_sub(1)
            .is_multiple_of(steps_per(POSE_RATE_HZ));
        let pose_due = new_episode || pose_step || step.decision.is_some();
        if self.detail == Detail::Full || pose_due {
            r.record(
                t_sensed,
                Sample::Joints(JointState {
                    names: (1..=7).map(|j| format!("panda_joint{j}")).collect(),
                    position_rad: sensors.q_rad.iter().copied().collect(),
                    velocity_rad_per_s: sensors.qd_rad_per_s.iter().copied().collect(),
                    effort_nm: step.torque_nm.iter().copied().collect(),
                }),
            );
            r.record(t_sensed, Sample::FtRaw(sensors.ft_raw_sensor));
            if let Some(w) = sensors.contact_wrench_probe {
                r.record(t_sensed, Sample::Wrench(w));
            }
        }
        if pose_due {
            r.record(
                t_sensed,
                Sample::ProbePoseKinematic(sensors.world_from_probe),
            );
            r.record(
                t_sensed,
                Sample::Contact(step.sense.contact_point.map(|c| ContactGuess {
                    point_probe: c.point_probe,
                    normal_probe: c.normal_probe,
                })),
            );
        }
        let breathing = step.sense.inspiration_detected;
        if self.breathing != Some(breathing) {
            r.record(t_sensed, Sample::Breathing(breathing));
            self.breathing = Some(breathing);
        }
        if let Some((start_s, action)) = step.decision {
            // The decision taken, verbatim, at its start.
            let t = grid_ns(start_s, dt_s);
            if self.door_action_ns != Some(t) {
                // The frame it begins with, if held back: before it (a frame of the same time is
                // read as seen only if written first) and before this step's new frame replaces it.
                write_held_frame(r, &mut self.held_frame, t, dt_s);
                r.record(t, Sample::Action(action));
                self.door_action_ns = Some(t);
            }
        }
        if step.step.is_multiple_of(steps_per(POSE_RATE_HZ)) {
            r.record(t_now, Sample::ProbePose(step.world_from_probe));
        }
        if !door_drives
            && step.mode != DriveMode::Autonomous
            && step.step.is_multiple_of(steps_per(ACTION_RATE_HZ))
        {
            // A hand drives: the action taken is the increment since the last decision, with the
            // force asked for.
            if let Some((t0, pose0)) = self.decision {
                let delta = pose0.inverse() * step.world_from_probe;
                r.record(
                    t0,
                    Sample::Action(Action {
                        probe_delta: delta,
                        desired_wrench_probe: Wrench {
                            force_n: nalgebra::Vector3::new(0.0, 0.0, -step.force_target_n),
                            torque_nm: nalgebra::Vector3::zeros(),
                        },
                    }),
                );
            }
            self.decision = Some((t_now, step.world_from_probe));
        }
        if step.frames_rendered > self.frames_written
            && let Some(f) = frame()
        {
            self.frames_written = step.frames_rendered;
            match self.detail {
                Detail::Full => write_frame(r, t_now, f, dt_s),
                Detail::Dataset => self.held_frame = Some((t_now, f)),
            }
        }
        // A decision sees the newest frame formed by its start: a hand's begins at this step (its
        // action is written a decision later), and the frame an episode starts with was formed before
        // its first step, so before the door's first action too.
        if let Some(t) = self.door_action_ns.max(self.decision.map(|(t, _)| t)) {
            write_held_frame(r, &mut self.held_frame, t, dt_s);
        }
        for e in &step.safety_log[self.safety_written.min(step.safety_log.len())..] {
            let level = match e.kind {
                SafetyKind::ForceWarning | SafetyKind::StaleTarget => LogLevel::Warning,
                _ => LogLevel::Error,
            };
            r.record(
                grid_ns(e.time_s, dt_s),
                Sample::Safety(LogLine {
                    level,
                    name: "safety".into(),
                    message: format!("{:?}: {}", e.kind, e.message),
                }),
            );
        }
        self.safety_written = step.safety_log.len();
        for (t, label) in marks.drain(..) {
            r.record(
                grid_ns(t, dt_s),
                Sample::Mark(LogLine {
                    level: LogLevel::Info,
                    name: "operator".into(),
                    message: label,
                }),
            );
            r.flush();
        }
    }
}

/// A new frame's samples: the images and truth at the time they were formed, `/tf` at `t_formed_ns`
/// (the end of the step that formed it).
fn write_frame(r: &EpisodeRecorder, t_formed_ns: u64, f: NewFrame, dt_s: f64) {
    let t_frame = grid_ns(f.time_s, dt_s);
    r.record(t_frame, Sample::Ultrasound(f.ultrasound));
    r.record(t_frame, Sample::UltrasoundTruth(f.truth));
    if let Some((colour, depth)) = f.wrist {
        r.record(t_frame, Sample::WristColour(colour));
        r.record(t_frame, Sample::WristDepth(depth));
    }
    r.record(t_formed_ns, Sample::Transforms(f.transforms));
}

/// Writes the held frame if a decision beginning at `t_ns` sees it (formed at or before then).
fn write_held_frame(r: &EpisodeRecorder, held: &mut Option<(u64, NewFrame)>, t_ns: u64, dt_s: f64) {
    if held
        .as_ref()
        .is_some_and(|(_, f)| grid_ns(f.time_s, dt_s) <= t_ns)
        && let Some((t_formed_ns, f)) = held.take()
    {
        write_frame(r, t_formed_ns, f, dt_s);
    }
}

/// `Record`: [`Recording::record_step`] on this step's resources.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
pub fn record_samples(
    mut rec: ResMut<Recording>,
    sim: Res<Sim>,
    operator: Res<OperatorCommand>,
    sensors: Res<Sensors>,
    sense: Res<ContactSense>,
    decision: Res<DecisionTaken>,
    torque: Res<JointTorqueCommand>,
    status: Res<ControlStatus>,
    safety: Res<Safety>,
    latest: Option<Res<LatestUltrasound>>,
    wrist: Option<Res<LatestWristCamera>>,
    mut marks: ResMut<Marks>,
) {
    let world = &sim.0;
    let s = world.state();
    let frames_rendered = latest.as_ref().map_or(0, |l| l.frames_rendered);
    let step = StepInputs {
        step: s.step,
        dt_s: world.config.dt_s,
        mode: operator.mode,
        operator: &operator.input,
        sensors: &sensors,
        sense: &sense,
        decision: decision.0,
        force_target_n: status.force_target_n,
        torque_nm: &torque.0,
        world_from_probe: s.world_from_probe,
        frames_rendered,
        safety_log: &safety.log,
    };
    let frame = || {
        let latest = latest.as_ref()?;
        let f = latest.frame.as_ref()?;
        // The wrist camera's frame of the same instant (absent when imaging runs without it).
        let cam = wrist
            .as_ref()
            .filter(|w| w.frame_index == latest.frames_rendered)
            .and_then(|w| w.frame.as_ref());
        let wrist = cam.map(|cam| {
            let (w, h) = (cam.width as u32, cam.height as u32);
            (
                Image {
                    width: w,
                    height: h,
                    pixels: Pixels::Rgb8(cam.rgb.clone()),
                },
                Image {
                    width: w,
                    height: h,
                    pixels: Pixels::Depth32F(cam.depth_m.clone()),
                },
            )
        });
        let mut transforms = vec![FrameTransform {
            parent: "world".into(),
            child: "panda_link0".into(),
            parent_from_child: *world.world_from_base(),
        }];
        for (i, pose) in world.rapier_link_poses().iter().enumerate().skip(1) {
            transforms.push(FrameTransform {
                parent: "world".into(),
                child: format!("panda_link{i}"),
                parent_from_child: *pose,
            });
        }
        transforms.push(FrameTransform {
            parent: "world".into(),
            child: "probe".into(),
            parent_from_child: s.world_from_probe,
        });
        Some(NewFrame {
            time_s: latest.time_s,
            ultrasound: Image {
                width: f.width as u32,
                height: f.height as u32,
                pixels: Pixels::Mono8(f.pixels.clone()),
            },
            truth: serde_json::to_value(&f.truth).unwrap_or_default(),
            wrist,
            transforms,
        })
    };
    rec.record_step(&step, frame, &mut marks.0);
}
