//! The carotid task's criteria (UltraDP): the artery horizontally centred in the image for most of the
//! scan, and the scan stopping at the bifurcation.

use serde::Serialize;

/// The artery counts as centred when its centre lies within this distance of the image's vertical
/// centre line (m). UltraDP gives no figure; 2.5 mm is about a third of a common carotid's diameter, so
/// a centred artery's lumen always covers the centre line.
pub const CENTRED_TOLERANCE_M: f64 = 0.0025;

/// Running score of a carotid scan, fed once per ultrasound frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CentringScore {
    pub frames: u64,
    pub centred_frames: u64,
    /// Frames where the artery was not in the image at all.
    pub lost_frames: u64,
    sum_abs_offset_m: f64,
    sum_abs_offset_px: f64,
    offset_frames: u64,
}

impl CentringScore {
    /// One frame: the artery's lateral offset from the centre line (m and px), or `None` when absent.
    pub fn push(&mut self, offset: Option<(f64, f64)>) {
        self.frames += 1;
        match offset {
            Some((m, px)) => {
                self.offset_frames += 1;
                self.sum_abs_offset_m += m.abs();
                self.sum_abs_offset_px += px.abs();
                if m.abs() <= CENTRED_TOLERANCE_M {
                    self.centred_frames += 1;
                }
            }
            None => self.lost_frames += 1,
        }
    }

    /// Share of frames with the artery centred.
    pub fn centred_share(&self) -> f64 {
        self.centred_frames as f64 / self.frames.max(1) as f64
    }

    /// Mean distance of the artery from the centre line over frames that show it (mm and px; UltraDP
    /// reports px).
    pub fn mean_offset_mm(&self) -> f64 {
        1e3 * self.sum_abs_offset_m / self.offset_frames.max(1) as f64
    }

    pub fn mean_offset_px(&self) -> f64 {
        self.sum_abs_offset_px / self.offset_frames.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centring_counts_frames_inside_the_tolerance() {
        let mut s = CentringScore::default();
        s.push(Some((0.001, 6.7)));
        s.push(Some((-0.004, -26.8)));
        s.push(None);
        s.push(Some((0.0025, 16.75)));
        assert_eq!((s.frames, s.centred_frames, s.lost_frames), (4, 2, 1));
        assert!((s.centred_share() - 0.5).abs() < 1e-12);
        assert!((s.mean_offset_mm() - 2.5).abs() < 1e-9);
    }
}
