//! Procedural neck anatomy from a subject, as a transverse scan of the right neck meets it: skin,
//! subcutaneous fat, the sternocleidomastoid (SCM) and the infrahyoid (strap) muscles in their fascia
//! with the fibrous septa between their fascicles, the right common carotid in its layered wall,
//! widening into the bulb and dividing at the flow divider into the internal (posterolateral) and
//! external (anteromedial) carotid, each in its own wall; the internal jugular vein lateral and
//! superficial to it, thin-walled and flattening under the probe; the thyroid lobe medial to the artery
//! between its poles, in its capsule; the trachea (air) and a vertebral body (bone).
//!
//! Coordinates are world (bed) coordinates at end-exhale, in the undeformed tissue; depths are measured
//! vertically below the skin; +y is lateral (the patient's right), +z anterior. The anatomy follows the
//! neck surface's breathing offset.
//!
//! What a sonographer recognises, and where each follows published anatomy (the numbers of
//! `shared/design/reference-data.md` unless named here; the rest are documented defaults):
//!
//! - The arterial wall: intima, media, adventitia ([`INTIMA_M`], [`MEDIA_M`], [`ADVENTITIA_M`]). B-mode
//!   shows "two parallel echogenic lines with an intervening zone of low echoes": the lumen-intima and
//!   the media-adventitia interfaces with the hypoechoic media between (Pignoli et al., Circulation
//!   1986; vascular sonography texts, e.g. Pellerito & Polak, Introduction to Vascular Ultrasonography:
//!   the intima itself, 0.2 mm or less, is below the resolution, what shows is its interface). The
//!   intima-media thickness is 0.6 mm: Diaz et al., Int J Hypertens 2018 (1012 healthy subjects):
//!   0.42 + 8.14e-5 age^2 mm for men, 0.58 mm at 45 years. Intima: [`Tissue::VesselWall`] (the
//!   wall's impedance: the bright lumen interface); media: [`Tissue::ArterialMedia`] (hypoechoic);
//!   adventitia: [`Tissue::Fascia`] (collagen, echogenic). All labelled [`Label::VesselWall`]. Blood
//!   attenuates 0.15 dB/cm/MHz against muscle's 0.96, so the tissue below the lumen shows posterior
//!   enhancement.
//! - The bifurcation ([`NeckAnatomy::carotid`]): over the last [`BULB_LENGTH_M`] the common carotid
//!   widens on its axis to the internal carotid's sinus (7.59 +- 1.00 mm, Baz et al., Medicina 2021;
//!   the subject's bulb diameter) and its lumen reaches out anteromedially toward the external
//!   carotid's origin: one lumen, an oval elongated along the bifurcation plane. At the flow divider it
//!   splits into the internal carotid, continuing from the axis and narrowing to the subject's distal
//!   ICA over [`ICA_SINUS_LENGTH_M`], and the external carotid, somewhat smaller ([`ECA_SHARE_OF_ICA`]),
//!   with their walls back to back between them. Above it they diverge at the mean branch angles of
//!   Thomas et al.'s young adults (Stroke 2005: bifurcation angle 48.5 +- 6.3 deg, 63.6 +- 15.4 in older
//!   adults; ICA angle 21.6 +- 6.7 deg, 29.2 older): ICA [`ICA_ANGLE_DEG`], ECA [`ECA_ANGLE_DEG`], in
//!   the plane [`BIFURCATION_PLANE`] (ICA posterolateral, ECA anteromedial, the usual arrangement). A
//!   transverse image just above the divider shows two round lumens with tissue between them.
//! - Muscle: hypoechoic fascicles with echogenic perimysium; in short axis "a speckled or starry sky
//!   appearance", in long axis a pennate one, a thin fascia around the muscle (Rumack, Diagnostic
//!   Ultrasound, ch. 23; Lee et al., AJR 2004: in transverse scans "echogenic dots or short lines
//!   scattered throughout the hypoechoic muscle"). A transverse carotid scan cuts the SCM's fibres
//!   across (they run from the sternum and clavicle up and back to the mastoid, [`SCM_FIBRE_ANGLE_DEG`]
//!   from the body axis), so its septa show as that starry-sky pattern, short bright lines and dots
//!   ([`NeckAnatomy::septum`]), not as the long parallel lines of a longitudinal scan. The septa are
//!   sheets along the fibres (fixed in the tissue, so they move with it), each cut by the image into a
//!   short line. The SCM is a lens [`SCM_THICKNESS_M`] thick and [`SCM_HALF_WIDTH_M`] wide each side
//!   of its centre line, which runs lateral of the carotid at the clavicle and past it going up: at the
//!   bifurcation, which lies in the carotid triangle, the artery is under the SCM's anterior border.
//! - Thyroid lobe: homogeneous fine parenchyma, brighter than the strap muscles in front of it
//!   ([`Tissue::Thyroid`]), in a thin capsule; it spans from above the clavicle to below the
//!   bifurcation (the upper pole at the thyroid cartilage, the bifurcation at its upper border, C3-C4).

