//! Procedural chest and abdomen anatomy from a subject: skin, BMI-dependent subcutaneous fat, the wall
//! muscle, ribs with intercostal spaces (costal cartilage near the sternum), sternum and xiphoid, the liver
//! (right and left lobes) under a dome-shaped diaphragm with the lung above it, the hepatic veins
//! converging on the inferior vena cava, the portal vein branching from the porta hepatis in its
//! echogenic sheath, the gallbladder, the right kidney (cortex, medullary pyramids, sinus, perirenal fat),
//! the aorta and the spine.
//!
//! Coordinates: the wall (skin, fat, muscle, ribs) follows the breathing body surface; the organs are
//! placed in an organ frame `q = (x + shift, y, d)`, where `d` is the depth below the inner wall
//! (peritoneum) and `shift` the craniocaudal excursion of breathing (the liver and the diaphragm move
//! caudally, toward -x, by the subject's `liver_shift_mm` at end-inhale, in phase with the surface).
//! Depths are vertical; +y is the patient's right. Organ placements scale with the subject's liver
//! length (x) and abdominal width (y); the subject's gallbladder and kidney depths are read as depths
//! below the inner wall. These are documented defaults built on `shared/design/reference-data.md`, not
//! measurements.
//!
//! What a sonographer recognises, and the published anatomy each follows (the coordinates of the two
//! vessel trees are ours, laid out on Couinaud's segments):
//!
//! - Portal veins (`PORTAL_TREE`): the main portal vein (11 mm; the usual sonographic figures are about
//!   8 cm long and at most 13 mm wide, Weinreb et al., AJR 1982) reaches the porta hepatis and divides
//!   into the right portal vein, which splits into anterior (segments V, VIII) and posterior (VI, VII)
//!   sectoral branches, and the left portal vein, whose transverse part turns anteriorly into the
//!   umbilical part that feeds segments II, III and IV (the U- or J-shaped left portal vein of
//!   sonography texts). Each branch lies in the fibrous sheath of its portal triad (Glisson's capsule),
//!   which makes its wall bright: portal veins "have bright echogenic walls due to thick collagenous
//!   tissue", hepatic veins are thin-walled (a sonography textbook's liver chapter, abdominal part);
//!   hepatic veins are told from portal branches by the echogenic periportal connective tissue against
//!   the hepatic veins' poorly echogenic margins (Ultraschallkurs, Deutscher Arzteverlag, 7th ed., liver
//!   chapter). The sheath is [`Tissue::Fibrous`], `PORTAL_SHEATH_SHARE` of the radius, labelled
//!   [`Label::PortalVein`]: the paper's segmentation outlines the vessel as seen, wall included.
//! - Hepatic veins (`HEPATIC_TREE`): right, middle and left; the middle and left join in a common
//!   trunk (in 96 %, the same textbook) that enters the IVC just below the diaphragm; they run between
//!   the segments (the middle one from the IVC toward the gallbladder fossa), widen toward the IVC
//!   (5-6 mm there) and have no sheath: anechoic branches with no bright wall.
//! - Diaphragm ([`Diaphragm`]): two paraboloid domes, the right one over the right lobe, the left one
//!   `LEFT_DOME_DROP_M` lower (the right dome is higher in about 95 % of adults, by 5-25 mm on erect
//!   inspiratory radiographs; "the left dome about half a rib interspace lower", radiology teaching
//!   texts); the liver's upper surface follows it. Radii of curvature of 10 cm coronal and 9 cm sagittal
//!   make a dome about 2 cm high over a 13 cm chord (derived; a dome under 1.5 cm above the
//!   costophrenic-cardiophrenic line is called flattened, unverified). It is `DIAPHRAGM_M` of
//!   [`Tissue::Fibrous`], a bright curved line; above it lie lung (air: the renderer's total reflection
//!   and shadow) and, within `HEART_HALF_WIDTH_M` of the midline, the heart.
//! - Right kidney: 11 x 6 x 5 cm (adult length 10-12 cm); the cortex [`Tissue::Kidney`] (less
//!   echogenic than, or as echogenic as, the liver in adults); 15 medullary pyramids
//!   ([`Tissue::RenalMedulla`], hypoechoic triangles with their apex at the sinus); the echogenic
//!   central sinus of fat, vessels and collecting system ([`Tissue::RenalFat`], about a third of the
//!   kidney); a rim of echogenic perirenal fat (Hansen, Nielsen & Ewertsen, "Ultrasonography of the
//!   kidney: a pictorial review", Diagnostics 2016: length 10-12 cm, cortex 7-10 mm, parenchyma 15-20 mm,
//!   cortex no brighter than the liver).
//!
//! The great vessels and the hepatic veins are looked up before the vertebral body: on thin subjects
//! the organ depths leave too little room in front of the spine, and the vessels displace it.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use sono_sim::patient::body::{MAX_REGIONS, PatientBody, Region, RegionOffsets};
use sono_sim::patient::breathing::breathing_level;
use sono_sim::patient::surface::HeightCell;
use sono_sim::subject::Subject;

