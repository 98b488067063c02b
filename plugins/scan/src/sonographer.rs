//! The scripted sonographer: a privileged demonstrator for the carotid scan that acts like a person's
//! hand in assist mode.
//!
//! It sees the ground truth of each ultrasound frame (artery offset from the centre line, bifurcation in
//! view, coupling) a reaction delay late, and pushes on the probe: a velocity loop in the skin's tangent
//! plane moves it up the neck at scan speed while a centring correction moves the artery back to the
//! centre line, and an orientation loop keeps the probe transverse. Like a person it centres the artery
//! before starting up the neck and slows down while the artery is off centre. Each correction is chosen the way
//! sonographers differ: translate along the array, tilt the probe about its elevation axis, or press
//! harder when the image loses coupling; occasionally a correction overshoots and is corrected back.
//! Per-episode style (delay, tilt preference, gains) and tremor come from the episode seed, so two
//! episodes on the same subject are different valid demonstrations.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sono_control::target::OperatorInput;

use crate::hand::{Delayed, Hand, HandConfig};
use crate::metrics::CENTRED_TOLERANCE_M;

/// What the sonographer reads off one ultrasound frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Perception {
    /// Simulation time of the frame (s).
    pub time_s: f64,
    pub artery: Option<ArteryInView>,
    pub bifurcation_visible: bool,
    /// Share of scanlines coupled to the skin.
    pub coupled_fraction: f64,
}

/// Where the artery is in the image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArteryInView {
    /// Artery centre minus image centre along the probe's x (the array) (m).
    pub lateral_offset_m: f64,
    /// Depth of the artery centre below the face (m).
    pub depth_m: f64,
}

/// The probe as the hand feels it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeState {
    pub time_s: f64,
    pub world_from_probe: Isometry3<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "phase", rename_all = "snake_case")]
pub enum SonographerPhase {
    Scanning,
    /// The bifurcation is in view: stop and hold it.
    Holding {
        since_s: f64,
    },
    Done {
        success: bool,
        reason: &'static str,
    },
}

/// The demonstrator's parameters; the ranges are drawn once per episode.
#[derive(Clone, Debug, PartialEq)]
pub struct SonographerConfig {
    /// Speed up the neck (m/s).
    pub scan_speed_m_per_s: f64,
    /// Nominal pressing force (N) and the most a press correction goes to.
    pub force_target_n: f64,
    pub max_force_target_n: f64,
    /// Lateral speed per metre of artery offset (1/s), drawn per episode in this range.
    pub lateral_gain_per_s: (f64, f64),
    /// The hand's velocity and orientation loops and its tremor.
    pub hand: HandConfig,
    /// Reaction delay range (s).
    pub reaction_delay_s: (f64, f64),
    /// Share of corrections made by tilting rather than translating, range per episode.
    pub tilt_share: (f64, f64),
    pub max_tilt_rad: f64,
    /// Overshoots: how often (1/s), how much larger the correction, how long (s).
    pub overshoot_rate_per_s: f64,
    pub overshoot_gain: f64,
    pub overshoot_duration_s: f64,
    /// Longest time spent centring before the sweep starts anyway (s).
    pub max_centring_s: f64,
    /// How long the bifurcation must stay in view before stopping, and the hold after (s).
    pub confirm_s: f64,
    pub hold_s: f64,
    /// Give up after this far, this long, or this long without the artery in view.
    pub max_scan_length_m: f64,
    pub max_duration_s: f64,
    pub lost_timeout_s: f64,
    /// How often the sonographer decides on a correction (s).
    pub decision_period_s: f64,
}

