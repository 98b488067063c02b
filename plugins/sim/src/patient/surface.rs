//! A body surface as a height map over a region's local (x, y) plane: regular grid, bilinear heights and
//! the matching analytic gradient, so normals vary continuously as the probe slides.

use nalgebra::{Point3, Vector3};

/// Heights `z(x, y)` on a regular grid in a region's local frame.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightMap {
    /// Local (x, y) of sample (0, 0) (m).
    pub origin_m: [f64; 2],
    pub spacing_m: f64,
    pub nx: usize,
    pub ny: usize,
    /// Row-major over x: `heights_m[ix * ny + iy]`.
    pub heights_m: Vec<f64>,
}

/// The grid cell of a [`HeightMap`]'s last lookup: its indices and corner heights.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HeightCell {
    valid: bool,
    per_m: f64,
    ix: f64,
    iy: f64,
    heights_m: [f64; 4],
}

/// The surface under a point: height, outward unit normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSample {
    pub height_m: f64,
    pub normal: Vector3<f64>,
}

impl HeightMap {
    /// Samples `f(x, y)` on `[x0, x1] x [y0, y1]` at `spacing_m`. `f` returns `None` off the body (height 0).
    pub fn from_fn(x: [f64; 2], y: [f64; 2], spacing_m: f64, f: impl Fn(f64, f64) -> f64) -> Self {
        let nx = ((x[1] - x[0]) / spacing_m).ceil() as usize + 1;
        let ny = ((y[1] - y[0]) / spacing_m).ceil() as usize + 1;
        let mut heights_m = Vec::with_capacity(nx * ny);
        for ix in 0..nx {
            for iy in 0..ny {
                heights_m.push(f(
                    x[0] + ix as f64 * spacing_m,
                    y[0] + iy as f64 * spacing_m,
                ));
            }
        }
        Self {
            origin_m: [x[0], y[0]],
            spacing_m,
            nx,
            ny,
            heights_m,
        }
    }

    #[inline]
    fn at(&self, ix: usize, iy: usize) -> f64 {
        self.heights_m[ix * self.ny + iy]
    }

    /// The grid cell under local (x, y) and the position in it; `None` outside the grid.
    #[inline]
    fn cell(&self, x: f64, y: f64) -> Option<(usize, usize, f64, f64)> {
        let per_m = 1.0 / self.spacing_m;
        let fx = (x - self.origin_m[0]) * per_m;
        let fy = (y - self.origin_m[1]) * per_m;
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        if ix + 1 >= self.nx || iy + 1 >= self.ny {
            return None;
        }
        Some((ix, iy, fx - ix as f64, fy - iy as f64))
    }

    /// Height and outward normal at local (x, y); `None` outside the grid.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<SurfaceSample> {
        let (ix, iy, tx, ty) = self.cell(x, y)?;
        let (h00, h10) = (self.at(ix, iy), self.at(ix + 1, iy));
        let (h01, h11) = (self.at(ix, iy + 1), self.at(ix + 1, iy + 1));
        let dhdx = ((h10 - h00) * (1.0 - ty) + (h11 - h01) * ty) / self.spacing_m;
        let dhdy = ((h01 - h00) * (1.0 - tx) + (h11 - h10) * tx) / self.spacing_m;
        Some(SurfaceSample {
            height_m: bilinear(h00, h10, h01, h11, tx, ty),
            normal: Vector3::new(-dhdx, -dhdy, 1.0).normalize(),
        })
    }

    /// Height alone at local (x, y): the height of [`HeightMap::sample`] without the normal.
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        let (ix, iy, tx, ty) = self.cell(x, y)?;
        Some(bilinear(
            self.at(ix, iy),
            self.at(ix + 1, iy),
            self.at(ix, iy + 1),
            self.at(ix + 1, iy + 1),
            tx,
            ty,
        ))
    }

    /// [`HeightMap::height`] reusing the grid cell of the last lookup while the point stays in it
    /// (consecutive samples along a ray): the same height, without the division and the four loads.
    #[inline]
    pub fn height_cached(&self, x: f64, y: f64, cell: &mut HeightCell) -> Option<f64> {
        if !cell.valid {
            cell.per_m = 1.0 / self.spacing_m;
        }
        let fx = (x - self.origin_m[0]) * cell.per_m;
        let fy = (y - self.origin_m[1]) * cell.per_m;
        let inside = |f: f64, i: f64| f >= i && f < i + 1.0;
        if !(cell.valid && inside(fx, cell.ix) && inside(fy, cell.iy)) {
            let (ix, iy, _, _) = self.cell(x, y)?;
            *cell = HeightCell {
                valid: true,
                per_m: cell.per_m,
                ix: ix as f64,
                iy: iy as f64,
                heights_m: [
                    self.at(ix, iy),
                    self.at(ix + 1, iy),
                    self.at(ix, iy + 1),
                    self.at(ix + 1, iy + 1),
                ],
            };
        }
        let [h00, h10, h01, h11] = cell.heights_m;
        Some(bilinear(h00, h10, h01, h11, fx - cell.ix, fy - cell.iy))
    }

    /// Signed distance of a local point to the surface's tangent plane below/above it (negative inside).
    #[inline]
    pub fn signed_distance(&self, p: &Point3<f64>) -> Option<(f64, SurfaceSample)> {
        let s = self.sample(p.x, p.y)?;
        Some(((p.z - s.height_m) * s.normal.z, s))
    }

    /// Grid extent in local x and y (m).
    pub fn extent_m(&self) -> ([f64; 2], [f64; 2]) {
        let x1 = self.origin_m[0] + (self.nx - 1) as f64 * self.spacing_m;
        let y1 = self.origin_m[1] + (self.ny - 1) as f64 * self.spacing_m;
        ([self.origin_m[0], x1], [self.origin_m[1], y1])
    }
}

#[inline]
fn bilinear(h00: f64, h10: f64, h01: f64, h11: f64, tx: f64, ty: f64) -> f64 {
    h00 * (1.0 - tx) * (1.0 - ty) + h10 * tx * (1.0 - ty) + h01 * (1.0 - tx) * ty + h11 * tx * ty
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_is_reproduced_exactly() {
        let map = HeightMap::from_fn([0.0, 0.1], [-0.05, 0.05], 0.002, |x, y| {
            0.1 + 0.2 * x - 0.3 * y
        });
        let s = map.sample(0.0371, 0.0123).unwrap();
        assert!((s.height_m - (0.1 + 0.2 * 0.0371 - 0.3 * 0.0123)).abs() < 1e-12);
        let n = Vector3::new(-0.2, 0.3, 1.0).normalize();
        assert!((s.normal - n).norm() < 1e-12);
        assert_eq!(map.height(0.0371, 0.0123), Some(s.height_m));
        assert!(map.sample(-0.001, 0.0).is_none());
        assert!(map.sample(0.0, 0.06).is_none());
    }

    #[test]
    fn a_cached_lookup_is_the_lookup() {
        let map = HeightMap::from_fn([0.0, 0.1], [-0.05, 0.05], 0.002, |x, y| {
            0.1 + (40.0 * x).sin() * (30.0 * y).cos() * 0.01
        });
        let mut cell = HeightCell::default();
        // A ray that leaves the grid and comes back, in small and large steps.
        for i in 0..4000 {
            let t = f64::from(i) * 3.1e-5 + if i % 97 == 0 { 0.01 } else { 0.0 };
            let (x, y) = (-0.005 + t, 0.06 - 0.9 * t);
            assert_eq!(
                map.height_cached(x, y, &mut cell),
                map.height(x, y),
                "{x} {y}"
            );
        }
    }
}