use crate::tissue::{Label, Tissue};

/// Skin thickness (m).
pub const SKIN_M: f64 = 0.002;
/// Muscle of the abdominal and chest wall under the fat (m); the ribs lie in it.
pub const WALL_MUSCLE_M: f64 = 0.012;
/// Rib width across its length, and its thickness (m).
pub const RIB_WIDTH_M: f64 = 0.012;
pub const RIB_THICKNESS_M: f64 = 0.009;
/// The costal margin falls this far caudally per metre lateral of the xiphoid.
pub const COSTAL_SLOPE: f64 = 0.85;
/// Ribs within this lateral distance of the midline are costal cartilage, not bone (m).
pub const CARTILAGE_HALF_WIDTH_M: f64 = 0.07;
/// Half-width of the sternum (m).
pub const STERNUM_HALF_WIDTH_M: f64 = 0.016;
/// Thickness of the diaphragm over the liver (m).
pub const DIAPHRAGM_M: f64 = 0.004;
/// Radii of curvature of each diaphragm dome across the body (coronal) and front to back (sagittal).
pub const DOME_CORONAL_RADIUS_M: f64 = 0.10;
pub const DOME_SAGITTAL_RADIUS_M: f64 = 0.09;
/// The left dome's apex lies this far caudal of the right one's (m).
pub const LEFT_DOME_DROP_M: f64 = 0.012;
/// Above the diaphragm within this distance of the midline lies the heart, not lung (m).
pub const HEART_HALF_WIDTH_M: f64 = 0.04;
/// Height of the vertebral bodies' centre above the bed (m).
pub const SPINE_HEIGHT_M: f64 = 0.05;
/// Glisson's sheath around a portal branch: this share of the branch's radius, within the bounds (m).
pub const PORTAL_SHEATH_SHARE: f64 = 0.25;
pub const PORTAL_SHEATH_MIN_M: f64 = 0.0008;
pub const PORTAL_SHEATH_MAX_M: f64 = 0.0015;
/// Echogenic perirenal fat around the kidney's capsule, at its thinnest (m).
pub const PERIRENAL_FAT_M: f64 = 0.004;
/// Medullary pyramids in the kidney's normalised radius: apex (papilla) at the sinus, base at the
/// corticomedullary junction, and the angular half-width of the base (rad).
pub const PYRAMID_APEX: f64 = 0.45;
pub const PYRAMID_BASE: f64 = 0.8;
pub const PYRAMID_HALF_ANGLE_RAD: f64 = 0.28;

/// An ellipsoid in the organ frame, or with `boxy` a superellipsoid of exponent 3 (the liver's lobes,
/// broad rather than pointed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipsoid {
    pub centre: Vector3<f64>,
    pub semi_axes: Vector3<f64>,
    pub boxy: bool,
}

impl Ellipsoid {
    /// Normalised radius to the shape's exponent (2 or 3): below 1 inside.
    #[inline]
    pub fn level(&self, q: &Vector3<f64>) -> f64 {
        let u = (q - self.centre).component_div(&self.semi_axes);
        if self.boxy {
            u.iter().map(|c| c * c * c.abs()).sum()
        } else {
            u.norm_squared()
        }
    }

    /// Inside a liver lobe whose upper surface is the diaphragm's underside at organ-frame x `roof_m`:
    /// caudal of its centre the (super)ellipsoid, cranial of it the shape's (y, depth) section up to
    /// the roof, so the liver's upper surface follows the dome.
    #[inline]
    pub fn lobe_contains(&self, q: &Vector3<f64>, roof_m: f64) -> bool {
        if q.x >= roof_m {
            return false;
        }
        let u = (q - self.centre).component_div(&self.semi_axes);
        let p = |c: f64| if self.boxy { c * c * c.abs() } else { c * c };
        let section = p(u.y) + p(u.z);
        if u.x > 0.0 {
            section < 1.0
        } else {
            section + p(u.x) < 1.0
        }
    }
}

