//! The decision door: the one place where a decision maker drives the probe, and the only writer of
//! the target Control tracks ([`TargetCommand`]).
//!
//! Every scan has it ([`ScanApp`] adds [`DecisionPlugin`]); who stands behind it is the
//! [`ActiveDecider`]:
//! - **the routine** alone (the default): the scripted contact routine steps at 1 kHz and proposes a
//!   command every step ([`ActiveRoutine::proposal`]); the door sends it on its decision clock:
//!   Cartesian targets once per decision period (10 Hz unless configured) or when the axis mode
//!   changes (contact made), joint targets (the F/T calibration) every step.
//! - **a [`Policy`]**: the routine calibrates, approaches, makes contact and ramps the force, as for a
//!   demonstration; at the first hold step the policy takes over ([`EpisodeContext`]). When the actions
//!   of its last decision have run, the door builds the [`Observation`] from what the robot has
//!   (sensors, kinematics, the contact and breathing estimates, the newest ultrasound and wrist frames:
//!   never the simulation's truth), asks the policy, and executes the chunk it returns, one action per
//!   action period. Each action moves the target ([`ProbeTarget::apply`]): its pose increment in the
//!   probe frame of the current target, its force along probe z. The actions taken are kept
//!   ([`ActiveDecider::taken`]) and published for the recorder ([`DecisionTaken`]).
//! - **a [`Demonstrator`]** (the scripted sonographers, the replay of a recording): a hand on the probe
//!   in assist mode from the hand-over, acting every controller step on privileged truth
//!   ([`Privileged`], which no policy gets); the routine's hold target passes the clock meanwhile.
//! - **the operator** with the devices (`sono_teleop`): assist mode from the hand-over; in teleop mode
//!   the door moves the target by the device's twist ([`follow_twist`]) and pauses the routine. An
//!   operator can also take the probe from a policy at any moment (the devices' mode leaves
//!   autonomous, [`crate::live::take_over`]) and hand it back; the policy then continues from where
//!   the probe was left ([`Policy::resume`]).
//!
//! [`run_policy`] runs one policy episode headless and scores it with the task's [`TaskScore`].

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::Result;
use bevy::app::{App, FixedUpdate};
use bevy::ecs::prelude::*;
use serde::Serialize;
use sono_control::force_impedance::{AxisMode, ImpedanceTarget};
use sono_control::plugin::{
    ActiveRoutine, ContactSense, ControlSystems, Controllers, DecisionTaken, OperatorCommand,
    Safety, TargetCommand,
};
use sono_control::routine::{ControlCommand, Phase};
use sono_control::safety::SafetyState;
use sono_control::target::{DriveMode, OperatorInput, ProbeTarget, follow_twist};
pub use sono_decide::DECISION_PERIOD_S;
use sono_decide::{
    Action, ContactGuess, Decision, EpisodeContext, Explanation, Observation, PlannedPath, Policy,
    RgbdImage, Sensed, Task, UltrasoundImage,
};
use sono_imaging::plugin::{
    FrameDelivery, FrameRequest, FrameSchedule, FramesInFlight, ImagingPlugin, LatestUltrasound,
    LatestWristCamera, Settle, UltrasoundImager, WristImaging, settle_frames,
};
use sono_record::plugin::{Marks, RecordPlugin, Recording, Sink};
use sono_record::prelude::EpisodeRecorder;
use sono_sim::plugin::{Sensors, Sim};
use sono_sim::subject::Subject;

use crate::album::FrameAlbum;
use crate::demo::{DemoReport, Demonstrator, Privileged, imager_for, start_assist};
use crate::metrics::TaskScore;
use crate::scan::{RunLimits, ScanApp, ScanSystems};
use crate::scenario::Scenario;
use crate::status::{Ending, RunStatus};
use crate::task::demo_scenario;

/// Where an episode of the door stands.
#[derive(Debug, Clone, PartialEq)]
enum Stage {
    /// The routine is still making contact.
    Waiting,
    /// The decision maker drives the probe.
    Driving,
    /// The decision maker ended the scan: whether it reached its goal, why, and when (s).
    Finished {
        success: bool,
        reason: String,
        at_s: f64,
    },
}

/// Who is behind the door.
enum Occupant {
    /// The scripted routine for the whole scan: no hand-over.
    Routine,
    /// A robot's decision maker: observations in, actions out, on the decision clock.
    Policy(Box<dyn Policy>),
    /// A scripted hand in assist mode on privileged truth, every step.
    Demonstrator(Box<dyn Demonstrator>),
    /// A person with the devices, from the hand-over: assist mode, or teleop mode's twist.
    Operator,
}

