//! Named points on the skin where scans start, from the subject's anatomy and body surfaces.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use super::body::PatientBody;
use crate::subject::Subject;

/// A point on the skin with its outward normal, world frame, at end-exhale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinPoint {
    pub position_m: Point3<f64>,
    pub normal: Vector3<f64>,
}

impl SkinPoint {
    /// A probe orientation pressing into the skin here: z = -normal, the array (x) as close to
    /// `array_hint` as the tangent plane allows. For transverse views of a vessel running along the body
    /// axis the hint is the world y axis.
    pub fn probe_orientation(&self, array_hint: &Vector3<f64>) -> UnitQuaternion<f64> {
        let z = -self.normal.normalize();
        let mut x = array_hint - z * array_hint.dot(&z);
        if x.norm() < 1e-6 {
            x = z.cross(&Vector3::x());
        }
        let x = x.normalize();
        let y = z.cross(&x);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ))
    }
}

/// Height of the lower-neck start above the clavicle (m): the first transverse carotid view.
pub const CAROTID_START_ABOVE_CLAVICLE_M: f64 = 0.025;

/// The skin over the right common carotid artery at the lower neck, where a transverse scan starts.
pub fn carotid_scan_start(subject: &Subject, body: &PatientBody) -> Option<SkinPoint> {
    let x = subject.torso.clavicle_x_m + CAROTID_START_ABOVE_CLAVICLE_M;
    let y = subject.carotid.lateral_offset_m
        + CAROTID_START_ABOVE_CLAVICLE_M * subject.carotid.course_angle_deg.to_radians().tan();
    skin_point(body, x, y)
}

/// The skin point above world (x, y), at end-exhale.
pub fn skin_point(body: &PatientBody, x: f64, y: f64) -> Option<SkinPoint> {
    let probe = Point3::new(x, y, 10.0);
    let hit = body.query(&probe, 0.0)?;
    Some(SkinPoint {
        position_m: Point3::new(x, y, hit.surface.height_m),
        normal: hit.surface.normal,
    })
}

/// Where a nipple sits along the body axis: this share of the way from the xiphoid to the clavicle
/// (about the fourth intercostal space).
pub const NIPPLE_AXIAL_SHARE: f64 = 0.4;
/// And across: this share of the chest's half-width from the midline.
pub const NIPPLE_LATERAL_SHARE: f64 = 0.6;

/// The torso's body keypoints an RGB-D camera can find (the abdominal paper's keypoint model; its
/// laryngeal prominence is left out: nothing on our neck's surface marks it): the xiphoid and the navel,
/// which the scan region is planned from, and both nipples. On the skin at end-exhale, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyKeypoints {
    pub points: [SkinPoint; BodyKeypoints::COUNT],
}

impl BodyKeypoints {
    pub const COUNT: usize = 4;
    /// The keypoints' names, in the order of [`BodyKeypoints::points`].
    pub const NAMES: [&'static str; BodyKeypoints::COUNT] =
        ["xiphoid", "navel", "right_nipple", "left_nipple"];
    pub const XIPHOID: usize = 0;
    pub const NAVEL: usize = 1;

    /// The subject's keypoints, `None` where one misses the body surfaces (a malformed subject).
    pub fn of(subject: &Subject, body: &PatientBody) -> Option<Self> {
        let t = &subject.torso;
        let nipple_x = t.xiphoid_x_m + NIPPLE_AXIAL_SHARE * (t.clavicle_x_m - t.xiphoid_x_m);
        let nipple_y = NIPPLE_LATERAL_SHARE * t.chest_half_width_m;
        Some(Self {
            points: [
                skin_point(body, t.xiphoid_x_m, 0.0)?,
                skin_point(body, t.navel_x_m, 0.0)?,
                skin_point(body, nipple_x, nipple_y)?,
                skin_point(body, nipple_x, -nipple_y)?,
            ],
        })
    }

    pub fn xiphoid(&self) -> &SkinPoint {
        &self.points[Self::XIPHOID]
    }

    pub fn navel(&self) -> &SkinPoint {
        &self.points[Self::NAVEL]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::subject::Split;

    #[test]
    fn body_keypoints_lie_in_order_on_the_torso() {
        for seed in 0..20 {
            let s = Subject::generate(Split::Train, seed);
            let body = PatientBody::from_subject(&s);
            let k = BodyKeypoints::of(&s, &body).unwrap();
            let [xiphoid, navel, right, left] = k.points;
            assert!(navel.position_m.x < xiphoid.position_m.x);
            assert!(xiphoid.position_m.x < right.position_m.x);
            assert!(right.position_m.x < s.torso.clavicle_x_m);
            assert!((right.position_m.x - left.position_m.x).abs() < 1e-12);
            assert!(right.position_m.y > 0.05 && left.position_m.y < -0.05);
            for p in k.points {
                assert!(p.position_m.z > 0.1 && p.normal.z > 0.5, "{p:?}");
            }
        }
    }

    #[test]
    fn carotid_start_is_on_the_right_neck_facing_up_and_out() {
        let s = Subject::generate(Split::Train, 11);
        let body = PatientBody::from_subject(&s);
        let p = carotid_scan_start(&s, &body).unwrap();
        assert!(p.normal.z > 0.5 && p.normal.y > 0.1, "{:?}", p.normal);
        let r = p.probe_orientation(&Vector3::y());
        let z = r * Vector3::z();
        assert!((z + p.normal).norm() < 1e-9);
        assert!(
            (r * Vector3::x()).dot(&Vector3::x()).abs() < 1e-9,
            "array is transverse to the body axis"
        );
    }
}
