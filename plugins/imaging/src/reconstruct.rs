//! 3-D reconstruction from tracked frames, and its coverage of the true anatomy (the abdominal paper's
//! liver volume ratio, `interpretation.md`; the share imaged, which the paper could not measure).
//!
//! Each frame's pixels go through the probe's pose into a world voxel grid, spread over the beam's
//! elevation thickness (the image plane is a slice of that thickness, not a plane): a voxel is
//! *imaged* once a pixel fell in it, holds the mean grey level of the pixels that did (the compounded
//! intensity volume, nearest-voxel compounding), and belongs to the *structure* followed (the liver)
//! when most of them showed it. Which pixels show it is the caller's: the frame's label map, or a
//! segmentation model's reading. Coverage compares with the truth on the same grid: the structure's
//! reconstructed volume over its true volume (the paper's ratio, 1 when complete; it can exceed 1
//! where the segmentation over-reports), and the share of the true volume imaged at least once.
//!
//! A pixel goes to the voxel it falls in (nearest) or is shared among the eight voxels around it by
//! trilinear weights ([`Compounding`]). The structure's cavities (vessels inside the liver, a gap a
//! sweep left inside it) are filled ([`fill_holes`]) before its surface is extracted by marching
//! cubes and smoothed ([`surface`]); [`export`] writes the volumes as NRRD and the surface as PLY.

pub mod export;
pub mod surface;

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

use crate::bmode::ImagingConfig;

/// An axis-aligned grid of cubic voxels in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelGrid {
    /// The corner of voxel (0, 0, 0) with the smallest coordinates (m).
    pub origin_m: Point3<f64>,
    pub voxel_m: f64,
    /// Voxels along x, y and z.
    pub dims: [usize; 3],
}

impl VoxelGrid {
    /// The grid of `voxel_m` voxels covering the box from `min_m` to `max_m`.
    pub fn covering(min_m: Point3<f64>, max_m: Point3<f64>, voxel_m: f64) -> Self {
        // Less a hair: a side of a whole number of voxels is not given one more.
        let n = |a: f64, b: f64| (((b - a) / voxel_m - 1e-9).ceil().max(1.0)) as usize;
        Self {
            origin_m: min_m,
            voxel_m,
            dims: [
                n(min_m.x, max_m.x),
                n(min_m.y, max_m.y),
                n(min_m.z, max_m.z),
            ],
        }
    }

    /// The grid over a subject's liver and its surroundings: from 5 cm below the navel to 12 cm above
    /// the xiphoid, 15 cm left of the midline to 20 cm right, the bed to 32 cm above it.
    pub fn over_abdomen(subject: &sono_sim::subject::Subject, voxel_m: f64) -> Self {
        let t = &subject.torso;
        Self::covering(
            Point3::new(t.navel_x_m - 0.05, -0.15, 0.0),
            Point3::new(t.xiphoid_x_m + 0.12, 0.20, 0.32),
            voxel_m,
        )
    }

    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The voxel holding `p`, or `None` outside the grid.
    pub fn index_of(&self, p: &Point3<f64>) -> Option<usize> {
        let q = (p - self.origin_m) / self.voxel_m;
        let [nx, ny, nz] = self.dims;
        let cell = |c: f64, n: usize| (c >= 0.0 && c < n as f64).then_some(c as usize);
        let (i, j, k) = (cell(q.x, nx)?, cell(q.y, ny)?, cell(q.z, nz)?);
        Some((k * ny + j) * nx + i)
    }

    /// The centre of voxel `index`.
    pub fn centre(&self, index: usize) -> Point3<f64> {
        let [nx, ny, _] = self.dims;
        let (i, j, k) = (index % nx, (index / nx) % ny, index / (nx * ny));
        self.origin_m + Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * self.voxel_m
    }

    pub fn voxel_volume_m3(&self) -> f64 {
        self.voxel_m.powi(3)
    }