/// The active decision maker, its clock and the target it moves.
#[derive(Resource)]
pub struct ActiveDecider {
    occupant: Occupant,
    /// The task being scanned (`None`: the routine alone, which scores nothing).
    task: Option<Task>,
    subject: String,
    seed: u64,
    decision_period_s: f64,
    stage: Stage,
    target: Option<ProbeTarget>,
    /// Teleop mode: the target the operator's twist moves (from the probe pose when the mode began).
    twist_target: Option<nalgebra::Isometry3<f64>>,
    /// An operator has taken the probe from the policy (assist or teleop mode) and not yet handed
    /// it back.
    operator_has_probe: bool,
    /// Set once the safety supervisor has taken the arm from a policy: when (simulated s), and why
    /// the policy is no longer asked.
    safety_took_arm: Option<(f64, String)>,
    queue: VecDeque<Action>,
    action_period_s: f64,
    next_action_s: f64,
    /// Simulated time and step of the hand-over.
    pub started_s: Option<f64>,
    pub started_step: Option<u64>,
    /// Decisions asked for so far.
    pub decisions: u64,
    /// Every action executed, with the time it began (s).
    pub taken: Vec<(f64, Action)>,
    /// The task's score over the frames since the hand-over (`None` for the routine alone).
    pub score: Option<TaskScore>,
    /// The frames since the hand-over by position along the neck, when asked for
    /// ([`ActiveDecider::keeping_frames`]; the evaluation's comparison with the expert).
    pub album: Option<FrameAlbum>,
    frames_seen: u64,
    /// Frames formed in the step they are due even for a policy ([`ActiveDecider::immediate_frames`]).
    immediate_frames: bool,
    /// Frames formed only for the decisions ([`ActiveDecider::frames_for_decisions_only`]).
    frames_for_decisions_only: bool,
    /// No wrist-camera frames ([`ActiveDecider::without_wrist_camera`]).
    without_wrist_camera: bool,
    ultrasound: Option<Arc<UltrasoundImage>>,
    wrist: Option<Arc<RgbdImage>>,
}

impl ActiveDecider {
    /// The routine drives the whole scan (every scan's default).
    pub fn routine() -> Self {
        Self::new(Occupant::Routine, None, String::new(), 0, DECISION_PERIOD_S)
    }

    /// The operator's devices take over at the first hold step, in assist mode.
    pub fn operator(task: Task, subject: String, seed: u64) -> Self {
        Self::new(
            Occupant::Operator,
            Some(task),
            subject,
            seed,
            DECISION_PERIOD_S,
        )
    }

    /// `policy` for an episode of `task` on `subject` with episode `seed`, deciding every
    /// `decision_period_s` unless a decision says otherwise.
    pub fn policy(
        policy: Box<dyn Policy>,
        task: Task,
        subject: String,
        seed: u64,
        decision_period_s: f64,
    ) -> Self {
        Self::new(
            Occupant::Policy(policy),
            Some(task),
            subject,
            seed,
            decision_period_s,
        )
    }

    /// A scripted demonstrator for an episode on `subject` with episode `seed`.
    pub fn demonstrator(demonstrator: Box<dyn Demonstrator>, subject: String, seed: u64) -> Self {
        let task = demonstrator.task();
        let d = Occupant::Demonstrator(demonstrator);
        Self::new(d, Some(task), subject, seed, DECISION_PERIOD_S)
    }

    fn new(
        occupant: Occupant,
        task: Option<Task>,
        subject: String,
        seed: u64,
        decision_period_s: f64,
    ) -> Self {
        Self {
            occupant,
            task,
            subject,
            seed,
            decision_period_s,
            stage: Stage::Waiting,
            target: None,
            twist_target: None,
            operator_has_probe: false,
            safety_took_arm: None,
            queue: VecDeque::new(),
            action_period_s: decision_period_s,
            next_action_s: f64::NEG_INFINITY,
            started_s: None,
            started_step: None,
            decisions: 0,
            taken: Vec::new(),
            score: task.map(TaskScore::new),
            album: None,
            frames_seen: 0,
            immediate_frames: false,
            frames_for_decisions_only: false,
            without_wrist_camera: false,
            ultrasound: None,
            wrist: None,
        }
    }

    /// Whether this decision maker's frames may wait to be published until it decides (pipelined
    /// delivery): a policy driving on its own, which looks at frames only then. Anyone who reacts to
    /// every frame (a demonstrator, an operator who took the probe) gets them at once.
    fn may_wait_for_frames(&self, mode: DriveMode) -> bool {
        matches!(self.occupant, Occupant::Policy(_))
            && self.stage == Stage::Driving
            && mode == DriveMode::Autonomous
    }

