//! Ultrasound probes as swappable tools: mass properties, mounting, and the face the contact model samples.
//!
//! Probe frame: origin at the centre of the face, x along the array, y elevation, z into tissue.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{SimError, read_toml};
use crate::robot::model::LinkInertia;
use crate::validate::{Checker, Validate};

/// Face geometry of the transducer.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProbeFace {
    /// Flat rectangular face (linear array).
    Linear { aperture_m: f64, elevation_m: f64 },
    /// Convex face: an arc of radius `radius_m` spanning `sector_deg` about the elevation (y) axis.
    Curvilinear {
        radius_m: f64,
        sector_deg: f64,
        elevation_m: f64,
    },
}

/// One probe, as read from `assets/probes/*.toml`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProbeSpec {
    pub name: String,
    pub face: ProbeFace,
    pub elements: u32,
    pub centre_frequency_hz: f64,
    /// From the sensor's measuring frame to the face centre, along the sensor's z (m).
    pub mount_to_face_m: f64,
    /// Rotation of the probe about the sensor's z axis in its holder (deg): where its array points.
    pub mount_yaw_deg: f64,
    /// Probe and holder: everything the sensor carries.
    pub mass_kg: f64,
    /// Centre of mass in the mount (sensor) frame (m).
    pub com_in_mount_m: [f64; 3],
    /// Principal inertia about the CoM, mount axes (kg m^2).
    pub inertia_com_kg_m2: [f64; 3],
    /// Contact surface elements: along the array, along elevation.
    pub contact_grid: [usize; 2],
}

impl Validate for ProbeFace {
    fn check(&self, c: &mut Checker) {
        match *self {
            ProbeFace::Linear {
                aperture_m,
                elevation_m,
            } => {
                c.above(
                    "aperture_m",
                    aperture_m,
                    0.0,
                    0.1,
                    "array length; clinical 20-60 mm",
                );
                c.above(
                    "elevation_m",
                    elevation_m,
                    0.0,
                    0.03,
                    "face width across the array",
                );
            }
            ProbeFace::Curvilinear {
                radius_m,
                sector_deg,
                elevation_m,
            } => {
                c.above("radius_m", radius_m, 0.0, 0.2, "radius of the convex face");
                c.require(
                    sector_deg > 0.0 && sector_deg < 180.0,
                    "sector_deg",
                    format_args!("= {sector_deg}: must be in (0, 180)"),
                );
                c.above(
                    "elevation_m",
                    elevation_m,
                    0.0,
                    0.03,
                    "face width across the array",
                );
            }
        }
    }
}

impl Validate for ProbeSpec {
    fn check(&self, c: &mut Checker) {
        c.section("face", &self.face);
        c.count(
            "elements",
            self.elements.into(),
            1,
            4096,
            "transducer elements",
        );
        let f = self.centre_frequency_hz;
        c.range(
            "centre_frequency_hz",
            f,
            1e6,
            30e6,
            "diagnostic ultrasound is 1-30 MHz",
        );
        c.above(
            "mount_to_face_m",
            self.mount_to_face_m,
            0.0,
            0.3,
            "sensor to face",
        );
        c.range(
            "mount_yaw_deg",
            self.mount_yaw_deg,
            -360.0,
            360.0,
            "turn in the holder",
        );
        // The Panda carries 3 kg; sensor and holder take their share.
        c.above(
            "mass_kg",
            self.mass_kg,
            0.0,
            2.0,
            "probe and holder on the sensor",
        );
        c.each(
            "com_in_mount_m",
            &self.com_in_mount_m,
            -0.2,
            0.2,
            "inside the holder",
        );
        c.each(
            "inertia_com_kg_m2",
            &self.inertia_com_kg_m2,
            0.0,
            0.05,
            "principal inertia",
        );
        // The contact model samples every element each 1 ms step: bounded cost and memory.
        let [along, across] = self.contact_grid;
        c.count(
            "contact_grid[0]",
            along as u64,
            2,
            64,
            "elements along the array",
        );
        c.count(
            "contact_grid[1]",
            across as u64,
            1,
            16,
            "elements along elevation",
        );
    }
}

/// A point of the face that the contact model samples, in the probe frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceElement {
    pub position_probe_m: Point3<f64>,
    /// Outward face normal (pointing into the tissue, +z at the centre).
    pub normal_probe: Vector3<f64>,
    pub area_m2: f64,
    /// Index along the array (lateral), 0 at -x.
    pub lateral_index: usize,
}