use nalgebra::{Point3, Vector3};
use sono_sim::patient::body::{PatientBody, Region};
use sono_sim::patient::surface::HeightCell;
use sono_sim::subject::Subject;

use crate::anatomy::AnatomyState;
use crate::speckle::{mix, unit};
use crate::tissue::{Label, Tissue};

/// Angle of the internal carotid from the common carotid's axis above the flow divider (deg): Thomas
/// et al.'s young adults' mean (21.6 +- 6.7; older adults 29.2).
pub const ICA_ANGLE_DEG: f64 = 21.6;
/// Angle of the external carotid (deg): their bifurcation angle (48.5 +- 6.3) less the internal
/// carotid's.
pub const ECA_ANGLE_DEG: f64 = 26.9;
/// The bifurcation plane in the transverse (y, z) section: from the external carotid toward the
/// internal, lateral and posterior (default, from the usual posterolateral ICA).
pub const BIFURCATION_PLANE: [f64; 2] = [0.6, -0.8];
/// External carotid diameter as a share of the distal internal carotid's: "the ICA is somewhat larger
/// than the ECA" (default; Thomas 2005 gives ECA/CCA 0.81 +- 0.06 young, 0.75 +- 0.13 older).
pub const ECA_SHARE_OF_ICA: f64 = 0.85;
/// Length of the bulb below the flow divider, over which the common carotid widens (m).
pub const BULB_LENGTH_M: f64 = 0.012;
/// Length above the flow divider over which the internal carotid narrows from the sinus (the bulb's
/// diameter) to the subject's distal ICA (m; default: "a steep decline in caliber" past the sinus).
pub const ICA_SINUS_LENGTH_M: f64 = 0.010;
/// The arterial wall's layers (m): intima and media make the 0.6 mm intima-media thickness; the
/// adventitia is a default.
pub const INTIMA_M: f64 = 0.0002;
pub const MEDIA_M: f64 = 0.0004;
pub const ADVENTITIA_M: f64 = 0.0004;
/// Wall thickness of the arteries (m).
pub const ARTERY_WALL_M: f64 = INTIMA_M + MEDIA_M + ADVENTITIA_M;
/// Wall of the internal jugular vein (m; default: a thin wall, one echogenic line).
pub const VEIN_WALL_M: f64 = 0.0003;
/// Pressing force at which the jugular vein is flat (N): "collapses at a few N" (reference-data.md).
pub const JUGULAR_COLLAPSE_FORCE_N: f64 = 6.0;
/// Peak-to-peak pulsatile change of the artery diameter (7 %, Hansen 1995).
pub const PULSE_DIAMETER_CHANGE: f64 = 0.07;
/// Skin thickness (m).
pub const SKIN_M: f64 = 0.002;
/// Fascia around a muscle, and the thyroid's capsule (m; default).
pub const FASCIA_M: f64 = 0.0003;
/// The SCM: greatest thickness, half-width, its centre line's lateral offset from the carotid's
/// origin at the clavicle, and the course of its fibres from the body axis, lateral going up (deg;
/// defaults: from the sternoclavicular heads about 4.5 cm lateral over about 13 cm to the mastoid).
pub const SCM_THICKNESS_M: f64 = 0.007;
pub const SCM_HALF_WIDTH_M: f64 = 0.018;
pub const SCM_OFFSET_M: f64 = 0.004;
pub const SCM_FIBRE_ANGLE_DEG: f64 = 12.0;
/// The strap muscles over the thyroid, medial of the SCM (m; default).
pub const STRAP_THICKNESS_M: f64 = 0.0035;
/// Septa in muscle: cells across the fibres (m) each holding at most one septum, the share that hold
/// one, its length range and thickness (m), the most it tilts from the muscle's surface (rad), and the
/// length of a septum along the fibres (m). Defaults chosen for fascicles a millimetre or two across.
pub const SEPTUM_CELL_ACROSS_M: f64 = 0.0015;
pub const SEPTUM_CELL_DEPTH_M: f64 = 0.001;
pub const SEPTUM_SHARE: f64 = 0.5;
pub const SEPTUM_LENGTH_M: (f64, f64) = (0.0003, 0.0022);
pub const SEPTUM_THICKNESS_M: f64 = 0.0002;
pub const SEPTUM_TILT_RAD: f64 = 0.2;
pub const SEPTUM_LENGTH_ALONG_M: f64 = 0.012;
/// The thyroid lobe: its poles above the clavicle and below the bifurcation, half-width and
/// half-depth at its middle, and its gap to the carotid wall (m; defaults: a lobe 4-6 cm long,
/// 1.5-2 cm wide).
pub const THYROID_LOWER_POLE_M: f64 = 0.015;
pub const THYROID_BELOW_BIFURCATION_M: f64 = 0.02;
pub const THYROID_HALF_WIDTH_M: f64 = 0.009;
pub const THYROID_HALF_DEPTH_M: f64 = 0.007;
pub const THYROID_GAP_M: f64 = 0.0005;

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

