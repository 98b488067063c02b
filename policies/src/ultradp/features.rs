//! What UltraDP's networks read and write, as plain vectors, built the same way from a recorded step
//! (training) and from a live observation (run time):
//! - one step's observation ([`STEP_FEATURES`] values): the frozen landmark encoder's features of the
//!   ultrasound frame, the wrist RGB-D frame pooled into a grid, the probe pose (position from the
//!   episode's first pose, in the world frame, and the 6-D rotation of Zhou et al.), the compensated
//!   contact wrench (probe frame);
//! - one action ([`ACTION_DIM`] values): the probe-frame pose increment (translation and 6-D rotation)
//!   and the pressing force;
//! - [`Normaliser`]: observations to zero mean and unit spread, actions to [-1, 1] (min-max, as Chi et
//!   al.'s diffusion policy), fitted on the training episodes;
//! - [`Inputs`]: which observation groups a model sees (the ablations zero the others).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use sono_decide::{Action, Observation, RgbdImage};

/// Features of the landmark encoder (its `feature_dim`).
pub const ULTRASOUND_FEATURES: usize = 128;
/// The wrist frame is pooled into a `WRIST_GRID x WRIST_GRID` grid of mean colour and mean valid depth.
pub const WRIST_GRID: usize = 4;
pub const WRIST_FEATURES: usize = WRIST_GRID * WRIST_GRID * 4;
pub const POSE_FEATURES: usize = 9;
pub const WRENCH_FEATURES: usize = 6;
pub const STEP_FEATURES: usize =
    ULTRASOUND_FEATURES + WRIST_FEATURES + POSE_FEATURES + WRENCH_FEATURES;
/// Translation (3), 6-D rotation (6), pressing force (1).
pub const ACTION_DIM: usize = 10;
/// Depth where the wrist camera sees nothing valid in a cell (its far limit, m).
const NO_DEPTH_M: f32 = 0.5;

/// Which observation groups a model reads; a group left out is zero after normalisation (so every
/// variant has the same network shape).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inputs {
    pub ultrasound: bool,
    pub wrist: bool,
    pub pose: bool,
    pub wrench: bool,
}

impl Inputs {
    pub const ALL: Inputs = Inputs {
        ultrasound: true,
        wrist: true,
        pose: true,
        wrench: true,
    };

    /// The feature ranges of one step left out.
    fn masked(&self) -> Vec<std::ops::Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for (on, n) in [
            (self.ultrasound, ULTRASOUND_FEATURES),
            (self.wrist, WRIST_FEATURES),
            (self.pose, POSE_FEATURES),
            (self.wrench, WRENCH_FEATURES),
        ] {
            if !on {
                out.push(start..start + n);
            }
            start += n;
        }
        out
    }

    /// Zeroes the left-out groups of a normalised step.
    pub fn apply(&self, step: &mut [f32]) {
        for r in self.masked() {
            step[r].fill(0.0);
        }
    }
}

/// One step's observation features. `ultrasound` is the encoder's feature vector of the observation's
/// frame (zeros without one); `world_from_start` the probe's first pose of the episode.
pub fn step_features(
    observation: &Observation,
    ultrasound: Option<&[f32]>,
    world_from_start: &Isometry3<f64>,
) -> Vec<f32> {
    let mut v = Vec::with_capacity(STEP_FEATURES);
    match ultrasound {
        Some(f) if f.len() == ULTRASOUND_FEATURES => v.extend_from_slice(f),
        _ => v.extend(std::iter::repeat_n(0.0, ULTRASOUND_FEATURES)),
    }
    match observation.wrist.as_deref() {
        Some(w) => v.extend(wrist_features(w)),
        None => v.extend(std::iter::repeat_n(0.0, WRIST_FEATURES)),
    }
    let pose = &observation.sensed.world_from_probe;
    let from_start = pose.translation.vector - world_from_start.translation.vector;
    v.extend(from_start.iter().map(|x| *x as f32));
    v.extend(six_d(&pose.rotation).iter().map(|x| *x as f32));
    match &observation.sensed.wrench_probe {
        Some(w) => v.extend(
            w.force_n
                .iter()
                .chain(w.torque_nm.iter())
                .map(|x| *x as f32),
        ),
        None => v.extend([0.0; WRENCH_FEATURES]),
    }
    debug_assert_eq!(v.len(), STEP_FEATURES);
    v
}

