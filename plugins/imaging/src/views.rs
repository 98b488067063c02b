//! Named probe placements for still images and tests: the probe pressed onto the skin with a given
//! force, found by bisection on the contact model (no arm, no dynamics).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::planes::LiverPlanes;
use crate::torso::TorsoAnatomy;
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
pub const VIEW_NAMES: [&str; 11] = [
    "carotid-low",
    "carotid-bifurcation",
    "carotid-poor-contact",
    "liver-plane-1",
    "liver-plane-2",
    "liver-plane-3",
    "liver-plane-4",
    "liver-plane-5",
    "liver-plane-6",
    "liver-plane-7",
    "liver-plane-8",
];

/// Pressing force of the liver views (N).
pub const LIVER_VIEW_FORCE_N: f64 = 12.0;

/// A named placement: where, how the probe is turned, how hard it presses and which probe it is
/// (`assets/probes/NAME.toml`).
#[derive(Clone, Copy, Debug)]
pub struct ViewSpec {
    pub skin: SkinPoint,
    pub rotation: UnitQuaternion<f64>,
    pub force_n: f64,
    pub probe: &'static str,
}

impl ViewSpec {
    /// The probe pressed onto the skin at this view (see [`press_onto_skin`]).
    pub fn place(&self, face: &[FaceElement], body: &PatientBody) -> StaticView {
        press_onto_skin(face, body, &self.skin, self.rotation, self.force_n)
    }
}

/// A named view of `subject`: the carotid views with the linear probe (transverse, tilted about the
/// elevation axis for poor contact), the liver planes with the curvilinear one at their target poses.
pub fn named_view(subject: &Subject, body: &PatientBody, name: &str) -> Option<ViewSpec> {
    let c = &subject.carotid;
    let carotid = |skin: SkinPoint, tilt_deg: f64, force_n: f64| ViewSpec {
        rotation: skin.probe_orientation(&Vector3::y())
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_deg.to_radians()),
        skin,
        force_n,
        probe: "linear_l11_5",
    };
    match name {
        "carotid-low" => Some(carotid(carotid_scan_start(subject, body)?, 0.0, 5.0)),
        "carotid-bifurcation" => {
            let h = c.bifurcation_height_m + 0.006;
            let x = subject.torso.clavicle_x_m + h;
            let y = c.lateral_offset_m + h * c.course_angle_deg.to_radians().tan();
            Some(carotid(skin_point(body, x, y)?, 0.0, 5.0))
        }
        "carotid-poor-contact" => Some(carotid(carotid_scan_start(subject, body)?, 9.0, 1.5)),
        _ => {
            let plane: u8 = name.strip_prefix("liver-plane-")?.parse().ok()?;
            let planes = LiverPlanes::new(subject, body, &TorsoAnatomy::new(subject));
            let t = planes.target(plane)?;
            Some(ViewSpec {
                skin: t.skin,
                rotation: t.rotation,
                force_n: LIVER_VIEW_FORCE_N,
                probe: "curvilinear_c5_2",
            })
        }
    }
}

/// The probe at `skin` turned by `rotation` (world from probe), pressed in along the skin normal until
/// the contact model gives `force_n` along the probe axis.
pub fn press_onto_skin(
    face: &[FaceElement],
    body: &PatientBody,
    skin: &SkinPoint,
    rotation: UnitQuaternion<f64>,
    force_n: f64,
) -> StaticView {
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
