//! The expert's ghost: its recorded attempt on the trainee's subject, read as a track that the app
//! draws beside the trainee (the probe's pose and its image at the trainee's time since the hand-over,
//! the frame it took nearest to the trainee's probe, the distance to its path) and that the debrief
//! compares with ([`super::debrief::compare`]).

use nalgebra::{Isometry3, Translation3, Vector3};

use super::trace::{Trace, TraceFrame};

/// An expert's attempt as a ghost: its trace, and where the probe was at each of its frames.
#[derive(Clone, Debug)]
pub struct GhostTrack {
    pub trace: Trace,
    /// Who the expert was (`scripted`, `policy:NAME`).
    pub expert: String,
    /// Each frame's probe position (world, m), by frame index; frames without a pose are left out.
    places: Vec<(Vector3<f64>, usize)>,
}

impl GhostTrack {
    pub fn new(trace: Trace, expert: &str) -> Self {
        let places = trace
            .frames
            .iter()
            .enumerate()
            .filter_map(|(i, f)| trace.position_at(f.time_s).map(|p| (p, i)))
            .collect();
        Self {
            trace,
            expert: expert.to_string(),
            places,
        }
    }

    /// From the expert's hand-over to the end of its attempt (s).
    pub fn duration_s(&self) -> f64 {
        self.trace.duration_s()
    }

    /// The expert's probe pose `since_s` after its hand-over: interpolated between its samples, its
    /// first pose before them and its last after them. None if it recorded no pose.
    pub fn pose_at(&self, since_s: f64) -> Option<Isometry3<f64>> {
        let poses = &self.trace.world_from_probe;
        let t = self.trace.start_s + since_s;
        let i = poses.partition_point(|(ti, _)| *ti <= t);
        match (i.checked_sub(1).and_then(|k| poses.get(k)), poses.get(i)) {
            (Some((ta, a)), Some((tb, b))) => {
                let s = ((t - ta) / (tb - ta).max(1e-12)).clamp(0.0, 1.0);
                let translation = a.translation.vector.lerp(&b.translation.vector, s);
                let rotation = a.rotation.slerp(&b.rotation, s);
                Some(Isometry3::from_parts(
                    Translation3::from(translation),
                    rotation,
                ))
            }
            (Some((_, a)), None) => Some(*a),
            (None, Some((_, b))) => Some(*b),
            (None, None) => None,
        }
    }

    /// The expert's newest frame `since_s` after its hand-over (its first before it).
    pub fn frame_at(&self, since_s: f64) -> Option<&TraceFrame> {
        let frames = &self.trace.frames;
        let t = self.trace.start_s + since_s;
        let i = frames.partition_point(|f| f.time_s <= t);
        frames.get(i.saturating_sub(1))
    }

    /// The expert's frame taken nearest to `position_m` (world), and how far from it its probe was
    /// (m): the frame to compare a trainee's with at that place.
    pub fn nearest_frame(&self, position_m: &Vector3<f64>) -> Option<(&TraceFrame, f64)> {
        self.places
            .iter()
            .map(|(p, i)| ((p - position_m).norm(), *i))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(d, i)| (&self.trace.frames[i], d))
    }

    /// How far `position_m` is from the nearest place on the expert's path (m).
    pub fn distance_to_path_m(&self, position_m: &Vector3<f64>) -> Option<f64> {
        self.trace
            .world_from_probe
            .iter()
            .map(|(_, p)| (p.translation.vector - position_m).norm())
            .min_by(f64::total_cmp)
    }

    /// The expert's path (world, m), a position every `step_s` at most.
    pub fn path_m(&self, step_s: f64) -> Vec<Vector3<f64>> {
        let mut out = Vec::new();
        let mut next = f64::NEG_INFINITY;
        for (t, p) in &self.trace.world_from_probe {
            if *t >= next {
                out.push(p.translation.vector);
                next = t + step_s;
            }
        }
        if let Some((_, last)) = self.trace.world_from_probe.last() {
            out.push(last.translation.vector);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use sono_imaging::truth::FrameTruth;
    use std::sync::Arc;

    fn frame(time_s: f64, value: u8) -> TraceFrame {
        TraceFrame {
            time_s,
            width: 2,
            height: 1,
            pixels: Arc::new(vec![value; 2]),
            truth: FrameTruth {
                px_per_mm: [1.0, 1.0],
                lumens: Vec::new(),
                artery_present: false,
                bifurcation_visible: false,
                coupled_fraction: 1.0,
                label_share: Vec::new(),
                visible: Vec::new(),
                liver_plane: 0,
                intercostal: false,
            },
        }
    }

    /// A ghost handed over at 10 s that slides 0.1 m along x over 1 s while turning 90 degrees about
    /// z, with a frame every 0.25 s.
    fn ghost() -> GhostTrack {
        let pose = |s: f64| {
            Isometry3::from_parts(
                Translation3::new(0.1 * s, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, s * std::f64::consts::FRAC_PI_2),
            )
        };
        let trace = Trace {
            start_s: 10.0,
            end_s: 11.0,
            world_from_probe: (0..=10)
                .map(|k| (10.0 + k as f64 * 0.1, pose(k as f64 * 0.1)))
                .collect(),
            frames: (0..=4)
                .map(|k| frame(10.0 + k as f64 * 0.25, k as u8))
                .collect(),
            ..Trace::default()
        };
        GhostTrack::new(trace, "scripted")
    }

    #[test]
    fn the_pose_is_interpolated_on_the_time_since_the_hand_over_and_held_at_the_ends() {
        let g = ghost();
        let p = g.pose_at(0.55).unwrap();
        assert!((p.translation.x - 0.055).abs() < 1e-12, "{p}");
        let angle = p.rotation.angle();
        assert!(
            (angle - 0.55 * std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "{angle}"
        );
        assert!(g.pose_at(-3.0).unwrap().translation.x.abs() < 1e-12);
        assert!((g.pose_at(50.0).unwrap().translation.x - 0.1).abs() < 1e-12);
        assert!(
            GhostTrack::new(Trace::default(), "scripted")
                .pose_at(0.0)
                .is_none()
        );
    }

    #[test]
    fn frames_by_time_and_by_place() {
        let g = ghost();
        // The newest frame at the time; the first before the hand-over.
        assert_eq!(g.frame_at(0.6).unwrap().pixels[0], 2);
        assert_eq!(g.frame_at(-1.0).unwrap().pixels[0], 0);
        assert_eq!(g.frame_at(9.0).unwrap().pixels[0], 4);
        // Nearest the place: the last frame was taken at x = 0.1 m.
        let (f, d) = g.nearest_frame(&Vector3::new(0.1, 0.01, 0.0)).unwrap();
        assert_eq!(f.pixels[0], 4);
        assert!((d - 0.01).abs() < 1e-12, "{d}");
        let d = g.distance_to_path_m(&Vector3::new(0.5, 0.0, 0.0)).unwrap();
        assert!((d - 0.4).abs() < 1e-12, "{d}");
        // The path at most every 0.25 s (0, 0.3, 0.6, 0.9 s), with its end.
        let path = g.path_m(0.25);
        assert_eq!(path.len(), 5, "{path:?}");
        assert!((path[4].x - 0.1).abs() < 1e-12);
    }
}