/// Mean colour (over 255) and mean valid depth (m) of each grid cell, colour cells first.
pub fn wrist_features(w: &RgbdImage) -> Vec<f32> {
    let g = WRIST_GRID;
    let mut colour = vec![0.0f64; g * g * 3];
    let mut pixels = vec![0u32; g * g];
    let mut depth = vec![0.0f64; g * g];
    let mut valid = vec![0u32; g * g];
    for v in 0..w.height {
        for u in 0..w.width {
            let cell = (v * g / w.height.max(1)) * g + u * g / w.width.max(1);
            let k = v * w.width + u;
            if let Some(rgb) = w.rgb.get(3 * k..3 * k + 3) {
                for c in 0..3 {
                    colour[3 * cell + c] += f64::from(rgb[c]);
                }
                pixels[cell] += 1;
            }
            if let Some(d) = w.depth_m.get(k).filter(|d| d.is_finite()) {
                depth[cell] += f64::from(*d);
                valid[cell] += 1;
            }
        }
    }
    let mut out = Vec::with_capacity(WRIST_FEATURES);
    for cell in 0..g * g {
        let n = f64::from(pixels[cell].max(1));
        out.extend((0..3).map(|c| (colour[3 * cell + c] / n / 255.0) as f32));
    }
    for cell in 0..g * g {
        out.push(if valid[cell] > 0 {
            (depth[cell] / f64::from(valid[cell])) as f32
        } else {
            NO_DEPTH_M
        });
    }
    out
}

/// The first two columns of a rotation matrix (Zhou et al.'s continuous 6-D representation).
pub fn six_d(r: &UnitQuaternion<f64>) -> [f64; 6] {
    let m = r.to_rotation_matrix();
    let m = m.matrix();
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    ]
}

/// The rotation of a 6-D vector: Gram-Schmidt on its two columns; `None` when they are degenerate.
pub fn from_six_d(v: &[f64]) -> Option<UnitQuaternion<f64>> {
    let a = Vector3::new(v[0], v[1], v[2]).try_normalize(1e-9)?;
    let b = Vector3::new(v[3], v[4], v[5]);
    let b = (b - a * a.dot(&b)).try_normalize(1e-9)?;
    let c = a.cross(&b);
    let m = Matrix3::from_columns(&[a, b, c]);
    Some(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}

/// An action as the networks' vector.
pub fn action_vector(a: &Action) -> [f32; ACTION_DIM] {
    let t = a.probe_delta.translation.vector;
    let r = six_d(&a.probe_delta.rotation);
    [
        t.x as f32,
        t.y as f32,
        t.z as f32,
        r[0] as f32,
        r[1] as f32,
        r[2] as f32,
        r[3] as f32,
        r[4] as f32,
        r[5] as f32,
        a.pressing_force_n() as f32,
    ]
}

/// The action of a network's vector (a degenerate rotation reads as none).
pub fn action_from_vector(v: &[f32]) -> Action {
    let v: Vec<f64> = v.iter().map(|x| f64::from(*x)).collect();
    let rotation = from_six_d(&v[3..9]).unwrap_or_else(UnitQuaternion::identity);
    Action::new(
        Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), rotation),
        v[9],
    )
}

/// The smallest half-range an action dimension is normalised by: a dimension the demonstrations
/// hardly vary (the force target, the rotation's unchanged entries) would otherwise blow its noise
/// up to the whole [-1, 1] range. Translation 0.1 mm, rotation entries 1e-3, force 0.1 N.
const MIN_HALF_RANGE: [f32; ACTION_DIM] =
    [1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 0.1];

/// The normalisation fitted on the training data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normaliser {
    pub observation_mean: Vec<f32>,
    pub observation_std: Vec<f32>,
    /// Actions map `mid +- half_range` to [-1, 1].
    pub action_mid: Vec<f32>,
    pub action_half_range: Vec<f32>,
}

