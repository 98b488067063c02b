//! The imaging system's point-spread function, from the pulse and the aperture rather than set by hand.
//!
//! - **Axial**: the envelope of the received pulse. A pulse of `n` cycles at wavelength `lambda` is
//!   `n lambda` long in the tissue; after the round trip its echo envelope spans `n lambda / 2` of depth,
//!   taken as the envelope's full width at half maximum (Szabo, *Diagnostic Ultrasound Imaging: Inside
//!   Out*, 2nd ed. 2014, ch. 7: axial resolution about half the spatial pulse length). Independent of
//!   depth (the frequency downshift with depth is not modelled).
//! - **Lateral**: dynamic receive focusing with a growing aperture, as scanners do: the f-number stays
//!   at its minimum until the active aperture is fully open, then grows with depth (`F = z / D`); the
//!   pulse-echo beam's full width at half maximum is about `lambda F` (Szabo 2014, ch. 6-7). Speckle
//!   grains are therefore elongated laterally and grow with depth beyond the full-aperture depth.
//! - **Elevation**: the slice thickness of the probe's elevation lens, `lambda F_elevation` at its focus,
//!   growing away from it like a Gaussian beam (waist at the lens focus, Rayleigh range
//!   `pi w0^2 / lambda`): [`Beam::elevation_sigma_m`]. The speckle samples the slice's centre plane
//!   only. Summing the scatterers across the slice would need a lattice node every 0.3 mm over its
//!   0.4-1 mm (linear probe), three to seven times the speckle's cost, and it changes the speckle's
//!   statistics in the plane not at all (a sum of Gaussian phasors is one); what it would change is
//!   how fast speckle decorrelates when the probe moves out of plane, here over the lattice spacing
//!   rather than the slice thickness. Two points at +-sigma were tried: as independent as any two
//!   nodes, so they gave neither, at a quarter more time per frame.
//!
//! The renderer samples the beam more coarsely than a scanner does (a frame must take a few
//! milliseconds on one core), so each width is never below what its sampling can carry
//! ([`MIN_SIGMA_SAMPLES`]): the image is as sharp as its sample grid allows, and no sharper than the
//! physics.

use serde::{Deserialize, Serialize};

/// Speed of sound in soft tissue (m/s), the value scanners assume.
pub const SOUND_SPEED_M_PER_S: f64 = 1540.0;

/// Full width at half maximum of a Gaussian over its standard deviation: `2 sqrt(2 ln 2)`.
pub const FWHM_PER_SIGMA: f64 = 2.354_820_045_030_949;

/// The narrowest PSF standard deviation a sample grid represents along the beam, in samples: below
/// about 0.6 spacings a sampled Gaussian is a single tap and the speckle grain would be the grid's.
pub const MIN_SIGMA_SAMPLES: f64 = 0.6;

/// The narrowest lateral PSF standard deviation, in scanline spacings. Scanlines sample the beam's
/// field across the array; below about one spacing the speckle aliases between them, and a probe moved
/// by a fraction of a spacing sees different speckle instead of the same speckle moved (the image's
/// speckle must move with the tissue). A scanner places its lines at two or more per beam width for the
/// same reason.
pub const MIN_LATERAL_SIGMA_LINES: f64 = 1.0;

/// What shapes the PSF: the pulse, the receive aperture and the elevation lens.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Beam {
    /// Cycles in the transmitted pulse (2-3 for B-mode).
    pub pulse_cycles: f64,
    /// The receive aperture once fully open (m): a linear array's active sub-aperture, a convex array's
    /// face chord.
    pub active_aperture_m: f64,
    /// The smallest receive f-number (near the face, where the aperture grows with depth).
    pub f_number_min: f64,
    /// The elevation lens: its focal depth (m) and its f-number there.
    pub elevation_focus_m: f64,
    pub elevation_f_number: f64,
}

impl Beam {
    /// A linear array like the L11-5 (128 elements at 0.3 mm pitch): a 2.5-cycle pulse, a 64-element
    /// sub-aperture (19 mm) opening from f/2, an elevation lens focused at 18 mm at f/4.5.
    pub fn linear() -> Self {
        Self {
            pulse_cycles: 2.5,
            active_aperture_m: 0.019,
            f_number_min: 2.0,
            elevation_focus_m: 0.018,
            elevation_f_number: 4.5,
        }
    }

    /// A convex array like the C5-2 (128 elements at 0.46 mm pitch): a 2.5-cycle pulse, a 64-element
    /// sub-aperture (29 mm) opening from f/2, an elevation lens focused at 60 mm at f/4.6.
    pub fn convex() -> Self {
        Self {
            pulse_cycles: 2.5,
            active_aperture_m: 0.029,
            f_number_min: 2.0,
            elevation_focus_m: 0.060,
            elevation_f_number: 4.6,
        }
    }

    /// Wavelength at `frequency_hz` (m).
    pub fn wavelength_m(frequency_hz: f64) -> f64 {
        SOUND_SPEED_M_PER_S / frequency_hz
    }

    /// Standard deviation of the echo envelope along the beam (m).
    pub fn axial_sigma_m(&self, frequency_hz: f64) -> f64 {
        self.pulse_cycles * Self::wavelength_m(frequency_hz) / 2.0 / FWHM_PER_SIGMA
    }