/// Lookups reused between consecutive samples of a scanline: the carotid section at the last
/// body-axis position, and the skin's height-map cell.
#[derive(Clone, Copy, Debug, Default)]
pub struct NeckCache {
    section: Option<(f64, Option<CarotidSection>)>,
    skin: HeightCell,
}

/// What the anatomy needs of one instant, computed once per frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NeckFrame {
    pub time_s: f64,
    offset: Vector3<f64>,
    pulse: f64,
    /// The internal jugular vein's half-width and half-height (m): it flattens under the probe.
    jugular_half_m: [f64; 2],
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
    ica_tan: f64,
    eca_tan: f64,
    /// The SCM's fibre direction in the (x, y) plane: cosine and sine of its angle.
    scm_fibre: (f64, f64),
    /// Hash key of this subject's septa.
    septum_key: u64,
}

/// A vessel cross-section in the plane x = const: centre (y, z) and radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Section {
    pub vessel: Vessel,
    pub centre_m: Point3<f64>,
    pub radius_m: f64,
}

/// One lobe of the carotid lumen in the plane x = const: centre (y, z) and radius (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    pub vessel: Vessel,
    pub y: f64,
    pub z: f64,
    pub radius_m: f64,
}

/// The carotid in the plane x = const: the common carotid's axis, and the lumen as two lobes (toward
/// the internal carotid, then toward the external), either joined into one lumen (the common carotid,
/// where the lobes coincide, and the bulb) or two lumens each in its own wall (above the flow divider).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarotidSection {
    pub axis_m: Point3<f64>,
    pub lobes: [Lobe; 2],
    pub merged: bool,
    /// How far the lumen reaches lateral of the axis, without the pulse (m): the jugular lies beyond.
    pub lateral_reach_m: f64,
    /// Lumen and wall lie within this distance of the axis along y and z (m).
    pub bound_m: f64,
}

impl CarotidSection {
    /// Signed distance (m) from the point (y, z) to the nearest lumen's edge (negative inside), and that
    /// lumen's vessel.
    #[inline]
    pub fn distance(&self, y: f64, z: f64) -> (f64, Vessel) {
        let [i, e] = &self.lobes;
        if self.merged {
            return (tapered_capsule(y, z, e, i), i.vessel);
        }
        let di = len(y - i.y, z - i.z) - i.radius_m;
        let de = len(y - e.y, z - e.z) - e.radius_m;
        if di <= de {
            (di, i.vessel)
        } else {
            (de, e.vessel)
        }
    }
}

/// Length of (a, b) (`f64::hypot` guards against overflow at a library call's cost; not needed here).
#[inline]
fn len(a: f64, b: f64) -> f64 {
    (a * a + b * b).sqrt()
}

