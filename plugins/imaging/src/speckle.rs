//! A scatterer field indexed by tissue (undeformed) coordinates, so speckle stays with the tissue as the
//! probe moves and the tissue compresses (the Lagrangian approach of COLE / Storve & Torp 2017). Each
//! lattice node holds a scatterer of amplitude `mu1 |1 + sigma s|` and a random phase, interpolated
//! between nodes; blurring the in-phase and quadrature fields with the PSF and taking the envelope gives
//! Rayleigh speckle.

use nalgebra::Point3;

use crate::tissue::Acoustics;

/// The scatterer lattice's spacing for an image sampled every `sample_m` along the beam with scanlines
/// `line_m` apart at the face (m): the coarser of the two. The PSF is applied on the sampled scanlines,
/// so the field must be smooth at the image's sampling or the samples alias it and a probe moved by a
/// fraction of a spacing sees new speckle: the trilinear interpolation between nodes (a hat of one
/// spacing each side, standard deviation spacing / sqrt(6)) is part of the system's PSF, beside the
/// pulse and the beam. For the linear probe this is 0.3 mm (the scanline pitch); a finer lattice (0.2
/// mm) dropped the correlation of re-aligned speckle after a 1 mm move from 0.96 to 0.70. The
/// curvilinear probe samples every 0.59 mm along the beam, and its lattice follows.
pub fn lattice_spacing_m(sample_m: f64, line_m: f64) -> f64 {
    sample_m.max(line_m)
}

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

/// A tissue's scattering as the field applies it: a node of spread `s` scatters `amplitude (1 +
/// spread s)` times its random phasor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scattering {
    pub amplitude: f64,
    pub spread: f64,
}

impl Scattering {
    /// Burger's parameters as amplitudes: every node scatters (soft tissue holds many scatterers per
    /// resolution cell, so its speckle is fully developed: Rayleigh, Wagner et al., IEEE Trans. Sonics
    /// Ultrason. 30 (1983)); the density `mu0` sets the mean backscattered power (as the share of
    /// occupied nodes did), not a sparseness. Tissues that do not scatter have amplitude 0.
    pub fn of(a: &Acoustics) -> Self {
        let amplitude = if a.scatter_density > 0.0 {
            a.scatter_mean.max(0.05) * a.scatter_density.sqrt()
        } else {
            0.0
        };
        Self {
            amplitude,
            spread: a.scatter_std,
        }
    }
}

/// Largest spread `s` of a node (uniform with unit variance on [-sqrt 3, sqrt 3]).
pub const MAX_NODE_SPREAD: f64 = 1.732_050_807_568_877_2;

/// One lattice node: its phasor `c` (a random point of the unit square: enough for a circular Gaussian
/// sum) and `s c`, in that order (re, im, re, im). `1 + spread s` stays positive for every tissue
/// (spread under 1 / sqrt 3; a test checks it), so a tissue's amplitude applies after the interpolation:
/// `sum w (1 + spread s) c = sum w c + spread sum w s c`, and the nodes do not depend on the tissue.
/// Single precision: four lanes of one SIMD register, far finer than the 16-bit draws.
type Node = [f32; 4];

/// Hash-key steps of the lattice axes: a node's key is `ix KX + iy KY + iz KZ` (wrapping), so that a
/// neighbour's key is one addition away.
const KEY_STEP: [u64; 3] = [
    0x9e37_79b9_7f4a_7c15,
    0xc2b2_ae3d_27d4_eb4f,
    0x1656_67b1_9e37_79f9,
];

/// The key offset of corner `n` of a cell from its corner 0.
const CORNER_KEY: [u64; 8] = {
    let mut k = [0u64; 8];
    let mut n = 0;
    while n < 8 {
        let mut axis = 0;
        while axis < 3 {
            if n >> axis & 1 == 1 {
                k[n] = k[n].wrapping_add(KEY_STEP[axis]);
            }
            axis += 1;
        }
        n += 1;
    }
    k
};

impl ScatterField {
    /// The node of hash key `key`: one hash, its bits split between the draws (no transcendental
    /// functions: this runs for up to eight nodes per image sample and elevation point).
    #[inline]
    fn node(&self, key: u64) -> Node {
        let h = mix(self.seed ^ key);
        // 16 bits each: the spread, and the two components.
        let u16_unit = |bits: u64| (f32::from(bits as u16) + 0.5) * (2.0 / 65_536.0) - 1.0;
        let s = u16_unit(h) * MAX_NODE_SPREAD as f32;
        let (re, im) = (u16_unit(h >> 32), u16_unit(h >> 48));
        [re, im, s * re, s * im]
    }

