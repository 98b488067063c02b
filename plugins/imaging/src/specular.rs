//! Specular echoes of tissue interfaces: as strong as the impedance step makes them at normal
//! incidence, weaker the more obliquely the beam meets the interface, and spread along the beam by
//! the beam's width where the interface is oblique.
//!
//! A smooth interface reflects like a mirror: the echo that returns to the transducer falls off with the
//! incidence angle, over a lobe whose width is set by the interface's roughness at the wavelength
//! (Burger, Bauer and Westermann, IEEE TMI 32 (2013), their specular term; Mattausch and Goksel, IEEE
//! TMI 37 (2018), the surface-normal dependence of reflections in ray-traced ultrasound). The share a
//! rough interface scatters back regardless of angle stays. A beam of lateral width `w` crossing an
//! interface inclined by `theta` meets it over `w tan(theta)` of depth, so the echo is blurred over that
//! depth instead of being a step on each scanline (the "comb" of a staircase of per-line impulses).
//!
//! The incidence angle is estimated from the scan itself: the same interface (the same pair of tissues)
//! on the neighbouring scanlines gives its slope across the lines.

use crate::tissue::Tissue;

/// Width of the specular lobe (rad): the echo at `theta` is `exp(-(theta / lobe)^2)` of the normal one.
pub const SPECULAR_LOBE_RAD: f64 = 0.26;
/// Share of an interface's normal-incidence echo that returns at any angle (rough-surface scattering).
pub const DIFFUSE_SHARE: f64 = 0.15;
/// The farthest (in samples) the same interface is looked for on a neighbouring scanline.
pub const NEIGHBOUR_SEARCH_SAMPLES: usize = 24;
/// The widest axial spread of one echo (in samples).
pub const MAX_SPREAD_SAMPLES: f64 = 8.0;

/// One change of tissue along a scanline: at fractional sample `at` (sample `k` is at `k`), with the
/// echo it would give at normal incidence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interface {
    pub at: f64,
    pub amplitude: f64,
    pub from: Tissue,
    pub to: Tissue,
}

/// The echo returned at incidence angle `theta_rad`, as a share of the normal-incidence echo.
pub fn angle_factor(theta_rad: f64) -> f64 {
    DIFFUSE_SHARE + (1.0 - DIFFUSE_SHARE) * (-(theta_rad / SPECULAR_LOBE_RAD).powi(2)).exp()
}

/// The sample (fractional) of the same interface on `line`, within the search window of `e`.
fn same_interface(line: &[Interface], e: &Interface) -> Option<f64> {
    line.iter()
        .filter(|o| o.from == e.from && o.to == e.to)
        .map(|o| o.at)
        .filter(|k| (k - e.at).abs() <= NEIGHBOUR_SEARCH_SAMPLES as f64)
        .min_by(|a, b| (a - e.at).abs().total_cmp(&(b - e.at).abs()))
}

/// Adds every scanline's interface echoes to `field` (scanline-major, `samples` per line): each at the
/// interface's depth, weighed by its incidence angle and spread along the beam by the beam's width. `line_spacing_m(k)` is the distance between scanlines at sample `k`,
/// `lateral_sigma_m(k)` the beam's width there, `dz_m` the sample spacing.
pub fn add_interface_echoes(
    lines: &[Vec<Interface>],
    samples: usize,
    dz_m: f64,
    line_spacing_m: impl Fn(usize) -> f64,
    lateral_sigma_m: impl Fn(usize) -> f64,
    field: &mut [f64],
) {
    for (i, events) in lines.iter().enumerate() {
        let before = i.checked_sub(1).map(|j| &lines[j]);
        let after = lines.get(i + 1);
        let out = &mut field[i * samples..(i + 1) * samples];
        for e in events {
            let k = e.at;
            let prev = before.and_then(|l| same_interface(l, e));
            let next = after.and_then(|l| same_interface(l, e));
            // Slope across the lines (samples per line).
            let slope = match (prev, next) {
                (Some(p), Some(n)) => (n - p) / 2.0,
                (Some(p), None) => k - p,
                (None, Some(n)) => n - k,
                (None, None) => 0.0,
            };
            let ki = (k.round().max(0.0) as usize).min(samples.saturating_sub(1));
            let tan = slope * dz_m / line_spacing_m(ki);
            let spread = (lateral_sigma_m(ki) * tan.abs() / dz_m).min(MAX_SPREAD_SAMPLES);
            let a = e.amplitude * angle_factor(tan.abs().atan());
            deposit(out, k, spread, a);
        }
    }
}

/// Adds `amount` to `line` around fractional sample `centre`: a normalised Gaussian of `sigma` samples,
/// or, for a sharp echo, split between the two nearest samples.
fn deposit(line: &mut [f64], centre: f64, sigma: f64, amount: f64) {
    let n = line.len();
    if n == 0 {
        return;
    }
    let centre = centre.clamp(0.0, (n - 1) as f64);
    if sigma < 0.5 {
        let k0 = centre.floor() as usize;
        let t = centre - k0 as f64;
        line[k0] += amount * (1.0 - t);
        if k0 + 1 < n {
            line[k0 + 1] += amount * t;
        }
        return;
    }
    let radius = (2.5 * sigma).ceil() as i64;
    let c = centre.round() as i64;
    let lo = (c - radius).max(0);
    let hi = (c + radius).min(n as i64 - 1);
    let weight = |k: i64| (-0.5 * ((k as f64 - centre) / sigma).powi(2)).exp();
    let total: f64 = (lo..=hi).map(weight).sum();
    for k in lo..=hi {
        line[k as usize] += amount * weight(k) / total;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn interface(k: usize) -> Interface {
        Interface {
            at: k as f64,
            amplitude: 1.0,
            from: Tissue::Fat,
            to: Tissue::Muscle,
        }
    }

    #[test]
    fn oblique_interfaces_echo_less_and_wider_than_normal_ones() {
        let (samples, dz, pitch, sigma) = (64, 2e-4, 3e-4, 2e-4);
        let render = |slope: usize| {
            let lines: Vec<Vec<Interface>> =
                (0..8).map(|i| vec![interface(10 + slope * i)]).collect();
            let mut field = vec![0.0; 8 * samples];
            add_interface_echoes(&lines, samples, dz, |_| pitch, |_| sigma, &mut field);
            field[4 * samples..5 * samples].to_vec()
        };
        let flat = render(0);
        let oblique = render(2);
        let peak = |l: &[f64]| l.iter().copied().fold(0.0, f64::max);
        // At normal incidence the whole echo sits in one sample.
        assert!((peak(&flat) - 1.0).abs() < 1e-12);
        // Two samples per line: tan(theta) = 2 dz / pitch = 1.33, 53 degrees: the diffuse share and a
        // little of the lobe, spread over about sigma tan(theta) / dz = 1.3 samples.
        let total: f64 = oblique.iter().sum();
        assert!(
            (total - angle_factor((4.0f64 / 3.0).atan())).abs() < 1e-9,
            "{total}"
        );
        assert!(total < 0.2 && peak(&oblique) < 0.5 * total, "{oblique:?}");
    }

    #[test]
    fn the_angle_factor_falls_from_one_to_the_diffuse_share() {
        assert!((angle_factor(0.0) - 1.0).abs() < 1e-12);
        assert!(angle_factor(0.1) < 1.0 && angle_factor(0.1) > angle_factor(0.3));
        assert!((angle_factor(1.5) - DIFFUSE_SHARE).abs() < 1e-6);
    }
}