/// The diaphragm: two paraboloid domes in the organ frame, cranial (+x) at their apices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Diaphragm {
    /// Organ-frame x of the right dome's apex (the liver dome at end-exhale).
    pub apex_x_m: f64,
    /// (y, depth) of the right and left apices.
    pub right_apex: Vector2<f64>,
    pub left_apex: Vector2<f64>,
}

impl Diaphragm {
    /// Organ-frame x of the diaphragm's upper (thoracic) surface above lateral `y` and depth `d`.
    #[inline]
    pub fn top_x_m(&self, y: f64, d: f64) -> f64 {
        let fall = |apex: &Vector2<f64>| {
            let (dy, dd) = (y - apex.x, d - apex.y);
            dy * dy / (2.0 * DOME_CORONAL_RADIUS_M) + dd * dd / (2.0 * DOME_SAGITTAL_RADIUS_M)
        };
        (self.apex_x_m - fall(&self.right_apex))
            .max(self.apex_x_m - LEFT_DOME_DROP_M - fall(&self.left_apex))
    }
}
/// A vessel segment with a radius tapering from `a` to `b`, in the organ frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tube {
    pub a: Vector3<f64>,
    pub b: Vector3<f64>,
    pub radius_a_m: f64,
    pub radius_b_m: f64,
    /// Axis-aligned bounds of the tube and its wall margin, for a quick rejection.
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

/// How far outside a tube [`Tube::signed_distance`] stays exact (m): it reports this margin beyond.
pub const TUBE_MARGIN_M: f64 = 0.002;

impl Tube {
    pub fn new(a: Vector3<f64>, b: Vector3<f64>, radius_a_m: f64, radius_b_m: f64) -> Self {
        let r = Vector3::repeat(radius_a_m.max(radius_b_m) + TUBE_MARGIN_M);
        Self {
            a,
            b,
            radius_a_m,
            radius_b_m,
            lo: a.inf(&b) - r,
            hi: a.sup(&b) + r,
        }
    }

