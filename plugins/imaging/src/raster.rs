//! Depth rasterisation of the scene the cameras see: the patient's breathing height maps drawn as
//! triangles (two per grid cell) into a z-buffer, and the bed as a box hit analytically per pixel. This
//! is what a GPU does, on the CPU: per frame it touches only the map blocks inside the camera's frustum,
//! where ray casting against Rapier's height fields cost about a microsecond a ray at grazing angles.

use nalgebra::{Isometry3, Point3, Vector3};
use sono_sim::patient::body::PatientBody;
use sono_sim::world::{BED_CENTRE_X_M, BED_HALF_EXTENTS_M};

use crate::camera::CameraConfig;

/// Cells per side of a culling block of a height map.
const BLOCK: usize = 16;
/// Vertices closer than this to the camera plane are not drawn (m); the cameras' minimum ranges are
/// larger.
const NEAR_CLIP_M: f64 = 0.01;

/// What a pixel sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Nothing,
    Skin,
    Bed,
    /// The arm, the sensor and holder, the probe.
    Robot,
}

/// A piece of robot geometry in the world: a capsule (segment and radius) or a box (pose, half extents).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Solid {
    Capsule {
        a: Point3<f64>,
        b: Point3<f64>,
        radius_m: f64,
    },
    Cuboid {
        world_from_box: Isometry3<f64>,
        half_m: Vector3<f64>,
    },
}

impl Solid {
    /// Distance from a world point to the solid's surface (negative inside).
    pub fn distance_m(&self, p: &Point3<f64>) -> f64 {
        match self {
            Solid::Capsule { a, b, radius_m } => {
                let ab = b - a;
                let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                (p - (a + ab * t)).norm() - radius_m
            }
            Solid::Cuboid {
                world_from_box,
                half_m,
            } => {
                let q = (world_from_box.inverse() * p).coords.abs() - half_m;
                q.sup(&Vector3::zeros()).norm() + q.max().min(0.0)
            }
        }
    }
}

/// Points farther than `margin_m` from every solid: the robot's own geometry removed from a cloud, as a
/// robot that knows its pose does (a self filter).
pub fn without_robot(
    points: Vec<Point3<f64>>,
    solids: &[Solid],
    margin_m: f64,
) -> Vec<Point3<f64>> {
    points
        .into_iter()
        .filter(|p| solids.iter().all(|s| s.distance_m(p) > margin_m))
        .collect()
}

/// Radii of the arm's link capsules, from link 0 (base) to the flange (m): a simple hull of the Panda.
pub const LINK_RADII_M: [f64; 8] = [0.07, 0.065, 0.065, 0.06, 0.06, 0.055, 0.05, 0.045];

/// The robot as the cameras see it: a capsule between consecutive link origins, one from the flange to
/// the probe's mount (sensor and holder), and the probe head as a box from the face up 90 mm.
pub fn robot_solids(world: &sono_sim::world::SimWorld) -> Vec<Solid> {
    let s = world.state();
    robot_solids_at(world, &s.q_rad, &s.world_from_probe)
}

/// [`robot_solids`] of `world`'s arm and probe at joint positions `q` (a recorded episode's, say).
pub fn robot_solids_at(
    world: &sono_sim::world::SimWorld,
    q: &sono_sim::robot::model::JointVector,
    world_from_probe: &Isometry3<f64>,
) -> Vec<Solid> {
    let base = world.world_from_base();
    let poses = world.model.link_poses(q);
    let mut out = Vec::new();
    for (i, pair) in poses.windows(2).enumerate() {
        let (a, b) = (base * pair[0], base * pair[1]);
        out.push(Solid::Capsule {
            a: a.translation.vector.into(),
            b: b.translation.vector.into(),
            radius_m: LINK_RADII_M[i.min(LINK_RADII_M.len() - 1)],
        });
    }
    let probe = *world_from_probe;
    let mount = base * poses[world.mount_frame().link] * world.mount_frame().link_from_frame;
    out.push(Solid::Capsule {
        a: poses.last().map_or(mount.translation.vector.into(), |p| {
            (base * p).translation.vector.into()
        }),
        b: mount.translation.vector.into(),
        radius_m: 0.03,
    });
    let (half_x, half_y) = match world.probe.face {
        sono_sim::probe::ProbeFace::Linear {
            aperture_m,
            elevation_m,
        } => (aperture_m / 2.0 + 0.003, elevation_m / 2.0 + 0.002),
        sono_sim::probe::ProbeFace::Curvilinear {
            radius_m,
            sector_deg,
            elevation_m,
        } => (
            radius_m * (sector_deg.to_radians() / 2.0).sin() + 0.003,
            elevation_m / 2.0 + 0.002,
        ),
    };
    let head_m = 0.09f64.min(world.probe.mount_to_face_m);
    out.push(Solid::Cuboid {
        world_from_box: probe * Isometry3::translation(0.0, 0.0, -head_m / 2.0),
        half_m: Vector3::new(half_x, half_y, head_m / 2.0),
    });
    out.push(Solid::Capsule {
        a: (probe * Point3::new(0.0, 0.0, -head_m)),
        b: mount.translation.vector.into(),
        radius_m: 0.018,
    });
    out
}