    /// Whether each voxel's centre lies in the region `inside` gives.
    pub fn mask(&self, mut inside: impl FnMut(&Point3<f64>) -> bool) -> Vec<bool> {
        (0..self.len()).map(|i| inside(&self.centre(i))).collect()
    }
}

/// How a pixel's sample reaches the grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Compounding {
    /// All of it to the voxel it falls in.
    #[default]
    Nearest,
    /// Shared among the eight voxel centres around it by trilinear weights (smoother, and a voxel
    /// is imaged when a sample falls within one voxel of its centre).
    Trilinear,
}

impl std::str::FromStr for Compounding {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nearest" => Ok(Self::Nearest),
            "trilinear" => Ok(Self::Trilinear),
            _ => Err(format!("unknown compounding `{s}` (nearest or trilinear)")),
        }
    }
}

/// The pixels a frame contributes (their index in the image) with their probe-frame points.
type PixelSamples = Arc<[(usize, Point3<f64>)]>;

/// Frames compounded into a grid.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    pub grid: VoxelGrid,
    /// The image slice's thickness across the image plane (m): the beam's elevation width.
    pub slice_thickness_m: f64,
    pub compounding: Compounding,
    /// The weight of the samples that reached each voxel (their count with nearest compounding),
    /// of those that showed the structure, and their weighted sum of grey levels.
    weight: Vec<f32>,
    structure_weight: Vec<f32>,
    grey_sum: Vec<f32>,
    pub frames: usize,
    /// The pixels a frame of the last image configuration contributes, with their probe-frame points.
    samples: Option<(ImagingConfig, PixelSamples)>,
}

impl Reconstruction {
    /// An empty reconstruction with nearest-voxel compounding.
    pub fn new(grid: VoxelGrid, slice_thickness_m: f64) -> Self {
        Self::with_compounding(grid, slice_thickness_m, Compounding::Nearest)
    }

    pub fn with_compounding(
        grid: VoxelGrid,
        slice_thickness_m: f64,
        compounding: Compounding,
    ) -> Self {
        let n = grid.len();
        Self {
            grid,
            slice_thickness_m,
            compounding,
            weight: vec![0.0; n],
            structure_weight: vec![0.0; n],
            grey_sum: vec![0.0; n],
            frames: 0,
            samples: None,
        }
    }

    /// Every how many pixels along each image axis a frame is sampled: pixels finer than half a voxel
    /// are thinned to about half a voxel apart (the convex probe's 0.95 mm pixels into 3 mm voxels:
    /// every second), which still gives each voxel the slice crosses several samples.
    pub fn pixel_stride(&self, image: &ImagingConfig) -> usize {
        let [u, v] = image.px_per_mm();
        let pixel_m = (1e-3 / u).max(1e-3 / v);
        ((0.5 * self.grid.voxel_m / pixel_m).round() as usize).max(1)
    }

    /// The sampled pixels of `image` in the scanned region, with their probe-frame points (made once
    /// for an image configuration).
    fn samples_of(&mut self, image: &ImagingConfig) -> PixelSamples {
        if let Some((config, samples)) = &self.samples
            && config == image
        {
            return Arc::clone(samples);
        }
        let stride = self.pixel_stride(image);
        let (w, h) = (image.width_px, image.height_px);
        let mut samples = Vec::new();
        for v in (stride / 2..h).step_by(stride) {
            for u in (stride / 2..w).step_by(stride) {
                let p = image.pixel_point(u, v);
                if image.in_scan(&p) {
                    samples.push((v * w + u, p));
                }
            }
        }
        let samples: PixelSamples = samples.into();
        self.samples = Some((image.clone(), Arc::clone(&samples)));
        samples
    }

    /// Adds one sample of weight `w` to voxel `i`.
    #[inline]
    fn add(&mut self, i: usize, w: f32, grey: u8, structure: bool) {
        self.weight[i] += w;
        if structure {
            self.structure_weight[i] += w;
        }
        self.grey_sum[i] += w * f32::from(grey);
    }

