//! A 6-axis force/torque sensor between flange and probe (ATI Mini40-like), and the payload calibration
//! that turns its raw readings into the contact wrench controllers need.
//!
//! Convention: the sensor reports the wrench that the tool side exerts on it, in the sensor frame, about
//! the sensor origin: `F = F_contact + m g - m a_com` (and the matching moment), plus bias and noise. With
//! the probe pressing into tissue the contact force points back out of the tissue, along -z of the probe.

use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::robot::model::LinkInertia;

/// A force and a moment, in a frame and about a point that the holder's name says.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Wrench {
    pub force_n: Vector3<f64>,
    pub torque_nm: Vector3<f64>,
}

impl Wrench {
    pub const ZERO: Wrench = Wrench {
        force_n: Vector3::new(0.0, 0.0, 0.0),
        torque_nm: Vector3::new(0.0, 0.0, 0.0),
    };

    /// The same wrench about another point `p` (same frame): `M' = M - p x F`.
    pub fn about(&self, p: &Vector3<f64>) -> Wrench {
        Wrench {
            force_n: self.force_n,
            torque_nm: self.torque_nm - p.cross(&self.force_n),
        }
    }

    /// Expressed in a frame rotated by `new_from_old`.
    pub fn rotated(&self, new_from_old: &UnitQuaternion<f64>) -> Wrench {
        Wrench {
            force_n: new_from_old * self.force_n,
            torque_nm: new_from_old * self.torque_nm,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.force_n
            .iter()
            .chain(self.torque_nm.iter())
            .all(|v| v.is_finite())
    }

    pub fn as_array(&self) -> [f64; 6] {
        let (f, t) = (self.force_n, self.torque_nm);
        [f.x, f.y, f.z, t.x, t.y, t.z]
    }
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n + o.force_n,
            torque_nm: self.torque_nm + o.torque_nm,
        }
    }
}

impl std::ops::Sub for Wrench {
    type Output = Wrench;
    fn sub(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n - o.force_n,
            torque_nm: self.torque_nm - o.torque_nm,
        }
    }
}

/// Noise and bias of the sensor. Defaults: Mini40 SI-40-2 resolution is 0.01 N / 0.000125 N m
/// (ATI datasheet); noise is set a few counts above it, bias as after a day without re-zeroing.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FtSensorConfig {
    pub force_noise_std_n: f64,
    pub torque_noise_std_nm: f64,
    /// Each bias component is drawn uniformly within +- this.
    pub force_bias_max_n: f64,
    pub torque_bias_max_nm: f64,
}

impl Default for FtSensorConfig {
    fn default() -> Self {
        Self {
            force_noise_std_n: 0.03,
            torque_noise_std_nm: 0.0005,
            force_bias_max_n: 0.8,
            torque_bias_max_nm: 0.02,
        }
    }
}

impl crate::validate::Validate for FtSensorConfig {
    fn check(&self, c: &mut crate::validate::Checker) {
        // A Mini40 reads 0.01 N; its range is 40-80 N: noise or bias past these is a broken sensor.
        // Every real sensor has some noise, and the supervisor tells a hung driver by a reading that
        // stops changing: zero noise would look frozen.
        let why = "noise std; a real ADC is never silent";
        c.range("force_noise_std_n", self.force_noise_std_n, 1e-4, 1.0, why);
        c.range(
            "torque_noise_std_nm",
            self.torque_noise_std_nm,
            1e-6,
            0.05,
            why,
        );
        c.range(
            "force_bias_max_n",
            self.force_bias_max_n,
            0.0,
            5.0,
            "bias bound",
        );
        c.range(
            "torque_bias_max_nm",
            self.torque_bias_max_nm,
            0.0,
            0.5,
            "bias bound",
        );
    }
}

/// The sensor's own state: its bias and its noise stream.
#[derive(Clone, Debug)]
pub struct FtSensor {
    pub config: FtSensorConfig,
    bias: Wrench,
    rng: ChaCha8Rng,
    force_noise: Normal<f64>,
    torque_noise: Normal<f64>,
}

