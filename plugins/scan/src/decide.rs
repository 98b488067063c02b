//! The decision plugin: the door through which a [`Policy`] drives the probe.
//!
//! The episode's routine calibrates the F/T sensor, approaches, makes contact and ramps the force, as
//! for a demonstration; at the first hold step the policy takes over ([`EpisodeContext`]). From then on
//! [`DecisionPlugin`] owns the decision clock (10 Hz unless configured): when the actions of the last
//! decision have run, it builds the [`Observation`] from what the robot has (sensors, kinematics, the
//! contact and breathing estimates, the newest ultrasound and wrist frames: never the simulation's
//! truth), asks the policy, and executes the chunk it returns, one action per action period. Each
//! action moves the target ([`ProbeTarget::apply`]): its pose increment in the probe frame of the
//! current target, its force along probe z. That target is what Control tracks and the supervisor
//! checks; the actions taken are kept ([`ActiveDecider::taken`]).
//!
//! The scripted sonographers come through the same door as a [`Demonstrator`]: a hand on the probe in
//! assist mode, acting every controller step on privileged truth ([`Privileged`], which no policy
//! gets).
//!
//! [`run_policy`] runs one policy episode headless and scores it with the task's [`TaskScore`].

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::Result;
use bevy::app::{App, FixedUpdate};
use bevy::ecs::prelude::*;
use serde::Serialize;
use sono_control::force_impedance::{AxisMode, ImpedanceTarget};
use sono_control::plugin::{ActiveRoutine, ContactSense, Controllers, OperatorCommand};
use sono_control::routine::{ControlCommand, Phase};
use sono_control::target::ProbeTarget;
use sono_decide::{
    Action, ContactGuess, Decision, EpisodeContext, Observation, Policy, RgbdImage, Task,
    UltrasoundImage,
};
use sono_imaging::plugin::{ImagingPlugin, LatestUltrasound, LatestWristCamera};
use sono_record::plugin::Marks;
use sono_sim::plugin::{Sensors, Sim};
use sono_sim::subject::Subject;

use crate::demo::{DemoReport, Demonstrator, Privileged, imager_for, start_assist};
use crate::metrics::TaskScore;
use crate::scan::{RunLimits, ScanApp, ScanSystems};
use crate::status::{Ending, RunStatus};
use crate::task::demo_scenario;

/// The decision clock's default period: 10 Hz, as in both papers.
pub const DECISION_PERIOD_S: f64 = sono_control::plugin::DECISION_PERIOD_S;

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
    /// A robot's decision maker: observations in, actions out, on the decision clock.
    Policy(Box<dyn Policy>),
    /// A scripted hand in assist mode on privileged truth, every step.
    Demonstrator(Box<dyn Demonstrator>),
}

/// The active decision maker, its clock and the target it moves.
#[derive(Resource)]
pub struct ActiveDecider {
    occupant: Occupant,
    task: Task,
    subject: String,
    seed: u64,
    decision_period_s: f64,
    stage: Stage,
    target: Option<ProbeTarget>,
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
    /// The task's score over the frames since the hand-over.
    pub score: TaskScore,
    frames_seen: u64,
    ultrasound: Option<Arc<UltrasoundImage>>,
    wrist: Option<Arc<RgbdImage>>,
}