    /// The newest published frame, if it is new and the decision maker is past the hand-over: its
    /// truth to the score and the album, its images (and the wrist camera's of the same instant) to a
    /// policy.
    fn take_frame(&mut self, latest: &LatestUltrasound, wrist: &LatestWristCamera) {
        if self.stage == Stage::Waiting || latest.frames_rendered <= self.frames_seen {
            return;
        }
        let Some(frame) = latest.frame.as_ref() else {
            return;
        };
        let (time_s, index) = (latest.time_s, latest.frames_rendered);
        self.frames_seen = index;
        if let Some(score) = &mut self.score {
            score.push(&frame.truth, frame.width, time_s);
            score.label_frame(index, &frame.truth);
        }
        if let Some(album) = &mut self.album {
            let along_m = latest.world_from_probe.translation.vector.x;
            album.offer(along_m, time_s, frame.width, frame.height, &frame.pixels);
        }
        if matches!(self.occupant, Occupant::Policy(_)) {
            self.ultrasound = Some(Arc::new(UltrasoundImage {
                time_s,
                index,
                width: frame.width,
                height: frame.height,
                pixels: frame.pixels.clone(),
            }));
            self.wrist = (wrist.frame_index == index)
                .then_some(wrist.frame.as_ref())
                .flatten()
                .map(|w| {
                    Arc::new(RgbdImage {
                        time_s: wrist.time_s,
                        width: w.width,
                        height: w.height,
                        rgb: w.rgb.clone(),
                        depth_m: w.depth_m.clone(),
                    })
                });
        }
    }

    /// A policy's frames formed in the step they are due and handed over in the next, as for every
    /// other decision maker, instead of pipelined (the same episode, more wall time: for comparison).
    pub fn immediate_frames(mut self) -> Self {
        self.immediate_frames = true;
        self
    }

    /// A policy's frames formed only where it reads them, one before each decision
    /// ([`FrameSchedule::BeforeDecisions`]): for its training, where nobody watches, records or scores
    /// the frames between (the task's score then counts these frames only).
    pub fn frames_for_decisions_only(mut self) -> Self {
        self.frames_for_decisions_only = true;
        self
    }

    /// No wrist-camera frames (the observations' `wrist` is `None`): for a policy that never reads
    /// them (the liver plane search), where nobody records them.
    pub fn without_wrist_camera(mut self) -> Self {
        self.without_wrist_camera = true;
        self
    }

    /// Keeps the scan's frames in [`ActiveDecider::album`].
    pub fn keeping_frames(mut self) -> Self {
        self.album = Some(FrameAlbum::default());
        self
    }

    pub fn name(&self) -> &str {
        match &self.occupant {
            Occupant::Routine => "routine",
            Occupant::Policy(p) => p.name(),
            Occupant::Demonstrator(d) => d.name(),
            Occupant::Operator => "operator",
        }
    }

    /// Once the decision maker has ended the scan: whether it reached its goal, why, and when (s).
    pub fn finished(&self) -> Option<(bool, &str, f64)> {
        match &self.stage {
            Stage::Finished {
                success,
                reason,
                at_s,
            } => Some((*success, reason, *at_s)),
            _ => None,
        }
    }

    /// A demonstrator's own report (`None` for a policy).
    pub fn demo_report(&self) -> Option<DemoReport> {
        match &self.occupant {
            Occupant::Demonstrator(d) => Some(d.report()),
            _ => None,
        }
    }

    /// The task being scanned (`None`: the routine alone).
    pub fn task(&self) -> Option<Task> {
        self.task
    }

    /// Whether the decision maker has taken over from the routine.
    pub fn handed_over(&self) -> bool {
        self.started_s.is_some()
    }

    /// The target the policy's actions have moved to so far.
    pub fn target(&self) -> Option<&ProbeTarget> {
        self.target.as_ref()
    }

    /// Whether a policy drives (so that an operator can take over from it).
    pub fn is_policy(&self) -> bool {
        matches!(self.occupant, Occupant::Policy(_))
    }

    /// Whether an operator has taken the probe from the policy and not handed it back.
    pub fn operator_has_probe(&self) -> bool {
        self.operator_has_probe
    }

    /// The policy's account of itself for the trainee's overlay (`None` for other decision makers);
    /// once the safety supervisor has the arm, that it is no longer asked.
    pub fn explain(&self) -> Option<Explanation> {
        match &self.occupant {
            Occupant::Policy(p) => p.explain().map(|mut e| {
                if e.finished.is_none() {
                    e.finished = self.safety_took_arm.as_ref().map(|(_, why)| why.clone());
                }
                e
            }),
            _ => None,
        }
    }

