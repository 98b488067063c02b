//! Named probe placements for still images and tests: the probe pressed onto the skin with a given
//! force, found by bisection on the contact model (no arm, no dynamics).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sono_sim::contact::{ContactConfig, ContactField, ProbeTwist, compute_contact};
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::{SkinPoint, carotid_scan_start, skin_point};
use sono_sim::probe::FaceElement;
use sono_sim::subject::Subject;

/// A still placement of the probe.
#[derive(Clone, Debug)]
pub struct StaticView {
    pub world_from_probe: Isometry3<f64>,
    pub contact: ContactField,
    pub pressing_force_n: f64,
}

/// The named views of `sonodojo-headless image`.
pub const VIEW_NAMES: [&str; 3] = ["carotid-low", "carotid-bifurcation", "carotid-poor-contact"];

/// The skin point, the tilt about the probe's elevation axis (deg) and the force of a named view.
pub fn named_view(
    subject: &Subject,
    body: &PatientBody,
    name: &str,
) -> Option<(SkinPoint, f64, f64)> {
    let c = &subject.carotid;
    match name {
        "carotid-low" => Some((carotid_scan_start(subject, body)?, 0.0, 5.0)),
        "carotid-bifurcation" => {
            let h = c.bifurcation_height_m + 0.006;
            let x = subject.torso.clavicle_x_m + h;
            let y = c.lateral_offset_m + h * c.course_angle_deg.to_radians().tan();
            Some((skin_point(body, x, y)?, 0.0, 5.0))
        }
        "carotid-poor-contact" => Some((carotid_scan_start(subject, body)?, 9.0, 1.5)),
        _ => None,
    }
}

/// The probe at `skin` (array across the body, tilted `tilt_deg` about its elevation axis), pressed in
/// along the skin normal until the contact model gives `force_n`.
pub fn press_onto_skin(
    face: &[FaceElement],
    body: &PatientBody,
    skin: &SkinPoint,
    tilt_deg: f64,
    force_n: f64,
) -> StaticView {
    let rotation = skin.probe_orientation(&Vector3::y())
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_deg.to_radians());
    let config = ContactConfig::default();
    let place = |depth_m: f64| {
        let pose = Isometry3::from_parts(
            Translation3::from(skin.position_m.coords - skin.normal * depth_m),
            rotation,
        );
        let mut field = ContactField::default();
        compute_contact(
            &config,
            face,
            &pose,
            &ProbeTwist::default(),
            body,
            0.0,
            &mut field,
        );
        let force = -(rotation.inverse() * field.force_world_n).z;
        (pose, field, force)
    };
    let (mut lo, mut hi) = (-0.002, 0.03);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if place(mid).2 < force_n {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let (world_from_probe, contact, pressing_force_n) = place(0.5 * (lo + hi));
    StaticView {
        world_from_probe,
        contact,
        pressing_force_n,
    }
}
