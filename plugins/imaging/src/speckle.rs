//! A scatterer field indexed by tissue (undeformed) coordinates, so speckle stays with the tissue as the
//! probe moves and the tissue compresses (the Lagrangian approach of COLE / Storve & Torp 2017). Each
//! voxel holds a scatterer with probability `mu0`, of amplitude `mu1 |1 + sigma n|` and a random phase;
//! blurring the in-phase and quadrature fields with the PSF and taking the envelope gives Rayleigh speckle.

use nalgebra::Point3;

use crate::tissue::Acoustics;

/// Voxel size of the scatterer field (m): finer than the PSF.
pub const SCATTER_VOXEL_M: f64 = 0.00012;

/// A deterministic scatterer field for one seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScatterField {
    pub seed: u64,
}

#[inline]
fn mix(mut z: u64) -> u64 {
    // SplitMix64 finaliser.
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[inline]
fn unit(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

impl ScatterField {
    /// Scatterer echo at a tissue point as an in-phase / quadrature pair (amplitude with a random phase:
    /// the envelope of their blurred sums is Rayleigh-distributed speckle).
    #[inline]
    pub fn echo(&self, p_tissue: &Point3<f64>, a: &Acoustics) -> (f64, f64) {
        let amp = self.amplitude(p_tissue, a);
        if amp == 0.0 {
            return (0.0, 0.0);
        }
        let q = |v: f64| (v / SCATTER_VOXEL_M).floor() as i64 as u64;
        let phase = unit(mix(self.seed.rotate_left(17)
            ^ mix(q(p_tissue.z) ^ mix(q(p_tissue.x) ^ mix(q(p_tissue.y))))));
        let phi = std::f64::consts::TAU * phase;
        (amp * phi.cos(), amp * phi.sin())
    }

    /// Scatterer amplitude at a tissue point for a tissue's scatter parameters (0 where no scatterer).
    #[inline]
    pub fn amplitude(&self, p_tissue: &Point3<f64>, a: &Acoustics) -> f64 {
        if a.scatter_density <= 0.0 {
            return 0.0;
        }
        let q = |v: f64| (v / SCATTER_VOXEL_M).floor() as i64 as u64;
        let h = mix(self.seed
            ^ mix(
                q(p_tissue.x) ^ mix(q(p_tissue.y).wrapping_add(0x9e37_79b9) ^ mix(q(p_tissue.z)))
            ));
        if unit(h) >= a.scatter_density {
            return 0.0;
        }
        let h2 = mix(h);
        let h3 = mix(h2);
        // Box-Muller from two uniforms.
        let (u1, u2) = (unit(h2).max(1e-12), unit(h3));
        let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        a.scatter_mean.max(0.05) * (1.0 + a.scatter_std * n).abs()
    }
}
