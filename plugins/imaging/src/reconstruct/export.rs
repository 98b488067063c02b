//! What a reconstruction is written as: volumes as NRRD (3D Slicer opens them in place), orthogonal
//! slices and a shaded view of the surface as RGB pictures (the caller encodes them).
//!
//! NRRD's space is 3D Slicer's patient frame, right-anterior-superior, in millimetres. The world frame
//! has x toward the head, y toward the patient's right and z up from the bed (anterior for a supine
//! patient), so the volume's axes (world x, y, z, x fastest) run along S, R and A: see
//! [`ras_from_world`]. A sample is a voxel's centre, so the space origin is voxel (0, 0, 0)'s centre.

use std::io::Write;

use nalgebra::{Point3, Vector3};

use super::VoxelGrid;
use super::surface::SurfaceMesh;

/// A world point (m) in NRRD's right-anterior-superior space (mm).
pub fn ras_from_world(p: &Point3<f64>) -> [f64; 3] {
    [p.y * 1e3, p.z * 1e3, p.x * 1e3]
}

/// Writes one byte a voxel of `grid` (x fastest, then y, then z) as an attached, raw NRRD, with
/// `description` as its content line and `key: value` lines after it.
pub fn write_nrrd_u8(
    mut w: impl Write,
    grid: &VoxelGrid,
    data: &[u8],
    description: &str,
    fields: &[(&str, String)],
) -> std::io::Result<()> {
    if data.len() != grid.len() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{} values for a grid of {} voxels", data.len(), grid.len()),
        ));
    }
    let v = grid.voxel_m;
    let axis = |d: Vector3<f64>| {
        let [r, a, s] = ras_from_world(&Point3::from(d * v));
        format!("({r},{a},{s})")
    };
    let origin = ras_from_world(&(grid.origin_m + Vector3::repeat(0.5 * v)));
    let [nx, ny, nz] = grid.dims;
    write!(
        w,
        "NRRD0004\n# Complete NRRD file format specification at:\n\
         # http://teem.sourceforge.net/nrrd/format.html\n\
         content: {}\ntype: uint8\ndimension: 3\nspace: right-anterior-superior\n\
         sizes: {nx} {ny} {nz}\nspace directions: {} {} {}\nkinds: domain domain domain\n\
         endian: little\nencoding: raw\nspace origin: ({},{},{})\nspace units: \"mm\" \"mm\" \"mm\"\n",
        description.replace('\n', " "),
        axis(Vector3::x()),
        axis(Vector3::y()),
        axis(Vector3::z()),
        origin[0],
        origin[1],
        origin[2],
    )?;
    for (k, value) in fields {
        writeln!(w, "{k}:={}", value.replace('\n', " "))?;
    }
    writeln!(w)?;
    w.write_all(data)
}

/// Which plane a slice lies in, named by the world axis it is across.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SliceAxis {
    /// Transverse (world x fixed): y across, z up.
    X,
    /// Sagittal (world y fixed): x across, z up.
    Y,
    /// Coronal (world z fixed): x across, y up.
    Z,
}

/// An RGB picture, row-major, three bytes a pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

impl Rgb {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Self {
            width,
            height,
            pixels: fill.repeat(width * height),
        }
    }

    fn set(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let i = (y * self.width + x) * 3;
        self.pixels[i..i + 3].copy_from_slice(&c);
    }
}

/// Colour of the true structure's outline in [`slice_picture`].
pub const TRUTH_OUTLINE: [u8; 3] = [60, 230, 90];

