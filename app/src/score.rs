//! The trainee's live score: the papers' success criteria computed over the frames seen so far. Carotid
//! (UltraDP): the share of frames with the artery centred (within `CENTRED_TOLERANCE_M` of the image
//! centre line) and whether the bifurcation has been reached. Liver: which standard planes have shown.

use std::collections::BTreeSet;

use sono_imaging::bmode::FrameTruth;
use sono_scan::metrics::{CENTRED_TOLERANCE_M, CentringScore};

#[derive(Clone, Debug, Default)]
pub struct LiveScore {
    pub centring: CentringScore,
    /// Simulated time the bifurcation first showed (s).
    pub bifurcation_at_s: Option<f64>,
    /// Liver standard planes seen (1-8).
    pub planes_seen: BTreeSet<u8>,
    /// Frames counted only while the probe is coupled: out of contact there is nothing to score.
    pub uncoupled_frames: u64,
}

/// Below this share of coupled elements a frame is not scored.
pub const MIN_COUPLED_FRACTION: f64 = 0.5;

impl LiveScore {
    pub fn push(&mut self, truth: &FrameTruth, width_px: usize, time_s: f64) {
        if truth.coupled_fraction < MIN_COUPLED_FRACTION {
            self.uncoupled_frames += 1;
            return;
        }
        self.centring.push(
            truth
                .artery_offset(width_px)
                .map(|a| (a.lateral_m, a.lateral_px)),
        );
        if truth.bifurcation_visible && self.bifurcation_at_s.is_none() {
            self.bifurcation_at_s = Some(time_s);
        }
        if truth.liver_plane > 0 {
            self.planes_seen.insert(truth.liver_plane);
        }
    }

    pub fn tolerance_mm() -> f64 {
        CENTRED_TOLERANCE_M * 1e3
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sono_imaging::bmode::LumenTruth;
    use sono_imaging::tissue::Label;

    fn truth(artery_u_px: Option<f64>, coupled: f64, bifurcation: bool, plane: u8) -> FrameTruth {
        FrameTruth {
            px_per_mm: [5.0, 5.0],
            lumens: artery_u_px
                .map(|u| LumenTruth {
                    label: Label::CommonCarotid,
                    centre_px: [u, 100.0],
                    radius_px: [15.0, 15.0],
                })
                .into_iter()
                .collect(),
            artery_present: artery_u_px.is_some(),
            bifurcation_visible: bifurcation,
            coupled_fraction: coupled,
            label_share: vec![],
            visible: vec![],
            liver_plane: plane,
            intercostal: false,
        }
    }

    #[test]
    fn centred_share_bifurcation_and_planes() {
        let mut s = LiveScore::default();
        // 256 px wide at 5 px/mm: the centre line is u = 128; 2.5 mm is 12.5 px.
        s.push(&truth(Some(130.0), 1.0, false, 0), 256, 0.0);
        s.push(&truth(Some(150.0), 1.0, false, 0), 256, 0.1);
        s.push(&truth(None, 1.0, false, 0), 256, 0.2);
        s.push(&truth(Some(128.0), 0.1, true, 0), 256, 0.3);
        s.push(&truth(Some(120.0), 1.0, true, 3), 256, 0.4);
        assert_eq!(s.centring.frames, 4);
        assert_eq!(s.centring.centred_frames, 2);
        assert_eq!(s.centring.lost_frames, 1);
        assert_eq!(s.uncoupled_frames, 1);
        assert_eq!(s.bifurcation_at_s, Some(0.4));
        assert_eq!(s.planes_seen.iter().copied().collect::<Vec<_>>(), vec![3]);
    }
}
