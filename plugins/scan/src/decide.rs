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
//! checks; the actions taken are kept ([`ActivePolicy::taken`]).
//!
//! [`run_policy`] runs one such episode headless and scores it with the task's [`TaskScore`].

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::Result;
use bevy::app::{App, FixedUpdate};
use bevy::ecs::prelude::*;
use serde::Serialize;
use sono_control::force_impedance::{AxisMode, ImpedanceTarget};
use sono_control::plugin::{ActiveRoutine, ContactSense, Controllers};
use sono_control::routine::{ControlCommand, Phase};
use sono_control::target::ProbeTarget;
use sono_decide::{
    Action, ContactGuess, Decision, EpisodeContext, Observation, Policy, RgbdImage, Task,
    UltrasoundImage,
};
use sono_imaging::plugin::{ImagingPlugin, LatestUltrasound, LatestWristCamera};
use sono_sim::plugin::{Sensors, Sim};
use sono_sim::subject::Subject;

use crate::demo::imager_for;
use crate::metrics::TaskScore;
use crate::scan::{RunLimits, ScanApp, ScanSystems};
use crate::status::{Ending, RunStatus};
use crate::task::demo_scenario;

/// The decision clock's default period: 10 Hz, as in both papers.
pub const DECISION_PERIOD_S: f64 = sono_control::plugin::DECISION_PERIOD_S;

/// Where a policy episode stands.
#[derive(Debug, Clone, PartialEq)]
enum Stage {
    /// The routine is still making contact.
    Waiting,
    /// The policy drives the probe.
    Driving,
    /// The policy said the scan is finished, and why; the last target is held.
    Finished(String),
}

/// The active policy, its clock and the target it moves.
#[derive(Resource)]
pub struct ActivePolicy {
    policy: Box<dyn Policy>,
    task: Task,
    subject: String,
    seed: u64,
    decision_period_s: f64,
    stage: Stage,
    target: Option<ProbeTarget>,
    queue: VecDeque<Action>,
    action_period_s: f64,
    next_action_s: f64,
    /// Simulated time of the hand-over (s).
    pub started_s: Option<f64>,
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

impl ActivePolicy {
    /// `policy` for an episode of `task` on `subject` with episode `seed`, deciding every
    /// `decision_period_s` unless a decision says otherwise.
    pub fn new(
        policy: Box<dyn Policy>,
        task: Task,
        subject: String,
        seed: u64,
        decision_period_s: f64,
    ) -> Self {
        Self {
            policy,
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
            decisions: 0,
            taken: Vec::new(),
            score: TaskScore::new(task),
            frames_seen: 0,
            ultrasound: None,
            wrist: None,
        }
    }

    pub fn name(&self) -> &str {
        self.policy.name()
    }

    /// Why the policy finished the scan, once it has.
    pub fn finished(&self) -> Option<&str> {
        match &self.stage {
            Stage::Finished(why) => Some(why),
            _ => None,
        }
    }

    /// The target the policy's actions have moved to so far.
    pub fn target(&self) -> Option<&ProbeTarget> {
        self.target.as_ref()
    }
}

impl std::fmt::Debug for ActivePolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActivePolicy")
            .field("policy", &self.policy.name())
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

/// `Decide` (after the routine): hand over at the first hold step, then run the policy on its clock
/// and write the target Control tracks.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn drive_policy(
    mut commands: Commands,
    mut active: ResMut<ActivePolicy>,
    mut routine: ResMut<ActiveRoutine>,
    sim: Res<Sim>,
    sensors: Res<Sensors>,
    controllers: Res<Controllers>,
    sense: Res<ContactSense>,
    latest: Res<LatestUltrasound>,
    wrist: Res<LatestWristCamera>,
) {
    let now = sensors.time_s;
    let a = &mut *active;
    if a.stage == Stage::Waiting {
        if routine.routine.phase() != Phase::Hold {
            return;
        }
        let target = ProbeTarget {
            world_from_probe: *routine.routine.hold_pose(),
            pressing_force_n: routine.routine.force_target_n(),
            stamp_s: now,
        };
        routine.paused = true;
        a.stage = Stage::Driving;
        a.started_s = Some(now);
        a.target = Some(target);
        a.policy.reset(&EpisodeContext {
            task: a.task,
            subject: a.subject.clone(),
            seed: a.seed,
            start_s: now,
            dt_s: controllers.dt_s,
            decision_period_s: a.decision_period_s,
            world_from_probe: target.world_from_probe,
            pressing_force_n: target.pressing_force_n,
        });
        commands.insert_resource(imager_for(&sim.0, a.seed));
    }
    // The newest frames, converted once each (the truth stays behind: it feeds only the score).
    if latest.frames_rendered > a.frames_seen
        && let Some(frame) = &latest.frame
    {
        a.frames_seen = latest.frames_rendered;
        a.score.push(&frame.truth, frame.width, latest.time_s);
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
    if a.stage == Stage::Driving && now + 1e-9 >= a.next_action_s {
        if a.queue.is_empty() {
            let obs = observe(&sensors, &sense, a.ultrasound.clone(), a.wrist.clone());
            let Decision {
                actions,
                action_period_s,
            } = a.policy.act(&obs);
            a.decisions += 1;
            a.queue = actions.into();
            a.action_period_s = action_period_s.unwrap_or(a.decision_period_s);
            if let Some(why) = a.policy.finished() {
                a.stage = Stage::Finished(why);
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

/// Adds the decision door to a scan: the policy in `active` drives the probe from the hand-over on,
/// with imaging from then.
pub fn add_policy(app: &mut App, active: ActivePolicy) {
    app.add_plugins(ImagingPlugin::default())
        .insert_resource(active)
        .add_systems(FixedUpdate, drive_policy.in_set(ScanSystems::Deciders));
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
    let active = ActivePolicy::new(policy, task, subject.id.clone(), seed, DECISION_PERIOD_S);
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app| add_policy(app, active))?;
    let limits = RunLimits {
        max_sim_s: Some(scan.expected_duration_s() + max_driven_s + 10.0),
        ..RunLimits::default()
    };
    scan.run_until(
        &limits,
        |scan| {
            let a = scan.app.world().resource::<ActivePolicy>();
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
    let a = scan.app.world().resource::<ActivePolicy>();
    let subject = &scan.sim().subject;
    Ok(PolicyOutcome {
        policy: a.name().to_string(),
        task,
        subject: subject.id.clone(),
        split: subject.split.as_str().into(),
        seed,
        status,
        finished: a.finished().map(str::to_string),
        score: a.score.clone(),
        decisions: a.decisions,
        actions: a.taken.len(),
        driven_s: a.started_s.map_or(0.0, |t0| now - t0),
    })
}
