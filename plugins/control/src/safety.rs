//! The safety supervisor: it watches sensors and targets every step and may override the controller.
//!
//! | trigger | response |
//! |---|---|
//! | pressing force above `force_warn_n` | warning event only |
//! | pressing force above `force_stop_n`, **in any state** | retract along -probe z by `retract_distance_m`, then stop |
//! | F/T reading non-finite, frozen, jumping, or disagreeing with the joint-torque estimate | retract, then stop |
//! | probe speed above `max_speed_m_per_s` | hold the current pose |
//! | probe outside the workspace box | stop |
//! | a joint within `joint_margin_rad` of its limit | stop |
//! | target older than `target_timeout_s` (watchdog) | hold the current pose |
//! | non-finite target, or one that jumps more than `max_target_jump_m` | reject it, hold the current pose |
//! | non-finite joint reading | stop at the last finite joint positions |
//! | e-stop | stop |
//!
//! "Stop" holds the joints where they are with a damped joint impedance; "hold" keeps the probe pose with
//! Cartesian impedance; "retract" backs the probe off along its -z at `retract_speed_m_per_s` with
//! Cartesian impedance, which needs no force reading. States rank normal < hold < stop < retract: a
//! trigger only ever moves the supervisor up, except that a retraction ends in a stop, and a force above
//! the stop limit while stopped retracts again. Every move up is a [`SafetyEvent`]. The supervisor stays
//! in its safe state until [`SafetySupervisor::clear`].
//!
//! The pressing force checked is the larger of the F/T sensor's (with the calibrated payload, or the
//! probe file's nominal one before calibration) and the joint-torque estimate's, when no hand is on the
//! probe (in assist mode the operator's push is part of the joint-torque estimate, so only the F/T
//! sensor counts there).
//!
//! The limits are bounded by ceilings compiled in here, as Franka's own reflexes are: a scenario can
//! lower them but not raise them past [`FORCE_STOP_CEILING_N`], [`SPEED_CEILING_M_PER_S`] and
//! [`TARGET_TIMEOUT_CEILING_S`]; a non-finite limit falls back to its ceiling.

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use sono_sim::ft_sensor::Wrench;
use sono_sim::robot::model::{JointVector, NDOF};
use sono_sim::validate::{Checker, Validate};

/// The pressing force no configuration can allow (N): abdominal exams reach 35 N.
pub const FORCE_STOP_CEILING_N: f64 = 45.0;
/// The probe speed no configuration can allow (m/s); Franka's Cartesian limit is 1.7 m/s.
pub const SPEED_CEILING_M_PER_S: f64 = 0.5;
/// The longest a decision maker may go silent (s).
pub const TARGET_TIMEOUT_CEILING_S: f64 = 2.0;
/// A change of the F/T reading faster than this is not a contact but a glitch (N/s): the simulated
/// contact changed by up to 21 N in a millisecond when a probe slid fast into the side of the neck, never
/// by 40.
pub const FT_JUMP_MAX_N_PER_S: f64 = 40_000.0;
/// A reading that repeats bit for bit this long comes from a hung driver: noise never repeats (s).
pub const FT_FROZEN_S: f64 = 0.02;
/// How long the F/T and joint-torque estimates may disagree by more than `sensor_disagreement_n` (s).
pub const DISAGREEMENT_S: f64 = 0.05;
/// Pressing force above which the probe counts as on the skin, for the contact speed limit (N): above
/// the F/T bias and the joint-torque estimate's error.
pub const CONTACT_FORCE_N: f64 = 2.0;
/// A retraction first moves its target this far off the skin at once (m), so that the arm's
/// momentum into the tissue is met by the impedance's pull rather than by a target at the pose where
/// the force was already too high; then it backs off at `retract_speed_m_per_s`.
pub const RETRACT_STEP_M: f64 = 0.005;
/// Cutoff of the low-pass on the joint-torque estimate before it is compared (Hz).
const EXTERNAL_FILTER_HZ: f64 = 30.0;

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Warning level (N), at most the stop limit.
    pub force_warn_n: f64,
    /// Retract above this pressing force (N), at most [`FORCE_STOP_CEILING_N`].
    pub force_stop_n: f64,
    /// Hold above this probe speed (m/s), at most [`SPEED_CEILING_M_PER_S`].
    pub max_speed_m_per_s: f64,
    /// Hold above this probe speed while pressing on the skin (m/s), at most `max_speed_m_per_s`:
    /// sonographers move a probe at a few mm/s, and a fast probe drives the force up faster than any
    /// retraction can take it back.
    pub max_contact_speed_m_per_s: f64,
    /// Workspace box for the probe-face origin, world frame (m), within 2 m of the bed's origin.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// Stop this close to a joint limit (rad), in [0, 0.5].
    pub joint_margin_rad: f64,
    /// Watchdog (s), at most [`TARGET_TIMEOUT_CEILING_S`].
    pub target_timeout_s: f64,
    /// Retraction distance (m) in [5 mm, 10 cm] and speed (m/s) in [5 mm/s, 10 cm/s].
    pub retract_distance_m: f64,
    pub retract_speed_m_per_s: f64,
    /// Largest move of the target between two decisions (m), in [1 mm, 20 cm].
    pub max_target_jump_m: f64,
    /// Largest disagreement of the F/T and joint-torque force estimates (N), in [2, 20].
    pub sensor_disagreement_n: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            // Robot scans run at 2-10 N, abdominal exams up to 35 N (reference-data.md).
            force_warn_n: 20.0,
            force_stop_n: 30.0,
            max_speed_m_per_s: 0.3,
            max_contact_speed_m_per_s: 0.1,
            workspace_min_m: [-0.2, -0.4, 0.02],
            workspace_max_m: [1.0, 0.9, 0.9],
            joint_margin_rad: 0.03,
            target_timeout_s: 0.5,
            retract_distance_m: 0.03,
            retract_speed_m_per_s: 0.03,
            // A decision every 100 ms at the approach's 0.1 m/s moves 1 cm.
            max_target_jump_m: 0.05,
            sensor_disagreement_n: 6.0,
        }
    }
}