/// Two uniform numbers in [0, 1) from the two halves of a hash.
#[inline]
fn halves(bits: u64) -> (f64, f64) {
    let scale = 1.0 / 4_294_967_296.0;
    (
        (bits >> 32) as f64 * scale,
        (bits & 0xffff_ffff) as f64 * scale,
    )
}

/// Signed distance from (y, z) to the hull of two circles (a tapered capsule; exact).
#[inline]
fn tapered_capsule(y: f64, z: f64, a: &Lobe, b: &Lobe) -> f64 {
    let (ay, az) = (y - a.y, z - a.z);
    let (dy, dz) = (b.y - a.y, b.z - a.z);
    let h = len(dy, dz);
    let (ra, rb) = (a.radius_m, b.radius_m);
    if h <= (ra - rb).abs() + 1e-9 {
        // One circle holds the other (or they coincide).
        return (len(ay, az) - ra).min(len(y - b.y, z - b.z) - rb);
    }
    let (uy, uz) = (dy / h, dz / h);
    let along = ay * uy + az * uz;
    let across = (-ay * uz + az * uy).abs();
    let sb = (ra - rb) / h;
    let ca = (1.0 - sb * sb).sqrt();
    let k = -sb * across + ca * along;
    if k < 0.0 {
        len(ay, az) - ra
    } else if k > ca * h {
        len(across, along - h) - rb
    } else {
        ca * across + sb * along - ra
    }
}

impl NeckAnatomy {
    pub fn new(subject: &Subject) -> Self {
        let body = PatientBody::from_subject(subject);
        let scm = SCM_FIBRE_ANGLE_DEG.to_radians();
        Self {
            subject: subject.clone(),
            neck_region: body.regions.iter().position(|r| r.region == Region::Neck),
            body,
            fat_m: (subject.subcutaneous_fat_mm * 0.3).clamp(2.0, 8.0) * 1e-3,
            course_tan: subject.carotid.course_angle_deg.to_radians().tan(),
            ica_tan: ICA_ANGLE_DEG.to_radians().tan(),
            eca_tan: ECA_ANGLE_DEG.to_radians().tan(),
            scm_fibre: (scm.cos(), scm.sin()),
            septum_key: mix(subject.seed ^ 0x5e97_a1d0_c0de_f00d),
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
            jugular_half_m: {
                let squash =
                    (1.0 - state.pressing_force_n / JUGULAR_COLLAPSE_FORCE_N).clamp(0.08, 1.0);
                let half_width = self.subject.carotid.ijv_width_mm * 0.5e-3;
                [
                    half_width,
                    1.4e-4 / (std::f64::consts::PI * half_width) * squash,
                ]
            },
        }
    }

    /// World offset of the anatomy at this frame (breathing).
    pub fn frame_offset(frame: &NeckFrame) -> Vector3<f64> {
        frame.offset
    }

    /// Height of the bifurcation (the flow divider) along the body axis (world x, m).
    pub fn bifurcation_x_m(&self) -> f64 {
        self.subject.torso.clavicle_x_m + self.subject.carotid.bifurcation_height_m
    }