/// Distance along the unit ray `d` from `o` to a capsule, and the outward normal there.
fn hit_capsule(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    r: f64,
) -> Option<(f64, Vector3<f64>)> {
    let ba = b - a;
    let oa = o - a;
    let (baba, bard, baoa) = (ba.dot(&ba), ba.dot(d), ba.dot(&oa));
    let (rdoa, oaoa) = (d.dot(&oa), oa.dot(&oa));
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let h = qb * qb - qa * qc;
    if h >= 0.0 && qa > 1e-12 {
        let t = (-qb - h.sqrt()) / qa;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba && t > 0.0 {
            let p = oa + d * t;
            return Some((t, (p - ba * (y / baba)) / r));
        }
    }
    // The end spheres.
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for c in [a, b] {
        let oc = o - c;
        let (hb, hc) = (d.dot(&oc), oc.dot(&oc) - r * r);
        let disc = hb * hb - hc;
        if disc > 0.0 {
            let t = -hb - disc.sqrt();
            if t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, (oc + d * t) / r));
            }
        }
    }
    best
}

/// Entry distance along the unit ray `d` from `o` into an axis-aligned box `[lo, hi]`, and the normal.
fn hit_box(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    lo: &Vector3<f64>,
    hi: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    let (mut t_near, mut t_far, mut axis) = (0.0f64, f64::INFINITY, None);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (t0, t1) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        let (t0, t1) = (t0.min(t1), t0.max(t1));
        if t0 > t_near {
            t_near = t0;
            axis = Some(a);
        }
        t_far = t_far.min(t1);
    }
    let a = axis?;
    if t_near > t_far {
        return None;
    }
    let mut n = Vector3::zeros();
    n[a] = -d[a].signum();
    Some((t_near, n))
}

/// Per pixel: depth along the optical axis (m, infinite where nothing), outward world normal, surface.
#[derive(Clone, Debug)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    pub depth_m: Vec<f64>,
    pub normal: Vec<Vector3<f64>>,
    pub surface: Vec<Surface>,
}

/// A vertex in the camera: pixel coordinates and depth; `None` behind the near plane.
type Projected = Option<(f64, f64, f64)>;

struct Camera<'a> {
    config: &'a CameraConfig,
    camera_from_world: Isometry3<f64>,
    fx: f64,
    fy: f64,
    /// Half-width and half-height of the image at unit depth.
    tan_x: f64,
    tan_y: f64,
}