impl ActiveDecider {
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
            task,
            subject,
            seed,
            decision_period_s,
        )
    }

    /// A scripted demonstrator for an episode on `subject` with episode `seed`.
    pub fn demonstrator(demonstrator: Box<dyn Demonstrator>, subject: String, seed: u64) -> Self {
        let task = demonstrator.task();
        let d = Occupant::Demonstrator(demonstrator);
        Self::new(d, task, subject, seed, DECISION_PERIOD_S)
    }

    fn new(
        occupant: Occupant,
        task: Task,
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
            queue: VecDeque::new(),
            action_period_s: decision_period_s,
            next_action_s: f64::NEG_INFINITY,
            started_s: None,
            started_step: None,
            decisions: 0,
            taken: Vec::new(),
            score: TaskScore::new(task),
            frames_seen: 0,
            ultrasound: None,
            wrist: None,
        }
    }

    pub fn name(&self) -> &str {
        match &self.occupant {
            Occupant::Policy(p) => p.name(),
            Occupant::Demonstrator(d) => d.name(),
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
            Occupant::Policy(_) => None,
        }
    }

    /// The target the policy's actions have moved to so far.
    pub fn target(&self) -> Option<&ProbeTarget> {
        self.target.as_ref()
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

/// What the robot has this step, as the policy sees it. The newest frames are shared between
/// observations (converted once per frame).
fn observe(
    sensors: &Sensors,
    sense: &ContactSense,
    ultrasound: Option<Arc<UltrasoundImage>>,
    wrist: Option<Arc<RgbdImage>>,
) -> Observation {
    Observation {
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
        ultrasound,
        wrist,
    }
}

/// `Decide` (after the routine): hand over at the first hold step, then run the decision maker: a
/// policy on its clock, writing the target Control tracks; a demonstrator every step, writing the
/// hand's input.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn drive_decider(
    mut commands: Commands,
    mut active: ResMut<ActiveDecider>,
    mut routine: ResMut<ActiveRoutine>,
    mut operator: ResMut<OperatorCommand>,
    mut marks: ResMut<Marks>,
    sim: Res<Sim>,
    sensors: Res<Sensors>,
    controllers: Res<Controllers>,
    sense: Res<ContactSense>,
    latest: Res<LatestUltrasound>,
    wrist: Res<LatestWristCamera>,
) {
    let a = &mut *active;
    if matches!(a.stage, Stage::Finished { .. }) {
        return;
    }
    let s = sim.0.state();
    let now = s.time_s;
    if a.stage == Stage::Waiting {
        if routine.routine.phase() != Phase::Hold {
            return;
        }
        a.stage = Stage::Driving;
        a.started_s = Some(now);
        a.started_step = Some(s.step);
        match &mut a.occupant {
            Occupant::Policy(policy) => {
                let target = ProbeTarget {
                    world_from_probe: *routine.routine.hold_pose(),
                    pressing_force_n: routine.routine.force_target_n(),
                    stamp_s: now,
                };
                routine.paused = true;
                a.target = Some(target);
                policy.reset(&EpisodeContext {
                    task: a.task,
                    subject: a.subject.clone(),
                    seed: a.seed,
                    start_s: now,
                    dt_s: controllers.dt_s,
                    decision_period_s: a.decision_period_s,
                    world_from_probe: target.world_from_probe,
                    pressing_force_n: target.pressing_force_n,
                });
            }
            Occupant::Demonstrator(_) => start_assist(&mut operator),
        }
        commands.insert_resource(imager_for(&sim.0, a.seed));
    }
    // A new frame: its truth feeds the score (and a demonstrator); a policy gets the image only.
    let new_frame = (latest.frames_rendered > a.frames_seen)
        .then_some(latest.frame.as_ref())
        .flatten();
    if let Some(frame) = new_frame {
        a.frames_seen = latest.frames_rendered;
        a.score.push(&frame.truth, frame.width, latest.time_s);
    }
    match &mut a.occupant {
        Occupant::Demonstrator(d) => {
            let truth = Privileged {
                time_s: now,
                world_from_probe: s.world_from_probe,
                new_frame: new_frame.map(|f| (latest.time_s, &f.truth, f.width)),
            };
            operator.input = d.act(&truth, sim.0.config.dt_s);
            marks.0.extend(d.take_marks());
            if let Some((success, reason)) = d.finished() {
                a.stage = Stage::Finished {
                    success,
                    reason,
                    at_s: now,
                };
            }
        }
        Occupant::Policy(policy) => {
            if let Some(frame) = new_frame {
                a.ultrasound = Some(Arc::new(UltrasoundImage {
                    time_s: latest.time_s,
                    index: latest.frames_rendered,
                    width: frame.width,
                    height: frame.height,
                    pixels: frame.pixels.clone(),
                }));
                a.wrist = wrist
                    .frame
                    .as_ref()
                    .filter(|_| wrist.frame_index == latest.frames_rendered)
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
            let Some(mut target) = a.target else { return };
            if now + 1e-9 >= a.next_action_s {
                if a.queue.is_empty() {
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
                a.taken.push((now, action));
                a.next_action_s = now + a.action_period_s;
            }
            let f = target.pressing_force_n;
            routine.command = Some(ControlCommand::Cartesian(ImpedanceTarget {
                world_from_probe: target.world_from_probe,
                z_mode: if f > 0.0 {
                    AxisMode::Force {
                        pressing_force_n: f,
                    }
                } else {
                    AxisMode::Position
                },
            }));
            routine.command_stamp_s = target.stamp_s;
        }
    }
}

/// Adds the decision door to a scan: the decision maker in `active` drives the probe from the
/// hand-over on, with imaging from then.
pub fn add_decider(app: &mut App, active: ActiveDecider) {
    if !app.is_plugin_added::<ImagingPlugin>() {
        app.add_plugins(ImagingPlugin::default());
    }
    app.init_resource::<Marks>()
        .insert_resource(active)
        .configure_sets(
            FixedUpdate,
            DecisionSystems::Drive.in_set(ScanSystems::Deciders),
        )
        .add_systems(FixedUpdate, drive_decider.in_set(DecisionSystems::Drive));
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
    /// Why the policy finished, if it did.
    pub finished: Option<String>,
    pub score: TaskScore,
    pub decisions: u64,
    pub actions: usize,
    /// From the hand-over to the end (s).
    pub driven_s: f64,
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
    let scenario = demo_scenario(task, &subject, seed)?;
    let active = ActiveDecider::policy(policy, task, subject.id.clone(), seed, DECISION_PERIOD_S);
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app| add_decider(app, active))?;
    let limits = RunLimits {
        max_sim_s: Some(scan.expected_duration_s() + max_driven_s + 10.0),
        ..RunLimits::default()
    };
    scan.run_until(
        &limits,
        |scan| {
            let a = scan.app.world().resource::<ActiveDecider>();
            let now = scan.sim().state().time_s;
            if a.finished().is_some() {
                return Some(Ending::Completed);
            }
            let over = a.started_s.is_some_and(|t0| now - t0 >= max_driven_s);
            over.then(|| Ending::GaveUp {
                reason: format!("not finished after {max_driven_s:.0} s"),
            })
        },
        |_| {},
    )?;
    let status = scan.run_status();
    let now = scan.sim().state().time_s;
    let a = scan.app.world().resource::<ActiveDecider>();
    let subject = &scan.sim().subject;
    Ok(PolicyOutcome {
        policy: a.name().to_string(),
        task,
        subject: subject.id.clone(),
        split: subject.split.as_str().into(),
        seed,
        status,
        finished: a.finished().map(|(_, why, _)| why.to_string()),
        score: a.score.clone(),
        decisions: a.decisions,
        actions: a.taken.len(),
        driven_s: a.started_s.map_or(0.0, |t0| now - t0),
    })
}
