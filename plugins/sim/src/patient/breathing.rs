//! Breathing waveform (Lujan et al. 1999 style): displacement from end-exhale `b (1 - cos^(2n)(pi t / T))`,
//! n = 2, so the chest rests longer at end-exhale than at end-inhale, as in tidal breathing.

use crate::subject::Breathing;

/// Exponent `n` of the waveform.
pub const LUJAN_N: i32 = 2;

/// Normalised displacement in [0, 1] (0 end-exhale, 1 end-inhale) at time `t_s`.
pub fn breathing_level(b: &Breathing, t_s: f64) -> f64 {
    let period_s = 60.0 / b.rate_per_min;
    let c = (std::f64::consts::PI * t_s / period_s).cos();
    1.0 - c.powi(2 * LUJAN_N)
}

/// Whether the subject is inhaling at `t_s` (displacement rising): the first half of each cycle.
pub fn is_inspiration(b: &Breathing, t_s: f64) -> bool {
    let period_s = 60.0 / b.rate_per_min;
    (t_s / period_s).rem_euclid(1.0) < 0.5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waveform_spans_zero_to_one_once_per_breath() {
        let b = Breathing {
            rate_per_min: 15.0,
            abdomen_rise_mm: 7.0,
            chest_rise_mm: 4.0,
            neck_rise_mm: 1.0,
            liver_shift_mm: 13.0,
        };
        assert!(breathing_level(&b, 0.0).abs() < 1e-12);
        assert!(
            (breathing_level(&b, 2.0) - 1.0).abs() < 1e-12,
            "peak at half the 4 s period"
        );
        assert!(breathing_level(&b, 4.0).abs() < 1e-12);
        assert!(is_inspiration(&b, 1.0) && !is_inspiration(&b, 3.0));
    }
}