impl Camera<'_> {
    fn project(&self, p_world: &Point3<f64>) -> Projected {
        let p = self.camera_from_world * p_world;
        (p.z > NEAR_CLIP_M).then(|| {
            (
                self.fx * p.x / p.z + self.config.width_px as f64 / 2.0,
                self.fy * p.y / p.z + self.config.height_px as f64 / 2.0,
                p.z,
            )
        })
    }

    /// `None` when a world box lies wholly outside one plane of the frustum (near, far or a side);
    /// otherwise the nearest depth of its corners (at least the near clip).
    fn visible(&self, lo: &Point3<f64>, hi: &Point3<f64>) -> Option<f64> {
        let corners: [Point3<f64>; 8] = std::array::from_fn(|n| {
            let pick = |bit: usize, a: f64, b: f64| if n & bit == 0 { a } else { b };
            self.camera_from_world
                * Point3::new(
                    pick(1, lo.x, hi.x),
                    pick(2, lo.y, hi.y),
                    pick(4, lo.z, hi.z),
                )
        });
        let all = |f: &dyn Fn(&Point3<f64>) -> bool| corners.iter().all(f);
        let outside = all(&|p| p.z < NEAR_CLIP_M)
            || all(&|p| p.z > self.config.max_range_m)
            || all(&|p| p.x > self.tan_x * p.z)
            || all(&|p| p.x < -self.tan_x * p.z)
            || all(&|p| p.y > self.tan_y * p.z)
            || all(&|p| p.y < -self.tan_y * p.z);
        (!outside).then(|| {
            corners
                .iter()
                .map(|p| p.z)
                .fold(f64::INFINITY, f64::min)
                .max(NEAR_CLIP_M)
        })
    }
}

impl DepthImage {
    fn empty(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth_m: vec![f64::INFINITY; width * height],
            normal: vec![Vector3::z(); width * height],
            surface: vec![Surface::Nothing; width * height],
        }
    }

    /// Keeps the nearer of what the pixel holds and this.
    #[inline]
    fn put(&mut self, idx: usize, depth_m: f64, normal: Vector3<f64>, surface: Surface) {
        if depth_m < self.depth_m[idx] {
            self.depth_m[idx] = depth_m;
            self.normal[idx] = normal;
            self.surface[idx] = surface;
        }
    }

    /// Draws one triangle (world vertices and their projections) into the z-buffer.
    fn triangle(&mut self, world: [&Point3<f64>; 3], screen: [(f64, f64, f64); 3]) {
        let [(ua, va, za), (ub, vb, zb), (uc, vc, zc)] = screen;
        let area = (ub - ua) * (vc - va) - (vb - va) * (uc - ua);
        if area.abs() < 1e-12 {
            return;
        }
        // Pixel centres (index + 0.5) inside the bounding box.
        let first = |lo: f64| ceil_i64(lo - 0.5).max(0);
        let last = |hi: f64, n: usize| floor_i64(hi - 0.5).min(n as i64 - 1);
        let (u0, u1) = (first(min3(ua, ub, uc)), last(max3(ua, ub, uc), self.width));
        let (v0, v1) = (first(min3(va, vb, vc)), last(max3(va, vb, vc), self.height));
        if u0 > u1 || v0 > v1 {
            return;
        }
        // The face normal, computed when the triangle first wins a pixel.
        let mut normal = None;
        let inv = 1.0 / area;
        for v in v0 as usize..=v1 as usize {
            let pv = v as f64 + 0.5;
            for u in u0 as usize..=u1 as usize {
                let pu = u as f64 + 0.5;
                let wa = ((ub - pu) * (vc - pv) - (vb - pv) * (uc - pu)) * inv;
                let wb = ((uc - pu) * (va - pv) - (vc - pv) * (ua - pu)) * inv;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                // Perspective-correct depth: 1/z is linear in screen space.
                let z = 1.0 / (wa / za + wb / zb + wc / zc);
                let idx = v * self.width + u;
                if z < self.depth_m[idx] {
                    let n = *normal.get_or_insert_with(|| {
                        let n = (world[1] - world[0]).cross(&(world[2] - world[0]));
                        if n.z < 0.0 { -n } else { n }.normalize()
                    });
                    self.depth_m[idx] = z;
                    self.normal[idx] = n;
                    self.surface[idx] = Surface::Skin;
                }
            }
        }
    }
}

/// `x.ceil()` and `x.floor()` as integers without the library calls (generic x86-64 has no rounding
/// instruction); `as` saturates values far outside the image.
#[inline]
fn ceil_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) < x { t + 1 } else { t }
}

/// Smallest and largest of three finite numbers (plain comparisons: `f64::min` handles NaN and is slower).
#[inline]
fn min3(a: f64, b: f64, c: f64) -> f64 {
    let m = if a < b { a } else { b };
    if m < c { m } else { c }
}

