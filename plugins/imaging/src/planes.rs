//! The eight liver standard planes of the abdominal paper (its Table 1), each defined as a target probe
//! pose on the skin with a tolerance and the structures the image must show, and the classifier that
//! gives a frame its plane class (0 = non-standard).
//!
//! The paper names each plane by its clinical content and gives the start points of its search (planes
//! 1, 2, 3 and 7 at the xiphoid, 5 and 6 at 1/5 of the right costal line from the xiphoid, 8 at 4/5); the
//! targets below are our reading of its descriptions, placed in the anatomy frame: a skin site and the
//! structure the beam is aimed through, so each target shows its structures on every subject.
//!
//! | plane | content (Table 1) | skin site | beam through | array |
//! |---|---|---|---|---|
//! | 1 | left lobe and abdominal aorta | subxiphoid over the aorta, beam 15 deg cranial | left lobe in front of the aorta | sagittal |
//! | 2 | liver long axis, hepatic veins into the IVC | subxiphoid over the IVC, 25 deg cranial | hepatic vein confluence | sagittal |
//! | 3 | left branch of the portal vein | subxiphoid midline, 10 deg cranial | left portal vein | transverse |
//! | 4 | right lobe and porta hepatis | below the costal margin at 2/5 (not given: ours) | portal bifurcation | along the margin |
//! | 5 | hepatic vein confluence into the IVC | below the costal margin at 1/5 | hepatic vein confluence | along the margin |
//! | 6 | maximum oblique diameter of the right lobe | below the costal margin at 1/5 | right lobe under the dome | along the margin |
//! | 7 | upper right lobe and porta hepatis, between ribs | first intercostal space 8 cm right of the midline | skin normal | along the ribs |
//! | 8 | right lobe and right kidney (hepatorenal) | 2 cm below the costal margin at 4/5 | kidney's upper pole | sagittal |
//!
//! The costal line runs from the xiphoid along the right costal margin to the body contour (90 % of the
//! abdominal half-width). Tolerances: 25 mm on the skin, 25 deg for the array direction, 15 deg for the
//! beam direction; the structures must each cover at least `MIN_STRUCTURE_SHARE` of the image (the liver
//! `MIN_LIVER_SHARE`). Plane 7 also needs the probe in an intercostal space.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::{SkinPoint, skin_point};
use sono_sim::subject::Subject;

use crate::tissue::Label;
use crate::torso::{COSTAL_SLOPE, RIB_WIDTH_M, TorsoAnatomy};

pub const POSITION_TOLERANCE_M: f64 = 0.025;
pub const ARRAY_TOLERANCE_DEG: f64 = 25.0;
pub const BEAM_TOLERANCE_DEG: f64 = 15.0;
/// Share of the image a required structure must cover.
pub const MIN_STRUCTURE_SHARE: f64 = 0.002;
pub const MIN_LIVER_SHARE: f64 = 0.05;
/// Fraction along the costal line of each start point (planes 4, 5, 6, 8).
pub const COSTAL_FRACTIONS: [f64; 4] = [0.4, 0.2, 0.2, 0.8];

/// One standard plane: where the probe goes and what the image must show.
#[derive(Clone, Debug, Serialize)]
pub struct PlaneTarget {
    /// 1 to 8.
    pub plane: u8,
    pub name: &'static str,
    #[serde(skip)]
    pub skin: SkinPoint,
    /// Target probe orientation (world from probe): z the beam, x the array.
    #[serde(skip)]
    pub rotation: UnitQuaternion<f64>,
    pub required: Vec<Label>,
    /// The probe must lie in an intercostal space.
    pub intercostal: bool,
}

impl PlaneTarget {
    pub fn world_from_probe(&self) -> Isometry3<f64> {
        Isometry3::from_parts(self.skin.position_m.coords.into(), self.rotation)
    }

