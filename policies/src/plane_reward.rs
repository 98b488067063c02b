//! The reward of a plane search (the abdominal paper's eq. 10), on what the liver perception reads:
//! 1 when the classifier gives the target plane a probability above 0.95; otherwise a term in the
//! change of the weighted organ area between the last frame and this one.
//!
//! Our reading of the garbled equation (interpretation.md reconstructs its condition as "either area
//! non-zero", which would make the second case always `sigmoid(1.001, 0) = 0`): with `a` the weighted
//! organ area in pixels of the frame,
//! - `(a_curr - a_last) / (2 (a_curr + a_last))` when exactly one of the two is zero (an organ comes
//!   into view or leaves it: +-1/2);
//! - `sigmoid(1.001, a_curr - a_last)` when both are non-zero, with `sigmoid(b, x) = 2 / (1 + b^-x) - 1`
//!   (in (-1, 1); base 1.001 suits pixel counts: a change of 1000 px gives 0.46);
//! - 0 when both are zero.
//!
//! Organ weights (per plane): the inverse of each organ's mean area over that plane's frames,
//! normalised to sum 1; organs never seen on the plane weigh 0. Background, ribs, rib shadow and lung
//! are not organs a plane is looked for by, and weigh 0 too.

use serde::{Deserialize, Serialize};

use crate::liver::SEG_CLASSES;

/// The classifier probability that ends a plane's search with reward 1.
pub const SUCCESS_PROBABILITY: f64 = 0.95;

/// Segmentation classes that never earn area reward (background, rib, rib shadow, lung).
pub const UNREWARDED: [usize; 4] = [0, 8, 9, 11];

/// Each organ's weight on one plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrganWeights(pub Vec<f64>);

impl OrganWeights {
    /// From each class's mean area (px) over frames of the plane.
    pub fn from_mean_areas(mean_area_px: &[f64; SEG_CLASSES]) -> Self {
        let inverse: Vec<f64> = (0..SEG_CLASSES)
            .map(|c| {
                if UNREWARDED.contains(&c) || mean_area_px[c] <= 0.0 {
                    0.0
                } else {
                    1.0 / mean_area_px[c]
                }
            })
            .collect();
        let total: f64 = inverse.iter().sum();
        Self(
            inverse
                .into_iter()
                .map(|w| if total > 0.0 { w / total } else { 0.0 })
                .collect(),
        )
    }

    /// The weighted organ area (px) of a frame whose classes cover `area_px`.
    pub fn area(&self, area_px: &[f64; SEG_CLASSES]) -> f64 {
        self.0.iter().zip(area_px).map(|(w, a)| w * a).sum()
    }
}

/// `2 / (1 + b^-x) - 1`.
pub fn sigmoid(b: f64, x: f64) -> f64 {
    2.0 / (1.0 + b.powf(-x)) - 1.0
}

/// Eq. 10: the reward of a step that saw the target plane with probability `probability` and moved
/// the weighted organ area from `area_last` to `area_curr` (px).
pub fn reward(probability: f64, area_last: f64, area_curr: f64) -> f64 {
    if probability > SUCCESS_PROBABILITY {
        1.0
    } else if area_last == 0.0 && area_curr == 0.0 {
        0.0
    } else if area_last == 0.0 || area_curr == 0.0 {
        (area_curr - area_last) / (2.0 * (area_curr + area_last))
    } else {
        sigmoid(1.001, area_curr - area_last)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn the_reward_follows_worked_examples() {
        // A confident classifier wins whatever the areas do.
        assert!(close(reward(0.96, 5000.0, 100.0), 1.0));
        // 0.95 itself is not above the threshold.
        assert!(close(reward(0.95, 0.0, 0.0), 0.0));
        // An organ comes into view, or leaves it.
        assert!(close(reward(0.2, 0.0, 800.0), 0.5));
        assert!(close(reward(0.2, 800.0, 0.0), -0.5));
        // Both seen: 2 / (1 + 1.001^-1000) - 1 = 0.4619 (1.001^-1000 = e^-0.9995 = 0.36806).
        assert!((reward(0.2, 1000.0, 2000.0) - 0.4619).abs() < 1e-4);
        assert!(close(
            reward(0.2, 2000.0, 1000.0),
            -reward(0.2, 1000.0, 2000.0)
        ));
        assert!(close(reward(0.2, 1500.0, 1500.0), 0.0));
    }

    #[test]
    fn organ_weights_are_the_normalised_inverse_mean_areas() {
        let mut mean = [0.0; SEG_CLASSES];
        mean[1] = 3000.0; // liver
        mean[2] = 300.0; // portal vein
        mean[6] = 600.0; // gallbladder
        mean[9] = 50.0; // rib shadow: never rewarded
        let w = OrganWeights::from_mean_areas(&mean);
        // Inverses 1/3000, 1/300, 1/600 = 1 : 10 : 5 over 16.
        assert!(
            close(w.0[1], 1.0 / 16.0) && close(w.0[2], 10.0 / 16.0) && close(w.0[6], 5.0 / 16.0)
        );
        assert!(close(w.0[9], 0.0) && close(w.0[0], 0.0));
        assert!(close(w.0.iter().sum::<f64>(), 1.0));
        // A frame of the plane's mean areas: each organ adds the same, 3000 / 16 = 187.5 px.
        assert!(close(w.area(&mean), 3.0 * 187.5));
        // Nothing seen on the plane: all zero, no division by zero.
        assert!(
            OrganWeights::from_mean_areas(&[0.0; SEG_CLASSES])
                .0
                .iter()
                .all(|&x| close(x, 0.0))
        );
    }
}