    /// Distance from the axis minus the local radius: negative inside; `TUBE_MARGIN_M` or more far away.
    #[inline]
    pub fn signed_distance(&self, q: &Vector3<f64>) -> f64 {
        if q.x < self.lo.x
            || q.y < self.lo.y
            || q.z < self.lo.z
            || q.x > self.hi.x
            || q.y > self.hi.y
            || q.z > self.hi.z
        {
            return TUBE_MARGIN_M;
        }
        let ab = self.b - self.a;
        let t = ((q - self.a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        let r = self.radius_a_m + (self.radius_b_m - self.radius_a_m) * t;
        (q - (self.a + ab * t)).norm() - r
    }

    /// Point of the axis at fraction `t` from `a`.
    pub fn point(&self, t: f64) -> Vector3<f64> {
        self.a + (self.b - self.a) * t
    }
}

/// A portal vein branch and the fibrous sheath around it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PortalBranch {
    pub tube: Tube,
    /// Thickness of the echogenic sheath outside the lumen (m).
    pub sheath_m: f64,
}

/// Organ-frame points of a vessel tree, as (below the dome, lateral, depth) before scaling: see
/// [`TorsoAnatomy::new`].
type TreeNode = (f64, f64, f64);
/// A branch: from node, to node, radius at each end (m).
type TreeBranch = (usize, usize, f64, f64);

/// Nodes of the portal tree: 0 main portal vein (from behind the pancreas' neck), 1 porta hepatis
/// (bifurcation), 2 right portal vein's division, 3 anterior sectoral branch, 4 segment V, 5 segment
/// VIII, 6 posterior sectoral branch, 7 segment VI, 8 segment VII, 9 left portal vein's turn from the
/// transverse into the umbilical part, 10 the umbilical part's end at the ligamentum teres, 11 the
/// umbilical part's middle, 12 segment II, 13 segment III, 14 segment IV.
const PORTAL_NODES: [TreeNode; 15] = [
    (0.12, 0.04, 0.085),
    (0.08, 0.05, 0.072),
    (0.08, 0.09, 0.07),
    (0.065, 0.10, 0.045),
    (0.10, 0.095, 0.03),
    (0.035, 0.09, 0.05),
    (0.095, 0.12, 0.105),
    (0.12, 0.125, 0.09),
    (0.055, 0.125, 0.105),
    (0.07, 0.0, 0.06),
    (0.085, -0.015, 0.025),
    (0.0775, -0.0075, 0.0425),
    (0.065, -0.075, 0.05),
    (0.085, -0.06, 0.022),
    (0.095, 0.025, 0.025),
];
const PORTAL_TREE: [TreeBranch; 13] = [
    (0, 1, 0.0055, 0.0055),
    (1, 2, 0.0045, 0.0045),
    (2, 3, 0.0035, 0.003),
    (3, 4, 0.0025, 0.0015),
    (3, 5, 0.0025, 0.0015),
    (2, 6, 0.0035, 0.003),
    (6, 7, 0.0025, 0.0015),
    (6, 8, 0.0025, 0.0015),
    (1, 9, 0.0045, 0.004),
    (9, 10, 0.004, 0.0035),
    (11, 12, 0.0025, 0.0015),
    (10, 13, 0.0025, 0.0015),
    (10, 14, 0.0025, 0.0015),
];

/// Nodes of the hepatic veins: 0 the right hepatic vein's ostium at the IVC, 1 and 2 along it (lateral,
/// caudal and a little anterior, between the anterior and posterior sectors, near the plane of a
/// subcostal oblique view), 3 its tributary from segment VII, 4 the common trunk's ostium, 5 where the
/// middle and left veins join in it, 6 to 8 along the middle vein (first anterior in the IVC's sagittal
/// plane, then toward the gallbladder fossa), 9 its tributary (segments V/VIII), 10 and 11 along the
/// left vein, 12 its tributary.
const HEPATIC_NODES: [TreeNode; 13] = [
    (0.035, 0.03, 0.10),
    (0.065, 0.075, 0.09),
    (0.10, 0.125, 0.085),
    (0.03, 0.11, 0.11),
    (0.028, 0.02, 0.10),
    (0.036, 0.02, 0.085),
    (0.055, 0.022, 0.055),
    (0.085, 0.04, 0.035),
    (0.11, 0.05, 0.02),
    (0.065, 0.08, 0.03),
    (0.045, -0.03, 0.045),
    (0.05, -0.08, 0.03),
    (0.035, -0.06, 0.02),
];
const HEPATIC_TREE: [TreeBranch; 11] = [
    (0, 1, 0.005, 0.004),
    (1, 2, 0.004, 0.002),
    (1, 3, 0.002, 0.0012),
    (4, 5, 0.006, 0.0055),
    (5, 6, 0.0045, 0.004),
    (6, 7, 0.004, 0.003),
    (7, 8, 0.003, 0.0018),
    (7, 9, 0.002, 0.0012),
    (5, 10, 0.004, 0.003),
    (10, 11, 0.003, 0.0015),
    (10, 12, 0.002, 0.0012),
];

/// What the torso needs of one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorsoFrame {
    pub time_s: f64,
    offsets: RegionOffsets,
    /// Caudal excursion of the organs (m, >= 0).
    pub organ_shift_m: f64,
}

/// Chest and abdomen of one subject.
#[derive(Clone, Debug)]
pub struct TorsoAnatomy {
    body: PatientBody,
    pub xiphoid_x_m: f64,
    /// Liver dome (most cranial point of the right lobe's diaphragm) along x at end-exhale.
    pub dome_x_m: f64,
    pub fat_m: f64,
    pub rib_pitch_m: f64,
    liver_shift_m: f64,
    breathing: sono_sim::subject::Breathing,
    pub right_lobe: Ellipsoid,
    pub left_lobe: Ellipsoid,
    pub diaphragm: Diaphragm,
    pub gallbladder: Ellipsoid,
    pub kidney: Ellipsoid,
    /// The renal sinus (fat, vessels, collecting system) inside the kidney.
    pub renal_sinus: Ellipsoid,
    /// Axes of the medullary pyramids, unit vectors in the kidney's normalised coordinates.
    pyramid_axes: Vec<Vector3<f64>>,
    pub ivc: Tube,
    pub aorta: Tube,
    /// Hepatic veins, trunks first ([`HEPATIC_TREE`]).
    pub hepatic_veins: Vec<Tube>,
    /// Portal vein branches, the main portal vein first ([`PORTAL_TREE`]).
    pub portal_veins: Vec<PortalBranch>,
    /// Where the hepatic veins meet the IVC (planes 2 and 5 aim through it).
    pub hepatic_confluence: Vector3<f64>,
    /// The portal bifurcation at the porta hepatis (plane 4).
    pub porta_hepatis: Vector3<f64>,
    /// The left portal vein where its transverse part turns into the umbilical part (plane 3).
    pub left_portal_vein: Vector3<f64>,
}