    /// Adds a sample at world point `p` as the compounding says.
    #[inline]
    fn splat(&mut self, p: &Point3<f64>, grey: u8, structure: bool) {
        match self.compounding {
            Compounding::Nearest => {
                if let Some(i) = self.grid.index_of(p) {
                    self.add(i, 1.0, grey, structure);
                }
            }
            Compounding::Trilinear => {
                // In voxel-centre coordinates: centre (i, j, k) at (i, j, k).
                let q = (p - self.grid.origin_m) / self.grid.voxel_m - Vector3::repeat(0.5);
                let base = q.map(f64::floor);
                let f = q - base;
                let [nx, ny, nz] = self.grid.dims;
                for corner in 0..8usize {
                    let d = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
                    let mut w = 1.0;
                    let mut idx = [0usize; 3];
                    let mut inside = true;
                    for a in 0..3 {
                        let c = base[a] + d[a] as f64;
                        w *= if d[a] == 1 { f[a] } else { 1.0 - f[a] };
                        let n = [nx, ny, nz][a];
                        inside &= c >= 0.0 && c < n as f64;
                        idx[a] = c.max(0.0) as usize;
                    }
                    if inside && w > 0.0 {
                        let i = (idx[2] * ny + idx[1]) * nx + idx[0];
                        self.add(i, w as f32, grey, structure);
                    }
                }
            }
        }
    }

    /// Adds one frame imaged with `image` from `world_from_probe`: `pixels` its grey levels
    /// (row-major), `shows_structure(k, p)` whether pixel `k`, at world point `p`, shows the structure
    /// followed (asked only of the pixels sampled: [`Reconstruction::pixel_stride`]; a label map reads
    /// `k`, the true anatomy `p`). Pixels outside the scanned region are left out; the slice is
    /// sampled across its thickness every half voxel.
    pub fn insert(
        &mut self,
        image: &ImagingConfig,
        pixels: &[u8],
        shows_structure: impl Fn(usize, &Point3<f64>) -> bool,
        world_from_probe: &Isometry3<f64>,
    ) {
        let layers = ((self.slice_thickness_m / (self.grid.voxel_m / 2.0)).ceil() as usize).max(1);
        let elevation = world_from_probe.rotation * Vector3::y();
        let offsets: Vec<Vector3<f64>> = (0..layers)
            .map(|layer| {
                // Layer centres spread evenly across the thickness.
                elevation * (((layer as f64 + 0.5) / layers as f64 - 0.5) * self.slice_thickness_m)
            })
            .collect();
        for &(k, p) in self.samples_of(image).iter() {
            let centre = world_from_probe * p;
            let (grey, structure) = (
                pixels.get(k).copied().unwrap_or(0),
                shows_structure(k, &centre),
            );
            for offset in &offsets {
                self.splat(&(centre + offset), grey, structure);
            }
        }
        self.frames += 1;
    }

    /// Empties the grid (its frames forgotten; the grid and the pixel sampling kept).
    pub fn clear(&mut self) {
        for v in [
            &mut self.weight,
            &mut self.structure_weight,
            &mut self.grey_sum,
        ] {
            v.fill(0.0);
        }
        self.frames = 0;
    }

    /// The mean grey level of voxel `index`, `None` where not imaged.
    pub fn grey(&self, index: usize) -> Option<f32> {
        let w = self.weight[index];
        (w > 0.0).then(|| self.grey_sum[index] / w)
    }

    /// Whether each voxel was imaged.
    pub fn imaged(&self) -> Vec<bool> {
        self.weight.iter().map(|&w| w > 0.0).collect()
    }

    /// Whether each voxel belongs to the structure: more than half its samples' weight showed it.
    pub fn structure(&self) -> Vec<bool> {
        self.weight
            .iter()
            .zip(&self.structure_weight)
            .map(|(&w, &s)| w > 0.0 && 2.0 * s > w)
            .collect()
    }

