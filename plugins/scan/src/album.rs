//! The frames of a scan by position along the neck, and their structural similarity to the scripted
//! expert's on the same subject (UltraDP's image-quality comparison).
//!
//! **Matching.** A frame's position is the probe's world x (the subject's head-to-foot axis: up the
//! neck) when it was formed. Each of a policy's kept frames is matched with the expert's frame nearest
//! in that position, if one lies within [`MATCH_GAP_M`]; frames past either end of the expert's scan
//! stay unmatched. The figure is the mean SSIM ([`sono_imaging::ssim`]) over the matched frames, with
//! the share of the policy's frames that found a match. Lateral position, tilt and pressure are not
//! matched: a policy that scans off the artery, tilted or with another force is meant to score lower.

use serde::Serialize;

/// Frames are kept at most this often (s): the decision rate.
pub const KEEP_EVERY_S: f64 = 0.1;

/// Largest distance along the neck between matched frames (m).
pub const MATCH_GAP_M: f64 = 0.001;

/// One kept frame.
#[derive(Clone, Debug)]
pub struct AlbumFrame {
    /// Probe position along the neck (world x, m).
    pub along_m: f64,
    pub time_s: f64,
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// A scan's frames, one per [`KEEP_EVERY_S`].
#[derive(Clone, Debug, Default)]
pub struct FrameAlbum {
    pub frames: Vec<AlbumFrame>,
}

impl FrameAlbum {
    /// Keeps the frame formed at `time_s` with the probe at `along_m` if the last kept one is at
    /// least [`KEEP_EVERY_S`] older.
    pub fn offer(&mut self, along_m: f64, time_s: f64, width: usize, height: usize, pixels: &[u8]) {
        if self
            .frames
            .last()
            .is_some_and(|f| time_s - f.time_s < KEEP_EVERY_S - 1e-9)
        {
            return;
        }
        self.frames.push(AlbumFrame {
            along_m,
            time_s,
            width,
            height,
            pixels: pixels.to_vec(),
        });
    }
}

/// A scan's frames against the expert's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ExpertSimilarity {
    /// Mean SSIM over the matched frames (`None`: none matched).
    pub mean_ssim: Option<f64>,
    pub matched: usize,
    pub frames: usize,
}

impl ExpertSimilarity {
    /// Share of the policy's frames matched with one of the expert's.
    pub fn matched_share(&self) -> f64 {
        self.matched as f64 / self.frames.max(1) as f64
    }
}

/// `scan`'s frames matched along the neck with `expert`'s (see the module's documentation).
pub fn expert_similarity(scan: &FrameAlbum, expert: &FrameAlbum) -> ExpertSimilarity {
    let mut by_position: Vec<&AlbumFrame> = expert.frames.iter().collect();
    by_position.sort_by(|a, b| a.along_m.total_cmp(&b.along_m));
    let (mut sum, mut matched) = (0.0, 0usize);
    for f in &scan.frames {
        let k = by_position.partition_point(|e| e.along_m < f.along_m);
        let nearest = [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter_map(|i| by_position.get(i))
            .min_by(|a, b| {
                (a.along_m - f.along_m)
                    .abs()
                    .total_cmp(&(b.along_m - f.along_m).abs())
            });
        let Some(e) = nearest.filter(|e| (e.along_m - f.along_m).abs() <= MATCH_GAP_M) else {
            continue;
        };
        if (e.width, e.height) != (f.width, f.height) {
            continue;
        }
        if let Some(s) = sono_imaging::ssim::ssim(&f.pixels, &e.pixels, f.width, f.height) {
            sum += s;
            matched += 1;
        }
    }
    ExpertSimilarity {
        mean_ssim: (matched > 0).then(|| sum / matched as f64),
        matched,
        frames: scan.frames.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seed: u8) -> Vec<u8> {
        (0..16 * 12)
            .map(|i: usize| ((i * 37 + usize::from(seed) * 101) % 251) as u8)
            .collect()
    }

    fn album(positions_m: &[f64], seeds: &[u8]) -> FrameAlbum {
        let mut a = FrameAlbum::default();
        for (k, (&x, &s)) in positions_m.iter().zip(seeds).enumerate() {
            a.offer(x, k as f64 * KEEP_EVERY_S, 16, 12, &frame(s));
        }
        a
    }

    #[test]
    fn frames_are_kept_at_the_decision_rate() {
        let mut a = FrameAlbum::default();
        for k in 0..30 {
            a.offer(0.0, k as f64 / 30.0, 16, 12, &frame(0));
        }
        assert_eq!(a.frames.len(), 10);
    }

    #[test]
    fn frames_match_the_nearest_expert_frame_along_the_neck_within_the_gap() {
        let expert = album(&[0.010, 0.011, 0.012, 0.013], &[1, 2, 3, 4]);
        // The same images at the same places: SSIM 1, all matched.
        let same = expert_similarity(&expert, &expert);
        assert_eq!((same.matched, same.frames), (4, 4));
        assert!((same.mean_ssim.unwrap() - 1.0).abs() < 1e-12);
        // 0.0114 m is nearest 0.011 (image 2); 0.0126 nearest 0.013 (image 4); 0.020 and 0.005 are
        // past the expert's scan.
        let scan = album(&[0.0114, 0.0126, 0.020, 0.005], &[2, 4, 2, 1]);
        let s = expert_similarity(&scan, &expert);
        assert_eq!((s.matched, s.frames), (2, 4));
        assert!((s.mean_ssim.unwrap() - 1.0).abs() < 1e-12);
        assert!((s.matched_share() - 0.5).abs() < 1e-12);
        // Other images at matched places score lower.
        let other = album(&[0.010, 0.011], &[7, 8]);
        assert!(expert_similarity(&other, &expert).mean_ssim.unwrap() < 0.9);
        // Nothing to match against.
        let none = expert_similarity(&scan, &FrameAlbum::default());
        assert_eq!(none.mean_ssim, None);
    }
}