    /// Up to `n` other plans the policy could have made from its last observation (see
    /// [`Policy::sample_plans`]; the episode is unchanged).
    pub fn sample_plans(&mut self, n: usize) -> Vec<PlannedPath> {
        match &mut self.occupant {
            Occupant::Policy(p) => p.sample_plans(n),
            _ => Vec::new(),
        }
    }
}

impl std::fmt::Debug for ActiveDecider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActiveDecider")
            .field("decider", &self.name())
            .field("task", &self.task)
            .field("stage", &self.stage)
            .field("decisions", &self.decisions)
            .finish_non_exhaustive()
    }
}

/// What the robot has this step, as the policy sees it: the same constructor the recorder's loader
/// uses ([`Observation::new`]). The newest frames are shared between observations (converted once
/// per frame).
fn observe(
    sensors: &Sensors,
    sense: &ContactSense,
    ultrasound: Option<Arc<UltrasoundImage>>,
    wrist: Option<Arc<RgbdImage>>,
) -> Observation {
    let sensed = Sensed {
        time_s: sensors.time_s,
        q_rad: sensors.q_rad,
        world_from_probe: sensors.world_from_probe,
        ft_raw_sensor: sensors.ft_raw_sensor,
        wrench_probe: sensors.contact_wrench_probe,
        contact: sense.contact_point.map(|c| ContactGuess {
            point_probe: c.point_probe,
            normal_probe: c.normal_probe,
        }),
        inspiration: sense.inspiration_detected,
    };
    Observation::new(sensed, ultrasound, wrist)
}

/// Sends the routine's proposal on the decision clock: a Cartesian target once per period or when its
/// axis mode changes (contact made: the force loop starts at once), a joint target every step.
fn send_on_clock(
    target: &mut TargetCommand,
    proposal: Option<ControlCommand>,
    now_s: f64,
    period_s: f64,
) {
    let Some(cmd) = proposal else { return };
    let due = now_s - target.stamp_s >= period_s - 1e-9;
    let joint = matches!(cmd, ControlCommand::Joint(_));
    let mode_changed = !matches!(
        (target.command, cmd),
        (Some(ControlCommand::Cartesian(a)), ControlCommand::Cartesian(b)) if a.z_mode_kind() == b.z_mode_kind()
    );
    if joint || due || mode_changed {
        target.command = Some(cmd);
        target.stamp_s = now_s;
    }
}

/// A Cartesian target: force control along probe z when `pressing_force_n` is positive.
fn cartesian(world_from_probe: nalgebra::Isometry3<f64>, pressing_force_n: f64) -> ControlCommand {
    ControlCommand::Cartesian(ImpedanceTarget {
        world_from_probe,
        z_mode: if pressing_force_n > 0.0 {
            AxisMode::Force { pressing_force_n }
        } else {
            AxisMode::Position
        },
    })
}

/// What the door reads and writes each step.
#[derive(bevy::ecs::system::SystemParam)]
struct Door<'w> {
    routine: ResMut<'w, ActiveRoutine>,
    /// When the next decision reads a frame (a scan without imaging has none to ask for).
    frame_request: Option<ResMut<'w, FrameRequest>>,
    target: ResMut<'w, TargetCommand>,
    taken: ResMut<'w, DecisionTaken>,
    operator: ResMut<'w, OperatorCommand>,
    marks: ResMut<'w, Marks>,
}

impl Door<'_> {
    /// The routine's proposal of this step, sent on the clock ([`send_on_clock`]).
    fn send_routine(&mut self, now_s: f64, period_s: f64) {
        let proposal = self.routine.proposal;
        send_on_clock(&mut self.target, proposal, now_s, period_s);
    }
}