impl Validate for SafetyConfig {
    fn check(&self, c: &mut Checker) {
        let stop = self.force_stop_n;
        c.above(
            "force_stop_n",
            stop,
            0.0,
            FORCE_STOP_CEILING_N,
            "the compiled ceiling",
        );
        c.above(
            "force_warn_n",
            self.force_warn_n,
            0.0,
            FORCE_STOP_CEILING_N,
            "warning",
        );
        c.require(
            !(self.force_warn_n > stop),
            "force_warn_n",
            "must not exceed force_stop_n",
        );
        let v = self.max_speed_m_per_s;
        c.above(
            "max_speed_m_per_s",
            v,
            0.0,
            SPEED_CEILING_M_PER_S,
            "the compiled ceiling",
        );
        let vc = self.max_contact_speed_m_per_s;
        c.above(
            "max_contact_speed_m_per_s",
            vc,
            0.0,
            SPEED_CEILING_M_PER_S,
            "in contact",
        );
        c.require(
            !(vc > v),
            "max_contact_speed_m_per_s",
            "must not exceed max_speed_m_per_s",
        );
        c.each(
            "workspace_min_m",
            &self.workspace_min_m,
            -2.0,
            2.0,
            "beside the bed",
        );
        c.each(
            "workspace_max_m",
            &self.workspace_max_m,
            -2.0,
            2.0,
            "beside the bed",
        );
        for k in 0..3 {
            c.require(
                !(self.workspace_min_m[k] >= self.workspace_max_m[k]),
                &format!("workspace_min_m[{k}]"),
                "must be below workspace_max_m",
            );
        }
        c.range(
            "joint_margin_rad",
            self.joint_margin_rad,
            0.0,
            0.5,
            "margin to a limit",
        );
        let t = self.target_timeout_s;
        c.above(
            "target_timeout_s",
            t,
            0.0,
            TARGET_TIMEOUT_CEILING_S,
            "the compiled ceiling",
        );
        let d = self.retract_distance_m;
        c.range("retract_distance_m", d, 0.005, 0.1, "back-off distance");
        let v = self.retract_speed_m_per_s;
        c.range("retract_speed_m_per_s", v, 0.005, 0.1, "back-off speed");
        let j = self.max_target_jump_m;
        c.range(
            "max_target_jump_m",
            j,
            0.001,
            0.2,
            "target move per decision",
        );
        let n = self.sensor_disagreement_n;
        c.range(
            "sensor_disagreement_n",
            n,
            2.0,
            20.0,
            "F/T against joint torques",
        );
    }
}