impl FtSensor {
    pub fn new(config: FtSensorConfig, seed: u64) -> Result<Self, SimError> {
        let normal = |std: f64, what: &str| {
            Normal::new(0.0, std).map_err(|_| {
                SimError::invalid(format!("F/T sensor {what} must be >= 0, got {std}"))
            })
        };
        let force_noise = normal(config.force_noise_std_n, "force_noise_std_n")?;
        let torque_noise = normal(config.torque_noise_std_nm, "torque_noise_std_nm")?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = |max: f64| {
            if max > 0.0 {
                rand::Rng::random_range(&mut rng, -max..max)
            } else {
                0.0
            }
        };
        let bias = Wrench {
            force_n: Vector3::new(
                uniform(config.force_bias_max_n),
                uniform(config.force_bias_max_n),
                uniform(config.force_bias_max_n),
            ),
            torque_nm: Vector3::new(
                uniform(config.torque_bias_max_nm),
                uniform(config.torque_bias_max_nm),
                uniform(config.torque_bias_max_nm),
            ),
        };
        Ok(Self {
            config,
            bias,
            rng,
            force_noise,
            torque_noise,
        })
    }

    /// The true bias (ground truth for tests; a controller must estimate it).
    pub fn true_bias(&self) -> Wrench {
        self.bias
    }

    /// A reading: the true wrench plus bias and noise.
    pub fn measure(&mut self, true_wrench_sensor: &Wrench) -> Wrench {
        let rng = &mut self.rng;
        let f = Vector3::from_fn(|_, _| self.force_noise.sample(rng));
        let t = Vector3::from_fn(|_, _| self.torque_noise.sample(rng));
        Wrench {
            force_n: true_wrench_sensor.force_n + self.bias.force_n + f,
            torque_nm: true_wrench_sensor.torque_nm + self.bias.torque_nm + t,
        }
    }
}

/// A fault of the F/T sensor, injected by a fault scenario (`[sim.ft_fault]`) or a test. Times are
/// simulated seconds.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FtFault {
    /// From `from_s` on the samples are lost: the driver reports NaN.
    Dropout { from_s: f64 },
    /// From `from_s` on the reading repeats the last sample before it (a hung driver).
    Frozen { from_s: f64 },
    /// The one sample at `at_s` carries an extra force along sensor z (N): an electrical spike.
    Spike { at_s: f64, force_n: f64 },
    /// From `from_s` on the force bias along sensor z drifts at this rate (N/s): a warming gauge.
    BiasDrift { from_s: f64, rate_n_per_s: f64 },
}

impl FtFault {
    /// The reading at `time_s` given the fault-free one and the previous reading.
    pub fn apply(&self, time_s: f64, dt_s: f64, clean: Wrench, previous: Wrench) -> Wrench {
        match *self {
            FtFault::Dropout { from_s } if time_s >= from_s => Wrench {
                force_n: Vector3::repeat(f64::NAN),
                torque_nm: Vector3::repeat(f64::NAN),
            },
            FtFault::Frozen { from_s } if time_s >= from_s => previous,
            FtFault::Spike { at_s, force_n } if (time_s - at_s).abs() < 0.5 * dt_s => Wrench {
                force_n: clean.force_n + Vector3::z() * force_n,
                ..clean
            },
            FtFault::BiasDrift {
                from_s,
                rate_n_per_s,
            } if time_s >= from_s => Wrench {
                force_n: clean.force_n + Vector3::z() * rate_n_per_s * (time_s - from_s),
                ..clean
            },
            _ => clean,
        }
    }
}

impl crate::validate::Validate for FtFault {
    fn check(&self, c: &mut crate::validate::Checker) {
        let when = "simulated time";
        match *self {
            FtFault::Dropout { from_s } | FtFault::Frozen { from_s } => {
                c.range("from_s", from_s, 0.0, 3600.0, when);
            }
            FtFault::Spike { at_s, force_n } => {
                c.range("at_s", at_s, 0.0, 3600.0, when);
                c.range("force_n", force_n, -1e4, 1e4, "spike size");
            }
            FtFault::BiasDrift {
                from_s,
                rate_n_per_s,
            } => {
                c.range("from_s", from_s, 0.0, 3600.0, when);
                c.range("rate_n_per_s", rate_n_per_s, -100.0, 100.0, "drift rate");
            }
        }
    }
}

/// The robot's own estimate of the external wrench from its joint-torque sensors, as Franka's
/// `O_F_ext_hat_K`: independent of the F/T sensor, coarser (a bias of up to
/// [`EXTERNAL_WRENCH_BIAS_MAX_N`] per axis and [`EXTERNAL_WRENCH_NOISE_STD_N`] of noise), and it feels
/// every external wrench on the arm, an operator's hand included. The safety supervisor cross-checks
/// the F/T sensor against it.
#[derive(Clone, Debug)]
pub struct ExternalWrenchObserver {
    bias_n: Vector3<f64>,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
}

