//! A scatterer field indexed by tissue (undeformed) coordinates, so speckle stays with the tissue as the
//! probe moves and the tissue compresses (the Lagrangian approach of COLE / Storve & Torp 2017). Each
//! lattice node holds a scatterer with probability `mu0`, of amplitude `mu1 |1 + sigma s|` and a random
//! phase, interpolated between nodes;
//! blurring the in-phase and quadrature fields with the PSF and taking the envelope gives Rayleigh speckle.

use nalgebra::Point3;

use crate::tissue::Acoustics;

/// Lattice spacing of the scatterer field (m). The PSF is applied on the sampled scanlines, so the
/// field must be smooth at the scanline spacing (0.3 mm for the linear probe) or the lines alias it and
/// a probe moved by a fraction of a spacing sees new speckle: the trilinear interpolation between nodes
/// (a hat of this spacing each side, standard deviation spacing / sqrt(6) = 0.12 mm) is part of the
/// system's PSF, beside the pulse and the beam. A finer lattice (0.2 mm) dropped the correlation of
/// re-aligned speckle after a 1 mm move from 0.96 to 0.70.
pub const SCATTER_VOXEL_M: f64 = 0.0003;

/// A deterministic scatterer field for one seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScatterField {
    pub seed: u64,
}

/// SplitMix64's finaliser: the hash behind every deterministic random draw of this crate.
#[inline]
pub(crate) fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The top 53 bits of a hash as a uniform number in [0, 1).
#[inline]
pub(crate) fn unit(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

impl ScatterField {
    /// The complex scatterer value of one lattice node: an amplitude `sqrt(mu0) mu1 (1 + sigma s)` (s
    /// uniform with unit variance) along a random direction of the complex plane. Every node scatters:
    /// soft tissue holds many scatterers per resolution cell, so its speckle is fully developed
    /// (Rayleigh: Wagner et al., IEEE Trans. Sonics Ultrason. 30 (1983)); Burger's density `mu0` sets
    /// the mean backscattered power (as the share of occupied nodes did), not a sparseness. One hash per
    /// node, its bits split between the draws (no transcendental functions: this runs eight times per
    /// image sample and elevation point).
    #[inline]
    fn node(&self, ix: i64, iy: i64, iz: i64, a: &Acoustics) -> (f64, f64) {
        let key = (ix as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (iy as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ (iz as u64).wrapping_mul(0x1656_67b1_9e37_79f9);
        let h = mix(self.seed ^ key);
        // 16 bits for the amplitude spread, 16 each for the two components.
        let spread = (2.0 * ((h & 0xffff) as f64 + 0.5) / 65_536.0 - 1.0) * 3f64.sqrt();
        let amp = a.scatter_mean.max(0.05)
            * a.scatter_density.sqrt()
            * (1.0 + a.scatter_std * spread).abs();
        // A random point of the unit disc's bounding square: enough for a circular Gaussian sum.
        let (re, im) = (
            2.0 * (((h >> 32) & 0xffff) as f64 + 0.5) / 65_536.0 - 1.0,
            2.0 * ((h >> 48) as f64 + 0.5) / 65_536.0 - 1.0,
        );
        (amp * re, amp * im)
    }

    /// Corner `n` (bits: x, y, z offsets) of lattice cell `cell`.
    #[inline]
    fn corner(&self, cell: &[i64; 3], n: usize, a: &Acoustics) -> (f64, f64) {
        self.node(
            cell[0] + (n & 1) as i64,
            cell[1] + ((n >> 1) & 1) as i64,
            cell[2] + ((n >> 2) & 1) as i64,
            a,
        )
    }

    /// Scatterer echo at a tissue point as an in-phase / quadrature pair, trilinearly interpolated
    /// between lattice nodes so that the field is continuous in tissue coordinates: a probe shifted by
    /// any distance sees the same speckle, shifted.
    #[inline]
    pub fn echo(&self, p_tissue: &Point3<f64>, a: &Acoustics) -> (f64, f64) {
        self.echo_cached(p_tissue, a, &mut EchoCache::default())
    }

    /// [`ScatterField::echo`] reusing the lattice cell's corner values while consecutive samples stay in
    /// it (along a scanline, about three samples share a cell).
    #[inline]
    pub fn echo_cached(
        &self,
        p_tissue: &Point3<f64>,
        a: &Acoustics,
        cache: &mut EchoCache,
    ) -> (f64, f64) {
        if a.scatter_density <= 0.0 {
            return (0.0, 0.0);
        }
        let g = p_tissue.coords * (1.0 / SCATTER_VOXEL_M);
        let (fx, fy, fz) = (floor(g.x), floor(g.y), floor(g.z));
        let (tx, ty, tz) = (g.x - fx, g.y - fy, g.z - fz);
        let cell = [fx as i64, fy as i64, fz as i64];
        let params = (
            a.scatter_density.to_bits(),
            a.scatter_mean.to_bits(),
            a.scatter_std.to_bits(),
        );
        // Scalar comparisons: comparing the stored arrays whole stalls on store forwarding.
        let same_params = cache.valid && cache.params == params;
        let d = [
            cell[0] - cache.cell[0],
            cell[1] - cache.cell[1],
            cell[2] - cache.cell[2],
        ];
        if same_params && d[0] == 0 && d[1] == 0 && d[2] == 0 {
            // Same cell: corners as they are.
        } else if let Some((axis, up)) = unit_step(&d).filter(|_| same_params) {
            // A neighbouring cell shares four corners with the last one: compute the other four.
            let bit = 1 << axis;
            let old_corners = cache.corners;
            for (n, c) in cache.corners.iter_mut().enumerate() {
                *c = if (n & bit != 0) == up {
                    self.corner(&cell, n, a)
                } else {
                    old_corners[n ^ bit]
                };
            }
        } else {
            for (n, c) in cache.corners.iter_mut().enumerate() {
                *c = self.corner(&cell, n, a);
            }
        }
        cache.cell = cell;
        cache.params = params;
        cache.valid = true;
        let (mut re, mut im) = (0.0, 0.0);
        for (n, (r, i)) in cache.corners.iter().enumerate() {
            let wx = if n & 1 == 1 { tx } else { 1.0 - tx };
            let wy = if (n >> 1) & 1 == 1 { ty } else { 1.0 - ty };
            let wz = if (n >> 2) & 1 == 1 { tz } else { 1.0 - tz };
            let w = wx * wy * wz;
            re += w * r;
            im += w * i;
        }
        (re, im)
    }
}

/// The corner values of the last lattice cell a scanline sampled.
#[derive(Clone, Copy, Debug, Default)]
pub struct EchoCache {
    valid: bool,
    cell: [i64; 3],
    params: (u64, u64, u64),
    corners: [(f64, f64); 8],
}

/// `x.floor()` without the library call (generic x86-64 has no rounding instruction); exact for the
/// lattice indices in range.
#[inline]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// The axis and direction (`true` = +1) when the cell step `d` is to a neighbour along one axis.
#[inline]
fn unit_step(d: &[i64; 3]) -> Option<(usize, bool)> {
    match *d {
        [1, 0, 0] => Some((0, true)),
        [-1, 0, 0] => Some((0, false)),
        [0, 1, 0] => Some((1, true)),
        [0, -1, 0] => Some((1, false)),
        [0, 0, 1] => Some((2, true)),
        [0, 0, -1] => Some((2, false)),
        _ => None,
    }
}
