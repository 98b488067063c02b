//! Procedural chest and abdomen anatomy from a subject: skin, BMI-dependent subcutaneous fat, the wall
//! muscle, ribs with intercostal spaces (costal cartilage near the sternum), sternum and xiphoid, the liver
//! (right and left lobes) with the hepatic veins joining the inferior vena cava and the portal vein
//! dividing into right and left branches, the gallbladder, the right kidney, the aorta, the diaphragm
//! over the liver dome with the lung above it, and the spine.
//!
//! Coordinates: the wall (skin, fat, muscle, ribs) follows the breathing body surface; the organs are
//! placed in an organ frame `q = (x + shift, y, d)`, where `d` is the depth below the inner wall
//! (peritoneum) and `shift` the craniocaudal excursion of breathing (the liver moves caudally, toward -x,
//! by the subject's `liver_shift_mm` at end-inhale, in phase with the surface). Depths are vertical.
//! Organ placements scale with the subject's liver length (x) and abdominal width (y); the subject's
//! gallbladder and kidney depths are read as depths below the inner wall. These are documented defaults
//! built on `shared/design/reference-data.md`, not measurements.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use sono_sim::patient::body::{PatientBody, RegionOffsets};
use sono_sim::patient::breathing::breathing_level;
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
/// Thickness of the diaphragm over the liver dome (m).
pub const DIAPHRAGM_M: f64 = 0.004;
/// Height of the vertebral bodies' centre above the bed (m).
pub const SPINE_HEIGHT_M: f64 = 0.05;
/// Wall of the portal veins, bright in B-mode (m).
pub const PORTAL_WALL_M: f64 = 0.001;

/// An ellipsoid in the organ frame, or with `boxy` a superellipsoid of exponent 3 (the liver's lobes,
/// broad under the diaphragm rather than pointed).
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
    /// Liver dome (most cranial point of the right lobe) along x at end-exhale.
    pub dome_x_m: f64,
    pub fat_m: f64,
    pub rib_pitch_m: f64,
    liver_shift_m: f64,
    breathing: sono_sim::subject::Breathing,
    pub right_lobe: Ellipsoid,
    pub left_lobe: Ellipsoid,
    pub gallbladder: Ellipsoid,
    pub kidney: Ellipsoid,
    pub ivc: Tube,
    pub aorta: Tube,
    pub hepatic_veins: [Tube; 3],
    pub portal_veins: [Tube; 3],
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
        let tube = Tube::new;
        let confluence = at(0.02, 0.025, 0.08);
        let porta = at(0.08, 0.05, 0.075);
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
            gallbladder: Ellipsoid {
                centre: Vector3::new(
                    o.gallbladder_m[0],
                    o.gallbladder_m[1] * sy,
                    o.gallbladder_m[2],
                ),
                semi_axes: Vector3::new(0.035, 0.014, 0.014),
                boxy: false,
            },
            kidney: Ellipsoid {
                centre: Vector3::new(
                    o.right_kidney_m[0],
                    o.right_kidney_m[1] * sy,
                    o.right_kidney_m[2],
                ),
                semi_axes: Vector3::new(0.055, 0.03, 0.025),
                boxy: false,
            },
            ivc: tube(at(-0.02, 0.02, 0.105), at(0.20, 0.025, 0.105), 0.010, 0.010),
            aorta: tube(
                at(-0.03, -0.02, 0.118),
                at(0.25, -0.015, 0.12),
                0.0095,
                0.009,
            ),
            hepatic_veins: [
                tube(confluence, at(0.075, 0.115, 0.08), 0.0055, 0.0025),
                tube(confluence, at(0.085, 0.045, 0.04), 0.005, 0.0025),
                tube(confluence, at(0.06, -0.045, 0.03), 0.0045, 0.002),
            ],
            portal_veins: [
                tube(at(0.115, 0.035, 0.095), porta, 0.0065, 0.006),
                tube(porta, at(0.075, 0.115, 0.075), 0.005, 0.003),
                tube(porta, at(0.065, -0.035, 0.04), 0.0045, 0.003),
            ],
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
        self.body
            .regions
            .iter()
            .zip(frame.offsets.0.iter())
            .filter(|(r, _)| r.region != sono_sim::patient::body::Region::Neck)
            .filter_map(|(r, (offset, _))| {
                r.map
                    .height(x - offset.x, y - offset.y)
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

    /// Liver membership level (below 1 inside either lobe).
    #[inline]
    fn liver_level(&self, q: &Vector3<f64>) -> f64 {
        self.right_lobe.level(q).min(self.left_lobe.level(q))
    }

    /// Tissue and label at a world point in the undeformed tissue.
    pub fn tissue_at(&self, p: &Point3<f64>, frame: &TorsoFrame) -> (Tissue, Label) {
        let Some(skin) = self.skin_height_m(p.x, p.y, frame) else {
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
        // Vertebral body in front of the bed.
        if ((p.z - SPINE_HEIGHT_M) / 0.018).powi(2) + (p.y / 0.022).powi(2) < 1.0 {
            return (Tissue::Bone, Label::Bone);
        }
        for (tube, label) in [
            (&self.ivc, Label::InferiorVenaCava),
            (&self.aorta, Label::Aorta),
        ] {
            if tube.signed_distance(&q) < 0.0 {
                return (Tissue::Blood, label);
            }
        }
        if self.kidney.level(&q) < 1.0 {
            // The renal sinus (fat, bright) inside the cortex and medulla.
            let sinus = Ellipsoid {
                centre: self.kidney.centre + Vector3::new(0.0, -0.008, 0.0),
                semi_axes: self.kidney.semi_axes * 0.45,
                boxy: false,
            };
            return if sinus.level(&q) < 1.0 {
                (Tissue::Fat, Label::Kidney)
            } else {
                (Tissue::Kidney, Label::Kidney)
            };
        }
        let liver = self.liver_level(&q);
        if liver < 1.0 {
            if self.gallbladder.level(&q) < 1.0 {
                return (Tissue::Bile, Label::Gallbladder);
            }
            for hv in &self.hepatic_veins {
                if hv.signed_distance(&q) < 0.0 {
                    return (Tissue::Blood, Label::HepaticVein);
                }
            }
            for pv in &self.portal_veins {
                let d = pv.signed_distance(&q);
                if d < 0.0 {
                    return (Tissue::Blood, Label::PortalVein);
                }
                if d < PORTAL_WALL_M {
                    return (Tissue::VesselWall, Label::PortalVein);
                }
            }
            return (Tissue::Liver, Label::Liver);
        }
        if self.gallbladder.level(&q) < 1.0 {
            return (Tissue::Bile, Label::Gallbladder);
        }
        // Above the liver's equator: the diaphragm over the dome, then lung (the heart at the midline).
        let cranial = q.x > self.right_lobe.centre.x.min(self.left_lobe.centre.x);
        if cranial {
            let shell = (1.0 + DIAPHRAGM_M / self.right_lobe.semi_axes.z).powi(3);
            if liver < shell {
                // Tendinous and fibrous: acoustically like a vessel wall, a bright curved line.
                return (Tissue::VesselWall, Label::Diaphragm);
            }
            if p.y.abs() < 0.04 {
                return (Tissue::Viscera, Label::SoftTissue);
            }
            if in_cage {
                return (Tissue::Air, Label::Lung);
            }
        }
        (Tissue::Viscera, Label::SoftTissue)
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