    /// The carotid at world x (end-exhale frame): below the bulb the common carotid (both lobes on its
    /// axis); in the bulb one lumen, the common carotid widening to the internal carotid's sinus on its
    /// axis and reaching out anteromedially, along the bifurcation plane, toward the external carotid's
    /// origin; above the flow divider the internal carotid continuing from the axis and the external
    /// from its anteromedial side, diverging, their walls back to back at the divider. `None` where the
    /// neck has no skin.
    pub fn carotid(&self, x: f64, frame: &NeckFrame) -> Option<CarotidSection> {
        let c = &self.subject.carotid;
        let y_axis = c.lateral_offset_m + (x - self.subject.torso.clavicle_x_m) * self.course_tan;
        let axis_m = Point3::new(x, y_axis, self.skin_height_m(x, y_axis)? - c.depth_m);
        let r_cca = c.cca_diameter_mm * 0.5e-3;
        let r_sinus = c.bulb_diameter_mm * 0.5e-3;
        let r_ica = c.ica_diameter_mm * 0.5e-3;
        let r_eca = ECA_SHARE_OF_ICA * r_ica;
        // At the divider: the internal carotid's sinus on the axis, the external carotid's centre apart
        // from it by both radii and both walls.
        let d0 = r_sinus + r_eca + 2.0 * ARTERY_WALL_M;
        let h = x - self.bifurcation_x_m();
        let (off_i, off_e, ri, re, merged) = if h <= -BULB_LENGTH_M {
            (0.0, 0.0, r_cca, r_cca, true)
        } else if h <= 0.0 {
            let t = 1.0 + h / BULB_LENGTH_M;
            let lerp = |a: f64, b: f64| a + (b - a) * t;
            (0.0, t * d0, lerp(r_cca, r_sinus), lerp(r_cca, r_eca), true)
        } else {
            let taper = (h / ICA_SINUS_LENGTH_M).min(1.0);
            (
                h * self.ica_tan,
                d0 + h * self.eca_tan,
                r_sinus + (r_ica - r_sinus) * taper,
                r_eca,
                false,
            )
        };
        let [uy, uz] = BIFURCATION_PLANE;
        let (vi, ve) = if merged {
            (Vessel::Common, Vessel::Common)
        } else {
            (Vessel::Internal, Vessel::External)
        };
        let pulse = frame.pulse;
        Some(CarotidSection {
            axis_m,
            lobes: [
                Lobe {
                    vessel: vi,
                    y: y_axis + uy * off_i,
                    z: axis_m.z + uz * off_i,
                    radius_m: ri * pulse,
                },
                Lobe {
                    vessel: ve,
                    y: y_axis - uy * off_e,
                    z: axis_m.z - uz * off_e,
                    radius_m: re * pulse,
                },
            ],
            merged,
            lateral_reach_m: r_cca.max(uy * off_i + ri),
            bound_m: (off_i + ri).max(off_e + re) * pulse + ARTERY_WALL_M,
        })
    }

    /// Carotid cross-sections at world x (end-exhale frame), for the ground truth: the common carotid
    /// below the flow divider (on its axis, with its own radius, widening to the sinus in the bulb; the
    /// bulb's reach toward the external carotid is not part of it), internal and external above it.
    pub fn sections(&self, x: f64, frame: &NeckFrame) -> [Option<Section>; 2] {
        let Some(cs) = self.carotid(x, frame) else {
            return [None, None];
        };
        let [i, e] = cs.lobes;
        if cs.merged {
            return [
                Some(Section {
                    vessel: Vessel::Common,
                    centre_m: cs.axis_m,
                    radius_m: i.radius_m,
                }),
                None,
            ];
        }
        [i, e].map(|l| {
            Some(Section {
                vessel: l.vessel,
                centre_m: Point3::new(x, l.y, l.z),
                radius_m: l.radius_m,
            })
        })
    }

    /// Tissue and label at a world point in the undeformed tissue.
    pub fn tissue_at(&self, p_world: &Point3<f64>, frame: &NeckFrame) -> (Tissue, Label) {
        self.tissue_at_cached(p_world, frame, &mut NeckCache::default())
    }