/// Bias bound and noise of [`ExternalWrenchObserver`] (N): joint-torque based estimates are good to a
/// few newtons.
pub const EXTERNAL_WRENCH_BIAS_MAX_N: f64 = 1.0;
pub const EXTERNAL_WRENCH_NOISE_STD_N: f64 = 0.3;

impl ExternalWrenchObserver {
    /// A stream of its own, so the F/T sensor's noise is the same with or without it.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6a6f_696e_745f_7471);
        let b = EXTERNAL_WRENCH_BIAS_MAX_N;
        let bias_n = Vector3::from_fn(|_, _| rand::Rng::random_range(&mut rng, -b..b));
        let noise = Normal::new(0.0, EXTERNAL_WRENCH_NOISE_STD_N)
            .unwrap_or_else(|_| unreachable!("a positive constant standard deviation"));
        Self { bias_n, rng, noise }
    }

    /// The estimate of `true_external` (probe frame, about the face centre): force only.
    pub fn measure(&mut self, true_external: &Wrench) -> Wrench {
        let rng = &mut self.rng;
        let n = Vector3::from_fn(|_, _| self.noise.sample(rng));
        Wrench {
            force_n: true_external.force_n + self.bias_n + n,
            torque_nm: Vector3::zeros(),
        }
    }
}

/// Motion of the payload, all in the sensor frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct PayloadMotion {
    /// Gravity as seen in the sensor frame (m/s^2).
    pub gravity_sensor: Vector3<f64>,
    /// Linear acceleration of the payload's centre of mass (m/s^2).
    pub com_accel_sensor: Vector3<f64>,
    pub angvel_sensor: Vector3<f64>,
    pub angaccel_sensor: Vector3<f64>,
}

/// What an ideal sensor reads: contact wrench (sensor frame, about the sensor origin) plus the payload's
/// weight and inertial reaction.
pub fn ideal_reading(
    payload: &LinkInertia,
    motion: &PayloadMotion,
    contact_sensor: &Wrench,
) -> Wrench {
    let m = payload.mass_kg;
    let c = payload.com_m;
    let inertial_force = m * (motion.gravity_sensor - motion.com_accel_sensor);
    let i = payload.inertia_com_kg_m2;
    let w = motion.angvel_sensor;
    let euler = i * motion.angaccel_sensor + w.cross(&(i * w));
    Wrench {
        force_n: contact_sensor.force_n + inertial_force,
        torque_nm: contact_sensor.torque_nm + c.cross(&inertial_force) - euler,
    }
}

/// Bias and payload identified from static readings in several orientations.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PayloadEstimate {
    pub bias: Wrench,
    pub mass_kg: f64,
    pub com_m: Vector3<f64>,
}

impl PayloadEstimate {
    /// The payload as configured (no bias): what the robot assumes before it has calibrated.
    pub fn nominal(payload: &LinkInertia) -> Self {
        Self {
            bias: Wrench::ZERO,
            mass_kg: payload.mass_kg,
            com_m: payload.com_m,
        }
    }

    /// The contact wrench on the probe (sensor frame, about the sensor origin) from a raw reading, removing
    /// bias and the payload's weight. Inertial terms are left in, as on the real robot.
    pub fn compensate(&self, reading: &Wrench, gravity_sensor: &Vector3<f64>) -> Wrench {
        let weight = self.mass_kg * gravity_sensor;
        Wrench {
            force_n: reading.force_n - self.bias.force_n - weight,
            torque_nm: reading.torque_nm - self.bias.torque_nm - self.com_m.cross(&weight),
        }
    }
}