/// `Decide` (after the routine and the devices): the only writer of [`TargetCommand`]. Sends the
/// routine's proposals on the clock until the hand-over (the first hold step), then runs the
/// decision maker: a policy on its clock, a demonstrator's hand every step, the operator's twist.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn drive_decider(
    mut commands: Commands,
    mut active: ResMut<ActiveDecider>,
    mut door: Door,
    sim: Res<Sim>,
    sensors: Res<Sensors>,
    controllers: Res<Controllers>,
    sense: Res<ContactSense>,
    // A scan without imaging (the routine alone, a replay) has no frames.
    mut latest: Option<ResMut<LatestUltrasound>>,
    mut wrist: Option<ResMut<LatestWristCamera>>,
    mut in_flight: Option<ResMut<FramesInFlight>>,
    // A live session images from the first step; otherwise imaging starts at the hand-over.
    imager: Option<Res<UltrasoundImager>>,
    safety: Option<Res<Safety>>,
) {
    let a = &mut *active;
    let s = sim.0.state();
    let now = s.time_s;
    door.taken.0 = None;
    let hands_over = !matches!(a.occupant, Occupant::Routine)
        && a.stage == Stage::Waiting
        && door.routine.routine.phase() == Phase::Hold
        && match &a.occupant {
            Occupant::Demonstrator(d) => d.ready(now),
            _ => true,
        };
    if hands_over {
        a.stage = Stage::Driving;
        a.started_s = Some(now);
        a.started_step = Some(s.step);
        match (&mut a.occupant, a.task) {
            (Occupant::Policy(policy), Some(task)) => {
                let target = ProbeTarget {
                    world_from_probe: *door.routine.routine.hold_pose(),
                    pressing_force_n: door.routine.routine.force_target_n(),
                    stamp_s: now,
                };
                door.routine.paused = true;
                a.target = Some(target);
                policy.reset(&EpisodeContext {
                    task,
                    subject: a.subject.clone(),
                    seed: a.seed,
                    start_s: now,
                    dt_s: controllers.dt_s,
                    decision_period_s: a.decision_period_s,
                    world_from_probe: target.world_from_probe,
                    pressing_force_n: target.pressing_force_n,
                });
            }
            (Occupant::Demonstrator(_) | Occupant::Operator, _) => {
                // The hand takes the probe holding the routine's force until it says otherwise.
                start_assist(&mut door.operator);
                door.operator.input = OperatorInput {
                    force_target_n: door.routine.routine.force_target_n(),
                    ..OperatorInput::default()
                };
            }
            _ => {}
        }
        if latest.is_some() && imager.is_none() {
            commands.insert_resource(imager_for(&sim.0, a.seed));
        }
    }
    // New frames: their truth feeds the score (and a demonstrator); a policy gets the images only.
    // With pipelined delivery a policy's frames are published as they are formed, and all of them
    // before it decides; everyone else's at once.
    let seen_before = a.frames_seen;
    if let (Some(latest), Some(wrist)) = (latest.as_mut(), wrist.as_mut()) {
        if let Some(in_flight) = in_flight.as_deref_mut().filter(|f| !f.is_empty()) {
            let decides_now = now + 1e-9 >= a.next_action_s && a.queue.is_empty();
            let settle = if a.may_wait_for_frames(door.operator.mode) && !decides_now {
                Settle::Ready
            } else {
                Settle::Before(u64::MAX)
            };
            settle_frames(in_flight, latest, wrist, settle, |latest, wrist| {
                a.take_frame(latest, wrist);
            });
        }
        a.take_frame(latest, wrist);
    }
    let new_frame = latest
        .as_deref()
        .filter(|_| a.frames_seen > seen_before)
        .and_then(|latest| latest.frame.as_ref().map(|f| (latest.time_s, f)));
    if a.stage == Stage::Driving
        && let Some(score) = &mut a.score
    {
        let pressing_force_n = sensors.contact_wrench_probe.map_or(0.0, |w| -w.force_n.z);
        score.push_force(pressing_force_n, sim.0.config.dt_s);
    }
    let period_s = a.decision_period_s;
    if a.stage == Stage::Waiting {
        door.send_routine(sensors.time_s, period_s);
        return;
    }
    match &mut a.occupant {
        Occupant::Routine => {}
        Occupant::Demonstrator(d) => {
            door.send_routine(sensors.time_s, period_s);
            if matches!(a.stage, Stage::Finished { .. }) {
                return;
            }
            let truth = Privileged {
                time_s: now,
                world_from_probe: s.world_from_probe,
                new_frame: new_frame.map(|(t, f)| (t, &f.truth, f.width)),
            };
            door.operator.input = d.act(&truth, sim.0.config.dt_s);
            door.marks.0.extend(d.take_marks());
            if let Some((success, reason)) = d.finished() {
                a.stage = Stage::Finished {
                    success,
                    reason,
                    at_s: now,
                };
            }
        }
        Occupant::Operator => {
            if door.operator.mode == DriveMode::Teleop {
                door.routine.paused = true;
                let target = a.twist_target.get_or_insert(s.world_from_probe);
                follow_twist(
                    target,
                    &door.operator.input,
                    &s.world_from_probe,
                    sim.0.config.dt_s,
                );
                door.target.command = Some(ControlCommand::Cartesian(ImpedanceTarget {
                    world_from_probe: *target,
                    z_mode: AxisMode::Force {
                        pressing_force_n: door.operator.input.force_target_n,
                    },
                }));
                door.target.stamp_s = now;
            } else {
                door.routine.paused = false;
                a.twist_target = None;
                door.send_routine(sensors.time_s, period_s);
            }
        }
        Occupant::Policy(policy) => {
            let Some(mut target) = a.target else { return };
            // An operator may take the probe at any moment (the devices' mode leaves autonomous):
            // the policy is not asked meanwhile, and continues from where the probe was left.
            if door.operator.mode != DriveMode::Autonomous {
                a.operator_has_probe = true;
                let input = &door.operator.input;
                let force_n = if input.force_target_n > 0.0 {
                    input.force_target_n
                } else {
                    target.pressing_force_n
                };
                let world_from_probe = if door.operator.mode == DriveMode::Teleop {
                    let twist = a.twist_target.get_or_insert(s.world_from_probe);
                    follow_twist(twist, input, &s.world_from_probe, sim.0.config.dt_s);
                    *twist
                } else {
                    // Assist: the hand moves the compliant probe; the force loop holds the contact.
                    a.twist_target = None;
                    s.world_from_probe
                };
                door.target.command = Some(cartesian(world_from_probe, force_n));
                door.target.stamp_s = now;
                return;
            }
            if std::mem::take(&mut a.operator_has_probe) {
                target = ProbeTarget {
                    world_from_probe: s.world_from_probe,
                    pressing_force_n: target.pressing_force_n,
                    stamp_s: now,
                };
                a.target = Some(target);
                a.twist_target = None;
                a.queue.clear();
                a.next_action_s = now;
                policy.resume();
            }
            // Once the safety supervisor has the arm (it holds, retracts or stops until it is
            // cleared) the policy is not asked again and its queue is dropped: its moves would pile
            // up behind the hold, and the arm would jump to them when released.
            if let Some(state) = safety
                .as_ref()
                .map(|s| s.supervisor.state())
                .filter(|s| !matches!(s, SafetyState::Normal))
            {
                a.queue.clear();
                a.safety_took_arm.get_or_insert_with(|| {
                    let why = format!(
                        "the safety supervisor {}: the policy is no longer asked",
                        state.name()
                    );
                    (now, why)
                });
            }
            if now + 1e-9 >= a.next_action_s {
                // A finished policy is not asked again: its target is held (and kept fresh).
                let finished =
                    matches!(a.stage, Stage::Finished { .. }) || a.safety_took_arm.is_some();
                if a.queue.is_empty() && !finished {
                    let obs = observe(&sensors, &sense, a.ultrasound.clone(), a.wrist.clone());
                    let Decision {
                        actions,
                        action_period_s,
                    } = policy.act(&obs);
                    a.decisions += 1;
                    a.queue = actions.into();
                    a.action_period_s = action_period_s.unwrap_or(a.decision_period_s);
                    if let Some(reason) = policy.finished() {
                        a.stage = Stage::Finished {
                            success: true,
                            reason,
                            at_s: now,
                        };
                    }
                }
                // An empty decision holds the target for one period.
                let action = a
                    .queue
                    .pop_front()
                    .unwrap_or_else(|| Action::hold(target.pressing_force_n));
                target = target.apply(&action, now);
                a.target = Some(target);
                if !finished {
                    a.taken.push((now, action));
                    door.taken.0 = Some((now, action));
                }
                a.next_action_s = now + a.action_period_s;
                if let Some(request) = door.frame_request.as_mut() {
                    // The policy reads a frame when its queue has run out.
                    request.at_s = a.queue.is_empty().then_some(a.next_action_s);
                }
            }
            door.target.command = Some(cartesian(target.world_from_probe, target.pressing_force_n));
            door.target.stamp_s = target.stamp_s;
        }
    }
}

