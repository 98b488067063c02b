//! The privileged ground truth of a frame: lumen centres and radii, bifurcation, coupled share of the
//! scanlines, the share of the image each label covers and the structures visible, liver plane class,
//! intercostal flag and pixels per mm. It is for labels, metrics and the scripted demonstrators, never
//! for a policy's input.
//!
//! [`crate::bmode::BmodeRenderer`] fills a frame's [`FrameTruth`] after image formation, from the same
//! anatomy frame, coupling and press; the label map itself is sampled during image formation and stays
//! in [`crate::bmode`].

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::anatomy::{AnatomyFrame, PatientAnatomy};
use crate::bmode::{ImagingConfig, ProbeView};
use crate::neck::{NeckAnatomy, Vessel};
use crate::tissue::Label;

/// Ground truth of one lumen in the image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LumenTruth {
    pub label: Label,
    /// Centre (u right, v down) in pixels, and radius in pixels along u and v.
    pub centre_px: [f64; 2],
    pub radius_px: [f64; 2],
}

/// Ground truth of a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Pixels per mm along u (lateral) and v (depth).
    pub px_per_mm: [f64; 2],
    /// The artery lumens the image plane cuts (common carotid, or internal and external above the
    /// bifurcation), inside the image.
    pub lumens: Vec<LumenTruth>,
    pub artery_present: bool,
    pub bifurcation_visible: bool,
    /// Share of scanlines coupled to the skin.
    pub coupled_fraction: f64,
    /// Share of the imaged region each label covers, indexed by label code.
    #[serde(skip)]
    pub label_share: Vec<f64>,
    /// Labels covering at least `planes::MIN_STRUCTURE_SHARE` of the imaged region.
    pub visible: Vec<Label>,
    /// Liver standard plane 1-8, or 0 (non-standard); see [`crate::planes`].
    pub liver_plane: u8,
    /// The probe lies in an intercostal space.
    pub intercostal: bool,
}

impl FrameTruth {
    /// The main artery lumen (the common carotid, or the internal carotid above the bifurcation).
    pub fn artery(&self) -> Option<&LumenTruth> {
        self.lumens
            .iter()
            .find(|l| l.label == Label::CommonCarotid)
            .or_else(|| {
                self.lumens
                    .iter()
                    .find(|l| l.label == Label::InternalCarotid)
            })
    }

    /// Where the artery's centre is against the image centre line, for an image `width_px` wide.
    pub fn artery_offset(&self, width_px: usize) -> Option<ArteryOffset> {
        let a = self.artery()?;
        let lateral_px = a.centre_px[0] - width_px as f64 / 2.0;
        Some(ArteryOffset {
            lateral_px,
            lateral_m: lateral_px / (self.px_per_mm[0] * 1e3),
            depth_m: a.centre_px[1] / (self.px_per_mm[1] * 1e3),
        })
    }
}

/// The artery's centre in an image: lateral offset from the centre line (+ toward +x probe, image
/// right) and depth below the face.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArteryOffset {
    pub lateral_px: f64,
    pub lateral_m: f64,
    pub depth_m: f64,
}

/// The ground truth of a frame rendered with `c` from `view`: the lumens the image plane cuts (moved
/// toward the probe by the per-scanline `press`), the coupled share of the scanlines (`couple`), the
/// structures covering `label_share` of the imaged region, the liver plane and the intercostal flag.
pub(crate) fn frame_truth(
    c: &ImagingConfig,
    anatomy: &PatientAnatomy,
    frame: &AnatomyFrame,
    view: &ProbeView,
    couple: &[f64],
    press: &[f64],
    label_share: Vec<f64>,
) -> FrameTruth {
    let px_per_mm = c.px_per_mm();
    let lumens = lumens(c, &anatomy.neck, frame, view, couple, press);
    let artery_present = lumens
        .iter()
        .any(|l| l.label == Label::CommonCarotid || l.label == Label::InternalCarotid);
    let bifurcation_visible = lumens.iter().any(|l| l.label == Label::InternalCarotid)
        && lumens.iter().any(|l| l.label == Label::ExternalCarotid);
    let elevation_half_m = view
        .face
        .iter()
        .map(|e| e.position_probe_m.y.abs())
        .fold(0.0, f64::max);
    let intercostal = anatomy
        .torso
        .intercostal(view.world_from_probe, elevation_half_m);
    let liver_plane = anatomy
        .planes
        .classify(view.world_from_probe, &label_share, intercostal);
    let visible = Label::ALL
        .iter()
        .filter(|l| **l != Label::Background)
        .filter(|l| label_share[**l as usize] >= crate::planes::MIN_STRUCTURE_SHARE)
        .copied()
        .collect();
    FrameTruth {
        px_per_mm,
        lumens,
        artery_present,
        bifurcation_visible,
        coupled_fraction: couple.iter().filter(|c| **c > 0.5).count() as f64
            / couple.len().max(1) as f64,
        label_share,
        visible,
        liver_plane,
        intercostal,
    }
}

