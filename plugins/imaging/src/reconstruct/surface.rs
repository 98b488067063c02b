//! The reconstructed structure's surface: marching cubes (the `mcubes` crate) over the voxel mask,
//! its triangles' shared corners welded into one vertex each, then Taubin's smoothing (a shrink-free
//! pair of Laplacian steps, lambda then mu), as the abdominal paper smooths its mesh. The mesh is
//! closed (the mask is padded with empty voxels), so its volume is the enclosed one.

use std::collections::HashMap;
use std::io::Write;

use nalgebra::{Point3, Vector3};

use super::VoxelGrid;

/// A triangle mesh in the world frame (m), outward-facing (counter-clockwise seen from outside).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceMesh {
    pub vertices_m: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

/// Taubin's smoothing factors: the Laplacian step in, then a slightly larger one out (no shrinking).
pub const TAUBIN_LAMBDA: f64 = 0.5;
pub const TAUBIN_MU: f64 = -0.53;

/// Welded vertices closer than this are one (m): well under any voxel.
const WELD_M: f64 = 1e-7;

impl SurfaceMesh {
    /// The surface of `mask` (a voxel of `grid` in the structure or not) at the boundary between its
    /// voxel centres, smoothed by `smoothing_iterations` Taubin pairs.
    pub fn of_mask(grid: &VoxelGrid, mask: &[bool], smoothing_iterations: usize) -> Self {
        let [nx, ny, nz] = grid.dims;
        assert_eq!(mask.len(), nx * ny * nz, "the mask has the grid's voxels");
        if !mask.iter().any(|&m| m) {
            return Self::default();
        }
        // One empty voxel around the grid closes the surface where the structure meets the border.
        let (px, py, pz) = (nx + 2, ny + 2, nz + 2);
        let mut values = vec![0f32; px * py * pz];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    if mask[(k * ny + j) * nx + i] {
                        values[((k + 1) * py + (j + 1)) * px + (i + 1)] = 1.0;
                    }
                }
            }
        }
        let v = grid.voxel_m as f32;
        // The padded grid's first sample is the centre of voxel (-1, -1, -1).
        let origin = grid.origin_m - Vector3::repeat(0.5 * grid.voxel_m);
        let mc = mcubes::MarchingCubes::new(
            (px, py, pz),
            (v, v, v),
            (1.0, 1.0, 1.0),
            lin_alg::f32::Vec3::new_zero(),
            values,
            0.5,
        )
        .expect("the padded values fill the padded grid");
        let raw = mc.generate(mcubes::MeshSide::OutsideOnly);
        // Positions relative to the grid's origin (f32 keeps them to well under a micrometre).
        let mut welded: HashMap<[i64; 3], u32> = HashMap::new();
        let mut vertices_m = Vec::new();
        let mut corners = Vec::with_capacity(raw.indices.len());
        for &i in &raw.indices {
            let p = &raw.vertices[i].posit;
            let world = origin + Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            let key = [world.x, world.y, world.z].map(|c| (c / WELD_M).round() as i64);
            let id = *welded.entry(key).or_insert_with(|| {
                vertices_m.push(world);
                (vertices_m.len() - 1) as u32
            });
            corners.push(id);
        }
        let triangles: Vec<[u32; 3]> = corners
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        let mut mesh = Self {
            vertices_m,
            triangles,
        };
        // The crate's winding for its outside faces is the table's; make the mesh face outward.
        if mesh.signed_volume_m3() < 0.0 {
            for t in &mut mesh.triangles {
                t.swap(0, 1);
            }
        }
        mesh.smooth(smoothing_iterations);
        mesh
    }

    /// `iterations` Taubin pairs: each vertex moves toward its neighbours' mean by lambda, then away by
    /// mu.
    pub fn smooth(&mut self, iterations: usize) {
        if iterations == 0 || self.vertices_m.is_empty() {
            return;
        }
        let n = self.vertices_m.len();
        let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
        for t in &self.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                neighbours[a as usize].push(b);
                neighbours[b as usize].push(a);
            }
        }
        for list in &mut neighbours {
            list.sort_unstable();
            list.dedup();
        }
        let mut next = self.vertices_m.clone();
        for _ in 0..iterations {
            for factor in [TAUBIN_LAMBDA, TAUBIN_MU] {
                for (i, list) in neighbours.iter().enumerate() {
                    if list.is_empty() {
                        continue;
                    }
                    let mean = list.iter().fold(Vector3::zeros(), |s, &j| {
                        s + self.vertices_m[j as usize].coords
                    }) / list.len() as f64;
                    let p = self.vertices_m[i];
                    next[i] = p + (mean - p.coords) * factor;
                }
                std::mem::swap(&mut self.vertices_m, &mut next);
            }
        }
    }

    /// The enclosed volume with the triangles' orientation (positive when they face outward), m^3.
    pub fn signed_volume_m3(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices_m[i as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// The enclosed volume (m^3).
    pub fn volume_m3(&self) -> f64 {
        self.signed_volume_m3().abs()
    }

    /// Unit normal of each triangle (zero for a degenerate one).
    pub fn triangle_normals(&self) -> Vec<Vector3<f64>> {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices_m[i as usize]);
                (b - a)
                    .cross(&(c - a))
                    .try_normalize(0.0)
                    .unwrap_or_default()
            })
            .collect()
    }

    /// Binary little-endian PLY (vertices in millimetres, as 3D Slicer and MeshLab expect).
    pub fn write_ply(&self, mut w: impl Write) -> std::io::Result<()> {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment sonodojo reconstruction, world frame, mm\n\
             element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
             element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.vertices_m.len(),
            self.triangles.len()
        )?;
        let mut bytes = Vec::with_capacity(self.vertices_m.len() * 12 + self.triangles.len() * 13);
        for p in &self.vertices_m {
            for c in [p.x, p.y, p.z] {
                bytes.extend_from_slice(&((c * 1e3) as f32).to_le_bytes());
            }
        }
        for t in &self.triangles {
            bytes.push(3);
            for i in t {
                bytes.extend_from_slice(&(*i as i32).to_le_bytes());
            }
        }
        w.write_all(&bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_mask(grid: &VoxelGrid, centre: Point3<f64>, r_m: f64) -> Vec<bool> {
        (0..grid.len())
            .map(|i| (grid.centre(i) - centre).norm() < r_m)
            .collect()
    }

    #[test]
    fn a_voxel_sphere_gives_a_closed_outward_surface_of_its_volume() {
        let grid = VoxelGrid::covering(
            Point3::new(-0.03, -0.03, -0.03),
            Point3::new(0.03, 0.03, 0.03),
            0.002,
        );
        let r_m = 0.02;
        let mask = sphere_mask(&grid, Point3::origin(), r_m);
        let raw = SurfaceMesh::of_mask(&grid, &mask, 0);
        let true_m3 = 4.0 / 3.0 * std::f64::consts::PI * r_m.powi(3);
        // Closed: every edge is shared by exactly two triangles.
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &raw.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        assert!(
            edges.values().all(|&n| n == 2),
            "an open or non-manifold edge"
        );
        assert!(raw.signed_volume_m3() > 0.0, "faces point outward");
        // The marching-cubes surface of a voxelised sphere at 10 voxels a radius: within 5 %.
        assert!(
            (raw.volume_m3() / true_m3 - 1.0).abs() < 0.05,
            "{} vs {true_m3}",
            raw.volume_m3()
        );
        // Smoothing keeps the volume (Taubin does not shrink) and brings the vertices to the sphere.
        let smooth = SurfaceMesh::of_mask(&grid, &mask, 10);
        assert!((smooth.volume_m3() / true_m3 - 1.0).abs() < 0.05);
        let rms = |m: &SurfaceMesh| {
            (m.vertices_m
                .iter()
                .map(|p| (p.coords.norm() - r_m).powi(2))
                .sum::<f64>()
                / m.vertices_m.len() as f64)
                .sqrt()
        };
        assert!(
            rms(&smooth) < rms(&raw),
            "{} vs {}",
            rms(&smooth),
            rms(&raw)
        );
        // Outward normals point away from the centre.
        let normals = smooth.triangle_normals();
        let outward = smooth
            .triangles
            .iter()
            .zip(&normals)
            .filter(|(t, n)| smooth.vertices_m[t[0] as usize].coords.dot(n) > 0.0)
            .count();
        assert!(outward as f64 > 0.99 * smooth.triangles.len() as f64);
    }

    #[test]
    fn an_empty_mask_has_no_surface_and_a_ply_names_its_counts() {
        let grid = VoxelGrid::covering(Point3::origin(), Point3::new(0.01, 0.01, 0.01), 0.002);
        let empty = SurfaceMesh::of_mask(&grid, &vec![false; grid.len()], 3);
        assert!(empty.triangles.is_empty() && empty.vertices_m.is_empty());
        let mut mask = vec![false; grid.len()];
        mask[grid.index_of(&Point3::new(0.005, 0.005, 0.005)).unwrap()] = true;
        let one = SurfaceMesh::of_mask(&grid, &mask, 0);
        let mut bytes = Vec::new();
        one.write_ply(&mut bytes).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains(&format!("element vertex {}", one.vertices_m.len())));
        assert!(text.contains(&format!("element face {}", one.triangles.len())));
        let header = text.find("end_header\n").unwrap() + "end_header\n".len();
        assert_eq!(
            bytes.len() - header,
            one.vertices_m.len() * 12 + one.triangles.len() * 13
        );
    }
}