#[inline]
fn max3(a: f64, b: f64, c: f64) -> f64 {
    let m = if a > b { a } else { b };
    if m > c { m } else { c }
}

#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t - 1 } else { t }
}

/// The scene from a camera at `world_from_camera`, with the body at time `time_s`.
pub fn rasterize(
    config: &CameraConfig,
    world_from_camera: &Isometry3<f64>,
    body: &PatientBody,
    time_s: f64,
) -> DepthImage {
    let (w, h) = (config.width_px, config.height_px);
    let (fx, fy) = config.focal_px();
    let cam = Camera {
        config,
        camera_from_world: world_from_camera.inverse(),
        fx,
        fy,
        tan_x: w as f64 / 2.0 / fx,
        tan_y: h as f64 / 2.0 / fy,
    };
    let mut image = DepthImage::empty(w, h);
    let offsets = body.offsets_at(time_s);
    let mut projected: Vec<Projected> = Vec::new();
    let mut points: Vec<Point3<f64>> = Vec::new();
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for (region, (offset, _)) in body.regions.iter().zip(offsets.0.iter()) {
        let map = &region.map;
        let vertex = |ix: usize, iy: usize| {
            Point3::new(
                map.origin_m[0] + ix as f64 * map.spacing_m + offset.x,
                map.origin_m[1] + iy as f64 * map.spacing_m + offset.y,
                map.heights_m[ix * map.ny + iy] + offset.z,
            )
        };
        for bx in (0..map.nx - 1).step_by(BLOCK) {
            for by in (0..map.ny - 1).step_by(BLOCK) {
                let (ex, ey) = ((bx + BLOCK).min(map.nx - 1), (by + BLOCK).min(map.ny - 1));
                let (mut zlo, mut zhi) = (f64::INFINITY, f64::NEG_INFINITY);
                for ix in bx..=ex {
                    for &hgt in &map.heights_m[ix * map.ny + by..=ix * map.ny + ey] {
                        zlo = zlo.min(hgt);
                        zhi = zhi.max(hgt);
                    }
                }
                let lo = vertex(bx, by);
                let hi = vertex(ex, ey);
                let Some(nearest_m) = cam.visible(
                    &Point3::new(lo.x, lo.y, zlo + offset.z),
                    &Point3::new(hi.x, hi.y, zhi + offset.z),
                ) else {
                    continue;
                };
                // Level of detail: every `step`-th grid line, as coarse as keeps a cell within about a
                // pixel at the block's nearest point (the chord error of a 2 cm cell on a 10 cm radius
                // body is 0.5 mm, where such cells are used a pixel spans several mm).
                let cell_px = cam.fx.max(cam.fy) * map.spacing_m / nearest_m;
                let mut step = 1;
                while step < BLOCK && cell_px * (2 * step) as f64 <= 1.0 {
                    step *= 2;
                }
                lines(bx, ex, step, &mut xs);
                lines(by, ey, step, &mut ys);
                let stride = ys.len();
                points.clear();
                projected.clear();
                for &ix in &xs {
                    for &iy in &ys {
                        let p = vertex(ix, iy);
                        projected.push(cam.project(&p));
                        points.push(p);
                    }
                }
                for i in 0..xs.len() - 1 {
                    for j in 0..ys.len() - 1 {
                        let k = [
                            i * stride + j,
                            (i + 1) * stride + j,
                            (i + 1) * stride + j + 1,
                            i * stride + j + 1,
                        ];
                        for tri in [[k[0], k[1], k[2]], [k[0], k[2], k[3]]] {
                            let (Some(a), Some(b), Some(c)) =
                                (projected[tri[0]], projected[tri[1]], projected[tri[2]])
                            else {
                                continue;
                            };
                            image.triangle(
                                [&points[tri[0]], &points[tri[1]], &points[tri[2]]],
                                [a, b, c],
                            );
                        }
                    }
                }
            }
        }
    }
    draw_bed(&mut image, config, world_from_camera);
    image
}

/// Grid lines `from, from + step, ...` up to and including `to`.
fn lines(from: usize, to: usize, step: usize, out: &mut Vec<usize>) {
    out.clear();
    out.extend((from..to).step_by(step));
    out.push(to);
}