/// The carotid lumens the image plane cuts, in pixels.
fn lumens(
    c: &ImagingConfig,
    anatomy: &NeckAnatomy,
    frame: &AnatomyFrame,
    view: &ProbeView,
    couple: &[f64],
    press: &[f64],
) -> Vec<LumenTruth> {
    let frame = &frame.neck;
    let px_per_mm = c.px_per_mm();
    let probe_from_world = view.world_from_probe.inverse();
    let elevation = view.world_from_probe.rotation * Vector3::y();
    let mut lumens = Vec::new();
    // Where each vessel's axis (running along world x) crosses the image plane: search x along the axis.
    let origin = view.world_from_probe.translation.vector;
    let offset = NeckAnatomy::frame_offset(frame);
    for vessel in [Vessel::Common, Vessel::Internal, Vessel::External] {
        let centre_at = |x: f64| {
            anatomy
                .sections(x, frame)
                .iter()
                .flatten()
                .find(|s| s.vessel == vessel)
                .map(|s| (s.centre_m + offset, s.radius_m))
        };
        let signed = |x: f64| centre_at(x).map(|(p, _)| (p.coords - origin).dot(&elevation));
        // Bracket the crossing within +-30 mm of the probe (and where the vessel exists), then bisect.
        let x_bif = anatomy.bifurcation_x_m() + offset.x;
        let (mut lo, mut hi) = match vessel {
            Vessel::Common => (origin.x - 0.03, (origin.x + 0.03).min(x_bif)),
            _ => ((origin.x - 0.03).max(x_bif + 1e-6), origin.x + 0.03),
        };
        // Pull the ends in to where the anatomy is defined (the neck surface ends at the jaw).
        while lo < hi && signed(lo).is_none() {
            lo += 0.001;
        }
        while hi > lo && signed(hi).is_none() {
            hi -= 0.001;
        }
        if lo >= hi {
            continue;
        }
        let (Some(slo), Some(shi)) = (signed(lo), signed(hi)) else {
            continue;
        };
        if slo * shi > 0.0 {
            continue;
        }
        let s_lo = slo;
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let Some(sm) = signed(mid) else { break };
            if sm * s_lo > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let Some((centre_tissue, radius)) = centre_at(0.5 * (lo + hi)) else {
            continue;
        };
        let in_probe = probe_from_world * centre_tissue;
        let (f, depth) = c.geometry.beam_coords(&in_probe);
        if !(0.0..=1.0).contains(&f) || depth < 0.0 || depth > c.depth_m {
            continue;
        }
        // The press moves tissue toward the probe: undeformed depth below the face is zeta - press, and
        // the tissue there was pushed u(zeta) deeper.
        let lane = ((f * couple.len() as f64) as usize).min(couple.len() - 1);
        let zeta = depth + press[lane];
        let seen_depth = depth + press[lane] * (-zeta / c.compression_decay_m).exp();
        let (start, dir) = c.geometry.scanline(f);
        let centre_px = c.pixel_of(&(start + dir * seen_depth));
        // The beam meets the vessel obliquely when the axis is not along the elevation direction.
        let axis_tilt = elevation.x.abs().max(0.2);
        lumens.push(LumenTruth {
            label: vessel.label(),
            centre_px,
            radius_px: [
                radius * 1e3 * px_per_mm[0] / axis_tilt,
                radius * 1e3 * px_per_mm[1],
            ],
        });
    }
    lumens
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lumen(label: Label, u: f64, v: f64) -> LumenTruth {
        LumenTruth {
            label,
            centre_px: [u, v],
            radius_px: [10.0, 10.0],
        }
    }

    fn frame_with(lumens: Vec<LumenTruth>) -> FrameTruth {
        FrameTruth {
            px_per_mm: [4.0, 5.0],
            lumens,
            artery_present: true,
            bifurcation_visible: false,
            coupled_fraction: 1.0,
            label_share: vec![0.0; Label::COUNT],
            visible: Vec::new(),
            liver_plane: 0,
            intercostal: false,
        }
    }

    #[test]
    fn the_artery_is_the_common_carotid_else_the_internal() {
        let t = frame_with(vec![
            lumen(Label::ExternalCarotid, 10.0, 10.0),
            lumen(Label::InternalCarotid, 20.0, 20.0),
            lumen(Label::CommonCarotid, 30.0, 30.0),
        ]);
        assert_eq!(t.artery().map(|l| l.label), Some(Label::CommonCarotid));
        let t = frame_with(vec![
            lumen(Label::ExternalCarotid, 10.0, 10.0),
            lumen(Label::InternalCarotid, 20.0, 20.0),
        ]);
        assert_eq!(t.artery().map(|l| l.label), Some(Label::InternalCarotid));
        let t = frame_with(vec![lumen(Label::ExternalCarotid, 10.0, 10.0)]);
        assert!(t.artery().is_none() && t.artery_offset(256).is_none());
    }

    #[test]
    fn the_artery_offset_is_from_the_centre_line_in_pixels_and_metres() {
        let t = frame_with(vec![lumen(Label::CommonCarotid, 148.0, 100.0)]);
        let o = t.artery_offset(256).unwrap();
        assert!((o.lateral_px - 20.0).abs() < 1e-12);
        assert!((o.lateral_m - 0.005).abs() < 1e-12);
        assert!((o.depth_m - 0.020).abs() < 1e-12);
    }
}