    /// [`Reconstruction::structure`] with its cavities filled ([`fill_holes`]).
    pub fn structure_filled(&self) -> Vec<bool> {
        fill_holes(&self.structure(), self.grid.dims)
    }

    /// The compounded intensity volume: each imaged voxel's mean grey level, `None` where not imaged.
    pub fn intensity(&self) -> Vec<Option<f32>> {
        (0..self.grid.len()).map(|i| self.grey(i)).collect()
    }
}

/// `mask` with its cavities filled: every voxel that cannot reach the grid's border through voxels
/// outside the mask (6-connected) joins it. A structure's enclosed vessels and the gaps a sweep left
/// inside it are filled; a notch open to the outside stays.
pub fn fill_holes(mask: &[bool], dims: [usize; 3]) -> Vec<bool> {
    let [nx, ny, nz] = dims;
    assert_eq!(mask.len(), nx * ny * nz, "the mask has the grid's voxels");
    let index = |i: usize, j: usize, k: usize| (k * ny + j) * nx + i;
    // Outside: reached from the border through non-mask voxels.
    let mut outside = vec![false; mask.len()];
    let mut stack = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let border =
                    i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz;
                let v = index(i, j, k);
                if border && !mask[v] && !outside[v] {
                    outside[v] = true;
                    stack.push((i, j, k));
                }
            }
        }
    }
    while let Some((i, j, k)) = stack.pop() {
        let mut visit = |i: usize, j: usize, k: usize| {
            let v = index(i, j, k);
            if !mask[v] && !outside[v] {
                outside[v] = true;
                stack.push((i, j, k));
            }
        };
        if i > 0 {
            visit(i - 1, j, k);
        }
        if i + 1 < nx {
            visit(i + 1, j, k);
        }
        if j > 0 {
            visit(i, j - 1, k);
        }
        if j + 1 < ny {
            visit(i, j + 1, k);
        }
        if k > 0 {
            visit(i, j, k - 1);
        }
        if k + 1 < nz {
            visit(i, j, k + 1);
        }
    }
    outside.iter().map(|o| !o).collect()
}

/// The voxels of `mask` on its surface: in the mask with a 6-neighbour outside it or on the grid's
/// border (what a view of the structure from outside shows).
pub fn surface_voxels(mask: &[bool], dims: [usize; 3]) -> Vec<usize> {
    let [nx, ny, nz] = dims;
    assert_eq!(mask.len(), nx * ny * nz, "the mask has the grid's voxels");
    let (sy, sz) = (nx, nx * ny);
    (0..mask.len())
        .filter(|&v| {
            if !mask[v] {
                return false;
            }
            let (i, j, k) = (v % nx, (v / nx) % ny, v / sz);
            i == 0
                || j == 0
                || k == 0
                || i + 1 == nx
                || j + 1 == ny
                || k + 1 == nz
                || !(mask[v - 1] && mask[v + 1])
                || !(mask[v - sy] && mask[v + sy])
                || !(mask[v - sz] && mask[v + sz])
        })
        .collect()
}

/// How much of a structure a reconstruction holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Coverage {
    /// The structure's true volume on the grid (voxels whose centre lies in it), m^3.
    pub true_volume_m3: f64,
    /// The reconstructed structure's volume, m^3.
    pub reconstructed_volume_m3: f64,
    /// Reconstructed over true (the paper's liver volume ratio).
    pub volume_ratio: f64,
    /// The same with the reconstruction's cavities filled ([`fill_holes`]), as the paper fills its
    /// mesh's holes.
    pub filled_volume_ratio: f64,
    /// The share of the true volume imaged at least once.
    pub imaged_share: f64,
    /// The share of the reconstructed structure that lies in the true one.
    pub precision: f64,
}

