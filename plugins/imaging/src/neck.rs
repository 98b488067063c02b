//! Procedural neck anatomy from a subject: skin, subcutaneous fat, sternocleidomastoid, the right common
//! carotid artery rising along the neck with its course, dividing at the bifurcation into internal
//! (posterolateral) and external (anteromedial) carotid with a bulb, the internal jugular vein lateral
//! and superficial to it, a thyroid lobe, the trachea (air) and a vertebral body (bone).
//!
//! Coordinates are world (bed) coordinates at end-exhale, in the undeformed tissue; depths are measured
//! vertically below the skin. The anatomy follows the neck surface's breathing offset.

use nalgebra::{Point3, Vector3};
use sono_sim::patient::body::{PatientBody, Region};
use sono_sim::subject::Subject;

use crate::anatomy::AnatomyState;
use crate::tissue::{Label, Tissue};

/// Divergence of the internal and external carotid from the common carotid's axis above the bifurcation.
pub const BRANCH_ANGLE_DEG: f64 = 15.0;
/// Length of the carotid bulb below the bifurcation (m).
pub const BULB_LENGTH_M: f64 = 0.012;
/// Wall thickness of the arteries (m).
pub const ARTERY_WALL_M: f64 = 0.0007;
/// Pressing force at which the jugular vein is flat (N): "collapses at a few N" (reference-data.md).
pub const JUGULAR_COLLAPSE_FORCE_N: f64 = 6.0;
/// Peak-to-peak pulsatile change of the artery diameter (7 %, Hansen 1995).
pub const PULSE_DIAMETER_CHANGE: f64 = 0.07;

/// Which vessel a lumen belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vessel {
    Common,
    Internal,
    External,
}

impl Vessel {
    pub fn label(self) -> Label {
        match self {
            Vessel::Common => Label::CommonCarotid,
            Vessel::Internal => Label::InternalCarotid,
            Vessel::External => Label::ExternalCarotid,
        }
    }
}

/// Body-axis distance over which vessel sections are reused (m): vessels change little over 0.05 mm.
pub const SECTION_CACHE_M: f64 = 5e-5;

/// The vessel sections at the last body-axis position looked up.
#[derive(Clone, Copy, Debug, Default)]
pub struct SectionCache(Option<(f64, [Option<Section>; 2])>);

/// What the anatomy needs of one instant, computed once per frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NeckFrame {
    pub time_s: f64,
    offset: Vector3<f64>,
    pulse: f64,
    jugular_squash: f64,
}

/// The neck of one subject.
#[derive(Clone, Debug)]
pub struct NeckAnatomy {
    pub subject: Subject,
    body: PatientBody,
    /// Which of the body's regions is the neck.
    neck_region: Option<usize>,
    fat_m: f64,
    course_tan: f64,
    branch_tan: f64,
}

/// A vessel cross-section in the plane x = const: centre (y, z) and radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Section {
    pub vessel: Vessel,
    pub centre_m: Point3<f64>,
    pub radius_m: f64,
}

impl NeckAnatomy {
    pub fn new(subject: &Subject) -> Self {
        let body = PatientBody::from_subject(subject);
        Self {
            subject: subject.clone(),
            neck_region: body.regions.iter().position(|r| r.region == Region::Neck),
            body,
            fat_m: (subject.subcutaneous_fat_mm * 0.3).clamp(2.0, 8.0) * 1e-3,
            course_tan: subject.carotid.course_angle_deg.to_radians().tan(),
            branch_tan: BRANCH_ANGLE_DEG.to_radians().tan(),
        }
    }

    /// The neck surface's breathing offset at `t_s` (the anatomy moves with it).
    fn offset(&self, t_s: f64) -> Vector3<f64> {
        let neck = self.neck_region.map(|i| &self.body.regions[i]);
        neck.map_or(Vector3::zeros(), |r| self.body.region_offset(r, t_s).0)
    }

