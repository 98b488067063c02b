//! Who does an exercise without a window: a registered policy (`policy:NAME`, through the decision
//! door as in the evaluations), the scripted sonographer (the expert), or one of two deliberately bad
//! operators built on it, so that CI checks that the scoring passes the expert and fails the bad for
//! the reason expected:
//! - `drifting`: its sense of where the probe is, and of where the artery lies in the image, drifts
//!   sideways as the attempt goes on, so it centres and steers ever further off;
//! - `pressing`: it holds two and a half times the force it means to.
//!
//! Every scripted trainee is held to the exercise's time limit, its attempt ended there.

use nalgebra::{Isometry3, Translation3, Vector3};
use sono_control::target::OperatorInput;
use sono_imaging::truth::FrameTruth;

use crate::demo::{DemoReport, Demonstrator, Privileged};
use crate::task::Task;

/// A headless trainee.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Trainee {
    Scripted,
    Drifting,
    Pressing,
    /// A policy of the registry (`sono_scan::policies::PolicyRegistry`), by name.
    Policy(String),
}

impl Trainee {
    /// The scripted trainees.
    pub const SCRIPTED: [Trainee; 3] = [Trainee::Scripted, Trainee::Drifting, Trainee::Pressing];

    /// The name `--decider` takes.
    pub fn as_str(&self) -> String {
        match self {
            Trainee::Scripted => "scripted".into(),
            Trainee::Drifting => "drifting".into(),
            Trainee::Pressing => "pressing".into(),
            Trainee::Policy(name) => format!("policy:{name}"),
        }
    }

    /// The episode's operator name.
    pub fn operator(&self) -> String {
        match self {
            Trainee::Scripted => "scripted-sonographer".into(),
            Trainee::Drifting => "drifting-operator".into(),
            Trainee::Pressing => "pressing-operator".into(),
            Trainee::Policy(name) => format!("policy:{name}"),
        }
    }

    /// `expert` as this (scripted) trainee at work, held to `limit_s` (simulated s from its first
    /// step).
    pub fn at_work(&self, expert: Box<dyn Demonstrator>, limit_s: f64) -> Box<dyn Demonstrator> {
        let fault = match self {
            Trainee::Scripted | Trainee::Policy(_) => None,
            Trainee::Drifting => Some(Fault::Drift {
                rate_m_per_s: DRIFT_M_PER_S,
            }),
            Trainee::Pressing => Some(Fault::Press {
                factor: PRESS_FACTOR,
            }),
        };
        Box::new(AtWork {
            inner: expert,
            fault,
            limit_s,
            started_s: None,
            out_of_time: false,
        })
    }
}

impl std::str::FromStr for Trainee {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(name) = s.strip_prefix("policy:") {
            return Ok(Trainee::Policy(name.to_string()));
        }
        Trainee::SCRIPTED
            .into_iter()
            .find(|t| t.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "`{s}` is not a headless trainee (one of: {}, policy:NAME)",
                    Trainee::SCRIPTED.map(|t| t.as_str()).join(", ")
                )
            })
    }
}

/// The drifting operator's drift (m/s, sideways: world y).
pub const DRIFT_M_PER_S: f64 = 0.0015;
/// The pressing operator's force, over what it means to hold.
pub const PRESS_FACTOR: f64 = 2.5;

#[derive(Clone, Copy, Debug)]
enum Fault {
    Drift { rate_m_per_s: f64 },
    Press { factor: f64 },
}

/// A scripted trainee at work: the expert, with its fault if it has one, held to the time limit.
struct AtWork {
    inner: Box<dyn Demonstrator>,
    fault: Option<Fault>,
    limit_s: f64,
    started_s: Option<f64>,
    out_of_time: bool,
}

impl Demonstrator for AtWork {
    fn name(&self) -> &str {
        match self.fault {
            Some(Fault::Drift { .. }) => "drifting-operator",
            Some(Fault::Press { .. }) => "pressing-operator",
            None => self.inner.name(),
        }
    }

    fn task(&self) -> Task {
        self.inner.task()
    }

    fn ready(&self, time_s: f64) -> bool {
        self.inner.ready(time_s)
    }

    fn act(&mut self, truth: &Privileged<'_>, dt_s: f64) -> OperatorInput {
        let t0 = *self.started_s.get_or_insert(truth.time_s);
        if truth.time_s - t0 >= self.limit_s {
            self.out_of_time = true;
        }
        match self.fault {
            None => self.inner.act(truth, dt_s),
            Some(Fault::Press { factor }) => {
                let mut input = self.inner.act(truth, dt_s);
                input.force_target_n *= factor;
                input
            }
            Some(Fault::Drift { rate_m_per_s }) => {
                let d = rate_m_per_s * (truth.time_s - t0);
                // It feels the probe d short of where it is, and sees the artery d further along
                // the array: it steers and centres d off.
                let p = truth.world_from_probe;
                let felt = Isometry3::from_parts(
                    Translation3::from(p.translation.vector - Vector3::y() * d),
                    p.rotation,
                );
                let shifted: Option<(f64, FrameTruth, usize)> =
                    truth.new_frame.map(|(t, f, width)| {
                        let mut f = f.clone();
                        let px = d * 1e3 * f.px_per_mm[0];
                        for l in &mut f.lumens {
                            l.centre_px[0] += px;
                        }
                        (t, f, width)
                    });
                let seen = Privileged {
                    time_s: truth.time_s,
                    world_from_probe: felt,
                    new_frame: shifted.as_ref().map(|(t, f, w)| (*t, f, *w)),
                };
                self.inner.act(&seen, dt_s)
            }
        }
    }

    fn finished(&self) -> Option<(bool, String)> {
        self.inner.finished().or_else(|| {
            self.out_of_time.then(|| {
                (
                    false,
                    format!("the time limit of {:.0} s ran out", self.limit_s),
                )
            })
        })
    }

    fn take_marks(&mut self) -> Vec<(f64, String)> {
        self.inner.take_marks()
    }

    fn report(&self) -> DemoReport {
        self.inner.report()
    }
}