    /// Pose errors of a probe against this target: (distance m, array angle deg, beam angle deg).
    pub fn pose_error(&self, world_from_probe: &Isometry3<f64>) -> (f64, f64, f64) {
        let d = (world_from_probe.translation.vector - self.skin.position_m.coords).norm();
        let axis = |r: &UnitQuaternion<f64>, v: Vector3<f64>| r * v;
        let a0 = axis(&self.rotation, Vector3::x());
        let a1 = axis(&world_from_probe.rotation, Vector3::x());
        // The array may point either way along the same line (the marker side is the user's choice).
        let array_deg = a0.dot(&a1).abs().clamp(-1.0, 1.0).acos().to_degrees();
        let b0 = axis(&self.rotation, Vector3::z());
        let b1 = axis(&world_from_probe.rotation, Vector3::z());
        let beam_deg = b0.dot(&b1).clamp(-1.0, 1.0).acos().to_degrees();
        (d, array_deg, beam_deg)
    }
}

/// A probe orientation at `skin` with the beam (z) through `focus` and the array (x) as close to
/// `array_hint` as the beam allows.
pub fn aimed(
    skin: &SkinPoint,
    focus: &Point3<f64>,
    array_hint: Vector3<f64>,
) -> UnitQuaternion<f64> {
    let z = (focus - skin.position_m).normalize();
    let mut x = array_hint - z * array_hint.dot(&z);
    if x.norm() < 1e-6 {
        x = z.cross(&Vector3::x());
    }
    let x = x.normalize();
    let y = z.cross(&x);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[x, y, z],
    )))
}

/// How one plane is placed: a skin site, the structure the beam passes through (`None`: along the
/// inward skin normal) and the array direction.
struct PlaneSpec {
    plane: u8,
    name: &'static str,
    site: (f64, f64),
    focus: Option<Point3<f64>>,
    hint: Vector3<f64>,
    required: Vec<Label>,
    intercostal: bool,
}

/// The eight planes of one subject.
#[derive(Clone, Debug, Serialize)]
pub struct LiverPlanes {
    pub targets: Vec<PlaneTarget>,
}