/// Lookups reused between consecutive samples of a scanline: each body region's height-map cell.
#[derive(Clone, Copy, Debug, Default)]
pub struct TorsoCache {
    skin: [HeightCell; MAX_REGIONS],
}

impl TorsoAnatomy {
    pub fn new(subject: &Subject) -> Self {
        let t = &subject.torso;
        let o = &subject.organs;
        let dome_x_m = t.xiphoid_x_m + 0.04 + o.liver_dome_offset_m;
        let sx = o.liver_cc_length_m / 0.14;
        let sy = t.abdomen_half_width_m / 0.15;
        // Organ-frame point from (x below the dome, y lateral, depth below the inner wall).
        let at = |dx: f64, y: f64, d: f64| Vector3::new(dome_x_m - dx * sx, y * sy, d);
        let node = |n: &TreeNode| at(n.0, n.1, n.2);
        let tube = Tube::new;
        let branches = |nodes: &[TreeNode], tree: &[TreeBranch]| -> Vec<Tube> {
            tree.iter()
                .map(|&(a, b, ra, rb)| tube(node(&nodes[a]), node(&nodes[b]), ra, rb))
                .collect()
        };
        let kidney = Ellipsoid {
            centre: Vector3::new(
                o.right_kidney_m[0],
                o.right_kidney_m[1] * sy,
                o.right_kidney_m[2],
            ),
            semi_axes: Vector3::new(0.055, 0.03, 0.025),
            boxy: false,
        };
        Self {
            body: PatientBody::from_subject(subject),
            xiphoid_x_m: t.xiphoid_x_m,
            dome_x_m,
            fat_m: subject.subcutaneous_fat_mm * 1e-3,
            rib_pitch_m: RIB_WIDTH_M + o.rib_spacing_m,
            liver_shift_m: subject.breathing.liver_shift_mm * 1e-3,
            breathing: subject.breathing,
            right_lobe: Ellipsoid {
                centre: at(0.07, 0.06, 0.07),
                semi_axes: Vector3::new(0.07 * sx, 0.085 * sy, 0.065),
                boxy: true,
            },
            left_lobe: Ellipsoid {
                centre: at(0.045, -0.035, 0.032),
                semi_axes: Vector3::new(0.05 * sx, 0.07 * sy, 0.03),
                boxy: true,
            },
            diaphragm: Diaphragm {
                apex_x_m: dome_x_m,
                right_apex: Vector2::new(0.06 * sy, 0.07),
                left_apex: Vector2::new(-0.06 * sy, 0.05),
            },
            gallbladder: Ellipsoid {
                centre: Vector3::new(
                    o.gallbladder_m[0],
                    o.gallbladder_m[1] * sy,
                    o.gallbladder_m[2],
                ),
                semi_axes: Vector3::new(0.035, 0.014, 0.014),
                boxy: false,
            },
            // The sinus sits toward the hilum (medial, -y) and fills about a third of the kidney.
            renal_sinus: Ellipsoid {
                centre: kidney.centre + Vector3::new(0.0, -0.008, 0.0),
                semi_axes: kidney
                    .semi_axes
                    .component_mul(&Vector3::new(0.6, 0.45, 0.5)),
                boxy: false,
            },
            pyramid_axes: pyramid_axes(),
            kidney,
            ivc: tube(at(-0.02, 0.02, 0.105), at(0.20, 0.025, 0.105), 0.010, 0.010),
            aorta: tube(
                at(-0.03, -0.02, 0.118),
                at(0.25, -0.015, 0.12),
                0.0095,
                0.009,
            ),
            hepatic_veins: branches(&HEPATIC_NODES, &HEPATIC_TREE),
            portal_veins: branches(&PORTAL_NODES, &PORTAL_TREE)
                .into_iter()
                .map(|tube| PortalBranch {
                    sheath_m: (PORTAL_SHEATH_SHARE * tube.radius_a_m.max(tube.radius_b_m))
                        .clamp(PORTAL_SHEATH_MIN_M, PORTAL_SHEATH_MAX_M),
                    tube,
                })
                .collect(),
            hepatic_confluence: at(0.035, 0.02, 0.09),
            porta_hepatis: node(&PORTAL_NODES[1]),
            left_portal_vein: node(&PORTAL_NODES[9]),
        }
    }