impl ProbeSpec {
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let spec: ProbeSpec = read_toml(path)?;
        spec.validate().map_err(|e| e.in_file(path))?;
        Ok(spec)
    }

    pub fn validate(&self) -> Result<(), SimError> {
        crate::validate::validate(self)
    }

    /// `mount_from_probe`: the face centre on the sensor's z axis, turned by `mount_yaw_deg` about it.
    pub fn mount_from_probe(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, self.mount_to_face_m),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.mount_yaw_deg.to_radians()),
        )
    }

    /// Mass properties in the mount frame.
    pub fn inertia(&self) -> LinkInertia {
        let [ixx, iyy, izz] = self.inertia_com_kg_m2;
        LinkInertia {
            mass_kg: self.mass_kg,
            com_m: Vector3::from(self.com_in_mount_m),
            inertia_com_kg_m2: Matrix3::from_diagonal(&Vector3::new(ixx, iyy, izz)),
        }
    }

    /// The face sampled as a `contact_grid` of elements, cell centres, in the probe frame.
    pub fn face_elements(&self) -> Vec<FaceElement> {
        let [nx, ny] = self.contact_grid;
        let mut out = Vec::with_capacity(nx * ny);
        let frac = |i: usize, n: usize| (i as f64 + 0.5) / n as f64 - 0.5;
        for ix in 0..nx {
            for iy in 0..ny {
                let (position, normal, area) = match self.face {
                    ProbeFace::Linear {
                        aperture_m,
                        elevation_m,
                    } => (
                        Point3::new(frac(ix, nx) * aperture_m, frac(iy, ny) * elevation_m, 0.0),
                        Vector3::z(),
                        aperture_m * elevation_m / (nx * ny) as f64,
                    ),
                    ProbeFace::Curvilinear {
                        radius_m,
                        sector_deg,
                        elevation_m,
                    } => {
                        let sector = sector_deg.to_radians();
                        let theta = frac(ix, nx) * sector;
                        // Centre of curvature at z = -radius: the face bulges toward +z.
                        (
                            Point3::new(
                                radius_m * theta.sin(),
                                frac(iy, ny) * elevation_m,
                                radius_m * (theta.cos() - 1.0),
                            ),
                            Vector3::new(theta.sin(), 0.0, theta.cos()),
                            radius_m * sector * elevation_m / (nx * ny) as f64,
                        )
                    }
                };
                out.push(FaceElement {
                    position_probe_m: position,
                    normal_probe: normal,
                    area_m2: area,
                    lateral_index: ix,
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn linear() -> ProbeSpec {
        ProbeSpec {
            name: "test".into(),
            face: ProbeFace::Linear {
                aperture_m: 0.038,
                elevation_m: 0.010,
            },
            elements: 128,
            centre_frequency_hz: 7.5e6,
            mount_to_face_m: 0.12,
            mount_yaw_deg: 0.0,
            mass_kg: 0.25,
            com_in_mount_m: [0.0, 0.0, 0.05],
            inertia_com_kg_m2: [3e-4, 3e-4, 5e-5],
            contact_grid: [19, 5],
        }
    }

    #[test]
    fn linear_face_elements_tile_the_face() {
        let els = linear().face_elements();
        assert_eq!(els.len(), 95);
        let area: f64 = els.iter().map(|e| e.area_m2).sum();
        assert!((area - 0.038 * 0.010).abs() < 1e-12);
        let max_x = els
            .iter()
            .map(|e| e.position_probe_m.x)
            .fold(f64::MIN, f64::max);
        assert!((max_x - 0.019 * 18.0 / 19.0).abs() < 1e-12);
    }

    #[test]
    fn curvilinear_face_is_convex_toward_tissue() {
        let mut p = linear();
        p.face = ProbeFace::Curvilinear {
            radius_m: 0.0496,
            sector_deg: 75.0,
            elevation_m: 0.013,
        };
        let els = p.face_elements();
        let centre = els
            .iter()
            .map(|e| e.position_probe_m.z)
            .fold(f64::MIN, f64::max);
        assert!(centre <= 0.0 && centre > -1e-3, "face centre at z = 0");
        for e in &els {
            let from_centre =
                e.position_probe_m.coords - Vector3::new(0.0, e.position_probe_m.y, -0.0496);
            assert!((from_centre.norm() - 0.0496).abs() < 1e-12);
            assert!((from_centre.normalize() - e.normal_probe).norm() < 1e-12);
        }
    }

    #[test]
    fn bad_spec_is_rejected_with_the_key() {
        let mut p = linear();
        p.mass_kg = -1.0;
        let err = p.validate().unwrap_err().to_string();
        assert!(err.contains("mass_kg"), "{err}");
        // A grid of 1e5 x 1e5 elements once aborted on a 640 GB allocation.
        let mut p = linear();
        p.contact_grid = [100_000, 100_000];
        let err = p.validate().unwrap_err().to_string();
        assert!(
            err.contains("`contact_grid[0]`") && err.contains("`contact_grid[1]`"),
            "{err}"
        );
    }
}