/// The decision door in every scan: the routine behind it until [`set_decider`] puts another
/// decision maker there.
#[derive(Debug, Default, Clone)]
pub struct DecisionPlugin;

impl bevy::app::Plugin for DecisionPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<Marks>()
            .configure_sets(
                FixedUpdate,
                DecisionSystems::Drive
                    .in_set(ScanSystems::Deciders)
                    .after(ControlSystems::Routine),
            )
            .add_systems(FixedUpdate, drive_decider.in_set(DecisionSystems::Drive));
    }

    fn finish(&self, app: &mut App) {
        sono_sim::plugin::require::<ActiveDecider>(app, "DecisionPlugin");
    }
}

/// Puts `active` behind the scan's decision door; a policy or a demonstrator brings imaging (it
/// starts at the hand-over).
pub fn set_decider(app: &mut App, active: ActiveDecider) {
    let images = matches!(
        active.occupant,
        Occupant::Policy(_) | Occupant::Demonstrator(_)
    );
    if images && !app.is_plugin_added::<ImagingPlugin>() {
        app.add_plugins(ImagingPlugin::default());
    }
    app.insert_resource(active);
}

/// The decision plugin's system, for what must see its decision in the same step.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DecisionSystems {
    /// `Decide`, among the session's deciders: the hand-over and the active decision maker.
    Drive,
}