    /// The per-instant quantities: region breathing offsets and the organs' caudal shift.
    pub fn frame(&self, time_s: f64) -> TorsoFrame {
        TorsoFrame {
            time_s,
            offsets: self.body.offsets_at(time_s),
            organ_shift_m: self.liver_shift_m * breathing_level(&self.breathing, time_s),
        }
    }

    /// The skin height (world z) above world (x, y) at this frame: the highest torso region there.
    fn skin_height_m(&self, x: f64, y: f64, frame: &TorsoFrame) -> Option<f64> {
        self.skin_height_cached(x, y, frame, &mut TorsoCache::default())
    }

    /// [`TorsoAnatomy::skin_height_m`] reusing each region's height-map cell.
    #[inline]
    fn skin_height_cached(
        &self,
        x: f64,
        y: f64,
        frame: &TorsoFrame,
        cache: &mut TorsoCache,
    ) -> Option<f64> {
        self.body
            .regions
            .iter()
            .zip(frame.offsets.0.iter())
            .zip(cache.skin.iter_mut())
            .filter(|((r, _), _)| r.region != Region::Neck)
            .filter_map(|((r, (offset, _)), cell)| {
                r.map
                    .height_cached(x - offset.x, y - offset.y, cell)
                    .map(|h| h + offset.z)
            })
            .reduce(f64::max)
    }

    /// The world point (end-exhale) of an organ-frame point: depth `q.z` below the inner wall at (x, y).
    pub fn organ_point(&self, q: &Vector3<f64>) -> Option<Point3<f64>> {
        let skin = self.skin_height_m(q.x, q.y, &self.frame(0.0))?;
        Some(Point3::new(
            q.x,
            q.y,
            skin - SKIN_M - self.fat_m - WALL_MUSCLE_M - q.z,
        ))
    }

    /// Where the costal margin crosses lateral position `y` (world x).
    pub fn costal_x_m(&self, y: f64) -> f64 {
        self.xiphoid_x_m - COSTAL_SLOPE * y.abs()
    }

    /// Unit direction of the ribs in the world x-y plane on the side of `y` (parallel to the costal
    /// margin, running lateral and caudal).
    pub fn rib_direction(&self, y: f64) -> Vector2<f64> {
        Vector2::new(-COSTAL_SLOPE, y.signum()).normalize()
    }

    /// Distance cranial of the costal margin, across the ribs (m); negative below the rib cage.
    fn rib_coordinate(&self, x: f64, y: f64) -> f64 {
        (x - self.costal_x_m(y)) / (1.0 + COSTAL_SLOPE * COSTAL_SLOPE).sqrt()
    }

    /// True when the probe lies in an intercostal space: its face centre over a gap between ribs, at
    /// least half its elevation half-width from either rib, and the array along the ribs (within 25
    /// degrees).
    pub fn intercostal(&self, world_from_probe: &Isometry3<f64>, elevation_half_m: f64) -> bool {
        let c = world_from_probe.translation.vector;
        if c.y.abs() < STERNUM_HALF_WIDTH_M + 0.01 {
            return false;
        }
        let s = self.rib_coordinate(c.x, c.y);
        if s < 0.0 {
            return false;
        }
        let phase = s.rem_euclid(self.rib_pitch_m);
        let margin = 0.5 * elevation_half_m;
        let in_gap = phase > RIB_WIDTH_M + margin && phase < self.rib_pitch_m - margin;
        let array = world_from_probe.rotation * Vector3::x();
        let along = Vector2::new(array.x, array.y);
        let aligned = along.norm() > 1e-6
            && (along.normalize().dot(&self.rib_direction(c.y))).abs() > 25f64.to_radians().cos();
        in_gap && aligned
    }