impl Default for SonographerConfig {
    fn default() -> Self {
        Self {
            scan_speed_m_per_s: 0.005,
            force_target_n: 5.0,
            max_force_target_n: 8.0,
            lateral_gain_per_s: (1.0, 1.8),
            hand: HandConfig {
                velocity_p_n_s_per_m: 400.0,
                velocity_i_n_per_m: 3000.0,
                max_hand_force_n: 10.0,
                orientation_stiffness_nm_per_rad: 3.0,
                orientation_damping_nm_s_per_rad: 0.15,
                max_hand_torque_nm: 0.8,
                tremor_force_n: 0.12,
                tremor_torque_nm: 0.004,
            },
            reaction_delay_s: (0.15, 0.35),
            tilt_share: (0.0, 0.4),
            max_tilt_rad: 8f64.to_radians(),
            overshoot_rate_per_s: 0.08,
            overshoot_gain: 2.5,
            overshoot_duration_s: 0.6,
            max_centring_s: 3.0,
            confirm_s: 0.3,
            hold_s: 1.0,
            max_scan_length_m: 0.10,
            max_duration_s: 40.0,
            lost_timeout_s: 3.0,
            decision_period_s: 0.1,
        }
    }
}

/// The privileged carotid demonstrator.
#[derive(Clone, Debug)]
pub struct ScriptedSonographer {
    pub config: SonographerConfig,
    rng: ChaCha8Rng,
    delay_s: f64,
    tilt_share: f64,
    lateral_gain_per_s: f64,
    seen: Delayed<Perception>,
    phase: SonographerPhase,
    start: Option<ProbeState>,
    last: Option<ProbeState>,
    hand: Hand,
    /// Lateral speed and tilt rate the current correction asks for.
    lateral_speed_m_per_s: f64,
    tilt_rad: f64,
    tilt_rate_rad_per_s: f64,
    force_target_n: f64,
    overshoot_until_s: f64,
    next_decision_s: f64,
    last_artery_s: f64,
    bifurcation_since_s: Option<f64>,
    /// When the artery was first centred (the sweep starts after `confirm_s` more).
    centred_since_s: Option<f64>,
    marks: Vec<(f64, String)>,
}