/// Slice `index` across `axis` of the intensity volume (grey; dark blue where nothing was imaged),
/// with the structure in `tint` over it and the true structure's outline ([`TRUTH_OUTLINE`]), each
/// voxel `scale` pixels wide, the image's up the world's up (z, or y for a coronal slice).
#[allow(
    clippy::too_many_arguments,
    reason = "the volumes, the slice and how it is drawn"
)]
pub fn slice_picture(
    grid: &VoxelGrid,
    intensity: &[Option<f32>],
    structure: &[bool],
    truth: &[bool],
    axis: SliceAxis,
    index: usize,
    scale: usize,
    tint: [u8; 3],
) -> Rgb {
    let [nx, ny, nz] = grid.dims;
    let (w, h) = match axis {
        SliceAxis::X => (ny, nz),
        SliceAxis::Y => (nx, nz),
        SliceAxis::Z => (nx, ny),
    };
    let scale = scale.max(1);
    let mut out = Rgb::new(w * scale, h * scale, [0, 0, 0]);
    let voxel = |a: usize, b: usize| {
        let (i, j, k) = match axis {
            SliceAxis::X => (index.min(nx - 1), a, b),
            SliceAxis::Y => (a, index.min(ny - 1), b),
            SliceAxis::Z => (a, b, index.min(nz - 1)),
        };
        (k * ny + j) * nx + i
    };
    for b in 0..h {
        for a in 0..w {
            let v = voxel(a, b);
            // The truth's edge within the slice: a true voxel next to one that is not.
            let edge = truth[v]
                && [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .any(|(da, db)| {
                        let (a2, b2) = (a as i64 + da, b as i64 + db);
                        a2 < 0
                            || b2 < 0
                            || a2 >= w as i64
                            || b2 >= h as i64
                            || !truth[voxel(a2 as usize, b2 as usize)]
                    });
            let c = match intensity[v] {
                _ if edge => TRUTH_OUTLINE,
                None => [10, 14, 40],
                Some(g) => {
                    let g = g.clamp(0.0, 255.0);
                    if structure[v] {
                        // Half grey, half the tint: the image shows through.
                        [0, 1, 2].map(|c| ((g + f32::from(tint[c])) * 0.5) as u8)
                    } else {
                        [g as u8; 3]
                    }
                }
            };
            // Up is the world's up: the last row is the lowest.
            let row = h - 1 - b;
            for dy in 0..scale {
                for dx in 0..scale {
                    out.set(a * scale + dx, row * scale + dy, c);
                }
            }
        }
    }
    out
}

/// The surface seen from above (world -z), shaded by a light from the viewer and the head: an
/// orthographic view over the grid's x-y extent, head to the top of the picture, the patient's right
/// to its left (as a sonographer facing the patient sees it).
pub fn surface_picture(mesh: &SurfaceMesh, grid: &VoxelGrid, px_per_voxel: usize) -> Rgb {
    let [nx, ny, _] = grid.dims;
    let s = px_per_voxel.max(1);
    let (w, h) = (ny * s, nx * s);
    let mut out = Rgb::new(w, h, [24, 24, 28]);
    let mut depth = vec![f64::NEG_INFINITY; w * h];
    let px_m = grid.voxel_m / s as f64;
    // Picture coordinates: column from +y (patient's right) at the left, row from +x (head) at the top.
    let to_px = |p: &Point3<f64>| {
        let col = (grid.origin_m.y + ny as f64 * grid.voxel_m - p.y) / px_m;
        let row = (grid.origin_m.x + nx as f64 * grid.voxel_m - p.x) / px_m;
        (col, row, p.z)
    };
    let light = Vector3::new(0.35, 0.2, 1.0).normalize();
    for (t, n) in mesh.triangles.iter().zip(mesh.triangle_normals()) {
        if n.z <= 0.0 {
            continue;
        }
        let shade = (0.25 + 0.75 * n.dot(&light).max(0.0)).min(1.0);
        let colour = [
            (200.0 * shade) as u8,
            (110.0 * shade) as u8,
            (90.0 * shade) as u8,
        ];
        let [a, b, c] = t.map(|i| to_px(&mesh.vertices_m[i as usize]));
        let (x0, x1) = (a.0.min(b.0).min(c.0).floor(), a.0.max(b.0).max(c.0).ceil());
        let (y0, y1) = (a.1.min(b.1).min(c.1).floor(), a.1.max(b.1).max(c.1).ceil());
        let area = (b.0 - a.0) * (c.1 - a.1) - (c.0 - a.0) * (b.1 - a.1);
        if area.abs() < 1e-12 {
            continue;
        }
        for y in (y0.max(0.0) as usize)..(y1.min(h as f64) as usize) {
            for x in (x0.max(0.0) as usize)..(x1.min(w as f64) as usize) {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((b.0 - px) * (c.1 - py) - (c.0 - px) * (b.1 - py)) / area;
                let w1 = ((c.0 - px) * (a.1 - py) - (a.0 - px) * (c.1 - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.2 + w1 * b.2 + w2 * c.2;
                let d = &mut depth[y * w + x];
                if z > *d {
                    *d = z;
                    out.set(x, y, colour);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_nrrd_header_places_the_grid_in_the_patient_frame() {
        let grid = VoxelGrid::covering(
            Point3::new(0.1, -0.05, 0.02),
            Point3::new(0.11, -0.04, 0.026),
            0.002,
        );
        assert_eq!(grid.dims, [5, 5, 3]);
        let data: Vec<u8> = (0..grid.len() as u8).collect();
        let mut bytes = Vec::new();
        write_nrrd_u8(
            &mut bytes,
            &grid,
            &data,
            "test",
            &[("voxel_mm", "2".into())],
        )
        .unwrap();
        let split = bytes.windows(2).position(|w| w == b"\n\n").unwrap() + 2;
        let header = String::from_utf8(bytes[..split].to_vec()).unwrap();
        assert!(header.contains("sizes: 5 5 3\n"), "{header}");
        // World x (head) is superior, y (patient's right) right, z (up) anterior.
        assert!(
            header.contains("space directions: (0,0,2) (2,0,0) (0,2,0)\n"),
            "{header}"
        );
        // Voxel (0, 0, 0)'s centre, 1 mm inside the corner: world (0.101, -0.049, 0.021) m.
        let origin = ras_from_world(&(grid.origin_m + Vector3::repeat(0.001)));
        assert!((origin[2] - 101.0).abs() < 1e-9 && (origin[0] + 49.0).abs() < 1e-9);
        assert!(header.contains(&format!(
            "space origin: ({},{},{})\n",
            origin[0], origin[1], origin[2]
        )));
        assert!(header.contains("voxel_mm:=2\n"));
        assert_eq!(&bytes[split..], &data[..]);
        // The wrong number of values is refused.
        assert!(write_nrrd_u8(Vec::new(), &grid, &data[1..], "x", &[]).is_err());
    }
}