    /// The rib label for a probe whose array points along `array_world`: cut across or along.
    pub fn rib_label(&self, y: f64, array_world: &Vector3<f64>) -> Label {
        let along = Vector2::new(array_world.x, array_world.y);
        if along.norm() > 1e-6
            && (along.normalize().dot(&self.rib_direction(y))).abs() > 45f64.to_radians().cos()
        {
            Label::RibLongitudinal
        } else {
            Label::RibTransverse
        }
    }

    /// Inside the liver: either lobe, below the diaphragm's underside (`roof_m`, organ-frame x).
    #[inline]
    fn in_liver(&self, q: &Vector3<f64>, roof_m: f64) -> bool {
        self.right_lobe.lobe_contains(q, roof_m) || self.left_lobe.lobe_contains(q, roof_m)
    }

    /// Tissue of the kidney at `q`, inside its outline: the sinus, a medullary pyramid or the cortex
    /// (with the columns of Bertin between the pyramids).
    #[inline]
    fn renal_tissue(&self, q: &Vector3<f64>) -> Tissue {
        if self.renal_sinus.level(q) < 1.0 {
            return Tissue::RenalFat;
        }
        let u = (q - self.kidney.centre).component_div(&self.kidney.semi_axes);
        let r = u.norm();
        if r > PYRAMID_APEX && r < PYRAMID_BASE {
            // A triangle in any section through its axis: zero width at the papilla, widest at the base.
            let half_angle =
                PYRAMID_HALF_ANGLE_RAD * (r - PYRAMID_APEX) / (PYRAMID_BASE - PYRAMID_APEX);
            let min_dot = half_angle.cos() * r;
            if self.pyramid_axes.iter().any(|a| a.dot(&u) > min_dot) {
                return Tissue::RenalMedulla;
            }
        }
        Tissue::Kidney
    }

    /// Tissue and label at a world point in the undeformed tissue.
    pub fn tissue_at(&self, p: &Point3<f64>, frame: &TorsoFrame) -> (Tissue, Label) {
        self.tissue_at_cached(p, frame, &mut TorsoCache::default())
    }

    /// [`TorsoAnatomy::tissue_at`] reusing the lookups of the last point (consecutive samples of a
    /// scanline).
    pub fn tissue_at_cached(
        &self,
        p: &Point3<f64>,
        frame: &TorsoFrame,
        cache: &mut TorsoCache,
    ) -> (Tissue, Label) {
        let Some(skin) = self.skin_height_cached(p.x, p.y, frame, cache) else {
            return (Tissue::Air, Label::Background);
        };
        let depth = skin - p.z;
        if depth < 0.0 {
            return (Tissue::Gel, Label::Background);
        }
        if depth < SKIN_M {
            return (Tissue::Skin, Label::Skin);
        }
        let fat_end = SKIN_M + self.fat_m;
        if depth < fat_end {
            return (Tissue::Fat, Label::Fat);
        }
        let wall_end = fat_end + WALL_MUSCLE_M;
        let in_cage = p.x > self.costal_x_m(p.y);
        if depth < wall_end {
            if in_cage && let Some(bone) = self.rib_cage_at(p, depth - fat_end) {
                return bone;
            }
            return (Tissue::Muscle, Label::Muscle);
        }
        // Organs.
        let q = Vector3::new(p.x + frame.organ_shift_m, p.y, depth - wall_end);
        // The great vessels and the hepatic veins before the vertebral body: on thin subjects the
        // organ depths (documented defaults) leave too little room in front of the spine, and the
        // vessels, which lie on it, displace it rather than vanish into it.
        for (tube, label) in [
            (&self.ivc, Label::InferiorVenaCava),
            (&self.aorta, Label::Aorta),
        ] {
            if tube.signed_distance(&q) < 0.0 {
                return (Tissue::Blood, label);
            }
        }
        let dome_top = self.diaphragm.top_x_m(q.y, q.z);
        let roof = dome_top - DIAPHRAGM_M;
        let in_liver = self.in_liver(&q, roof);
        if in_liver
            && self.gallbladder.level(&q) >= 1.0
            && self
                .hepatic_veins
                .iter()
                .any(|hv| hv.signed_distance(&q) < 0.0)
        {
            return (Tissue::Blood, Label::HepaticVein);
        }
        // Vertebral body in front of the bed.
        if ((p.z - SPINE_HEIGHT_M) / 0.018).powi(2) + (p.y / 0.022).powi(2) < 1.0 {
            return (Tissue::Bone, Label::Bone);
        }
        let kidney = self.kidney.level(&q);
        if kidney < 1.0 {
            return (self.renal_tissue(&q), Label::Kidney);
        }
        if in_liver {
            if self.gallbladder.level(&q) < 1.0 {
                return (Tissue::Bile, Label::Gallbladder);
            }
            // Any lumen before any sheath, so that a sheath never crosses a joining branch's lumen.
            let mut sheath = false;
            for pv in &self.portal_veins {
                let d = pv.tube.signed_distance(&q);
                if d < 0.0 {
                    return (Tissue::Blood, Label::PortalVein);
                }
                sheath |= d < pv.sheath_m;
            }
            if sheath {
                return (Tissue::Fibrous, Label::PortalVein);
            }
            return (Tissue::Liver, Label::Liver);
        }
        if self.gallbladder.level(&q) < 1.0 {
            return (Tissue::Bile, Label::Gallbladder);
        }
        if kidney < self.perirenal_level() {
            return (Tissue::RenalFat, Label::SoftTissue);
        }
        if q.x >= roof {
            if q.x < dome_top {
                // Muscle and central tendon between peritoneum and pleura: a bright curved line.
                return (Tissue::Fibrous, Label::Diaphragm);
            }
            if p.y.abs() < HEART_HALF_WIDTH_M {
                return (Tissue::Viscera, Label::SoftTissue);
            }
            if in_cage {
                return (Tissue::Air, Label::Lung);
            }
        }
        (Tissue::Viscera, Label::SoftTissue)
    }

