//! Soft-tissue contact between the probe face and the patient: the face is sampled as surface elements;
//! each element's penetration `d` into the body and its rate give a Hunt-Crossley pressure
//! `p = E (d / L)^n (1 + 1.5 alpha d')` along the local surface normal, plus regularised Coulomb friction.
//! The element forces sum to the contact wrench applied to the probe link.
//!
//! `E` and `alpha` come from the subject's region; `L` (the indentation length scale) and `n = 1.5`
//! (Hertzian) are model constants. `L` = 10.6 mm makes a flat 38 x 10 mm face on E = 20 kPa reach 5 N at
//! about 8 mm, the punch figure derived in `shared/design/reference-data.md`.

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::patient::body::{PatientBody, Region};
use crate::probe::FaceElement;

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ContactConfig {
    /// `L` in `p = E (d / L)^n` (m).
    pub indentation_scale_m: f64,
    /// `n`: 1.5 for Hertzian contact.
    pub exponent: f64,
    /// Sliding speed below which friction fades linearly to zero (m/s): regularised Coulomb.
    pub friction_regularisation_m_per_s: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            indentation_scale_m: 0.0106,
            exponent: 1.5,
            friction_regularisation_m_per_s: 0.005,
        }
    }
}

impl crate::validate::Validate for ContactConfig {
    fn check(&self, c: &mut crate::validate::Checker) {
        let l = self.indentation_scale_m;
        c.above("indentation_scale_m", l, 0.0, 0.1, "tissue length scale L");
        c.range(
            "exponent",
            self.exponent,
            1.0,
            3.0,
            "1 linear, 1.5 Hertzian",
        );
        let v = self.friction_regularisation_m_per_s;
        c.above(
            "friction_regularisation_m_per_s",
            v,
            0.0,
            0.1,
            "stick-slip speed",
        );
    }
}

impl ContactConfig {
    /// Static pressure at penetration `d_m` for modulus `e_pa` (no damping).
    pub fn static_pressure_pa(&self, e_pa: f64, d_m: f64) -> f64 {
        if d_m <= 0.0 {
            return 0.0;
        }
        let x = d_m / self.indentation_scale_m;
        // The Hertzian exponent without `powf`, which was a fifth of the contact model's cost.
        let shape = if (self.exponent - 1.5).abs() < 1e-12 {
            x * x.sqrt()
        } else {
            x.powf(self.exponent)
        };
        e_pa * shape
    }
}

/// Contact state of one face element.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ElementContact {
    pub in_contact: bool,
    /// Depth into the tissue along the surface normal (m), 0 when not in contact.
    pub penetration_m: f64,
    pub penetration_rate_m_per_s: f64,
    pub pressure_pa: f64,
    /// Signed distance to the skin (m): negative inside. Infinite where no body is under the element.
    pub gap_m: f64,
    #[serde(skip)]
    pub region: Option<Region>,
}

/// The whole face: one entry per [`FaceElement`], in the same order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContactField {
    pub elements: Vec<ElementContact>,
    /// Patient-on-probe force, world frame (N).
    pub force_world_n: Vector3<f64>,
    /// Patient-on-probe moment about the probe origin, world frame (N m).
    pub torque_world_nm: Vector3<f64>,
}

impl ContactField {
    pub fn max_penetration_m(&self) -> f64 {
        self.elements
            .iter()
            .map(|e| e.penetration_m)
            .fold(0.0, f64::max)
    }

    pub fn contact_fraction(&self) -> f64 {
        if self.elements.is_empty() {
            return 0.0;
        }
        self.elements.iter().filter(|e| e.in_contact).count() as f64 / self.elements.len() as f64
    }
}

/// Probe motion in the world frame: velocity of the probe origin and angular velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProbeTwist {
    pub linvel_m_per_s: Vector3<f64>,
    pub angvel_rad_per_s: Vector3<f64>,
}

/// Computes every element's contact and the resultant wrench, into `field` (reused, no allocation).
pub fn compute_contact(
    config: &ContactConfig,
    face: &[FaceElement],
    world_from_probe: &Isometry3<f64>,
    twist: &ProbeTwist,
    body: &PatientBody,
    t_s: f64,
    field: &mut ContactField,
) {
    field.elements.resize(face.len(), ElementContact::default());
    let origin = world_from_probe.translation.vector;
    let mut force = Vector3::zeros();
    let mut torque = Vector3::zeros();
    let offsets = body.offsets_at(t_s);
    for (el, out) in face.iter().zip(field.elements.iter_mut()) {
        let p = world_from_probe * el.position_probe_m;
        *out = ElementContact {
            gap_m: f64::INFINITY,
            ..Default::default()
        };
        let Some(hit) = body.query_with(&p, &offsets) else {
            continue;
        };
        out.gap_m = hit.signed_distance_m;
        out.region = Some(hit.region);
        let d = -hit.signed_distance_m;
        if d <= 0.0 {
            continue;
        }
        let n = hit.surface.normal;
        let facing = -(world_from_probe.rotation * el.normal_probe).dot(&n);
        if facing <= 0.0 {
            continue;
        }
        let r = p.coords - origin;
        let v_point = twist.linvel_m_per_s + twist.angvel_rad_per_s.cross(&r);
        let v_rel = v_point - hit.surface_velocity_m_per_s;
        let d_rate = -v_rel.dot(&n);
        let e_pa = hit.tissue.youngs_modulus_kpa * 1e3;
        let damping = (1.0 + 1.5 * hit.tissue.damping_s_per_m * d_rate).max(0.0);
        let pressure = config.static_pressure_pa(e_pa, d) * damping;
        let normal_force = pressure * el.area_m2 * facing;
        let v_t = v_rel - n * v_rel.dot(&n);
        let speed = v_t.norm();
        let eps = config.friction_regularisation_m_per_s;
        let friction = if speed > 0.0 {
            -v_t * (hit.tissue.friction_coefficient * normal_force / speed.max(eps))
        } else {
            Vector3::zeros()
        };
        let f = n * normal_force + friction;
        force += f;
        torque += r.cross(&f);
        *out = ElementContact {
            in_contact: true,
            penetration_m: d,
            penetration_rate_m_per_s: d_rate,
            pressure_pa: pressure,
            gap_m: hit.signed_distance_m,
            region: Some(hit.region),
        };
    }
    field.force_world_n = force;
    field.torque_world_nm = torque;
}