impl SafetyConfig {
    /// The limits in force: each bounded by its ceiling, a non-finite or non-positive one replaced by it
    /// (`f64::min` returns the other operand for NaN).
    pub fn bounded(&self) -> SafetyConfig {
        let cap = |v: f64, ceiling: f64| {
            if v > 0.0 { v.min(ceiling) } else { ceiling }
        };
        let d = SafetyConfig::default();
        let finite_or = |v: f64, fallback: f64| if v.is_finite() { v } else { fallback };
        let force_stop_n = cap(self.force_stop_n, FORCE_STOP_CEILING_N);
        let max_speed_m_per_s = cap(self.max_speed_m_per_s, SPEED_CEILING_M_PER_S);
        SafetyConfig {
            force_warn_n: cap(self.force_warn_n, force_stop_n).min(force_stop_n),
            force_stop_n,
            max_speed_m_per_s,
            max_contact_speed_m_per_s: cap(self.max_contact_speed_m_per_s, max_speed_m_per_s),
            workspace_min_m: std::array::from_fn(|k| {
                finite_or(self.workspace_min_m[k], d.workspace_min_m[k])
            }),
            workspace_max_m: std::array::from_fn(|k| {
                finite_or(self.workspace_max_m[k], d.workspace_max_m[k])
            }),
            // A wider margin only stops sooner: bounded below, not above.
            joint_margin_rad: finite_or(self.joint_margin_rad, d.joint_margin_rad).max(0.0),
            target_timeout_s: cap(self.target_timeout_s, TARGET_TIMEOUT_CEILING_S),
            retract_distance_m: finite_or(self.retract_distance_m, d.retract_distance_m)
                .clamp(0.005, 0.1),
            retract_speed_m_per_s: finite_or(self.retract_speed_m_per_s, d.retract_speed_m_per_s)
                .clamp(0.005, 0.1),
            max_target_jump_m: cap(self.max_target_jump_m, 0.2),
            sensor_disagreement_n: finite_or(self.sensor_disagreement_n, d.sensor_disagreement_n)
                .clamp(2.0, 20.0),
        }
    }
}

/// A pressing-force target as the controllers may take it: finite, in [0, [`FORCE_STOP_CEILING_N`]]
/// (a non-finite one is 0: press nothing).
pub fn bounded_force_target_n(f: f64) -> f64 {
    if f.is_finite() {
        f.clamp(0.0, FORCE_STOP_CEILING_N)
    } else {
        0.0
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyKind {
    ForceWarning,
    ForceLimit,
    SpeedLimit,
    Workspace,
    JointLimit,
    StaleTarget,
    NonFiniteTarget,
    TargetJump,
    NonFiniteSensor,
    /// The F/T sensor cannot be trusted: non-finite, frozen, jumping, or disagreeing with the joint
    /// torques.
    SensorFault,
    /// The operator's device went away.
    DeviceLost,
    /// The ultrasound or camera frames stopped coming: decisions on old images are not taken.
    ObservationMissing,
    /// The recorder could not write (disk full, I/O error): the run stops, what was written is kept.
    RecorderFault,
    EStop,
}

/// One trigger, for the recorder and the UI.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SafetyEvent {
    pub time_s: f64,
    pub kind: SafetyKind,
    /// The measured value and the limit it crossed (units of the kind; NaN where not applicable).
    pub value: f64,
    pub limit: f64,
    pub message: String,
}

/// What the supervisor is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SafetyState {
    Normal,
    /// Keep the probe at this world pose.
    Holding(Isometry3<f64>),
    /// Back the probe off along its -z to `to`, then stop.
    Retracting {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
        elapsed_s: f64,
    },
    /// Hold the joints here.
    Stopped(JointVector),
}

impl SafetyState {
    /// Normal < holding < stopped < retracting.
    fn rank(&self) -> u8 {
        match self {
            SafetyState::Normal => 0,
            SafetyState::Holding(_) => 1,
            SafetyState::Stopped(_) => 2,
            SafetyState::Retracting { .. } => 3,
        }
    }

    /// Its name in traces and summaries.
    pub fn name(&self) -> &'static str {
        match self {
            SafetyState::Normal => "normal",
            SafetyState::Holding(_) => "holding",
            SafetyState::Retracting { .. } => "retracting",
            SafetyState::Stopped(_) => "stopped",
        }
    }
}

/// The latest upper-level target, as the supervisor sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetSeen {
    /// When the decision maker sent it (simulated s).
    pub stamp_s: f64,
    pub world_from_probe: Isometry3<f64>,
    /// Pose and force all finite.
    pub finite: bool,
}