impl ScriptedSonographer {
    pub fn new(config: SonographerConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5c0e_0ca5);
        let draw = |rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)| rng.random_range(lo..=hi);
        let delay_s = draw(&mut rng, config.reaction_delay_s);
        let tilt_share = draw(&mut rng, config.tilt_share);
        let lateral_gain_per_s = draw(&mut rng, config.lateral_gain_per_s);
        let force_target_n = config.force_target_n;
        let hand = Hand::new(config.hand);
        Self {
            config,
            rng,
            delay_s,
            tilt_share,
            lateral_gain_per_s,
            seen: Delayed::new(delay_s),
            phase: SonographerPhase::Scanning,
            start: None,
            last: None,
            hand,
            lateral_speed_m_per_s: 0.0,
            tilt_rad: 0.0,
            tilt_rate_rad_per_s: 0.0,
            force_target_n,
            overshoot_until_s: f64::NEG_INFINITY,
            next_decision_s: 0.0,
            last_artery_s: f64::NEG_INFINITY,
            bifurcation_since_s: None,
            centred_since_s: None,
            marks: Vec::new(),
        }
    }

    pub fn phase(&self) -> SonographerPhase {
        self.phase
    }

    /// The reaction delay this episode's sonographer has (s).
    pub fn reaction_delay_s(&self) -> f64 {
        self.delay_s
    }

    /// Events the sonographer marked since the last call (time, label).
    pub fn take_marks(&mut self) -> Vec<(f64, String)> {
        std::mem::take(&mut self.marks)
    }

    /// A new ultrasound frame (it is acted on `reaction_delay_s` later).
    pub fn perceive(&mut self, p: Perception) {
        self.seen.push(p.time_s, p);
    }

    /// The newest frame old enough to have been reacted to.
    fn perceived(&mut self, now_s: f64) -> Option<Perception> {
        self.seen.seen(now_s)
    }

    /// Distance scanned up the neck so far (m).
    pub fn scanned_m(&self) -> f64 {
        match (self.start, self.last) {
            (Some(a), Some(b)) => {
                b.world_from_probe.translation.vector.x - a.world_from_probe.translation.vector.x
            }
            _ => 0.0,
        }
    }

    /// One 1 kHz step: the hand wrench and force target.
    pub fn act(&mut self, probe: &ProbeState, dt_s: f64) -> OperatorInput {
        let now = probe.time_s;
        let start = *self.start.get_or_insert(*probe);
        self.estimate_motion(probe, dt_s);
        let seen = self.perceived(now);
        if let Some(p) = &seen {
            self.update_phase(p, now, start.time_s);
            if now >= self.next_decision_s {
                self.decide(p, now, dt_s);
                self.next_decision_s = now + self.config.decision_period_s;
            }
        }
        let moving = matches!(self.phase, SonographerPhase::Scanning);
        // Like a person: centre the artery before starting up the neck, and slow down while it is off
        // centre (full speed within half the tolerance, a fifth of it at twice the tolerance).
        let offset = seen
            .and_then(|p| p.artery)
            .map(|a| a.lateral_offset_m.abs());
        if self.centred_since_s.is_none() && offset.is_some_and(|o| o < 0.5 * CENTRED_TOLERANCE_M) {
            self.centred_since_s = Some(now);
        }
        let started = self
            .centred_since_s
            .is_some_and(|t0| now - t0 >= self.config.confirm_s)
            || now - start.time_s > self.config.max_centring_s;
        let pace = match offset {
            _ if !started => 0.0,
            Some(o) => (1.0 - (o - 0.5 * CENTRED_TOLERANCE_M) / (1.5 * CENTRED_TOLERANCE_M))
                .clamp(0.2, 1.0),
            None => 0.5,
        };
        let r = probe.world_from_probe.rotation;
        let (x_probe, z_probe) = (r * Vector3::x(), r * Vector3::z());
        // Up the neck (world +x) in the tangent plane, plus the centring correction along the array.
        let up = Vector3::x() - z_probe * z_probe.x;
        let up = up.try_normalize(1e-9).unwrap_or_else(Vector3::x);
        let v_des = if moving {
            up * (pace * self.config.scan_speed_m_per_s) + x_probe * self.lateral_speed_m_per_s
        } else {
            Vector3::zeros()
        };
        // Orientation: the start orientation tilted about the probe's elevation axis by the tilt the
        // corrections asked for.
        self.tilt_rad = (self.tilt_rad + self.tilt_rate_rad_per_s * dt_s)
            .clamp(-self.config.max_tilt_rad, self.config.max_tilt_rad);
        let target = start.world_from_probe.rotation
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.tilt_rad);
        let wrench = self.hand.push(&mut self.rng, probe, v_des, &target, dt_s);
        OperatorInput {
            hand_wrench_world: wrench,
            twist_linear_probe_m_per_s: Vector3::zeros(),
            twist_angular_probe_rad_per_s: Vector3::zeros(),
            force_target_n: self.force_target_n,
            clutch: false,
        }
    }

    fn estimate_motion(&mut self, probe: &ProbeState, dt_s: f64) {
        self.hand.feel(probe, dt_s);
        self.last = Some(*probe);
    }

    fn update_phase(&mut self, p: &Perception, now: f64, start_s: f64) {
        // The lost-artery clock starts at the first frame, artery or not.
        if p.artery.is_some() || self.last_artery_s == f64::NEG_INFINITY {
            self.last_artery_s = now;
        }
        match self.phase {
            SonographerPhase::Scanning => {
                if p.bifurcation_visible {
                    let since = *self.bifurcation_since_s.get_or_insert(now);
                    if now - since >= self.config.confirm_s {
                        self.marks.push((now, "bifurcation seen".into()));
                        self.phase = SonographerPhase::Holding { since_s: now };
                    }
                } else {
                    self.bifurcation_since_s = None;
                }
                if now - self.last_artery_s > self.config.lost_timeout_s {
                    self.phase = SonographerPhase::Done {
                        success: false,
                        reason: "lost the artery",
                    };
                } else if self.scanned_m() > self.config.max_scan_length_m
                    || now - start_s > self.config.max_duration_s
                {
                    self.phase = SonographerPhase::Done {
                        success: false,
                        reason: "no bifurcation found",
                    };
                }
            }
            SonographerPhase::Holding { since_s } => {
                if now - since_s >= self.config.hold_s {
                    self.phase = SonographerPhase::Done {
                        success: true,
                        reason: "bifurcation reached",
                    };
                }
            }
            SonographerPhase::Done { .. } => {}
        }
    }

    /// A correction for what the frame shows.
    fn decide(&mut self, p: &Perception, now: f64, _dt_s: f64) {
        let c = &self.config;
        // Overshoot: now and then a correction comes out too large for a moment.
        if self.rng.random::<f64>() < c.overshoot_rate_per_s * c.decision_period_s {
            self.overshoot_until_s = now + c.overshoot_duration_s;
        }
        let gain = self.lateral_gain_per_s
            * if now < self.overshoot_until_s {
                c.overshoot_gain
            } else {
                1.0
            }
            * self.rng.random_range(0.8..1.2);
        // Press: a dropping image (coupling lost) gets more force, back to nominal when coupled.
        if p.coupled_fraction < 0.9 {
            self.force_target_n = (self.force_target_n + 0.5).min(c.max_force_target_n);
        } else if p.coupled_fraction > 0.98 {
            self.force_target_n = (self.force_target_n - 0.1).max(c.force_target_n);
        }
        let Some(a) = p.artery else {
            // Nothing to centre on: keep going straight, let the tilt relax.
            self.lateral_speed_m_per_s = 0.0;
            self.tilt_rate_rad_per_s = -self.tilt_rad.signum() * 1f64.to_radians();
            return;
        };
        if self.rng.random::<f64>() < self.tilt_share {
            // Tilt the beam toward the artery (about the elevation axis): offset / depth radians.
            self.tilt_rate_rad_per_s = gain * a.lateral_offset_m / a.depth_m.max(0.005);
            self.lateral_speed_m_per_s = 0.0;
        } else {
            // Translate toward it, and let any tilt relax slowly.
            self.lateral_speed_m_per_s = gain * a.lateral_offset_m;
            self.tilt_rate_rad_per_s = -self.tilt_rad.signum() * 1f64.to_radians();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_reacts_only_after_its_delay_and_stops_at_the_bifurcation() {
        let mut s = ScriptedSonographer::new(SonographerConfig::default(), 3);
        let delay = s.reaction_delay_s();
        let pose = Isometry3::from_parts(
            Vector3::new(0.6, 0.03, 0.15).into(),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let frame = |t: f64, offset: f64, bif: bool| Perception {
            time_s: t,
            artery: Some(ArteryInView {
                lateral_offset_m: offset,
                depth_m: 0.015,
            }),
            bifurcation_visible: bif,
            coupled_fraction: 1.0,
        };
        s.perceive(frame(0.0, 0.004, false));
        let mut t = 0.0;
        while t < delay - 0.01 {
            s.act(
                &ProbeState {
                    time_s: t,
                    world_from_probe: pose,
                },
                1e-3,
            );
            assert!(
                s.lateral_speed_m_per_s.abs() < 1e-12,
                "reacted before its delay"
            );
            t += 1e-3;
        }
        for _ in 0..50 {
            s.act(
                &ProbeState {
                    time_s: t,
                    world_from_probe: pose,
                },
                1e-3,
            );
            t += 1e-3;
        }
        assert!(s.lateral_speed_m_per_s > 0.0 || s.tilt_rate_rad_per_s > 0.0);
        // The bifurcation in view for longer than the confirmation time: a mark, a hold, success.
        for k in 0..2000 {
            if k % 33 == 0 {
                s.perceive(frame(t, 0.0, true));
            }
            s.act(
                &ProbeState {
                    time_s: t,
                    world_from_probe: pose,
                },
                1e-3,
            );
            t += 1e-3;
        }
        assert_eq!(s.take_marks().len(), 1);
        assert!(matches!(
            s.phase(),
            SonographerPhase::Done { success: true, .. }
        ));
    }
}