    /// [`NeckAnatomy::tissue_at`] reusing the carotid section while the body-axis position stays within
    /// `SECTION_CACHE_M` (consecutive samples of a scanline).
    pub fn tissue_at_cached(
        &self,
        p_world: &Point3<f64>,
        frame: &NeckFrame,
        cache: &mut NeckCache,
    ) -> (Tissue, Label) {
        let p = p_world - frame.offset;
        let Some(skin) = self.neck_region.and_then(|r| {
            self.body.regions[r]
                .map
                .height_cached(p.x, p.y, &mut cache.skin)
        }) else {
            return (Tissue::Air, Label::Background);
        };
        let depth = skin - p.z;
        if depth < 0.0 {
            return (Tissue::Gel, Label::Background);
        }
        if depth < SKIN_M {
            return (Tissue::Skin, Label::Skin);
        }
        let muscle_top = SKIN_M + self.fat_m;
        if depth < muscle_top {
            return (Tissue::Fat, Label::Fat);
        }
        let section = match cache.section {
            Some((x, s)) if (x - p.x).abs() < SECTION_CACHE_M => s,
            _ => {
                let s = self.carotid(p.x, frame);
                cache.section = Some((p.x, s));
                s
            }
        };
        let c = &self.subject.carotid;
        let r_cca = c.cca_diameter_mm * 0.5e-3;
        let (axis, reach) = match &section {
            Some(cs)
                if (p.y - cs.axis_m.y).abs() < cs.bound_m
                    && (p.z - cs.axis_m.z).abs() < cs.bound_m =>
            {
                // Carotid lumens and their layered walls (distance in the y-z section; the vessels run
                // along x).
                let (d, vessel) = cs.distance(p.y, p.z);
                if d < ARTERY_WALL_M {
                    return if d < 0.0 {
                        (Tissue::Blood, vessel.label())
                    } else if d < INTIMA_M {
                        (Tissue::VesselWall, Label::VesselWall)
                    } else if d < INTIMA_M + MEDIA_M {
                        (Tissue::ArterialMedia, Label::VesselWall)
                    } else {
                        (Tissue::Fascia, Label::VesselWall)
                    };
                }
                (cs.axis_m, cs.lateral_reach_m)
            }
            Some(cs) => (cs.axis_m, cs.lateral_reach_m),
            None => (
                Point3::new(p.x, c.lateral_offset_m, skin - c.depth_m),
                r_cca,
            ),
        };
        // Internal jugular vein: lateral and superficial, flattened by the probe's force.
        let [half_width, half_height] = frame.jugular_half_m;
        let (jy, jz) = (
            p.y - (axis.y + reach + half_width * 0.8),
            p.z - (axis.z + r_cca * 0.8),
        );
        // (jy / a)^2 + (jz / b)^2 < 1, without the divisions.
        let ellipse = |a: f64, b: f64| (jy * b).powi(2) + (jz * a).powi(2) < (a * b).powi(2);
        if ellipse(half_width + VEIN_WALL_M, half_height + VEIN_WALL_M) {
            return if ellipse(half_width, half_height) {
                (Tissue::Blood, Label::JugularVein)
            } else {
                (Tissue::VesselWall, Label::VesselWall)
            };
        }
        // Sternocleidomastoid: a lens under the fat, its fibres running up and out.
        let s = depth - muscle_top;
        let x0 = self.subject.torso.clavicle_x_m;
        let (cos_f, sin_f) = self.scm_fibre;
        let w = (p.y - (c.lateral_offset_m + SCM_OFFSET_M) - (p.x - x0) * sin_f / cos_f)
            / SCM_HALF_WIDTH_M;
        if s < SCM_THICKNESS_M && w.abs() < 1.0 {
            let scm_edge = (1.0 - w * w).sqrt() * SCM_THICKNESS_M;
            if s < scm_edge {
                let across = p.y * cos_f - p.x * sin_f;
                let along = p.x * cos_f + p.y * sin_f;
                return (self.muscle(s, scm_edge, across, along), Label::Muscle);
            }
        }
        // The strap muscles over the thyroid, medial of the SCM (under its medial edge), up to the hyoid
        // (about the bifurcation); their fibres run along the body axis.
        let scm_medial =
            c.lateral_offset_m + SCM_OFFSET_M + (p.x - x0) * sin_f / cos_f - SCM_HALF_WIDTH_M;
        if s < STRAP_THICKNESS_M
            && p.y < scm_medial + 0.5 * SCM_HALF_WIDTH_M
            && p.x < self.bifurcation_x_m()
        {
            return (self.muscle(s, STRAP_THICKNESS_M, p.y, p.x), Label::Muscle);
        }
        // Thyroid lobe, medial to the artery, between its poles.
        let lower = x0 + THYROID_LOWER_POLE_M;
        let upper = (self.bifurcation_x_m() - THYROID_BELOW_BIFURCATION_M).max(lower + 0.03);
        let t = (p.x - 0.5 * (lower + upper)) / (0.5 * (upper - lower));
        if t.abs() < 1.0 {
            // The section is an ellipse of half-axes k (width, depth), k^2 = 1 - t^4: compared
            // squared, without the root, since most points lie outside.
            let k2 = 1.0 - t.powi(4);
            let ty = p.y - (axis.y - r_cca - ARTERY_WALL_M - THYROID_GAP_M - THYROID_HALF_WIDTH_M);
            let tz = p.z - (axis.z + 0.003);
            let level = |a: f64, b: f64| (ty / a).powi(2) + (tz / b).powi(2);
            if level(THYROID_HALF_WIDTH_M, THYROID_HALF_DEPTH_M) < k2 {
                let k = k2.sqrt();
                let (ay, az) = (THYROID_HALF_WIDTH_M * k, THYROID_HALF_DEPTH_M * k);
                let inner = ay.min(az) > FASCIA_M && level(ay - FASCIA_M, az - FASCIA_M) < 1.0;
                let tissue = if inner {
                    Tissue::Thyroid
                } else {
                    Tissue::Fascia
                };
                return (tissue, Label::Thyroid);
            }
        }
        // Trachea at the midline: air inside a cartilage ring.
        let axis_h = self.subject.neck.axis_height_m;
        let r_neck = self.subject.neck.circumference_m * (0.5 * std::f64::consts::FRAC_1_PI);
        let trachea = Point3::new(p.x, 0.0, axis_h + r_neck - 0.025);
        let rt2 = (p.y - trachea.y).powi(2) + (p.z - trachea.z).powi(2);
        if rt2 < 0.008f64.powi(2) {
            return (Tissue::Air, Label::Trachea);
        }
        if rt2 < 0.010f64.powi(2) {
            return (Tissue::Cartilage, Label::Trachea);
        }
        // Vertebral body, deep.
        let vertebra = Point3::new(p.x, 0.005, axis_h - 0.012);
        if (p.y - vertebra.y).powi(2) + (p.z - vertebra.z).powi(2) < 0.014f64.powi(2) {
            return (Tissue::Bone, Label::Bone);
        }
        (Tissue::Muscle, Label::Muscle)
    }