    /// The receive f-number at `depth_m`.
    pub fn f_number(&self, depth_m: f64) -> f64 {
        (depth_m / self.active_aperture_m).max(self.f_number_min)
    }

    /// Standard deviation of the pulse-echo beam across the scanlines at `depth_m` (m).
    pub fn lateral_sigma_m(&self, frequency_hz: f64, depth_m: f64) -> f64 {
        Self::wavelength_m(frequency_hz) * self.f_number(depth_m) / FWHM_PER_SIGMA
    }

    /// Standard deviation of the slice across the elevation at `depth_m` (m).
    pub fn elevation_sigma_m(&self, frequency_hz: f64, depth_m: f64) -> f64 {
        let lambda = Self::wavelength_m(frequency_hz);
        let w0 = lambda * self.elevation_f_number / FWHM_PER_SIGMA;
        // A Gaussian beam's waist w0 (as a standard deviation of the intensity) and its Rayleigh range.
        let rayleigh_m = std::f64::consts::PI * (2.0 * w0).powi(2) / lambda;
        w0 * (1.0 + ((depth_m - self.elevation_focus_m) / rayleigh_m).powi(2)).sqrt()
    }
}

/// A normalised Gaussian kernel of standard deviation `sigma_samples` (at least
/// [`MIN_SIGMA_SAMPLES`]), truncated at 2.5 sigma.
pub fn gaussian_kernel(sigma_samples: f64) -> Vec<f64> {
    let sigma = sigma_samples.max(MIN_SIGMA_SAMPLES);
    gaussian_taps(sigma)
}

fn gaussian_taps(sigma: f64) -> Vec<f64> {
    let radius = (2.5 * sigma).ceil().max(1.0) as i64;
    let mut k: Vec<f64> = (-radius..=radius)
        .map(|i| (-0.5 * (i as f64 / sigma).powi(2)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k
}

/// Lateral kernels that vary with depth, stored tap-major so that one tap multiplies a whole scanline:
/// `weights[j * samples + k]` is tap `j` (of `2 radius + 1`) at sample `k`.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthKernels {
    pub radius: usize,
    pub samples: usize,
    pub weights: Vec<f64>,
}

impl DepthKernels {
    /// Kernels of standard deviation `sigma_lines[k]` (in scanlines, at least
    /// [`MIN_LATERAL_SIGMA_LINES`]) for each sample `k`.
    pub fn new(sigma_lines: &[f64]) -> Self {
        let kernels: Vec<Vec<f64>> = sigma_lines
            .iter()
            .map(|s| gaussian_taps(s.max(MIN_LATERAL_SIGMA_LINES)))
            .collect();
        let radius = kernels.iter().map(|k| k.len() / 2).max().unwrap_or(0);
        let taps = 2 * radius + 1;
        let samples = sigma_lines.len();
        let mut weights = vec![0.0; taps * samples];
        for (k, kernel) in kernels.iter().enumerate() {
            let h = kernel.len() / 2;
            for (j, w) in kernel.iter().enumerate() {
                weights[(radius - h + j) * samples + k] = *w;
            }
        }
        Self {
            radius,
            samples,
            weights,
        }
    }

    /// Tap `j`'s weights along the scanline.
    #[inline]
    pub fn tap(&self, j: usize) -> &[f64] {
        &self.weights[j * self.samples..(j + 1) * self.samples]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_widths_follow_the_pulse_and_the_aperture() {
        let b = Beam::linear();
        let f = 7.5e6;
        let lambda = Beam::wavelength_m(f);
        // 2.5 cycles at 7.5 MHz: a 0.51 mm pulse, 0.26 mm of envelope (FWHM).
        let fwhm_ax = b.axial_sigma_m(f) * FWHM_PER_SIGMA;
        assert!((fwhm_ax - 2.5 * lambda / 2.0).abs() < 1e-12);
        assert!((0.2e-3..0.3e-3).contains(&fwhm_ax), "{fwhm_ax}");
        // Constant f-number near the face, then wider with depth once the aperture is open (the convex
        // array's 15 cm: f/5.2).
        let near = b.lateral_sigma_m(f, 0.005);
        assert!((b.lateral_sigma_m(f, 0.03) - near).abs() < 1e-12);
        let convex = Beam::convex();
        let (c_near, c_deep) = (
            convex.lateral_sigma_m(3.5e6, 0.03),
            convex.lateral_sigma_m(3.5e6, 0.15),
        );
        assert!(c_deep > 2.5 * c_near, "{c_near} {c_deep}");
        // The slice is thinnest at the lens focus.
        let e = |z| b.elevation_sigma_m(f, z);
        assert!(e(0.018) < e(0.005) && e(0.018) < e(0.035));
    }

    #[test]
    fn depth_kernels_hold_each_depths_gaussian() {
        let sig = [1.0, 1.4, 2.5];
        let d = DepthKernels::new(&sig);
        for (k, s) in sig.iter().enumerate() {
            let g = gaussian_taps(*s);
            let h = g.len() / 2;
            let col: Vec<f64> = (0..2 * d.radius + 1).map(|j| d.tap(j)[k]).collect();
            assert!((col.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert_eq!(&col[d.radius - h..=d.radius + h], g.as_slice());
        }
    }
}
