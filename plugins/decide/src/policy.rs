//! The [`Policy`] trait: one door for every decision maker.

use nalgebra::Isometry3;
use serde::Serialize;

use crate::action::Action;
use crate::explain::{Explanation, PlannedPath};
use crate::observation::Observation;

/// The scan tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Transverse carotid scan from the lower neck to the bifurcation (UltraDP).
    Carotid,
    /// The eight liver standard planes (the abdominal system).
    Liver,
}

impl Task {
    pub const ALL: [Task; 2] = [Task::Carotid, Task::Liver];

    pub fn as_str(self) -> &'static str {
        match self {
            Task::Carotid => "carotid",
            Task::Liver => "liver",
        }
    }
}

/// A task name that is not one of [`Task::ALL`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownTask(pub String);

impl std::fmt::Display for UnknownTask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown task `{}` (known: carotid, liver)", self.0)
    }
}

impl std::error::Error for UnknownTask {}

impl std::str::FromStr for Task {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, UnknownTask> {
        Task::ALL
            .into_iter()
            .find(|t| t.as_str() == s)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

/// The decision clock's default period: 10 Hz, as in both papers.
pub const DECISION_PERIOD_S: f64 = 0.1;

/// What a decision maker is told when its episode starts: the hand-over in contact.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeContext {
    pub task: Task,
    /// The subject's id (a name, or split and seed): for logs, never for tuning.
    pub subject: String,
    /// The episode seed: a stochastic policy seeds its own RNG from it.
    pub seed: u64,
    /// Simulated time of the hand-over (s).
    pub start_s: f64,
    /// The controllers' step (s).
    pub dt_s: f64,
    /// The decision clock's period (s): a [`Decision`] without its own timing lasts this long.
    pub decision_period_s: f64,
    /// The probe target at the hand-over (world frame) and the pressing force held there (N).
    pub world_from_probe: Isometry3<f64>,
    pub pressing_force_n: f64,
}

/// What a decision maker decided: one action, or a chunk executed one after another (receding horizon:
/// the policy returns the part of its plan it wants executed and is asked again when that has run).
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    pub actions: Vec<Action>,
    /// How long each action lasts (s); `None`: one decision period each.
    pub action_period_s: Option<f64>,
}

impl Decision {
    /// One action for one decision period.
    pub fn one(action: Action) -> Self {
        Self {
            actions: vec![action],
            action_period_s: None,
        }
    }

    /// A chunk of actions, each lasting `action_period_s`.
    pub fn chunk(actions: Vec<Action>, action_period_s: f64) -> Self {
        Self {
            actions,
            action_period_s: Some(action_period_s),
        }
    }
}

/// A decision maker: a learned policy, a baseline, or anything else that turns observations into
/// actions. Plain Rust: the decision plugin calls it on its clock and executes what it returns; the
/// supervisor checks every target that results.
pub trait Policy: Send + Sync {
    /// A short name, for logs, summaries and the recorder.
    fn name(&self) -> &str;

    /// A new episode begins (the probe is in contact at `context.world_from_probe`).
    fn reset(&mut self, context: &EpisodeContext);

    /// The next decision.
    fn act(&mut self, observation: &Observation) -> Decision;

    /// Set once the policy considers the scan finished (for instance: the bifurcation reached), with
    /// why; the episode then ends.
    fn finished(&self) -> Option<String> {
        None
    }

    /// What it sees, plans and why, for the trainee's overlay (`None`: nothing to show).
    fn explain(&self) -> Option<Explanation> {
        None
    }

    /// Up to `n` other plans it could have made from the newest plan's observation (the spread of a
    /// stochastic policy, on demand); empty for a deterministic one. Drawing them never changes the
    /// episode: the policy's own random stream is left as it was.
    fn sample_plans(&mut self, n: usize) -> Vec<PlannedPath> {
        let _ = n;
        Vec::new()
    }

    /// Someone else moved the probe (an operator took over and has handed back): plans made before
    /// are stale. The next observation starts from wherever the probe is now.
    fn resume(&mut self) {}

    /// From now on decide without making the caller wait (a live session in real time, where the
    /// 1 kHz loop must not stall): a policy whose decisions take long computes them on a thread of its
    /// own and keeps executing what it has meanwhile. Not deterministic (when a result lands depends
    /// on the machine); headless runs never ask it. The default, for policies that decide quickly,
    /// does nothing.
    fn decide_off_loop(&mut self) {}
}
