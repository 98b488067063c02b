//! Contact point and skin normal from the F/T wrench (intrinsic contact sensing, Bicchi), as the
//! abdominal paper does it: the probe face is a set of triangular facets; for each facet with plane
//! `A x + B y + C z + D = 0` (unit normal n = (A, B, C)), solve
//!
//! ```text
//! [  0   Fz  -Fy  A ] [px]   [Mx]
//! [ -Fz  0    Fx  B ] [py] = [My]
//! [  Fy -Fx   0   C ] [pz]   [Mz]
//! [  A   B    C   0 ] [k ]   [-D]
//! ```
//!
//! (`M = p x F + k n`), keep the solutions inside their facet (barycentric test) and choose the facet
//! whose normal is most aligned with the push (-F). Wrench and facets are in the probe frame, the wrench
//! about the face centre, as the patient exerts it on the probe.

use nalgebra::{Matrix4, Point3, Vector3, Vector4};
use sono_sim::ft_sensor::Wrench;
use sono_sim::probe::{ProbeFace, ProbeSpec};

/// A triangle of the probe face with its outward normal (toward the tissue), probe frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facet {
    pub vertices: [Point3<f64>; 3],
    pub normal: Vector3<f64>,
}

impl Facet {
    /// A facet with the normal taken as the one of `(p2 - p0) x (p1 - p0)` flipped to `outward`.
    pub fn new(vertices: [Point3<f64>; 3], outward: &Vector3<f64>) -> Self {
        let n = (vertices[2] - vertices[0])
            .cross(&(vertices[1] - vertices[0]))
            .normalize();
        let normal = if n.dot(outward) < 0.0 { -n } else { n };
        Self { vertices, normal }
    }

    /// Barycentric coordinates of `p` (projected onto the facet's plane).
    pub fn barycentric(&self, p: &Point3<f64>) -> (f64, f64, f64) {
        let [a, b, c] = self.vertices;
        let (v0, v1, v2) = (b - a, c - a, p - a);
        let (d00, d01, d11) = (v0.dot(&v0), v0.dot(&v1), v1.dot(&v1));
        let (d20, d21) = (v2.dot(&v0), v2.dot(&v1));
        let denom = d00 * d11 - d01 * d01;
        let v = (d11 * d20 - d01 * d21) / denom;
        let w = (d00 * d21 - d01 * d20) / denom;
        (1.0 - v - w, v, w)
    }
}

/// Arc segments of a convex face: 75 degrees in 32 facets of 2.3 degrees, so the facet quantisation
/// alone stays near 1 degree.
pub const ARC_SEGMENTS: usize = 32;

/// The probe face as facets: two for a flat face, two per arc segment for a convex one.
pub fn probe_facets(probe: &ProbeSpec, arc_segments: usize) -> Vec<Facet> {
    let mut out = Vec::new();
    let mut quad =
        |a: Point3<f64>, b: Point3<f64>, c: Point3<f64>, d: Point3<f64>, n: Vector3<f64>| {
            out.push(Facet::new([a, b, c], &n));
            out.push(Facet::new([a, c, d], &n));
        };
    match probe.face {
        ProbeFace::Linear {
            aperture_m,
            elevation_m,
        } => {
            let (x, y) = (aperture_m / 2.0, elevation_m / 2.0);
            quad(
                Point3::new(-x, -y, 0.0),
                Point3::new(x, -y, 0.0),
                Point3::new(x, y, 0.0),
                Point3::new(-x, y, 0.0),
                Vector3::z(),
            );
        }
        ProbeFace::Curvilinear {
            radius_m,
            sector_deg,
            elevation_m,
        } => {
            let n = arc_segments.max(1);
            let half = sector_deg.to_radians() / 2.0;
            let y = elevation_m / 2.0;
            let at = |theta: f64, y: f64| {
                Point3::new(radius_m * theta.sin(), y, radius_m * (theta.cos() - 1.0))
            };
            for i in 0..n {
                let t0 = -half + 2.0 * half * i as f64 / n as f64;
                let t1 = -half + 2.0 * half * (i + 1) as f64 / n as f64;
                let mid = (t0 + t1) / 2.0;
                quad(
                    at(t0, -y),
                    at(t1, -y),
                    at(t1, y),
                    at(t0, y),
                    Vector3::new(mid.sin(), 0.0, mid.cos()),
                );
            }
        }
    }
    out
}

/// The estimated contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactPointEstimate {
    pub point_probe: Point3<f64>,
    /// Outward normal of the contact facet (probe frame): the skin's inward normal there.
    pub normal_probe: Vector3<f64>,
    pub facet: usize,
    /// Torsional moment about the normal (N m).
    pub k_nm: f64,
}

/// Solves the facet systems; `None` when the force is too small to say or no solution lies on the face.
pub fn estimate_contact_point(
    facets: &[Facet],
    wrench_probe: &Wrench,
    min_force_n: f64,
) -> Option<ContactPointEstimate> {
    let f = wrench_probe.force_n;
    if f.norm() < min_force_n {
        return None;
    }
    let push = -f / f.norm();
    let m = wrench_probe.torque_nm;
    let mut best: Option<(f64, ContactPointEstimate)> = None;
    for (i, facet) in facets.iter().enumerate() {
        let n = facet.normal;
        let d = -n.dot(&facet.vertices[0].coords);
        #[rustfmt::skip]
        let a = Matrix4::new(
            0.0, f.z, -f.y, n.x,
            -f.z, 0.0, f.x, n.y,
            f.y, -f.x, 0.0, n.z,
            n.x, n.y, n.z, 0.0,
        );
        let Some(sol) = a.lu().solve(&Vector4::new(m.x, m.y, m.z, -d)) else {
            continue;
        };
        let p = Point3::new(sol[0], sol[1], sol[2]);
        let (u, v, w) = facet.barycentric(&p);
        let tol = -1e-9;
        if u < tol || v < tol || w < tol {
            continue;
        }
        let cos = n.dot(&push);
        if best.is_none_or(|(c, _)| cos > c) {
            best = Some((
                cos,
                ContactPointEstimate {
                    point_probe: p,
                    normal_probe: n,
                    facet: i,
                    k_nm: sol[3],
                },
            ));
        }
    }
    best.map(|(_, e)| e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curvilinear() -> ProbeSpec {
        ProbeSpec::load(&sono_sim::assets::probe("curvilinear_c5_2")).unwrap()
    }

    #[test]
    fn a_point_load_is_located_on_its_facet() {
        let facets = probe_facets(&curvilinear(), 16);
        // A push along the normal of facet 11 at a point inside it.
        let f = &facets[11];
        let p = Point3::from(
            (f.vertices[0].coords + f.vertices[1].coords + f.vertices[2].coords) / 3.0,
        );
        let force = -f.normal * 6.0 + Vector3::new(0.0, 0.3, 0.0);
        let wrench = Wrench {
            force_n: force,
            torque_nm: p.coords.cross(&force),
        };
        let est = estimate_contact_point(&facets, &wrench, 0.5).unwrap();
        assert!(
            (est.point_probe - p).norm() < 1e-9,
            "{:?} vs {p}",
            est.point_probe
        );
        assert_eq!(est.facet / 2, 5, "facet pair of facet 11");
        assert!(estimate_contact_point(&facets, &Wrench::ZERO, 0.5).is_none());
    }
}