    /// Scatterer echo of a tissue scattering as `sc` at lattice coordinates `g` (tissue position over
    /// the lattice spacing), as an in-phase / quadrature pair, trilinearly interpolated between nodes so
    /// that the field is continuous in tissue coordinates: a probe shifted by any distance sees the same
    /// speckle, shifted. The lattice cell's corners are kept in `cache` and reused, the shared ones,
    /// when the next point lies in the same or a neighbouring cell (along a scanline, the usual case).
    #[inline]
    pub fn echo(&self, g: &Point3<f64>, sc: &Scattering, cache: &mut EchoCache) -> (f64, f64) {
        if sc.amplitude <= 0.0 {
            return (0.0, 0.0);
        }
        let (fx, fy, fz) = (floor(g.x), floor(g.y), floor(g.z));
        let (tx, ty, tz) = ((g.x - fx) as f32, (g.y - fy) as f32, (g.z - fz) as f32);
        let cell = [fx as i64, fy as i64, fz as i64];
        let d = [
            cell[0] - cache.cell[0],
            cell[1] - cache.cell[1],
            cell[2] - cache.cell[2],
        ];
        if !cache.valid || d.iter().any(|d| d.abs() > 1) {
            let base = key(&cell);
            for (c, k) in cache.corners.iter_mut().zip(CORNER_KEY) {
                *c = self.node(base.wrapping_add(k));
            }
        } else if d != [0, 0, 0] {
            // Corner `n` of the new cell is corner `n + d` of the last one where that lies in it.
            let base = key(&cell);
            let old = cache.corners;
            for (n, c) in cache.corners.iter_mut().enumerate() {
                let o = corner_offset(n);
                let r = [o[0] + d[0], o[1] + d[1], o[2] + d[2]];
                *c = if r.iter().all(|r| (0..=1).contains(r)) {
                    old[(r[0] | r[1] << 1 | r[2] << 2) as usize]
                } else {
                    self.node(base.wrapping_add(CORNER_KEY[n]))
                };
            }
        }
        cache.cell = cell;
        cache.valid = true;
        // Trilinear as seven linear interpolations: along x, then y, then z.
        let lerp = |a: &Node, b: &Node, t: f32| -> Node {
            [
                a[0] + (b[0] - a[0]) * t,
                a[1] + (b[1] - a[1]) * t,
                a[2] + (b[2] - a[2]) * t,
                a[3] + (b[3] - a[3]) * t,
            ]
        };
        let c = &cache.corners;
        let (x00, x10) = (lerp(&c[0], &c[1], tx), lerp(&c[2], &c[3], tx));
        let (x01, x11) = (lerp(&c[4], &c[5], tx), lerp(&c[6], &c[7], tx));
        let v = lerp(&lerp(&x00, &x10, ty), &lerp(&x01, &x11, ty), tz);
        (
            sc.amplitude * (f64::from(v[0]) + sc.spread * f64::from(v[2])),
            sc.amplitude * (f64::from(v[1]) + sc.spread * f64::from(v[3])),
        )
    }
}

/// The hash key of lattice node `(ix, iy, iz)`.
#[inline]
fn key(cell: &[i64; 3]) -> u64 {
    (cell[0] as u64)
        .wrapping_mul(KEY_STEP[0])
        .wrapping_add((cell[1] as u64).wrapping_mul(KEY_STEP[1]))
        .wrapping_add((cell[2] as u64).wrapping_mul(KEY_STEP[2]))
}

/// The x, y, z offsets (0 or 1) of corner `n` of a lattice cell (bits x, y, z).
#[inline]
fn corner_offset(n: usize) -> [i64; 3] {
    [(n & 1) as i64, ((n >> 1) & 1) as i64, ((n >> 2) & 1) as i64]
}

/// The corner nodes of the last lattice cell a scanline sampled.
#[derive(Clone, Copy, Debug, Default)]
pub struct EchoCache {
    valid: bool,
    cell: [i64; 3],
    corners: [Node; 8],
}

/// `x.floor()` without the library call (generic x86-64 has no rounding instruction); exact for the
/// lattice indices in range.
#[inline]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The field a cache gives equals the field computed afresh, wherever the next point lies.
    #[test]
    fn reused_corners_are_the_corners() {
        let field = ScatterField { seed: 9 };
        let sc = Scattering {
            amplitude: 0.7,
            spread: 0.3,
        };
        let mut cache = EchoCache::default();
        let mut h = 1u64;
        let mut p = Point3::new(10.3, -4.2, 7.9);
        for _ in 0..2000 {
            h = mix(h);
            // Steps of up to two cells along each axis, in every direction.
            let step = |bits: u64| 4.0 * unit(bits) - 2.0;
            p += nalgebra::Vector3::new(step(h), step(mix(h ^ 1)), step(mix(h ^ 2)));
            let cached = field.echo(&p, &sc, &mut cache);
            let fresh = field.echo(&p, &sc, &mut EchoCache::default());
            assert_eq!(cached, fresh, "at {p:?}");
        }
    }

    #[test]
    fn every_tissue_keeps_its_node_amplitudes_positive() {
        for t in crate::tissue::Tissue::ALL {
            let sc = Scattering::of(&t.acoustics());
            assert!(
                sc.spread * MAX_NODE_SPREAD < 1.0,
                "{t:?}: spread {}",
                sc.spread
            );
        }
    }
}
