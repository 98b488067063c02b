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

/// The probe assets (`assets/probes/NAME.toml`) of the views.
pub const LINEAR_PROBE: &str = "linear_l11_5";
pub const CURVILINEAR_PROBE: &str = "curvilinear_c5_2";

/// A probe placement given by the user (`sonodojo-headless image --at`): world position on the skin,
/// array heading in the tangent plane, rocking and fanning tilts, pressing force and probe.
#[derive(Clone, Copy, Debug)]
pub struct SkinPose {
    pub x_m: f64,
    pub y_m: f64,
    /// Array direction, from the world y axis toward +x, projected onto the tangent plane.
    pub heading_deg: f64,
    /// Rotation about the probe's elevation axis (y): rocks the array, lifting one end.
    pub tilt_deg: f64,
    /// Rotation about the probe's array axis (x): fans the beam toward elevation.
    pub fan_deg: f64,
    pub force_n: f64,
    pub probe: &'static str,
}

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
    /// The view of a user's [`SkinPose`]; `None` where there is no skin at `(x, y)`.
    pub fn on_skin(body: &PatientBody, pose: &SkinPose) -> Option<ViewSpec> {
        let skin = skin_point(body, pose.x_m, pose.y_m)?;
        let heading = pose.heading_deg.to_radians();
        let hint = Vector3::new(heading.sin(), heading.cos(), 0.0);
        let rotation = skin.probe_orientation(&hint)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pose.tilt_deg.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pose.fan_deg.to_radians());
        Some(ViewSpec {
            skin,
            rotation,
            force_n: pose.force_n,
            probe: pose.probe,
        })
    }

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
        probe: LINEAR_PROBE,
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
                probe: CURVILINEAR_PROBE,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_user_pose_at_the_carotid_start_matches_the_named_view() {
        let subject = Subject::load(&sono_sim::assets::subject("default")).unwrap();
        let body = PatientBody::from_subject(&subject);
        let named = named_view(&subject, &body, "carotid-low").unwrap();
        let p = named.skin.position_m;
        let pose = SkinPose {
            x_m: p.x,
            y_m: p.y,
            heading_deg: 0.0,
            tilt_deg: 0.0,
            fan_deg: 0.0,
            force_n: 5.0,
            probe: LINEAR_PROBE,
        };
        let user = ViewSpec::on_skin(&body, &pose).unwrap();
        assert!(user.rotation.angle_to(&named.rotation) < 1e-9);
        assert!((user.skin.position_m - p).norm() < 1e-9);

        // Turned sagittal: the array runs along the body; fanned: the beam leaves the skin normal.
        let sagittal = ViewSpec::on_skin(
            &body,
            &SkinPose {
                heading_deg: 90.0,
                fan_deg: 10.0,
                ..pose
            },
        )
        .unwrap();
        let array = sagittal.rotation * Vector3::x();
        assert!(array.x.abs() > 0.95, "array {array:?}");
        let beam = sagittal.rotation * Vector3::z();
        let off_normal = beam.angle(&-named.skin.normal).to_degrees();
        assert!((off_normal - 10.0).abs() < 0.5, "{off_normal} deg");

        // No skin beyond the bed.
        assert!(ViewSpec::on_skin(&body, &SkinPose { y_m: 2.0, ..pose }).is_none());
    }
}