/// One policy episode's result.
#[derive(Clone, Debug, Serialize)]
pub struct PolicyOutcome {
    pub policy: String,
    pub task: Task,
    pub subject: String,
    pub split: String,
    pub seed: u64,
    /// The run ended without a safety stop, a ceiling or a routine failure, and the policy finished.
    pub status: RunStatus,
    /// Why the policy finished, if it did, and when (simulated s).
    pub finished: Option<String>,
    pub finished_at_s: Option<f64>,
    pub score: TaskScore,
    pub decisions: u64,
    pub actions: usize,
    /// From the hand-over to the end (s).
    pub driven_s: f64,
    /// The frames along the neck, if the decider kept them.
    #[serde(skip)]
    pub album: Option<FrameAlbum>,
}

/// Runs `policy` on `task` for `subject` (episode `seed`): the demo scenario's routine makes contact,
/// the policy drives for at most `max_driven_s` or until it finishes.
pub fn run_policy(
    task: Task,
    subject: Subject,
    seed: u64,
    policy: Box<dyn Policy>,
    max_driven_s: f64,
) -> Result<PolicyOutcome> {
    let active = ActiveDecider::policy(policy, task, subject.id.clone(), seed, DECISION_PERIOD_S);
    run_decider(task, subject, seed, active, max_driven_s)
}

/// Runs `active` (a policy or a demonstrator) on `task` for `subject` (episode `seed`) as
/// [`run_policy`] does; the outcome holds its album if it keeps one.
pub fn run_decider(
    task: Task,
    subject: Subject,
    seed: u64,
    active: ActiveDecider,
    max_driven_s: f64,
) -> Result<PolicyOutcome> {
    Ok(run_decider_recorded(task, subject, seed, active, max_driven_s, None)?.0)
}

/// [`run_decider`], recording the episode to MCAP when given a recorder (`eval --record`): the
/// recorder comes back for the caller to close with its verdict.
pub fn run_decider_recorded(
    task: Task,
    subject: Subject,
    seed: u64,
    active: ActiveDecider,
    max_driven_s: f64,
    recorder: Option<EpisodeRecorder>,
) -> Result<(PolicyOutcome, Option<EpisodeRecorder>)> {
    let scenario = demo_scenario(task, &subject, seed)?;
    run_decider_in(task, scenario, subject, active, max_driven_s, recorder)
}

/// How a headless policy episode ends at `now_s`, if it does: the policy finished; the safety
/// supervisor has had the arm for [`crate::scan::AFTER_SAFETY_STOP_S`] (the policy is no longer asked,
/// so nothing would change until a person cleared it); or the policy drove `max_driven_s` unfinished.
pub fn policy_episode_ending(a: &ActiveDecider, now_s: f64, max_driven_s: f64) -> Option<Ending> {
    if a.finished().is_some() {
        return Some(Ending::Completed);
    }
    if a.safety_took_arm
        .as_ref()
        .is_some_and(|(t, _)| now_s - t >= crate::scan::AFTER_SAFETY_STOP_S)
    {
        return Some(Ending::SafetyStop);
    }
    let over = a.started_s.is_some_and(|t0| now_s - t0 >= max_driven_s);
    over.then(|| Ending::GaveUp {
        reason: format!("not finished after {max_driven_s:.0} s"),
    })
}