    /// The kidney's level function at the outside of the perirenal fat (at its thinnest).
    #[inline]
    fn perirenal_level(&self) -> f64 {
        let thinnest = self.kidney.semi_axes.min();
        (1.0 + PERIRENAL_FAT_M / thinnest).powi(2)
    }

    /// Sternum, xiphoid and ribs within the wall muscle (`d` below the fat).
    fn rib_cage_at(&self, p: &Point3<f64>, d: f64) -> Option<(Tissue, Label)> {
        // Bone sits in the deeper part of the wall muscle.
        let d0 = WALL_MUSCLE_M - RIB_THICKNESS_M;
        let dz = (d - d0 - RIB_THICKNESS_M / 2.0) / (RIB_THICKNESS_M / 2.0);
        if dz.abs() >= 1.0 {
            return None;
        }
        if p.y.abs() < STERNUM_HALF_WIDTH_M {
            if p.x > self.xiphoid_x_m + 0.04 {
                return Some((Tissue::Bone, Label::RibTransverse));
            }
            if p.x > self.xiphoid_x_m {
                return Some((Tissue::Cartilage, Label::RibTransverse));
            }
            return None;
        }
        let s = self.rib_coordinate(p.x, p.y);
        let phase = s.rem_euclid(self.rib_pitch_m);
        let u = (phase - RIB_WIDTH_M / 2.0) / (RIB_WIDTH_M / 2.0);
        if u * u + dz * dz >= 1.0 {
            return None;
        }
        let tissue = if p.y.abs() < CARTILAGE_HALF_WIDTH_M {
            Tissue::Cartilage
        } else {
            Tissue::Bone
        };
        Some((tissue, Label::RibTransverse))
    }
}

/// Axes of the kidney's 15 medullary pyramids in its normalised coordinates (x the long axis, y
/// lateral, z depth): one at each pole, seven round the middle (the medial hilum left open) and three
/// on each ring halfway to the poles, lateral side.
fn pyramid_axes() -> Vec<Vector3<f64>> {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
    let dir = |theta: f64, phi_deg: f64| {
        let phi = phi_deg.to_radians();
        Vector3::new(
            theta.cos(),
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
        )
    };
    let mut axes = vec![Vector3::x(), -Vector3::x()];
    for phi in [-135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0] {
        axes.push(dir(FRAC_PI_2, phi));
    }
    for theta in [FRAC_PI_4, 3.0 * FRAC_PI_4] {
        for phi in [-60.0, 0.0, 60.0] {
            axes.push(dir(theta, phi));
        }
    }
    axes
}
