//! The safety supervisor: it watches sensors and targets every step and may override the controller.
//!
//! | trigger | response |
//! |---|---|
//! | pressing force above `force_warn_n` | warning event only |
//! | pressing force above `force_stop_n` | retract along -probe z by `retract_distance_m`, then stop |
//! | probe speed above `max_speed_m_per_s` | hold the current pose |
//! | probe outside the workspace box | stop |
//! | a joint within `joint_margin_rad` of its limit | stop |
//! | target older than `target_timeout_s` (watchdog) | hold the current pose |
//! | non-finite target | reject it, hold the current pose |
//! | non-finite sensor value | stop at the last finite joint positions |
//! | e-stop | stop |
//!
//! "Stop" holds the joints where they are with a damped joint impedance; "hold" keeps the probe pose with
//! Cartesian impedance. Every trigger is a [`SafetyEvent`]. The supervisor stays in its safe state until
//! [`SafetySupervisor::clear`].

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use sono_sim::robot::model::{JointVector, NDOF};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    pub force_warn_n: f64,
    pub force_stop_n: f64,
    pub max_speed_m_per_s: f64,
    /// Workspace box for the probe-face origin, world frame (m).
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    pub joint_margin_rad: f64,
    pub target_timeout_s: f64,
    pub retract_distance_m: f64,
    pub retract_speed_m_per_s: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            // Robot scans run at 2-10 N, abdominal exams up to 35 N (reference-data.md).
            force_warn_n: 20.0,
            force_stop_n: 30.0,
            max_speed_m_per_s: 0.3,
            workspace_min_m: [-0.2, -0.4, 0.02],
            workspace_max_m: [1.0, 0.9, 0.9],
            joint_margin_rad: 0.03,
            target_timeout_s: 0.5,
            retract_distance_m: 0.03,
            retract_speed_m_per_s: 0.03,
        }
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
    NonFiniteSensor,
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
    /// Compensated pressing force, if the sensor is calibrated.
    pub pressing_force_n: Option<f64>,
    /// All six raw F/T values finite.
    pub ft_finite: bool,
    /// The latest upper-level target's stamp and finiteness, if the active decision maker streams targets.
    pub target: Option<(f64, bool)>,
}

#[derive(Clone, Debug)]
pub struct SafetySupervisor {
    pub config: SafetyConfig,
    state: SafetyState,
    estop_requested: bool,
    force_warned: bool,
    last_finite_q: Option<JointVector>,
}