    #[inline]
    fn skin_height_m(&self, x: f64, y: f64) -> Option<f64> {
        self.body.regions[self.neck_region?].map.height(x, y)
    }

    fn pulse_scale(&self, t_s: f64) -> f64 {
        let phase = std::f64::consts::TAU * self.subject.heart_rate_bpm / 60.0 * t_s;
        1.0 + PULSE_DIAMETER_CHANGE / 2.0 * phase.sin()
    }

    /// The per-instant quantities: breathing offset, pulse, jugular compression.
    pub fn frame(&self, state: &AnatomyState) -> NeckFrame {
        NeckFrame {
            time_s: state.time_s,
            offset: self.offset(state.time_s),
            pulse: self.pulse_scale(state.time_s),
            jugular_squash: (1.0 - state.pressing_force_n / JUGULAR_COLLAPSE_FORCE_N)
                .clamp(0.08, 1.0),
        }
    }

    /// World offset of the anatomy at this frame (breathing).
    pub fn frame_offset(frame: &NeckFrame) -> Vector3<f64> {
        frame.offset
    }

    /// Height of the bifurcation along the body axis (world x, m).
    pub fn bifurcation_x_m(&self) -> f64 {
        self.subject.torso.clavicle_x_m + self.subject.carotid.bifurcation_height_m
    }

    /// Carotid cross-sections at world x (end-exhale frame): the common carotid below the bifurcation,
    /// internal and external above it.
    pub fn sections(&self, x: f64, frame: &NeckFrame) -> [Option<Section>; 2] {
        let c = &self.subject.carotid;
        let x0 = self.subject.torso.clavicle_x_m;
        let rise = x - x0;
        let y_axis = c.lateral_offset_m + rise * self.course_tan;
        let z_of = |y: f64, depth: f64| self.skin_height_m(x, y).map(|h| h - depth);
        let pulse = frame.pulse;
        let x_bif = self.bifurcation_x_m();
        let mut out = [None, None];
        if x <= x_bif {
            let bulb = ((x - (x_bif - BULB_LENGTH_M)) / BULB_LENGTH_M).clamp(0.0, 1.0);
            let d_mm = c.cca_diameter_mm + (c.bulb_diameter_mm - c.cca_diameter_mm) * bulb;
            out[0] = z_of(y_axis, c.depth_m).map(|z| Section {
                vessel: Vessel::Common,
                centre_m: Point3::new(x, y_axis, z),
                radius_m: d_mm * 0.5e-3 * pulse,
            });
        } else {
            let spread = (x - x_bif) * self.branch_tan;
            // Internal: posterolateral (lateral and deeper), starting from the bulb; external: anteromedial.
            let ica_d = c.ica_diameter_mm
                + (c.bulb_diameter_mm - c.ica_diameter_mm) * (1.0 - (spread / 0.004).min(1.0));
            let branches = [
                (Vessel::Internal, spread * 0.8, spread * 0.6, ica_d),
                (
                    Vessel::External,
                    -spread * 0.8,
                    -spread * 0.5,
                    c.ica_diameter_mm * 0.85,
                ),
            ];
            for (slot, (vessel, dy, dz, d_mm)) in out.iter_mut().zip(branches) {
                let y = y_axis + dy;
                *slot = z_of(y, c.depth_m + dz).map(|z| Section {
                    vessel,
                    centre_m: Point3::new(x, y, z),
                    radius_m: d_mm * 0.5e-3 * pulse,
                });
            }
        }
        out
    }

    /// Tissue and label at a world point in the undeformed tissue.
    pub fn tissue_at(&self, p_world: &Point3<f64>, frame: &NeckFrame) -> (Tissue, Label) {
        self.tissue_at_cached(p_world, frame, &mut SectionCache::default())
    }

