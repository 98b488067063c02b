//! The scripted sonographer's liver protocol: it visits the standard planes in the paper's order
//! (1 to 6, then 7, then 8), each given as a target probe pose, acting only through the hand in assist
//! mode. For each plane it slides the probe along the skin toward the target and turns it toward the
//! target orientation; a plane counts as found when the image shows it (the frame's plane class, seen a
//! reaction delay late) for `confirm_s`. A plane not found within `plane_timeout_s` is marked missed
//! and the next one is tried, as a sonographer would move on.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sono_control::target::OperatorInput;

use crate::hand::{Delayed, Hand, HandConfig};
use crate::sonographer::{ProbeState, SonographerConfig};

/// One plane to visit: its number and target pose (world from probe, on the skin).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneGoal {
    pub plane: u8,
    pub world_from_probe: Isometry3<f64>,
}

/// What the sonographer reads off a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiverPerception {
    pub time_s: f64,
    /// The frame's standard-plane class, 0 for none.
    pub liver_plane: u8,
    pub coupled_fraction: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct LiverConfig {
    /// Largest speed along the skin (m/s) and the speed per metre to go (1/s).
    pub max_speed_m_per_s: f64,
    pub position_gain_per_s: f64,
    pub force_target_n: f64,
    pub reaction_delay_s: (f64, f64),
    /// Per-episode jitter of each target (m, rad): different valid ways to the same plane.
    pub target_jitter_m: f64,
    pub target_jitter_rad: f64,
    pub confirm_s: f64,
    pub plane_timeout_s: f64,
    pub hand: HandConfig,
}

impl Default for LiverConfig {
    fn default() -> Self {
        let carotid = SonographerConfig::default();
        Self {
            max_speed_m_per_s: 0.015,
            position_gain_per_s: 1.0,
            force_target_n: 8.0,
            reaction_delay_s: carotid.reaction_delay_s,
            target_jitter_m: 0.003,
            target_jitter_rad: 3f64.to_radians(),
            confirm_s: 0.5,
            plane_timeout_s: 20.0,
            hand: HandConfig {
                max_hand_torque_nm: 1.5,
                ..carotid.hand
            },
        }
    }
}

/// How a plane went.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PlaneVisit {
    pub plane: u8,
    pub found: bool,
    /// Time from the start of this plane's search (s).
    pub search_s: f64,
}

#[derive(Clone, Debug)]
pub struct LiverSonographer {
    pub config: LiverConfig,
    goals: Vec<PlaneGoal>,
    rng: ChaCha8Rng,
    delay_s: f64,
    hand: Hand,
    seen: Delayed<LiverPerception>,
    current: usize,
    search_start_s: Option<f64>,
    showing_since_s: Option<f64>,
    visits: Vec<PlaneVisit>,
    marks: Vec<(f64, String)>,
}

impl LiverSonographer {
    /// Visits `goals` in order; the targets are jittered once per episode from `seed`.
    pub fn new(goals: Vec<PlaneGoal>, config: LiverConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x11fe_5ca5);
        let (lo, hi) = config.reaction_delay_s;
        let delay_s = rng.random_range(lo..=hi);
        let goals = goals
            .into_iter()
            .map(|g| {
                let mut j = || rng.random_range(-1.0..=1.0);
                let dp = Vector3::new(j(), j(), 0.0) * config.target_jitter_m;
                let dr = Vector3::new(j(), j(), j()) * config.target_jitter_rad;
                PlaneGoal {
                    plane: g.plane,
                    world_from_probe: Isometry3::from_parts(
                        (g.world_from_probe.translation.vector + dp).into(),
                        g.world_from_probe.rotation * UnitQuaternion::from_scaled_axis(dr),
                    ),
                }
            })
            .collect();
        let hand = Hand::new(config.hand);
        Self {
            config,
            goals,
            rng,
            delay_s,
            hand,
            seen: Delayed::new(delay_s),
            current: 0,
            search_start_s: None,
            showing_since_s: None,
            visits: Vec::new(),
            marks: Vec::new(),
        }
    }

    pub fn perceive(&mut self, p: LiverPerception) {
        self.seen.push(p.time_s, p);
    }

    pub fn reaction_delay_s(&self) -> f64 {
        self.delay_s
    }

    /// Every plane has been found or given up on.
    pub fn done(&self) -> bool {
        self.current >= self.goals.len()
    }

    pub fn visits(&self) -> &[PlaneVisit] {
        &self.visits
    }

    pub fn take_marks(&mut self) -> Vec<(f64, String)> {
        std::mem::take(&mut self.marks)
    }

    /// The plane being looked for.
    pub fn goal(&self) -> Option<&PlaneGoal> {
        self.goals.get(self.current)
    }

    fn perceived(&mut self, now_s: f64) -> Option<LiverPerception> {
        self.seen.seen(now_s)
    }

    /// One 1 kHz step.
    pub fn act(&mut self, probe: &ProbeState, dt_s: f64) -> OperatorInput {
        let now = probe.time_s;
        self.hand.feel(probe, dt_s);
        let seen = self.perceived(now);
        let Some(goal) = self.goals.get(self.current).copied() else {
            // All done: hold still.
            let wrench = self.hand.push(
                &mut self.rng,
                probe,
                Vector3::zeros(),
                &probe.world_from_probe.rotation,
                dt_s,
            );
            return OperatorInput {
                hand_wrench_world: wrench,
                force_target_n: self.config.force_target_n,
                ..Default::default()
            };
        };
        let start = *self.search_start_s.get_or_insert(now);
        if let Some(p) = seen {
            if p.liver_plane == goal.plane {
                let since = *self.showing_since_s.get_or_insert(now);
                if now - since >= self.config.confirm_s {
                    self.finish_plane(now, start, true);
                }
            } else {
                self.showing_since_s = None;
            }
        }
        if self.search_start_s.is_some() && now - start > self.config.plane_timeout_s {
            self.finish_plane(now, start, false);
        }
        // Toward the target along the skin, slowing as it gets close; turn toward its orientation.
        let d =
            goal.world_from_probe.translation.vector - probe.world_from_probe.translation.vector;
        let mut v = d * self.config.position_gain_per_s;
        if v.norm() > self.config.max_speed_m_per_s {
            v *= self.config.max_speed_m_per_s / v.norm();
        }
        let wrench = self.hand.push(
            &mut self.rng,
            probe,
            v,
            &goal.world_from_probe.rotation,
            dt_s,
        );
        OperatorInput {
            hand_wrench_world: wrench,
            force_target_n: self.config.force_target_n,
            ..Default::default()
        }
    }

    fn finish_plane(&mut self, now: f64, start: f64, found: bool) {
        let Some(goal) = self.goals.get(self.current) else {
            return;
        };
        let plane = goal.plane;
        self.visits.push(PlaneVisit {
            plane,
            found,
            search_s: now - start,
        });
        self.marks.push((
            now,
            if found {
                format!("plane {plane}")
            } else {
                format!("plane {plane} not found")
            },
        ));
        self.current += 1;
        self.search_start_s = None;
        self.showing_since_s = None;
    }
}