impl Normaliser {
    /// Fitted on `steps` (each [`STEP_FEATURES`] long) and `actions` (each [`ACTION_DIM`] long).
    pub fn fit<'a>(
        steps: impl Iterator<Item = &'a [f32]>,
        actions: impl Iterator<Item = &'a [f32]>,
    ) -> Self {
        let mut sum = vec![0.0f64; STEP_FEATURES];
        let mut sq = vec![0.0f64; STEP_FEATURES];
        let mut n = 0usize;
        for s in steps {
            for (k, x) in s.iter().enumerate() {
                sum[k] += f64::from(*x);
                sq[k] += f64::from(*x).powi(2);
            }
            n += 1;
        }
        let n = n.max(1) as f64;
        let observation_mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let observation_std = sum
            .iter()
            .zip(&sq)
            .map(|(s, q)| ((q / n - (s / n).powi(2)).max(0.0).sqrt().max(1e-6)) as f32)
            .collect();
        let mut lo = [f32::INFINITY; ACTION_DIM];
        let mut hi = [f32::NEG_INFINITY; ACTION_DIM];
        for a in actions {
            for k in 0..ACTION_DIM {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(a[k]);
            }
        }
        let (mut action_mid, mut action_half_range) = (Vec::new(), Vec::new());
        for k in 0..ACTION_DIM {
            let (l, h) = if lo[k] <= hi[k] {
                (lo[k], hi[k])
            } else {
                (0.0, 0.0)
            };
            action_mid.push((l + h) / 2.0);
            action_half_range.push(((h - l) / 2.0).max(MIN_HALF_RANGE[k]));
        }
        Self {
            observation_mean,
            observation_std,
            action_mid,
            action_half_range,
        }
    }

    /// A step normalised, its left-out groups zeroed.
    pub fn observation(&self, step: &[f32], inputs: &Inputs) -> Vec<f32> {
        let mut v: Vec<f32> = step
            .iter()
            .enumerate()
            .map(|(k, x)| (x - self.observation_mean[k]) / self.observation_std[k])
            .collect();
        inputs.apply(&mut v);
        v
    }

    pub fn action(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .enumerate()
            .map(|(k, x)| (x - self.action_mid[k]) / self.action_half_range[k])
            .collect()
    }

    pub fn denormalise_action(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .enumerate()
            .map(|(k, x)| self.action_mid[k] + x * self.action_half_range[k])
            .collect()
    }

    /// The lengths fit the feature layout.
    pub fn check(&self) -> Result<(), String> {
        let ok = self.observation_mean.len() == STEP_FEATURES
            && self.observation_std.len() == STEP_FEATURES
            && self.action_mid.len() == ACTION_DIM
            && self.action_half_range.len() == ACTION_DIM;
        let finite = self
            .observation_mean
            .iter()
            .chain(&self.observation_std)
            .chain(&self.action_mid)
            .chain(&self.action_half_range)
            .all(|x| x.is_finite());
        let positive = self
            .observation_std
            .iter()
            .chain(&self.action_half_range)
            .all(|x| *x > 0.0);
        match (ok, finite && positive) {
            (false, _) => Err(format!(
                "normaliser lengths {} / {} / {} / {}, expected {STEP_FEATURES} and {ACTION_DIM}",
                self.observation_mean.len(),
                self.observation_std.len(),
                self.action_mid.len(),
                self.action_half_range.len()
            )),
            (true, false) => Err("normaliser values must be finite, spreads positive".into()),
            (true, true) => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use sono_decide::Sensed;
    use std::sync::Arc;

    #[test]
    fn an_action_survives_its_vector() {
        let a = Action::new(
            Isometry3::from_parts(
                Translation3::new(0.001, -0.0005, 0.0002),
                UnitQuaternion::from_euler_angles(0.01, -0.02, 0.03),
            ),
            6.5,
        );
        let back = action_from_vector(&action_vector(&a));
        assert!(
            (back.probe_delta.translation.vector - a.probe_delta.translation.vector).norm() < 1e-9
        );
        assert!(back.probe_delta.rotation.angle_to(&a.probe_delta.rotation) < 1e-6);
        assert!((back.pressing_force_n() - 6.5).abs() < 1e-6);
        // A degenerate rotation reads as none, not NaN.
        let mut v = action_vector(&a);
        v[3..9].fill(0.0);
        assert_eq!(
            action_from_vector(&v).probe_delta.rotation,
            UnitQuaternion::identity()
        );
    }

    #[test]
    fn normalising_maps_the_training_range_to_unit_and_back() {
        let actions: Vec<[f32; ACTION_DIM]> = (0..5)
            .map(|i| {
                let f = i as f32;
                [1e-3 * f, 0.0, -1e-3 * f, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 5.0]
            })
            .collect();
        let steps = [vec![1.0f32; STEP_FEATURES], vec![3.0; STEP_FEATURES]];
        let n = Normaliser::fit(steps.iter().map(|s| &s[..]), actions.iter().map(|a| &a[..]));
        n.check().unwrap();
        let lo = n.action(&actions[0]);
        let hi = n.action(&actions[4]);
        assert!(
            (lo[0] + 1.0).abs() < 1e-5 && (hi[0] - 1.0).abs() < 1e-5,
            "{lo:?} {hi:?}"
        );
        // A constant dimension sits at 0 and is not blown up.
        assert!(lo[9].abs() < 1e-6 && hi[1].abs() < 1e-6);
        let back = n.denormalise_action(&n.action(&actions[3]));
        assert!((back[0] - actions[3][0]).abs() < 1e-7);
        let o = n.observation(&steps[1], &Inputs::ALL);
        assert!((o[0] - 1.0).abs() < 1e-5, "{}", o[0]);
        let without_wrench = Inputs {
            wrench: false,
            ..Inputs::ALL
        };
        let o = n.observation(&steps[1], &without_wrench);
        assert!(
            o[STEP_FEATURES - WRENCH_FEATURES..]
                .iter()
                .all(|x| *x == 0.0)
        );
        assert!(
            o[..STEP_FEATURES - WRENCH_FEATURES]
                .iter()
                .all(|x| *x != 0.0)
        );
    }

    #[test]
    fn the_step_layout_reads_pose_and_wrench_where_they_belong() {
        let start = Isometry3::translation(0.5, 0.1, 0.2);
        let wrist = RgbdImage {
            time_s: 0.0,
            width: 8,
            height: 8,
            rgb: vec![255; 8 * 8 * 3],
            depth_m: (0..64)
                .map(|k| if k == 0 { f32::NAN } else { 0.1 })
                .collect(),
        };
        let sensed = Sensed {
            time_s: 1.0,
            q_rad: sono_sim::robot::model::JointVector::zeros(),
            world_from_probe: Isometry3::translation(0.51, 0.1, 0.2),
            ft_raw_sensor: sono_sim::ft_sensor::Wrench::ZERO,
            wrench_probe: Some(sono_sim_wrench(-5.0)),
            contact: Some(sono_decide::ContactGuess {
                point_probe: Point3::origin(),
                normal_probe: Vector3::z(),
            }),
            inspiration: None,
        };
        let obs = Observation::new(sensed, None, Some(Arc::new(wrist)));
        let v = step_features(&obs, Some(&[0.5; ULTRASOUND_FEATURES]), &start);
        assert_eq!(v.len(), STEP_FEATURES);
        assert!((v[0] - 0.5).abs() < 1e-6, "the encoder's features first");
        let w = ULTRASOUND_FEATURES;
        assert!((v[w] - 1.0).abs() < 1e-6, "colour over 255");
        assert!(
            (v[w + 48] - 0.1).abs() < 1e-6,
            "the NaN pixel is left out of the depth mean"
        );
        let p = w + WRIST_FEATURES;
        assert!((v[p] - 0.01).abs() < 1e-6, "x from the start");
        assert_eq!(&v[p + 3..p + 9], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert!((v[STEP_FEATURES - 4] + 5.0).abs() < 1e-6, "force z");
    }

    fn sono_sim_wrench(fz: f64) -> sono_sim::ft_sensor::Wrench {
        sono_sim::ft_sensor::Wrench {
            force_n: Vector3::new(0.0, 0.0, fz),
            torque_nm: Vector3::zeros(),
        }
    }
}