/// What the supervisor sees this step.
#[derive(Clone, Copy, Debug)]
pub struct SafetyInputs<'a> {
    pub time_s: f64,
    pub dt_s: f64,
    pub q_rad: &'a JointVector,
    pub qd_rad_per_s: &'a JointVector,
    pub q_min_rad: &'a JointVector,
    pub q_max_rad: &'a JointVector,
    pub world_from_probe: &'a Isometry3<f64>,
    pub probe_speed_m_per_s: f64,
    /// Raw F/T reading (sensor frame), for the sensor checks.
    pub ft_raw_sensor: &'a Wrench,
    /// Pressing force from the F/T reading, with the calibrated payload or, before calibration, the
    /// probe file's nominal one (N).
    pub pressing_force_n: f64,
    /// Pressing force from the joint-torque estimate, when no hand is on the probe (N).
    pub external_pressing_force_n: Option<f64>,
    /// The latest upper-level target, if the active decision maker streams targets.
    pub target: Option<TargetSeen>,
}

#[derive(Clone, Debug)]
pub struct SafetySupervisor {
    /// The configuration as given; [`SafetySupervisor::limits`] is what is enforced.
    pub config: SafetyConfig,
    state: SafetyState,
    estop_requested: bool,
    estop_reported: bool,
    force_warned: bool,
    last_finite_q: Option<JointVector>,
    last_ft: Option<Wrench>,
    ft_same_s: f64,
    disagree_s: f64,
    external_filtered_n: Option<f64>,
    ft_faulted: bool,
    last_target: Option<TargetSeen>,
    /// Reported, not yet acted on: (kind, message) of a fault outside the arm (frames, device).
    pending: Vec<(SafetyKind, String)>,
}