/// The coverage of the structure whose true extent on `r`'s grid is `truth` (each voxel centre in it
/// or not: [`VoxelGrid::mask`]), `filled` the reconstruction's structure with its cavities filled
/// ([`Reconstruction::structure_filled`], which the caller keeps for the surface).
pub fn coverage(r: &Reconstruction, truth: &[bool], filled: &[bool]) -> Coverage {
    assert_eq!(
        truth.len(),
        r.grid.len(),
        "the truth mask has the grid's voxels"
    );
    assert_eq!(
        filled.len(),
        r.grid.len(),
        "the filled mask has the grid's voxels"
    );
    let (imaged, structure) = (r.imaged(), r.structure());
    let (mut true_n, mut truth_imaged, mut recon, mut recon_true) =
        (0usize, 0usize, 0usize, 0usize);
    for i in 0..r.grid.len() {
        let t = truth[i];
        true_n += usize::from(t);
        truth_imaged += usize::from(t && imaged[i]);
        recon += usize::from(structure[i]);
        recon_true += usize::from(t && structure[i]);
    }
    let filled_count = filled.iter().filter(|&&f| f).count();
    let share = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let v = r.grid.voxel_volume_m3();
    Coverage {
        true_volume_m3: true_n as f64 * v,
        reconstructed_volume_m3: recon as f64 * v,
        volume_ratio: share(recon, true_n),
        filled_volume_ratio: share(filled_count, true_n),
        imaged_share: share(truth_imaged, true_n),
        precision: share(recon_true, recon),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bmode::ArrayGeometry;

    /// A linear probe imaging 40 mm deep over a 38 mm aperture, 128 x 128 pixels.
    fn image() -> ImagingConfig {
        ImagingConfig {
            width_px: 128,
            height_px: 128,
            ..ImagingConfig::linear()
        }
    }

    /// A sphere of radius 12 mm, 20 mm below the face of a probe at the origin (the beam along -z of
    /// the world: the probe looks down), and sweeps of that probe across it along world y.
    const R_M: f64 = 0.012;
    fn centre() -> Point3<f64> {
        Point3::new(0.0, 0.0, -0.020)
    }

    fn probe_at(y_m: f64) -> Isometry3<f64> {
        // Probe x along world x, probe z (the beam) along world -z: a half turn about x.
        Isometry3::new(
            Vector3::new(0.0, y_m, 0.0),
            Vector3::x() * std::f64::consts::PI,
        )
    }

    fn sweep(from_m: f64, to_m: f64, step_m: f64, thickness_m: f64) -> Reconstruction {
        let grid = VoxelGrid::covering(
            Point3::new(-0.02, -0.02, -0.04),
            Point3::new(0.02, 0.02, 0.0),
            0.0005,
        );
        let mut r = Reconstruction::new(grid, thickness_m);
        let c = image();
        let n = ((to_m - from_m) / step_m).round() as usize;
        for s in 0..=n {
            let pose = probe_at(from_m + s as f64 * step_m);
            let pixels = vec![200u8; c.width_px * c.height_px];
            r.insert(&c, &pixels, |_, p| in_sphere(p), &pose);
        }
        r
    }

    fn in_sphere(p: &Point3<f64>) -> bool {
        (p - centre()).norm() < R_M
    }

    /// The coverage of the sphere by `r`.
    fn sphere_coverage(r: &Reconstruction) -> Coverage {
        coverage(r, &r.grid.mask(in_sphere), &r.structure_filled())
    }

    #[test]
    fn pixels_map_to_the_probe_plane_and_back() {
        for c in [image(), ImagingConfig::curvilinear()] {
            for (u, v) in [
                (0, 0),
                (c.width_px / 2, c.height_px / 3),
                (7, c.height_px - 1),
            ] {
                let p = c.pixel_point(u, v);
                assert!(p.y.abs() < f64::EPSILON);
                let [pu, pv] = c.pixel_of(&p);
                assert!(
                    (pu - (u as f64 + 0.5)).abs() < 1e-9 && (pv - (v as f64 + 0.5)).abs() < 1e-9
                );
            }
        }
        let c = image();
        assert!(c.in_scan(&c.pixel_point(64, 64)));
        let convex = ImagingConfig::curvilinear();
        assert!(matches!(convex.geometry, ArrayGeometry::Convex { .. }));
        // The corners of a convex image lie outside the sector.
        assert!(!convex.in_scan(&convex.pixel_point(0, convex.height_px - 1)));
    }

    #[test]
    fn a_sweep_over_a_sphere_reconstructs_its_volume_and_half_a_sweep_half() {
        let true_m3 = 4.0 / 3.0 * std::f64::consts::PI * R_M.powi(3);
        // Frames 0.5 mm apart, each a 1 mm slice: every voxel of the sphere is imaged.
        let full = sphere_coverage(&sweep(-0.016, 0.016, 0.0005, 0.001));
        assert!(
            (full.true_volume_m3 / true_m3 - 1.0).abs() < 0.02,
            "{:?}",
            full
        );
        // The majority rule loses a little of the boundary voxels (0.979 measured at 0.5 mm voxels).
        assert!((full.volume_ratio - 1.0).abs() < 0.03, "{full:?}");
        assert!(full.imaged_share > 0.999, "{full:?}");
        assert!(full.precision > 0.98, "{full:?}");
        // Up to the sphere's centre (the last slice ends at y = 0): half of it.
        let half = sphere_coverage(&sweep(-0.016, -0.0005, 0.0005, 0.001));
        assert!((half.volume_ratio - 0.5).abs() < 0.02, "{half:?}");
        assert!((half.imaged_share - 0.5).abs() < 0.02, "{half:?}");
        // Frames 3 mm apart with 1 mm slices image about a third of it, and the ratio says so.
        let sparse = sphere_coverage(&sweep(-0.015, 0.015, 0.003, 0.001));
        assert!((sparse.imaged_share - 1.0 / 3.0).abs() < 0.05, "{sparse:?}");
        assert!(
            (sparse.volume_ratio - sparse.imaged_share).abs() < 0.03,
            "{sparse:?}"
        );
    }

    #[test]
    fn the_intensity_volume_is_the_mean_of_the_pixels_in_each_voxel() {
        let (mut r, c) = (thin_slab(), image());
        let pose = probe_at(0.0);
        r.insert(
            &c,
            &vec![100; c.width_px * c.height_px],
            |_, _| false,
            &pose,
        );
        r.insert(&c, &vec![200; c.width_px * c.height_px], |_, _| true, &pose);
        let intensity = r.intensity();
        let imaged: Vec<f32> = intensity.iter().flatten().copied().collect();
        assert!(!imaged.is_empty());
        assert!(
            imaged.iter().all(|g| (g - 150.0).abs() < 1e-3),
            "{imaged:?}"
        );
        // Half the pixels showed the structure: not more than half, so no voxel is the structure.
        assert!(r.structure().iter().all(|s| !s));
        // Below the imaging depth nothing is imaged.
        let deep = r.grid.index_of(&Point3::new(0.0, 0.0, -0.045)).unwrap();
        assert!(intensity[deep].is_none());
        assert_eq!(r.frames, 2);
    }

    /// A subject's true liver (the torso anatomy's label), imaged by virtual frames labelled from that
    /// anatomy: transverse slices 4 mm thick and 4 mm apart from a convex array held 45 cm above the
    /// bed and imaging 45 cm deep (its fan then spans the body). The liver is reconstructed whole, and
    /// nothing else with it.
    #[test]
    fn a_dense_sweep_over_a_subjects_liver_reconstructs_it() {
        use crate::tissue::Label;
        use crate::torso::TorsoAnatomy;
        let subject =
            sono_sim::subject::Subject::load(&sono_sim::assets::subject("default")).unwrap();
        let torso = TorsoAnatomy::new(&subject);
        let frame = torso.frame(0.0);
        let liver = |p: &Point3<f64>| torso.tissue_at(p, &frame).1 == Label::Liver;
        let grid = VoxelGrid::over_abdomen(&subject, 0.004);
        let (x0, x1) = (
            grid.origin_m.x,
            grid.origin_m.x + grid.dims[0] as f64 * grid.voxel_m,
        );
        // 3.2 mm pixels: every 4 mm voxel a slice cuts holds one.
        let c = ImagingConfig {
            width_px: 192,
            height_px: 192,
            depth_m: 0.45,
            ..ImagingConfig::curvilinear()
        };
        // The body-axis position that halves the true liver (by voxel count): a sweep that skips the
        // cranial half should reconstruct half of it.
        let mut liver_x: Vec<f64> = (0..grid.len())
            .map(|i| grid.centre(i))
            .filter(liver)
            .map(|p| p.x)
            .collect();
        liver_x.sort_by(f64::total_cmp);
        let x_half = liver_x[liver_x.len() / 2];
        let mut r = Reconstruction::new(grid.clone(), 0.004);
        let mut half = Reconstruction::new(grid, 0.004);
        let steps = ((x1 - x0) / 0.004).round() as usize;
        for s in 0..=steps {
            // The array across the body (probe x along world y), the beam down.
            let x = x0 + s as f64 * 0.004;
            let pose = Isometry3::from_parts(
                nalgebra::Translation3::new(x, 0.03, 0.45),
                nalgebra::UnitQuaternion::from_basis_unchecked(&[
                    Vector3::y(),
                    Vector3::x(),
                    -Vector3::z(),
                ]),
            );
            let grey = vec![128; c.width_px * c.height_px];
            r.insert(&c, &grey, |_, p| liver(p), &pose);
            // Slices wholly below the halving plane.
            if x + 0.002 <= x_half {
                half.insert(&c, &grey, |_, p| liver(p), &pose);
            }
        }
        let truth = r.grid.mask(liver);
        let cov = coverage(&r, &truth, &r.structure_filled());
        let half_cov = coverage(&half, &truth, &half.structure_filled());
        assert!((half_cov.imaged_share - 0.5).abs() < 0.03, "{half_cov:?}");
        assert!(
            (half_cov.volume_ratio - 0.5 * cov.volume_ratio).abs() < 0.03,
            "{half_cov:?} against {cov:?}"
        );
        // About a litre and a half (the default subject).
        assert!((0.8e-3..2.5e-3).contains(&cov.true_volume_m3), "{:?}", cov);
        assert!(cov.imaged_share > 0.95, "{cov:?}");
        // Measured: 98.6 % imaged and a ratio of 0.93 at 4 mm voxels; the majority rule loses part of
        // the voxels on the liver's surface and around its vessels (labelled vessels, not liver).
        assert!((0.9..1.02).contains(&cov.volume_ratio), "{cov:?}");
        assert!(cov.precision > 0.95, "{cov:?}");
        // Filling the cavities the vessels left brings the volume closer to the truth.
        assert!(
            cov.filled_volume_ratio > cov.volume_ratio && cov.filled_volume_ratio < 1.05,
            "{cov:?}"
        );
    }

    /// An empty reconstruction on a 2 mm grid 4 mm thick about the image plane of [`probe_at`]`(0)`,
    /// of 1 mm slices.
    fn thin_slab() -> Reconstruction {
        let grid = VoxelGrid::covering(
            Point3::new(-0.02, -0.002, -0.05),
            Point3::new(0.02, 0.002, 0.0),
            0.002,
        );
        Reconstruction::new(grid, 0.001)
    }

    /// A mask on an `n`-cube grid: the voxels with every index in `span` for which `keep` holds.
    fn cube_mask(
        n: usize,
        span: std::ops::Range<usize>,
        keep: impl Fn(usize, usize, usize) -> bool,
    ) -> Vec<bool> {
        let mut mask = vec![false; n * n * n];
        for k in span.clone() {
            for j in span.clone() {
                for i in span.clone() {
                    mask[(k * n + j) * n + i] = keep(i, j, k);
                }
            }
        }
        mask
    }

    #[test]
    fn holes_inside_a_structure_are_filled_and_a_notch_open_to_the_outside_is_not() {
        let dims = [7, 7, 7];
        let index = |i: usize, j: usize, k: usize| (k * 7 + j) * 7 + i;
        // A hollow 5-voxel cube (its shell one voxel thick) away from the border.
        let mut mask = cube_mask(7, 1..6, |i, j, k| {
            !((2..5).contains(&i) && (2..5).contains(&j) && (2..5).contains(&k))
        });
        let filled = fill_holes(&mask, dims);
        assert_eq!(filled.iter().filter(|&&f| f).count(), 125);
        // Open the cavity to the outside through one face: it is a notch now, and stays empty.
        mask[index(3, 3, 5)] = false;
        let notch = fill_holes(&mask, dims);
        assert_eq!(notch, mask);
    }

    #[test]
    fn trilinear_compounding_reconstructs_the_sphere_too() {
        let grid = VoxelGrid::covering(
            Point3::new(-0.02, -0.02, -0.04),
            Point3::new(0.02, 0.02, 0.0),
            0.0005,
        );
        let mut r = Reconstruction::with_compounding(grid, 0.001, Compounding::Trilinear);
        let c = image();
        for s in 0..=64 {
            let pose = probe_at(-0.016 + f64::from(s) * 0.0005);
            r.insert(
                &c,
                &vec![90u8; c.width_px * c.height_px],
                |_, p| in_sphere(p),
                &pose,
            );
        }
        let cov = sphere_coverage(&r);
        assert!((cov.volume_ratio - 1.0).abs() < 0.03, "{cov:?}");
        assert!(cov.precision > 0.97, "{cov:?}");
        // Every imaged voxel holds the grey level the pixels had, whatever their weights.
        assert!(
            r.intensity()
                .iter()
                .flatten()
                .all(|g| (g - 90.0).abs() < 1e-3)
        );
        assert_eq!(
            "trilinear".parse::<Compounding>(),
            Ok(Compounding::Trilinear)
        );
        assert!("cubic".parse::<Compounding>().is_err());
    }

    #[test]
    fn the_surface_of_a_solid_cube_is_its_shell_and_clearing_forgets_the_frames() {
        let dims = [6, 6, 6];
        let index = |i: usize, j: usize, k: usize| (k * 6 + j) * 6 + i;
        // A solid 4-voxel cube away from the border: its 64 voxels, 8 of them inside.
        let mask = cube_mask(6, 1..5, |_, _, _| true);
        let shell = surface_voxels(&mask, dims);
        assert_eq!(shell.len(), 64 - 8);
        assert!(!shell.contains(&index(2, 2, 2)) && shell.contains(&index(1, 2, 2)));
        // At the border every voxel of the mask is on its surface.
        assert_eq!(surface_voxels(&[true; 8], [2, 2, 2]).len(), 8);

        let (mut r, c) = (thin_slab(), image());
        r.insert(
            &c,
            &vec![100; c.width_px * c.height_px],
            |_, _| true,
            &probe_at(0.0),
        );
        let i = (0..r.grid.len()).find(|&i| r.grey(i).is_some()).unwrap();
        assert_eq!(r.grey(i), Some(100.0));
        r.clear();
        assert!(r.imaged().iter().all(|i| !i) && r.frames == 0 && r.grey(i).is_none());
    }

    #[test]
    fn grid_indices_and_centres_agree() {
        let g = VoxelGrid::covering(
            Point3::new(-0.01, 0.0, 0.1),
            Point3::new(0.01, 0.005, 0.12),
            0.002,
        );
        assert_eq!(g.dims, [10, 3, 10]);
        for i in [0, 7, 123, g.len() - 1] {
            assert_eq!(g.index_of(&g.centre(i)), Some(i));
        }
        assert_eq!(g.index_of(&Point3::new(-0.0101, 0.001, 0.11)), None);
        assert_eq!(g.index_of(&Point3::new(0.0, 0.0061, 0.11)), None);
    }
}