/// [`run_decider_recorded`] from `scenario` (its routine makes contact where its landmark says):
/// a liver plane's search starts where the scan region puts that plane's start.
pub fn run_decider_in(
    task: Task,
    scenario: Scenario,
    subject: Subject,
    active: ActiveDecider,
    max_driven_s: f64,
    recorder: Option<EpisodeRecorder>,
) -> Result<(PolicyOutcome, Option<EpisodeRecorder>)> {
    let seed = scenario.seed;
    let recording = recorder.is_some();
    let is_policy = matches!(active.occupant, Occupant::Policy(_));
    // A policy's frames are formed while the simulation steps on, unless every frame is recorded as
    // it comes.
    let pipelined = !recording && !active.immediate_frames && is_policy;
    // Only the frames a policy reads, where nobody records them.
    let for_decisions_only = !recording && active.frames_for_decisions_only && is_policy;
    let no_wrist = !recording && active.without_wrist_camera && is_policy;
    let controller = scenario.controller.as_str().to_string();
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app| {
        if let Some(recorder) = recorder {
            app.add_plugins(RecordPlugin)
                .insert_resource(Recording::new(Sink::Episode(Some(recorder)), controller));
        }
        set_decider(app, active);
        if pipelined {
            app.insert_resource(FrameDelivery::Pipelined);
        }
        if for_decisions_only {
            app.insert_resource(FrameSchedule::BeforeDecisions);
        }
        if no_wrist {
            app.insert_resource(WristImaging(false));
        }
    })?;
    let limits = RunLimits {
        max_sim_s: Some(scan.expected_duration_s() + max_driven_s + 10.0),
        ..RunLimits::default()
    };
    scan.run_until(
        &limits,
        |scan| {
            policy_episode_ending(
                scan.app.world().resource::<ActiveDecider>(),
                scan.sim().state().time_s,
                max_driven_s,
            )
        },
        |_| {},
    )?;
    hand_over_formed_frames(scan.app.world_mut());
    let recorder = if recording {
        match &mut scan.app.world_mut().resource_mut::<Recording>().sink {
            Sink::Episode(r) => r.take(),
            Sink::Session(_) => None,
        }
    } else {
        None
    };
    let status = scan.run_status();
    let now = scan.sim().state().time_s;
    let subject_id = scan.sim().subject.id.clone();
    let split = scan.sim().subject.split.as_str().to_string();
    let mut a = scan.app.world_mut().resource_mut::<ActiveDecider>();
    let outcome = PolicyOutcome {
        policy: a.name().to_string(),
        task,
        subject: subject_id,
        split,
        seed,
        status,
        finished: a.finished().map(|(_, why, _)| why.to_string()),
        finished_at_s: a.finished().map(|(_, _, at_s)| at_s),
        score: a.score.clone().unwrap_or_else(|| TaskScore::new(task)),
        decisions: a.decisions,
        actions: a.taken.len(),
        driven_s: a.started_s.map_or(0.0, |t0| now - t0),
        album: a.album.take(),
    };
    Ok((outcome, recorder))
}

/// At the end of a pipelined episode: the frames formed before its last step go to the decision
/// maker (its score), as immediate delivery hands each over in the step after its instant; a frame of
/// the last step was never seen there either.
fn hand_over_formed_frames(world: &mut World) {
    let Some(mut in_flight) = world.remove_resource::<FramesInFlight>() else {
        return;
    };
    let step = world.resource::<Sim>().0.state().step;
    world.resource_scope(|world, mut latest: Mut<LatestUltrasound>| {
        world.resource_scope(|world, mut wrist: Mut<LatestWristCamera>| {
            let mut active = world.resource_mut::<ActiveDecider>();
            settle_frames(
                &mut in_flight,
                &mut latest,
                &mut wrist,
                Settle::Before(step),
                |latest, wrist| active.take_frame(latest, wrist),
            );
        });
    });
    world.insert_resource(in_flight);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    fn cart(z: f64, force_n: f64) -> ControlCommand {
        cartesian(Isometry3::translation(0.0, 0.0, z), force_n)
    }

    #[test]
    fn the_clock_sends_cartesian_targets_per_period_mode_changes_and_joint_targets_at_once() {
        let mut t = TargetCommand::default();
        let dt = 0.001;
        let mut sent = Vec::new();
        // 0.35 s of a moving position target, then contact (force mode) at 0.35 s.
        for k in 0..500 {
            let now = k as f64 * dt;
            let cmd = if k < 350 {
                cart(0.1 - now * 0.01, 0.0)
            } else {
                cart(0.0965, 1.0)
            };
            send_on_clock(&mut t, Some(cmd), now, DECISION_PERIOD_S);
            if (t.stamp_s - now).abs() < 1e-12 {
                sent.push(k);
            }
        }
        // Every 100 steps, and at once when the force loop starts (step 350, then 100 steps on).
        assert_eq!(sent, vec![0, 100, 200, 300, 350, 450]);
        // Nothing proposed: the last target stays, with its stamp (the watchdog ages it).
        send_on_clock(&mut t, None, 0.6, DECISION_PERIOD_S);
        assert!((t.stamp_s - 0.45).abs() < 1e-12, "{}", t.stamp_s);
        // A joint target (the F/T calibration) goes out every step.
        let q = ControlCommand::Joint(Default::default());
        send_on_clock(&mut t, Some(q), 0.601, DECISION_PERIOD_S);
        send_on_clock(&mut t, Some(q), 0.602, DECISION_PERIOD_S);
        assert!((t.stamp_s - 0.602).abs() < 1e-12, "{}", t.stamp_s);
    }
}