/// Least-squares bias and payload from `(gravity in the sensor frame, reading)` pairs taken at rest out of
/// contact: `F = b_F + m g`, `M = b_M + c x (m g)`. Needs orientations that span at least two gravity
/// directions well apart.
pub fn estimate_payload(samples: &[(Vector3<f64>, Wrench)]) -> Result<PayloadEstimate, SimError> {
    if samples.len() < 3 {
        return Err(SimError::invalid(format!(
            "payload calibration needs at least 3 orientations, got {}",
            samples.len()
        )));
    }
    let n = samples.len();
    let mut a = DMatrix::zeros(3 * n, 4);
    let mut b = DVector::zeros(3 * n);
    for (k, (g, w)) in samples.iter().enumerate() {
        a.fixed_view_mut::<3, 3>(3 * k, 0)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 1>(3 * k, 3).copy_from(g);
        b.fixed_rows_mut::<3>(3 * k).copy_from(&w.force_n);
    }
    let force_fit = solve_least_squares(a, b, "force")?;
    let mass_kg = force_fit[3];
    let mut a = DMatrix::zeros(3 * n, 6);
    let mut b = DVector::zeros(3 * n);
    for (k, (g, w)) in samples.iter().enumerate() {
        a.fixed_view_mut::<3, 3>(3 * k, 0)
            .copy_from(&Matrix3::identity());
        // c x (m g) = -(m g) x c = -skew(m g) c
        a.fixed_view_mut::<3, 3>(3 * k, 3)
            .copy_from(&(-(mass_kg * g).cross_matrix()));
        b.fixed_rows_mut::<3>(3 * k).copy_from(&w.torque_nm);
    }
    let torque_fit = solve_least_squares(a, b, "torque")?;
    Ok(PayloadEstimate {
        bias: Wrench {
            force_n: force_fit.fixed_rows::<3>(0).into(),
            torque_nm: torque_fit.fixed_rows::<3>(0).into(),
        },
        mass_kg,
        com_m: torque_fit.fixed_rows::<3>(3).into(),
    })
}

fn solve_least_squares(
    a: DMatrix<f64>,
    b: DVector<f64>,
    what: &str,
) -> Result<DVector<f64>, SimError> {
    let svd = a.svd(true, true);
    let s = &svd.singular_values;
    let (max, min) = (s.max(), s.min());
    if !(min > 1e-6 * max) {
        return Err(SimError::invalid(format!(
            "payload calibration ({what}): orientations too alike to separate bias from payload"
        )));
    }
    svd.solve(&b, 1e-12)
        .map_err(|e| SimError::invalid(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_recovers_bias_and_payload() {
        let payload = LinkInertia {
            mass_kg: 0.25,
            com_m: Vector3::new(0.002, -0.001, 0.055),
            inertia_com_kg_m2: Matrix3::from_diagonal_element(1e-4),
        };
        let mut sensor = FtSensor::new(FtSensorConfig::default(), 7).unwrap();
        let mut samples = Vec::new();
        for (rx, ry) in [
            (0.0, 0.0),
            (0.6, 0.0),
            (-0.6, 0.0),
            (0.0, 0.7),
            (0.0, -0.7),
            (1.2, 0.5),
        ] {
            let world_from_sensor =
                UnitQuaternion::from_euler_angles(rx + std::f64::consts::PI, ry, 0.3);
            let g = world_from_sensor.inverse() * Vector3::new(0.0, 0.0, -9.81);
            let motion = PayloadMotion {
                gravity_sensor: g,
                ..Default::default()
            };
            let mean = (0..200)
                .map(|_| sensor.measure(&ideal_reading(&payload, &motion, &Wrench::ZERO)))
                .fold(Wrench::ZERO, |a, b| a + b);
            let mean = Wrench {
                force_n: mean.force_n / 200.0,
                torque_nm: mean.torque_nm / 200.0,
            };
            samples.push((g, mean));
        }
        let est = estimate_payload(&samples).unwrap();
        assert!((est.mass_kg - 0.25).abs() < 0.005, "{est:?}");
        assert!((est.com_m - payload.com_m).norm() < 0.003, "{est:?}");
        assert!((est.bias.force_n - sensor.true_bias().force_n).norm() < 0.01);
        // A compensated reading with a known contact gives the contact back.
        let g = Vector3::new(0.0, 0.0, 9.81);
        let contact = Wrench {
            force_n: Vector3::new(0.3, -0.2, -5.0),
            torque_nm: Vector3::new(0.01, 0.02, 0.0),
        };
        let reading = sensor.measure(&ideal_reading(
            &payload,
            &PayloadMotion {
                gravity_sensor: g,
                ..Default::default()
            },
            &contact,
        ));
        let back = est.compensate(&reading, &g);
        assert!((back.force_n - contact.force_n).norm() < 0.15, "{back:?}");
    }

    #[test]
    fn calibration_refuses_a_single_orientation() {
        let w = Wrench::ZERO;
        let g = Vector3::new(0.0, 0.0, -9.81);
        let err = estimate_payload(&[(g, w), (g, w), (g, w)]).unwrap_err();
        assert!(err.to_string().contains("too alike"), "{err}");
    }
}