    /// A muscle's tissue at depth `s` below its top, `thickness` deep here: fascia at its top and bottom,
    /// septa between its fascicles (`across` and `along` its fibres, m), muscle elsewhere.
    #[inline]
    fn muscle(&self, s: f64, thickness: f64, across: f64, along: f64) -> Tissue {
        if s < FASCIA_M || s > thickness - FASCIA_M || self.septum(s, across, along) {
            Tissue::Fascia
        } else {
            Tissue::Muscle
        }
    }

    /// Whether a muscle point lies in a septum: `s` below the muscle's top, `across` and `along` its
    /// fibres (m). The section across the fibres is cut into cells of [`SEPTUM_CELL_ACROSS_M`] x
    /// [`SEPTUM_CELL_DEPTH_M`]; [`SEPTUM_SHARE`] of them hold a short septum, nearly parallel to the
    /// muscle's surface, at a random place; along the fibres a septum runs [`SEPTUM_LENGTH_ALONG_M`]
    /// (staggered between cells) before the pattern draws anew. A transverse image so shows the dots and
    /// short lines of muscle in short axis.
    fn septum(&self, s: f64, across: f64, along: f64) -> bool {
        let js = (s / SEPTUM_CELL_DEPTH_M).floor();
        let jw0 = (across / SEPTUM_CELL_ACROSS_M).floor();
        let (len_min, len_max) = SEPTUM_LENGTH_M;
        // A septum reaches less than one cell beyond its own (half its longest length is under a cell).
        for jw in [jw0 - 1.0, jw0, jw0 + 1.0] {
            let cell = self.septum_key
                ^ (jw as i64 as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
                ^ (js as i64 as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
            let h0 = mix(cell);
            let ja = (along / SEPTUM_LENGTH_ALONG_M + unit(h0)).floor();
            let h = mix(h0 ^ (ja as i64 as u64).wrapping_mul(0x1656_67b1_9e37_79f9));
            if unit(h) >= SEPTUM_SHARE {
                continue;
            }
            let (h1, h2) = (mix(h), mix(h ^ 0x2545_f491_4f6c_dd1d));
            // Centre anywhere across the cell, near the middle of its depth; the tilt and the jitter keep
            // it inside its depth cell.
            let cw = (jw + halves(h1).0) * SEPTUM_CELL_ACROSS_M;
            let cs = (js + 0.5 + 0.3 * (halves(h1).1 - 0.5)) * SEPTUM_CELL_DEPTH_M;
            let len = len_min + (len_max - len_min) * halves(h2).0;
            let tilt = SEPTUM_TILT_RAD * (2.0 * halves(h2).1 - 1.0);
            let (dw, ds) = (across - cw, s - cs);
            if (dw + ds * tilt).abs() < 0.5 * len
                && (ds - dw * tilt).abs() < 0.5 * SEPTUM_THICKNESS_M
            {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn neck() -> NeckAnatomy {
        NeckAnatomy::new(&Subject::load(&sono_sim::assets::subject("default")).unwrap())
    }

    fn still(n: &NeckAnatomy) -> NeckFrame {
        n.frame(&AnatomyState {
            time_s: 0.0,
            pressing_force_n: 0.0,
        })
    }

    #[test]
    fn the_capsule_distance_is_that_of_its_circles_at_the_ends_and_its_tangent_between() {
        let lobe = |y, z, r| Lobe {
            vessel: Vessel::Common,
            y,
            z,
            radius_m: r,
        };
        let (a, b) = (lobe(0.0, 0.0, 2.0), lobe(10.0, 0.0, 1.0));
        assert!((tapered_capsule(-5.0, 0.0, &a, &b) - 3.0).abs() < 1e-12);
        assert!((tapered_capsule(14.0, 0.0, &a, &b) - 3.0).abs() < 1e-12);
        assert!(tapered_capsule(5.0, 0.0, &a, &b) < 0.0);
        // Above the middle: the tangent line lies between the radii.
        let d = tapered_capsule(5.0, 3.0, &a, &b);
        assert!(d > 1.0 && d < 2.0, "{d}");
        // Coinciding lobes: a circle.
        assert!((tapered_capsule(3.0, 4.0, &a, &a) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn above_the_divider_two_lumens_in_their_own_walls_diverge_below_it_one() {
        let n = neck();
        let f = still(&n);
        let x_bif = n.bifurcation_x_m();
        let mut last_gap = f64::NEG_INFINITY;
        for h_mm in [0.5, 3.0, 6.0, 10.0] {
            let cs = n.carotid(x_bif + h_mm * 1e-3, &f).unwrap();
            assert!(!cs.merged);
            let [i, e] = cs.lobes;
            assert_eq!((i.vessel, e.vessel), (Vessel::Internal, Vessel::External));
            let gap = len(i.y - e.y, i.z - e.z) - i.radius_m - e.radius_m;
            assert!(
                gap >= 2.0 * ARTERY_WALL_M - 1e-9 && gap > last_gap,
                "{h_mm} mm: {gap}"
            );
            last_gap = gap;
            // Internal posterolateral of the external.
            assert!(i.y > e.y && i.z < e.z);
            // Between the lumens, on the line joining them: wall or tissue, not blood.
            let mid = (0.5 * (i.y + e.y), 0.5 * (i.z + e.z));
            assert!(cs.distance(mid.0, mid.1).0 > 0.0);
        }
        for h_mm in [-11.0, -6.0, -0.5] {
            let cs = n.carotid(x_bif + h_mm * 1e-3, &f).unwrap();
            assert!(cs.merged);
            let [i, e] = cs.lobes;
            let mid = (0.5 * (i.y + e.y), 0.5 * (i.z + e.z));
            assert!(
                cs.distance(mid.0, mid.1).0 < 0.0,
                "{h_mm} mm: the bulb is one lumen"
            );
        }
    }
    #[test]
    fn the_arteries_pulse_at_the_heart_rate_and_the_walls_follow() {
        let n = neck();
        let period_s = 60.0 / n.subject.heart_rate_bpm;
        let at = |t_s: f64, x: f64| {
            let f = n.frame(&AnatomyState {
                time_s: t_s,
                pressing_force_n: 0.0,
            });
            n.carotid(x, &f).unwrap().lobes[0].radius_m
        };
        for x in [
            n.subject.torso.clavicle_x_m + 0.03,
            n.bifurcation_x_m() + 0.006,
        ] {
            let (peak, trough) = (at(0.25 * period_s, x), at(0.75 * period_s, x));
            let change = (peak - trough) / (0.5 * (peak + trough));
            assert!((change - PULSE_DIAMETER_CHANGE).abs() < 1e-3, "{change}");
            assert!((at(period_s + 0.1, x) - at(0.1, x)).abs() < 1e-12);
        }
    }
}