    /// [`NeckAnatomy::tissue_at`] reusing the vessel sections while the body-axis position stays within
    /// `SECTION_CACHE_M` (consecutive samples of a scanline).
    pub fn tissue_at_cached(
        &self,
        p_world: &Point3<f64>,
        frame: &NeckFrame,
        cache: &mut SectionCache,
    ) -> (Tissue, Label) {
        let p = p_world - frame.offset;
        let Some(skin) = self.skin_height_m(p.x, p.y) else {
            return (Tissue::Air, Label::Background);
        };
        let depth = skin - p.z;
        if depth < 0.0 {
            return (Tissue::Gel, Label::Background);
        }
        if depth < 0.002 {
            return (Tissue::Skin, Label::Skin);
        }
        if depth < 0.002 + self.fat_m {
            return (Tissue::Fat, Label::Fat);
        }
        // Carotid lumens and walls (distance in the y-z section; the vessels run along x).
        let sections = match cache.0 {
            Some((x, s)) if (x - p.x).abs() < SECTION_CACHE_M => s,
            _ => {
                let s = self.sections(p.x, frame);
                cache.0 = Some((p.x, s));
                s
            }
        };
        for s in sections.iter().flatten() {
            let r2 = (p.y - s.centre_m.y).powi(2) + (p.z - s.centre_m.z).powi(2);
            if r2 < s.radius_m * s.radius_m {
                return (Tissue::Blood, s.vessel.label());
            }
            if r2 < (s.radius_m + ARTERY_WALL_M).powi(2) {
                return (Tissue::VesselWall, Label::VesselWall);
            }
        }
        let c = &self.subject.carotid;
        let cca = sections[0].map(|s| s.centre_m).unwrap_or(Point3::new(
            p.x,
            c.lateral_offset_m,
            skin - c.depth_m,
        ));
        let r_cca = c.cca_diameter_mm * 0.5e-3;
        // Internal jugular vein: lateral and superficial, flattened by the probe's force.
        let half_width = c.ijv_width_mm * 0.5e-3;
        let half_height = 1.4e-4 / (std::f64::consts::PI * half_width) * frame.jugular_squash;
        let ijv = Point3::new(p.x, cca.y + r_cca + half_width * 0.8, cca.z + r_cca * 0.8);
        if ((p.y - ijv.y) / half_width).powi(2) + ((p.z - ijv.z) / half_height).powi(2) < 1.0 {
            return (Tissue::Blood, Label::JugularVein);
        }
        // Sternocleidomastoid: a flat band over the vessels, below the fat.
        let scm_top = 0.002 + self.fat_m;
        if depth < scm_top + 0.006 && (p.y - (cca.y + 0.006)).abs() < 0.02 {
            return (Tissue::Muscle, Label::Muscle);
        }
        // Thyroid lobe, medial to the artery.
        let thyroid = Point3::new(p.x, cca.y - r_cca - 0.009, cca.z + 0.003);
        if ((p.y - thyroid.y) / 0.009).powi(2) + ((p.z - thyroid.z) / 0.007).powi(2) < 1.0 {
            return (Tissue::Thyroid, Label::Thyroid);
        }
        // Trachea at the midline: air inside a cartilage ring.
        let axis = self.subject.neck.axis_height_m;
        let r_neck = self.subject.neck.circumference_m / (2.0 * std::f64::consts::PI);
        let trachea = Point3::new(p.x, 0.0, axis + r_neck - 0.025);
        let rt2 = (p.y - trachea.y).powi(2) + (p.z - trachea.z).powi(2);
        if rt2 < 0.008f64.powi(2) {
            return (Tissue::Air, Label::Trachea);
        }
        if rt2 < 0.010f64.powi(2) {
            return (Tissue::Cartilage, Label::Trachea);
        }
        // Vertebral body, deep.
        let vertebra = Point3::new(p.x, 0.005, axis - 0.012);
        if (p.y - vertebra.y).powi(2) + (p.z - vertebra.z).powi(2) < 0.014f64.powi(2) {
            return (Tissue::Bone, Label::Bone);
        }
        (Tissue::Muscle, Label::Muscle)
    }
}