impl SafetySupervisor {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            state: SafetyState::Normal,
            estop_requested: false,
            estop_reported: false,
            force_warned: false,
            last_finite_q: None,
            last_ft: None,
            ft_same_s: 0.0,
            disagree_s: 0.0,
            external_filtered_n: None,
            ft_faulted: false,
            last_target: None,
            pending: Vec::new(),
        }
    }

    pub fn state(&self) -> &SafetyState {
        &self.state
    }

    /// The limits enforced: the configuration bounded by the compiled ceilings.
    pub fn limits(&self) -> SafetyConfig {
        self.config.bounded()
    }

    /// Press the e-stop: the next check stops the arm.
    pub fn estop(&mut self) {
        self.estop_requested = true;
    }

    /// A fault outside the arm (`ObservationMissing`, `DeviceLost`): the next check holds the pose and
    /// logs it.
    pub fn report(&mut self, kind: SafetyKind, message: impl Into<String>) {
        self.pending.push((kind, message.into()));
    }

    /// The operator acknowledges: back to normal operation (a faulted F/T sensor stays faulted).
    pub fn clear(&mut self) {
        self.state = SafetyState::Normal;
        self.estop_requested = false;
        self.estop_reported = false;
        self.force_warned = false;
    }

    /// Checks one step; returns the events it raised. The state says how to override the controller.
    pub fn check(&mut self, i: &SafetyInputs) -> Vec<SafetyEvent> {
        let c = self.limits();
        let mut events = Vec::new();
        let joints_finite = i
            .q_rad
            .iter()
            .chain(i.qd_rad_per_s.iter())
            .all(|v| v.is_finite());
        if joints_finite {
            self.last_finite_q = Some(*i.q_rad);
        }
        let stop_here = SafetyState::Stopped(self.last_finite_q.unwrap_or(JointVector::zeros()));
        let hold_here = *i.world_from_probe;
        let retract_here = {
            let mut to = hold_here;
            to.translation.vector -= hold_here.rotation * Vector3::z() * c.retract_distance_m;
            SafetyState::Retracting {
                from: hold_here,
                to,
                elapsed_s: 0.0,
            }
        };
        let event = |kind, value, limit, message| SafetyEvent {
            time_s: i.time_s,
            kind,
            value,
            limit,
            message,
        };
        // Moves the state up to `to`, with its event; a state at least as strong stays, silently.
        let enter = |events: &mut Vec<SafetyEvent>, state: &mut SafetyState, to: SafetyState, e| {
            if to.rank() > state.rank() {
                *state = to;
                events.push(e);
            }
        };

        // Advance a retraction in progress.
        if let SafetyState::Retracting {
            from,
            to,
            elapsed_s,
        } = self.state
        {
            let distance = (to.translation.vector - from.translation.vector).norm();
            let elapsed_s = elapsed_s + i.dt_s;
            self.state = if elapsed_s * c.retract_speed_m_per_s >= distance + 0.005 {
                stop_here
            } else {
                SafetyState::Retracting {
                    from,
                    to,
                    elapsed_s,
                }
            };
        }

        if self.estop_requested && !self.estop_reported {
            self.estop_reported = true;
            let msg = "e-stop pressed".to_string();
            // Logged even while a retraction runs, which then ends in the stop.
            let to = if self.state.rank() > stop_here.rank() {
                self.state
            } else {
                stop_here
            };
            self.state = to;
            events.push(event(SafetyKind::EStop, f64::NAN, f64::NAN, msg));
        }
        if !joints_finite {
            let msg = "a joint reading is not finite; stopping at the last finite posture".into();
            let (nan, kind) = (f64::NAN, SafetyKind::NonFiniteSensor);
            enter(
                &mut events,
                &mut self.state,
                stop_here,
                event(kind, nan, nan, msg),
            );
            return events;
        }

        // The joint-torque estimate, low-passed: it guards the force alone once the F/T sensor faults.
        let alpha = {
            let tau = 1.0 / (2.0 * std::f64::consts::PI * EXTERNAL_FILTER_HZ);
            i.dt_s / (i.dt_s + tau)
        };
        self.external_filtered_n = match (i.external_pressing_force_n, self.external_filtered_n) {
            (Some(x), Some(f)) if x.is_finite() => Some(f + alpha * (x - f)),
            (Some(x), None) if x.is_finite() => Some(x),
            (_, f) => f,
        };
        // The F/T sensor's own health: a faulted sensor is not trusted again until a new supervisor.
        if !self.ft_faulted {
            let fault = self.ft_fault(i, &c);
            if let Some((value, limit, message)) = fault {
                self.ft_faulted = true;
                let kind = SafetyKind::SensorFault;
                enter(
                    &mut events,
                    &mut self.state,
                    retract_here,
                    event(kind, value, limit, message),
                );
            }
        }
        let ft_force = (!self.ft_faulted).then_some(i.pressing_force_n);
        let external = self
            .external_filtered_n
            .filter(|_| i.external_pressing_force_n.is_some());
        let force = match (ft_force, external) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };

        let p = i.world_from_probe.translation.vector;
        let outside =
            (0..3).any(|k| !(c.workspace_min_m[k] <= p[k] && p[k] <= c.workspace_max_m[k]));
        if outside {
            let msg = format!(
                "probe at ({:.3}, {:.3}, {:.3}) m left the workspace box",
                p.x, p.y, p.z
            );
            let (nan, kind) = (f64::NAN, SafetyKind::Workspace);
            enter(
                &mut events,
                &mut self.state,
                stop_here,
                event(kind, nan, nan, msg),
            );
        }
        for j in 0..NDOF {
            let margin = (i.q_rad[j] - i.q_min_rad[j]).min(i.q_max_rad[j] - i.q_rad[j]);
            if margin < c.joint_margin_rad {
                let msg = format!("joint {} is {margin:.3} rad from its limit", j + 1);
                let kind = SafetyKind::JointLimit;
                enter(
                    &mut events,
                    &mut self.state,
                    stop_here,
                    event(kind, margin, c.joint_margin_rad, msg),
                );
            }
        }
        // The force limit holds in every state: above it the probe backs off, whatever else happened.
        if let Some(f) = force {
            if f > c.force_stop_n {
                let msg = format!(
                    "pressing force {f:.1} N above {:.1} N: retracting",
                    c.force_stop_n
                );
                let kind = SafetyKind::ForceLimit;
                enter(
                    &mut events,
                    &mut self.state,
                    retract_here,
                    event(kind, f, c.force_stop_n, msg),
                );
            } else if f > c.force_warn_n && !self.force_warned {
                self.force_warned = true;
                let msg = format!(
                    "pressing force {f:.1} N above the warning level {:.1} N",
                    c.force_warn_n
                );
                events.push(event(SafetyKind::ForceWarning, f, c.force_warn_n, msg));
            } else if f < 0.8 * c.force_warn_n {
                self.force_warned = false;
            }
        }
        let hold = SafetyState::Holding(hold_here);
        // On the skin when every estimate says so: a swinging payload alone moves one of them.
        let in_contact = force.is_some()
            && ft_force.is_none_or(|f| f > CONTACT_FORCE_N)
            && external.is_none_or(|f| f > CONTACT_FORCE_N);
        if in_contact && !(i.probe_speed_m_per_s <= c.max_contact_speed_m_per_s) {
            let v = i.probe_speed_m_per_s;
            let limit = c.max_contact_speed_m_per_s;
            let msg = format!("probe speed {v:.3} m/s in contact, above {limit:.3} m/s: holding");
            let e = event(SafetyKind::SpeedLimit, v, limit, msg);
            enter(&mut events, &mut self.state, hold, e);
        }
        for (kind, message) in std::mem::take(&mut self.pending) {
            // Logged even when the state is already as safe or safer.
            events.push(event(kind, f64::NAN, f64::NAN, message));
            if hold.rank() > self.state.rank() {
                self.state = hold;
            }
        }
        if !(i.probe_speed_m_per_s <= c.max_speed_m_per_s) {
            let v = i.probe_speed_m_per_s;
            let msg = format!(
                "probe speed {v:.3} m/s above {:.3} m/s: holding",
                c.max_speed_m_per_s
            );
            enter(
                &mut events,
                &mut self.state,
                hold,
                event(SafetyKind::SpeedLimit, v, c.max_speed_m_per_s, msg),
            );
        }
        if let Some(t) = i.target {
            let previous = self.last_target.replace(t);
            let new = previous.is_none_or(|p| p.stamp_s.to_bits() != t.stamp_s.to_bits());
            if !t.finite {
                let msg = "target has non-finite values: rejected, holding".into();
                let (nan, kind) = (f64::NAN, SafetyKind::NonFiniteTarget);
                enter(
                    &mut events,
                    &mut self.state,
                    hold,
                    event(kind, nan, nan, msg),
                );
            } else if let Some(p) = previous.filter(|p| new && p.finite) {
                let jump = (t.world_from_probe.translation.vector
                    - p.world_from_probe.translation.vector)
                    .norm();
                if jump > c.max_target_jump_m {
                    let msg = format!(
                        "target moved {:.0} mm in one decision (at most {:.0} mm): rejected, holding",
                        jump * 1e3,
                        c.max_target_jump_m * 1e3
                    );
                    let kind = SafetyKind::TargetJump;
                    enter(
                        &mut events,
                        &mut self.state,
                        hold,
                        event(kind, jump, c.max_target_jump_m, msg),
                    );
                }
            }
            let age = i.time_s - t.stamp_s;
            if !(age <= c.target_timeout_s) {
                let msg = format!("no new target for {age:.2} s: holding");
                let kind = SafetyKind::StaleTarget;
                enter(
                    &mut events,
                    &mut self.state,
                    hold,
                    event(kind, age, c.target_timeout_s, msg),
                );
            }
        }
        events
    }

    /// Whether the F/T reading has stopped being believable this step: (value, limit, message).
    fn ft_fault(&mut self, i: &SafetyInputs, c: &SafetyConfig) -> Option<(f64, f64, String)> {
        let raw = *i.ft_raw_sensor;
        let previous = self.last_ft.replace(raw);
        if !raw.is_finite() || !i.pressing_force_n.is_finite() {
            let msg = "the F/T reading is not finite (sensor dropout): retracting".into();
            return Some((f64::NAN, f64::NAN, msg));
        }
        let previous = previous.filter(|p| p.is_finite())?;
        if raw.as_array().map(f64::to_bits) == previous.as_array().map(f64::to_bits) {
            self.ft_same_s += i.dt_s;
            if self.ft_same_s >= FT_FROZEN_S {
                let msg = format!(
                    "the F/T reading has not changed for {:.0} ms (frozen sensor): retracting",
                    self.ft_same_s * 1e3
                );
                return Some((self.ft_same_s, FT_FROZEN_S, msg));
            }
        } else {
            self.ft_same_s = 0.0;
        }
        let rate = (raw.force_n - previous.force_n).norm() / i.dt_s.max(1e-9);
        if rate > FT_JUMP_MAX_N_PER_S {
            let msg = format!(
                "the F/T force jumped {:.1} N in one step (a glitch, not a contact): retracting",
                rate * i.dt_s
            );
            return Some((rate, FT_JUMP_MAX_N_PER_S, msg));
        }
        if let (Some(ext), Some(_)) = (self.external_filtered_n, i.external_pressing_force_n) {
            let gap = (i.pressing_force_n - ext).abs();
            if gap > c.sensor_disagreement_n {
                self.disagree_s += i.dt_s;
                if self.disagree_s >= DISAGREEMENT_S {
                    let msg = format!(
                        "the F/T sensor reads {:.1} N, the joint torques {ext:.1} N (bias drift?): \
                         retracting",
                        i.pressing_force_n
                    );
                    return Some((gap, c.sensor_disagreement_n, msg));
                }
            } else {
                self.disagree_s = 0.0;
            }
        } else {
            self.disagree_s = 0.0;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rig {
        q: JointVector,
        lim: (JointVector, JointVector),
        pose: Isometry3<f64>,
        ft: Wrench,
    }

    impl Rig {
        fn new() -> Self {
            Self {
                q: JointVector::repeat(0.1),
                lim: (JointVector::repeat(-3.0), JointVector::repeat(3.0)),
                pose: Isometry3::translation(0.5, 0.0, 0.2),
                ft: Wrench {
                    force_n: Vector3::new(0.1, 0.2, 3.0),
                    torque_nm: Vector3::zeros(),
                },
            }
        }

        fn inputs(&self, force_n: f64) -> SafetyInputs<'_> {
            SafetyInputs {
                time_s: 10.0,
                dt_s: 1e-3,
                q_rad: &self.q,
                qd_rad_per_s: &self.q,
                q_min_rad: &self.lim.0,
                q_max_rad: &self.lim.1,
                world_from_probe: &self.pose,
                probe_speed_m_per_s: 0.0,
                ft_raw_sensor: &self.ft,
                pressing_force_n: force_n,
                external_pressing_force_n: Some(force_n),
                target: Some(TargetSeen {
                    stamp_s: 9.9,
                    world_from_probe: self.pose,
                    finite: true,
                }),
            }
        }

        /// A new noisy reading each step, as a live sensor gives.
        fn tick(&mut self, k: usize) {
            self.ft.force_n.x = 0.1 + 1e-3 * (k % 7) as f64;
        }
    }

    #[test]
    fn non_finite_joints_stop_at_the_last_finite_posture() {
        let mut rig = Rig::new();
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        assert!(s.check(&rig.inputs(5.0)).is_empty());
        let good = rig.q;
        rig.q[3] = f64::NAN;
        let events = s.check(&rig.inputs(5.0));
        assert_eq!(events.len(), 1);
        assert_eq!(events[0].kind, SafetyKind::NonFiniteSensor);
        assert_eq!(*s.state(), SafetyState::Stopped(good));
    }

    #[test]
    fn a_lost_ft_reading_retracts() {
        let mut rig = Rig::new();
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        assert!(s.check(&rig.inputs(5.0)).is_empty());
        rig.ft.force_n.z = f64::NAN;
        let events = s.check(&rig.inputs(f64::NAN));
        assert_eq!(events[0].kind, SafetyKind::SensorFault, "{events:?}");
        assert!(matches!(s.state(), SafetyState::Retracting { .. }));
    }

    #[test]
    fn after_an_ft_fault_the_joint_torques_still_guard_the_force() {
        let mut rig = Rig::new();
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        s.check(&rig.inputs(5.0));
        rig.ft.force_n.z = f64::NAN;
        let reading = |s: &mut SafetySupervisor, joint_torque_n: f64| {
            let i = SafetyInputs {
                external_pressing_force_n: Some(joint_torque_n),
                ..rig.inputs(f64::NAN)
            };
            s.check(&i)
        };
        assert_eq!(reading(&mut s, 5.0)[0].kind, SafetyKind::SensorFault);
        for _ in 0..1500 {
            reading(&mut s, 5.0);
        }
        assert!(
            matches!(s.state(), SafetyState::Stopped(_)),
            "{:?}",
            s.state()
        );
        let kinds: Vec<_> = (0..100)
            .flat_map(|_| reading(&mut s, 40.0))
            .map(|e| e.kind)
            .collect();
        assert!(kinds.contains(&SafetyKind::ForceLimit), "{kinds:?}");
        assert!(matches!(s.state(), SafetyState::Retracting { .. }));
    }

    #[test]
    fn a_frozen_reading_is_a_fault() {
        let rig = Rig::new();
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        let mut kinds = Vec::new();
        for _ in 0..30 {
            kinds.extend(s.check(&rig.inputs(5.0)).into_iter().map(|e| e.kind));
        }
        assert_eq!(kinds, vec![SafetyKind::SensorFault]);
    }

    #[test]
    fn the_force_limit_retracts_in_every_state() {
        let limits = SafetyConfig::default();
        let over = limits.force_stop_n + 1.0;
        let mut rig = Rig::new();
        for setup in ["normal", "holding", "stopped", "estop"] {
            let mut s = SafetySupervisor::new(limits.clone());
            match setup {
                "holding" => {
                    let mut i = rig.inputs(5.0);
                    i.probe_speed_m_per_s = 1.0;
                    s.check(&i);
                    assert!(matches!(s.state(), SafetyState::Holding(_)));
                }
                "stopped" => {
                    rig.pose.translation.vector.z = -1.0;
                    s.check(&rig.inputs(5.0));
                    assert!(matches!(s.state(), SafetyState::Stopped(_)));
                    rig.pose = Rig::new().pose;
                }
                "estop" => {
                    s.estop();
                    s.check(&rig.inputs(5.0));
                    assert!(matches!(s.state(), SafetyState::Stopped(_)));
                }
                _ => {}
            }
            rig.tick(1);
            let events = s.check(&rig.inputs(over));
            assert!(
                matches!(s.state(), SafetyState::Retracting { .. }),
                "{setup}: {:?}",
                s.state()
            );
            assert!(
                events.iter().any(|e| e.kind == SafetyKind::ForceLimit),
                "{setup}"
            );
        }
    }

    #[test]
    fn the_stop_limit_cannot_be_raised_past_its_ceiling_or_switched_off() {
        for stop in [f64::NAN, 1e9, f64::INFINITY, -5.0, 0.0] {
            let s = SafetySupervisor::new(SafetyConfig {
                force_stop_n: stop,
                force_warn_n: f64::NAN,
                max_speed_m_per_s: f64::NAN,
                target_timeout_s: 1e9,
                ..SafetyConfig::default()
            });
            let l = s.limits();
            assert!(
                l.force_stop_n <= FORCE_STOP_CEILING_N && l.force_stop_n > 0.0,
                "{stop}"
            );
            assert!(l.force_warn_n <= l.force_stop_n);
            assert!(l.max_speed_m_per_s <= SPEED_CEILING_M_PER_S);
            assert!(l.target_timeout_s <= TARGET_TIMEOUT_CEILING_S);
            let err = sono_sim::validate::validate(&s.config)
                .unwrap_err()
                .to_string();
            assert!(err.contains("`force_stop_n`"), "{err}");
        }
        assert!(sono_sim::validate::validate(&SafetyConfig::default()).is_ok());
    }

    #[test]
    fn the_watchdog_fires_once_on_a_stale_target_and_a_jump_is_rejected() {
        let rig = Rig::new();
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        let stale = SafetyInputs {
            target: Some(TargetSeen {
                stamp_s: 9.0,
                world_from_probe: rig.pose,
                finite: true,
            }),
            ..rig.inputs(5.0)
        };
        assert_eq!(s.check(&stale)[0].kind, SafetyKind::StaleTarget);
        assert!(s.check(&stale).is_empty(), "fires once");
        assert_eq!(*s.state(), SafetyState::Holding(rig.pose));
        s.clear();
        assert_eq!(*s.state(), SafetyState::Normal);

        let mut s = SafetySupervisor::new(SafetyConfig::default());
        s.check(&rig.inputs(5.0));
        let far = SafetyInputs {
            target: Some(TargetSeen {
                stamp_s: 10.0,
                world_from_probe: Isometry3::translation(0.5, 0.0, -0.3),
                finite: true,
            }),
            ..rig.inputs(5.0)
        };
        assert_eq!(s.check(&far)[0].kind, SafetyKind::TargetJump);
    }

    #[test]
    fn force_targets_are_bounded() {
        let cases = [
            (f64::NAN, 0.0),
            (1e9, FORCE_STOP_CEILING_N),
            (-3.0, 0.0),
            (5.0, 5.0),
        ];
        for (given, bounded) in cases {
            assert!(
                (bounded_force_target_n(given) - bounded).abs() < 1e-12,
                "{given}"
            );
        }
    }
}