impl SafetySupervisor {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            state: SafetyState::Normal,
            estop_requested: false,
            force_warned: false,
            last_finite_q: None,
        }
    }

    pub fn state(&self) -> &SafetyState {
        &self.state
    }

    /// Press the e-stop: the next check stops the arm.
    pub fn estop(&mut self) {
        self.estop_requested = true;
    }

    /// The operator acknowledges: back to normal operation.
    pub fn clear(&mut self) {
        self.state = SafetyState::Normal;
        self.estop_requested = false;
        self.force_warned = false;
    }

    /// Checks one step; returns the events it raised. The state says how to override the controller.
    pub fn check(&mut self, i: &SafetyInputs) -> Vec<SafetyEvent> {
        let c = self.config.clone();
        let mut events = Vec::new();
        let mut raise = |kind, value: f64, limit: f64, message: String| {
            events.push(SafetyEvent {
                time_s: i.time_s,
                kind,
                value,
                limit,
                message,
            });
        };
        let sensors_finite = i
            .q_rad
            .iter()
            .chain(i.qd_rad_per_s.iter())
            .all(|v| v.is_finite())
            && i.ft_finite;
        if sensors_finite {
            self.last_finite_q = Some(*i.q_rad);
        }
        let stop_here = self.last_finite_q.unwrap_or(JointVector::zeros());
        let hold_here = *i.world_from_probe;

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
                SafetyState::Stopped(stop_here)
            } else {
                SafetyState::Retracting {
                    from,
                    to,
                    elapsed_s,
                }
            };
        }
        let escalate = |state: &mut SafetyState, to: SafetyState| {
            let rank = |s: &SafetyState| match s {
                SafetyState::Normal => 0,
                SafetyState::Holding(_) => 1,
                SafetyState::Retracting { .. } => 2,
                SafetyState::Stopped(_) => 3,
            };
            if rank(&to) > rank(state) {
                *state = to;
            }
        };

        if self.estop_requested && !matches!(self.state, SafetyState::Stopped(_)) {
            raise(
                SafetyKind::EStop,
                f64::NAN,
                f64::NAN,
                "e-stop pressed".into(),
            );
            escalate(&mut self.state, SafetyState::Stopped(stop_here));
        }
        if !sensors_finite {
            if !matches!(self.state, SafetyState::Stopped(_)) {
                raise(
                    SafetyKind::NonFiniteSensor,
                    f64::NAN,
                    f64::NAN,
                    "a joint or F/T reading is not finite; stopping at the last finite posture"
                        .into(),
                );
            }
            escalate(&mut self.state, SafetyState::Stopped(stop_here));
            return events;
        }
        if let Some(f) = i.pressing_force_n {
            if f > c.force_stop_n
                && matches!(self.state, SafetyState::Normal | SafetyState::Holding(_))
            {
                raise(
                    SafetyKind::ForceLimit,
                    f,
                    c.force_stop_n,
                    format!(
                        "pressing force {f:.1} N above {:.1} N: retracting",
                        c.force_stop_n
                    ),
                );
                let mut to = hold_here;
                to.translation.vector -= hold_here.rotation * Vector3::z() * c.retract_distance_m;
                escalate(
                    &mut self.state,
                    SafetyState::Retracting {
                        from: hold_here,
                        to,
                        elapsed_s: 0.0,
                    },
                );
            } else if f > c.force_warn_n && !self.force_warned {
                self.force_warned = true;
                raise(
                    SafetyKind::ForceWarning,
                    f,
                    c.force_warn_n,
                    format!(
                        "pressing force {f:.1} N above the warning level {:.1} N",
                        c.force_warn_n
                    ),
                );
            } else if f < 0.8 * c.force_warn_n {
                self.force_warned = false;
            }
        }
        let p = i.world_from_probe.translation.vector;
        let outside = (0..3).any(|k| p[k] < c.workspace_min_m[k] || p[k] > c.workspace_max_m[k]);
        if outside && !matches!(self.state, SafetyState::Stopped(_)) {
            raise(
                SafetyKind::Workspace,
                f64::NAN,
                f64::NAN,
                format!(
                    "probe at ({:.3}, {:.3}, {:.3}) m left the workspace box",
                    p.x, p.y, p.z
                ),
            );
            escalate(&mut self.state, SafetyState::Stopped(stop_here));
        }
        for j in 0..NDOF {
            let margin = (i.q_rad[j] - i.q_min_rad[j]).min(i.q_max_rad[j] - i.q_rad[j]);
            if margin < c.joint_margin_rad && !matches!(self.state, SafetyState::Stopped(_)) {
                raise(
                    SafetyKind::JointLimit,
                    margin,
                    c.joint_margin_rad,
                    format!("joint {} is {margin:.3} rad from its limit", j + 1),
                );
                escalate(&mut self.state, SafetyState::Stopped(stop_here));
            }
        }
        if i.probe_speed_m_per_s > c.max_speed_m_per_s && self.state == SafetyState::Normal {
            raise(
                SafetyKind::SpeedLimit,
                i.probe_speed_m_per_s,
                c.max_speed_m_per_s,
                format!(
                    "probe speed {:.3} m/s above {:.3} m/s: holding",
                    i.probe_speed_m_per_s, c.max_speed_m_per_s
                ),
            );
            escalate(&mut self.state, SafetyState::Holding(hold_here));
        }
        if let Some((stamp_s, finite)) = i.target {
            if !finite && self.state == SafetyState::Normal {
                raise(
                    SafetyKind::NonFiniteTarget,
                    f64::NAN,
                    f64::NAN,
                    "target has non-finite values: rejected, holding".into(),
                );
                escalate(&mut self.state, SafetyState::Holding(hold_here));
            }
            let age = i.time_s - stamp_s;
            if finite && age > c.target_timeout_s && self.state == SafetyState::Normal {
                raise(
                    SafetyKind::StaleTarget,
                    age,
                    c.target_timeout_s,
                    format!("no new target for {age:.2} s: holding"),
                );
                escalate(&mut self.state, SafetyState::Holding(hold_here));
            }
        }
        events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inputs<'a>(
        q: &'a JointVector,
        lim: &'a (JointVector, JointVector),
        pose: &'a Isometry3<f64>,
    ) -> SafetyInputs<'a> {
        SafetyInputs {
            time_s: 10.0,
            dt_s: 1e-3,
            q_rad: q,
            qd_rad_per_s: q,
            q_min_rad: &lim.0,
            q_max_rad: &lim.1,
            world_from_probe: pose,
            probe_speed_m_per_s: 0.0,
            pressing_force_n: Some(5.0),
            ft_finite: true,
            target: Some((9.9, true)),
        }
    }

    #[test]
    fn non_finite_sensors_stop_at_the_last_finite_posture() {
        let lim = (JointVector::repeat(-3.0), JointVector::repeat(3.0));
        let pose = Isometry3::translation(0.5, 0.0, 0.2);
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        let good = JointVector::repeat(0.1);
        assert!(s.check(&inputs(&good, &lim, &pose)).is_empty());
        let mut bad = good;
        bad[3] = f64::NAN;
        let events = s.check(&inputs(&bad, &lim, &pose));
        assert_eq!(events.len(), 1);
        assert_eq!(events[0].kind, SafetyKind::NonFiniteSensor);
        assert_eq!(*s.state(), SafetyState::Stopped(good));
        // A bad F/T reading does the same.
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        let i = SafetyInputs {
            ft_finite: false,
            ..inputs(&good, &lim, &pose)
        };
        assert_eq!(s.check(&i)[0].kind, SafetyKind::NonFiniteSensor);
    }

    #[test]
    fn the_watchdog_fires_once_on_a_stale_target() {
        let lim = (JointVector::repeat(-3.0), JointVector::repeat(3.0));
        let pose = Isometry3::translation(0.5, 0.0, 0.2);
        let q = JointVector::repeat(0.1);
        let mut s = SafetySupervisor::new(SafetyConfig::default());
        let stale = SafetyInputs {
            target: Some((9.0, true)),
            ..inputs(&q, &lim, &pose)
        };
        assert_eq!(s.check(&stale)[0].kind, SafetyKind::StaleTarget);
        assert!(s.check(&stale).is_empty(), "fires once");
        assert_eq!(*s.state(), SafetyState::Holding(pose));
        s.clear();
        assert_eq!(*s.state(), SafetyState::Normal);
    }
}
