//! The visual-servoing baseline (UltraDP's rule-based comparison): the landmark encoder locates the
//! common carotid in each new frame, and a rule moves the probe up the neck while it steers the artery
//! back to the image's centre line, under the force controller's constant pressing force. It stops when
//! the encoder has seen the bifurcation in a few frames running, and gives up when the artery has been
//! out of view too long or the probe has gone too far. It reads what a robot has: the ultrasound image
//! (through the encoder), its own kinematic pose, and the patient's head-to-foot direction on the bed
//! (world +x), never the simulation's truth.

use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};
use sono_decide::{
    Action, Decision, EpisodeContext, Explanation, Observation, PlannedPath, Policy,
};

use crate::encoder::{Detector, Landmarks};
use crate::watch::{ScanWatch, WatchConfig};

/// The rule's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ServoConfig {
    /// Width of the ultrasound image (m): the linear array's aperture.
    pub image_width_m: f64,
    /// Speed up the neck while the artery is centred (m/s).
    pub scan_speed_m_per_s: f64,
    /// Lateral speed per metre of artery offset (1/s), and its bound (m/s).
    pub lateral_gain_per_s: f64,
    pub max_lateral_speed_m_per_s: f64,
    /// Pressing force held (N).
    pub pressing_force_n: f64,
    /// Detection thresholds and when the scan ends.
    pub watch: WatchConfig,
}

impl ServoConfig {
    /// The settings for an image `image_width_m` wide: the scripted sonographer's speed, force and
    /// centring gain (sono_scan's `SonographerConfig`), without its hand.
    pub fn for_width(image_width_m: f64) -> Self {
        Self {
            image_width_m,
            scan_speed_m_per_s: 0.005,
            lateral_gain_per_s: 1.5,
            max_lateral_speed_m_per_s: 0.01,
            pressing_force_n: 5.0,
            watch: WatchConfig::default(),
        }
    }
}

/// The visual-servoing decision maker.
#[derive(Debug)]
pub struct VisualServo {
    pub config: ServoConfig,
    detector: Arc<Detector>,
    watch: ScanWatch,
    period_s: f64,
    /// The last step taken: from where, and the probe-frame translation (m).
    last_step: Option<(f64, Isometry3<f64>, Vector3<f64>)>,
}

impl VisualServo {
    pub fn new(config: ServoConfig, detector: Arc<Detector>) -> Self {
        Self {
            watch: ScanWatch::new(config.watch.clone()),
            config,
            detector,
            period_s: sono_decide::DECISION_PERIOD_S,
            last_step: None,
        }
    }

    /// What the encoder saw in the newest frame.
    pub fn seen(&self) -> Option<Landmarks> {
        self.watch.seen()
    }
}

impl Policy for VisualServo {
    fn name(&self) -> &str {
        "vs"
    }

    fn reset(&mut self, context: &EpisodeContext) {
        self.watch.reset(context);
        self.period_s = context.decision_period_s;
        self.last_step = None;
    }

    fn act(&mut self, observation: &Observation) -> Decision {
        self.watch.look(&self.detector, observation);
        let force_n = self.config.pressing_force_n;
        let world_from_probe = &observation.sensed.world_from_probe;
        if self
            .watch
            .check(observation.time_s(), world_from_probe)
            .is_some()
        {
            return Decision::one(Action::hold(force_n));
        }
        let artery = self.watch.artery();
        let step = servo_step(
            &self.config,
            artery.as_ref(),
            world_from_probe,
            self.period_s,
        );
        let step = Vector3::new(step.x, step.y, 0.0);
        self.last_step = Some((observation.time_s(), *world_from_probe, step));
        Decision::one(Action::new(
            Isometry3::translation(step.x, step.y, 0.0),
            force_n,
        ))
    }

    fn finished(&self) -> Option<String> {
        self.watch.finished()
    }

    fn explain(&self) -> Option<Explanation> {
        let plan = self.last_step.map(|(t, from, step)| PlannedPath {
            planned_at_s: t,
            world_from_probe: vec![from, from * Isometry3::translation(step.x, step.y, step.z)],
            executed: 1,
        });
        let activity = match (self.watch.finished(), self.watch.artery(), self.last_step) {
            (Some(why), _, _) => format!("stopped: {why}"),
            (None, None, _) => "artery not detected: holding still until it shows".into(),
            (None, Some(a), Some((_, _, step))) => format!(
                "artery {:+.1} mm off centre; step {:+.2} mm across, {:+.2} mm up the neck",
                (a.lateral_share - 0.5) * self.config.image_width_m * 1e3,
                step.x * 1e3,
                step.y * 1e3
            ),
            (None, Some(_), None) => "waiting for the first decision".into(),
        };
        Some(Explanation {
            seen: self.watch.seen_landmarks(),
            plan,
            guidance_probe_m: None,
            activity,
            finished: self.watch.finished(),
            ..Explanation::default()
        })
    }
}

/// The rule: the probe-frame translation of one decision period (`period_s`) for the artery the
/// encoder detected (`None`: not in view). Centre first, then go up the neck: full speed within
/// 1.25 mm of the centre line, none past 5 mm; without the artery, hold still and wait for it. Up the
/// neck is world +x seen from the probe, in the plane of its face.
pub fn servo_step(
    c: &ServoConfig,
    artery: Option<&Landmarks>,
    world_from_probe: &Isometry3<f64>,
    period_s: f64,
) -> Vector3<f64> {
    let Some(a) = artery else {
        return Vector3::zeros();
    };
    let offset_m = (a.lateral_share - 0.5) * c.image_width_m;
    let lateral_m_per_s = (c.lateral_gain_per_s * offset_m)
        .clamp(-c.max_lateral_speed_m_per_s, c.max_lateral_speed_m_per_s);
    let pace = (1.0 - (offset_m.abs() - 0.00125) / 0.00375).clamp(0.0, 1.0);
    let up = world_from_probe.rotation.inverse() * Vector3::x();
    let up = Vector3::new(up.x, up.y, 0.0)
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::y);
    (up * (pace * c.scan_speed_m_per_s) + Vector3::x() * lateral_m_per_s) * period_s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn artery(lateral_share: f64) -> Landmarks {
        Landmarks {
            artery_probability: 0.9,
            lateral_share,
            depth_share: 0.4,
            bifurcation_probability: 0.1,
        }
    }

    #[test]
    fn the_rule_steers_toward_the_artery_and_goes_up_the_neck_once_centred() {
        let c = ServoConfig::for_width(0.038);
        // A probe with its face down and its elevation axis (y) along the neck.
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.2),
            UnitQuaternion::from_euler_angles(
                std::f64::consts::PI,
                0.0,
                -std::f64::consts::FRAC_PI_2,
            ),
        );
        let up = pose.rotation.inverse() * Vector3::x();
        assert!(up.y.abs() > 0.99, "{up}");
        let right = servo_step(&c, Some(&artery(0.7)), &pose, 0.1);
        let left = servo_step(&c, Some(&artery(0.3)), &pose, 0.1);
        assert!(right.x > 0.0 && left.x < 0.0, "{right} {left}");
        // 7.6 mm off centre: steer only; centred: scan speed up the neck, no lateral motion.
        assert!(right.dot(&up).abs() < 1e-12);
        let centred = servo_step(&c, Some(&artery(0.5)), &pose, 0.1);
        assert!((centred.dot(&up) - 0.0005).abs() < 1e-9 && centred.x.abs() < 1e-12);
        assert_eq!(servo_step(&c, None, &pose, 0.1), Vector3::zeros());
    }
}