impl LiverPlanes {
    pub fn new(subject: &Subject, body: &PatientBody, torso: &TorsoAnatomy) -> Self {
        let costal_end_y = 0.9 * subject.torso.abdomen_half_width_m;
        // A point just below the costal margin at fraction `f` of the costal line.
        let costal = |f: f64| {
            let y = f * costal_end_y;
            (torso.costal_x_m(y) - 0.012, y)
        };
        let costal_dir = Vector3::new(-COSTAL_SLOPE, 1.0, 0.0).normalize();
        let sagittal = Vector3::x();
        let transverse = Vector3::y();
        // A skin site at lateral `y` from which a beam tilted `cranial_deg` toward the head reaches `focus`.
        let below = |focus: &Point3<f64>, y: f64, cranial_deg: f64| {
            let depth = body.surface_height_m(focus.x, y, 0.0).unwrap_or(focus.z) - focus.z;
            (focus.x - depth * cranial_deg.to_radians().tan(), y)
        };
        let organ = |q: Vector3<f64>| torso.organ_point(&q);
        let lobe = torso.left_lobe.centre;
        let aorta_y = torso.aorta.point(0.2).y;
        let f1 = organ(Vector3::new(lobe.x, aorta_y, 0.06));
        let confluence = organ(torso.hepatic_confluence);
        let left_pv = organ(torso.left_portal_vein);
        let porta = organ(torso.porta_hepatis);
        let r = torso.right_lobe;
        let dome = organ(Vector3::new(
            r.centre.x + 0.7 * r.semi_axes.x,
            r.centre.y,
            r.centre.z + 0.3 * r.semi_axes.z,
        ));
        let k = torso.kidney;
        let upper_pole = organ(Vector3::new(
            k.centre.x + 0.5 * k.semi_axes.x,
            k.centre.y,
            k.centre.z,
        ));
        // Plane 7: the first intercostal space above the costal margin, 8 cm right of the midline.
        let y7 = 0.08;
        let s7 = RIB_WIDTH_M + 0.5 * (torso.rib_pitch_m - RIB_WIDTH_M);
        let x7 = torso.costal_x_m(y7) + s7 * (1.0 + COSTAL_SLOPE * COSTAL_SLOPE).sqrt();
        let rib7 = torso.rib_direction(y7);
        let rib7 = Vector3::new(rib7.x, rib7.y, 0.0);
        let (c8x, c8y) = costal(COSTAL_FRACTIONS[3]);
        use Label::*;
        let spec = |plane, name, site: Option<(f64, f64)>, focus, hint, required: &[Label]| {
            site.map(|site| PlaneSpec {
                plane,
                name,
                site,
                focus,
                hint,
                required: required.to_vec(),
                intercostal: false,
            })
        };
        let specs = [
            spec(
                1,
                "left lobe and aorta",
                f1.map(|f| below(&f, f.y, 15.0)),
                f1,
                sagittal,
                &[Liver, Aorta],
            ),
            spec(
                2,
                "liver long axis with hepatic veins into the IVC",
                confluence.map(|f| below(&f, f.y, 25.0)),
                confluence,
                sagittal,
                &[Liver, HepaticVein, InferiorVenaCava],
            ),
            spec(
                3,
                "left portal vein",
                left_pv.map(|f| below(&f, 0.0, 10.0)),
                left_pv,
                transverse,
                &[Liver, PortalVein],
            ),
            spec(
                4,
                "right lobe and porta hepatis",
                Some(costal(COSTAL_FRACTIONS[0])),
                porta,
                costal_dir,
                &[Liver, PortalVein],
            ),
            spec(
                5,
                "hepatic vein confluence into the IVC",
                Some(costal(COSTAL_FRACTIONS[1])),
                confluence,
                costal_dir,
                &[Liver, HepaticVein, InferiorVenaCava],
            ),
            spec(
                6,
                "right lobe oblique diameter",
                Some(costal(COSTAL_FRACTIONS[2])),
                dome,
                costal_dir,
                &[Liver, Diaphragm],
            ),
            Some(PlaneSpec {
                plane: 7,
                name: "intercostal upper right lobe",
                site: (x7, y7),
                focus: None,
                hint: rib7,
                required: vec![Liver, PortalVein],
                intercostal: true,
            }),
            spec(
                8,
                "hepatorenal",
                Some((c8x - 0.02, c8y)),
                upper_pole,
                sagittal,
                &[Liver, Kidney],
            ),
        ];
        let targets = specs
            .into_iter()
            .flatten()
            .filter_map(|s| {
                let skin = skin_point(body, s.site.0, s.site.1)?;
                let rotation = match s.focus {
                    Some(f) => aimed(&skin, &f, s.hint),
                    None => skin.probe_orientation(&s.hint),
                };
                Some(PlaneTarget {
                    plane: s.plane,
                    name: s.name,
                    rotation,
                    skin,
                    required: s.required,
                    intercostal: s.intercostal,
                })
            })
            .collect();
        Self { targets }
    }

    pub fn target(&self, plane: u8) -> Option<&PlaneTarget> {
        self.targets.iter().find(|t| t.plane == plane)
    }

    /// The plane class of a frame (0 = non-standard): the target whose pose tolerance the probe meets
    /// with the least error and whose structures the label histogram shows.
    pub fn classify(
        &self,
        world_from_probe: &Isometry3<f64>,
        label_share: &[f64],
        intercostal: bool,
    ) -> u8 {
        let share = |l: Label| label_share.get(l as usize).copied().unwrap_or(0.0);
        self.targets
            .iter()
            .filter_map(|t| {
                let (d, array, beam) = t.pose_error(world_from_probe);
                let pose_ok = d < POSITION_TOLERANCE_M
                    && array < ARRAY_TOLERANCE_DEG
                    && beam < BEAM_TOLERANCE_DEG;
                let content_ok = t.required.iter().all(|&l| {
                    share(l)
                        >= if l == Label::Liver {
                            MIN_LIVER_SHARE
                        } else {
                            MIN_STRUCTURE_SHARE
                        }
                });
                (pose_ok && content_ok && (intercostal || !t.intercostal)).then_some((
                    t.plane,
                    d / POSITION_TOLERANCE_M
                        + array / ARRAY_TOLERANCE_DEG
                        + beam / BEAM_TOLERANCE_DEG,
                ))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(0, |(plane, _)| plane)
    }
}