/// The bed box by a slab test per pixel: nearest face, if nearer than the body.
fn draw_bed(image: &mut DepthImage, config: &CameraConfig, world_from_camera: &Isometry3<f64>) {
    let (hx, hy, hz) = BED_HALF_EXTENTS_M;
    let lo = Vector3::new(BED_CENTRE_X_M - hx, -hy, -2.0 * hz);
    let hi = Vector3::new(BED_CENTRE_X_M + hx, hy, 0.0);
    let origin = world_from_camera.translation.vector;
    let rays = config.rays();
    for v in 0..image.height {
        for u in 0..image.width {
            // From above the bed top, a ray meets the skin (z > 0) before any of the bed (z <= 0).
            if origin.z > 0.0 && image.surface[v * image.width + u] == Surface::Skin {
                continue;
            }
            // Unnormalised (unit depth along the optical axis): the ray parameter is the depth.
            let d = world_from_camera.rotation * rays.at_unit_depth(u as f64 + 0.5, v as f64 + 0.5);
            if let Some((z, n)) = hit_box(&origin, &d, &lo, &hi) {
                image.put(v * image.width + u, z, n, Surface::Bed);
            }
        }
    }
}

/// Draws the robot's solids, each over the pixels its bounding sphere covers.
pub fn draw_solids(
    image: &mut DepthImage,
    config: &CameraConfig,
    world_from_camera: &Isometry3<f64>,
    solids: &[Solid],
) {
    let camera_from_world = world_from_camera.inverse();
    let origin = world_from_camera.translation.vector;
    let rays = config.rays();
    let (fx, fy) = config.focal_px();
    for solid in solids {
        let (centre, radius) = match solid {
            Solid::Capsule { a, b, radius_m } => {
                (nalgebra::center(a, b), (b - a).norm() / 2.0 + radius_m)
            }
            Solid::Cuboid {
                world_from_box,
                half_m,
            } => (world_from_box.translation.vector.into(), half_m.norm()),
        };
        let c = camera_from_world * centre;
        if c.z + radius < NEAR_CLIP_M {
            continue;
        }
        // Pixel bounds of the sphere (the whole image when it reaches the camera plane).
        let centre_px = if c.z - radius > NEAR_CLIP_M {
            config.project(&c)
        } else {
            None
        };
        let (u0, u1, v0, v1) = if let Some([cu, cv]) = centre_px {
            let (ru, rv) = (fx * radius / (c.z - radius), fy * radius / (c.z - radius));
            (
                floor_i64(cu - ru).max(0),
                ceil_i64(cu + ru).min(image.width as i64 - 1),
                floor_i64(cv - rv).max(0),
                ceil_i64(cv + rv).min(image.height as i64 - 1),
            )
        } else {
            (0, image.width as i64 - 1, 0, image.height as i64 - 1)
        };
        // The ray origin and the box's inverse pose, once per solid.
        let box_frame = match solid {
            Solid::Cuboid { world_from_box, .. } => {
                let inv = world_from_box.inverse();
                Some((inv, (inv * Point3::from(origin)).coords))
            }
            Solid::Capsule { .. } => None,
        };
        for v in v0..=v1 {
            for u in u0..=u1 {
                let ray_cam = rays.at(u as f64 + 0.5, v as f64 + 0.5);
                let d = world_from_camera.rotation * ray_cam;
                let hit = match (solid, &box_frame) {
                    (Solid::Capsule { a, b, radius_m }, _) => {
                        hit_capsule(&origin, &d, &a.coords, &b.coords, *radius_m)
                    }
                    (
                        Solid::Cuboid {
                            world_from_box,
                            half_m,
                        },
                        Some((inv, o_box)),
                    ) => hit_box(o_box, &(inv.rotation * d), &-half_m, half_m)
                        .map(|(t, n)| (t, world_from_box.rotation * n)),
                    (Solid::Cuboid { .. }, None) => None,
                };
                if let Some((t, n)) = hit {
                    image.put(
                        v as usize * image.width + u as usize,
                        t * ray_cam.z,
                        n,
                        Surface::Robot,
                    );
                }
            }
        }
    }
}
