//! RGB-D cameras by depth rasterisation of the patient's breathing surfaces, the bed and the robot (arm,
//! sensor, holder and probe as capsules and a box) ([`raster`]): a
//! wrist camera on the probe holder (RealSense D405-like) and an overhead camera over the bed. Depth has
//! noise growing with range and invalid pixels (out of range, grazing surfaces, random dropouts); colour
//! is Lambert-shaded skin and bed.
//!
//! Camera frame: x right, y down, z forward (optical axis), as in OpenCV and ROS optical frames.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use sono_sim::patient::body::PatientBody;
use sono_sim::world::SimWorld;
use std::sync::Arc;

use crate::raster::{Solid, Surface, draw_solids, rasterize, robot_solids};
use crate::speckle::{mix, unit};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width_px: usize,
    pub height_px: usize,
    /// Horizontal and vertical fields of view (deg).
    pub fov_deg: [f64; 2],
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Depth noise: `std = a + b z^2` (m).
    pub noise_a_m: f64,
    pub noise_b_per_m: f64,
    /// Share of pixels randomly invalid.
    pub dropout: f64,
}

impl CameraConfig {
    /// D405-like wrist camera: 87 x 58 deg, 7-50 cm, sub-millimetre noise near.
    pub fn wrist() -> Self {
        Self {
            width_px: 96,
            height_px: 72,
            fov_deg: [87.0, 58.0],
            min_range_m: 0.07,
            max_range_m: 0.5,
            noise_a_m: 0.0002,
            noise_b_per_m: 0.004,
            dropout: 0.01,
        }
    }

    /// Overhead camera 1.2 m over the bed (D435-like noise).
    pub fn overhead() -> Self {
        Self {
            width_px: 160,
            height_px: 120,
            fov_deg: [69.0, 42.0],
            min_range_m: 0.3,
            max_range_m: 3.0,
            noise_a_m: 0.0005,
            noise_b_per_m: 0.002,
            dropout: 0.02,
        }
    }

    pub(crate) fn focal_px(&self) -> (f64, f64) {
        let f = |px: usize, fov: f64| px as f64 / 2.0 / (fov.to_radians() / 2.0).tan();
        (
            f(self.width_px, self.fov_deg[0]),
            f(self.height_px, self.fov_deg[1]),
        )
    }

    /// Unit ray direction of pixel (u, v) in the camera frame.
    pub fn pixel_ray(&self, u: f64, v: f64) -> Vector3<f64> {
        self.rays().at(u, v)
    }

    /// The pixel (u, v) a point in the camera frame projects to; `None` behind the camera.
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<[f64; 2]> {
        if !(p_camera.z > 0.0) {
            return None;
        }
        let (fx, fy) = self.focal_px();
        Some([
            fx * p_camera.x / p_camera.z + self.width_px as f64 / 2.0,
            fy * p_camera.y / p_camera.z + self.height_px as f64 / 2.0,
        ])
    }

    /// The ray directions of this camera, with the focal lengths computed once.
    pub fn rays(&self) -> PixelRays {
        let (fx, fy) = self.focal_px();
        PixelRays {
            fx,
            fy,
            cx: self.width_px as f64 / 2.0,
            cy: self.height_px as f64 / 2.0,
        }
    }
}

/// Pixel rays of a pinhole camera.
#[derive(Clone, Copy, Debug)]
pub struct PixelRays {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl PixelRays {
    /// Unit ray direction of pixel (u, v) in the camera frame.
    #[inline]
    pub fn at(&self, u: f64, v: f64) -> Vector3<f64> {
        self.at_unit_depth(u, v).normalize()
    }

    /// The ray of pixel (u, v) scaled to unit depth (z = 1).
    #[inline]
    pub fn at_unit_depth(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// Where the wrist camera sits on the probe holder: 60 mm beside the probe along its +elevation axis
/// (toward the head in the transverse carotid pose) and 90 mm up from the face, looking at the skin just
/// in front of the face (beyond the D405's 7 cm minimum).
pub fn probe_from_wrist_camera() -> Isometry3<f64> {
    let position = Vector3::new(0.0, 0.06, -0.09);
    let look_at = Vector3::new(0.0, 0.0, 0.01);
    let z = (look_at - position).normalize();
    let x = Vector3::x();
    let y = z.cross(&x).normalize();
    let x = y.cross(&z);
    let rot =
        nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(position),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// The overhead camera: 1.2 m over the bed at the body axis position `x_m`, looking straight down,
/// image x along the body axis.
pub fn world_from_overhead_camera(x_m: f64) -> Isometry3<f64> {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
        Vector3::x(),
        -Vector3::y(),
        -Vector3::z(),
    ]));
    Isometry3::from_parts(
        Translation3::new(x_m, 0.0, 1.2),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// One RGB-D frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdFrame {
    pub width: usize,
    pub height: usize,
    /// Depth along the optical axis (m); NaN where invalid.
    pub depth_m: Vec<f32>,
    /// RGB, row-major.
    pub rgb: Vec<u8>,
    /// What each pixel shows (ground truth, for segmentation labels and tests).
    pub surface: Vec<Surface>,
    pub world_from_camera: Isometry3<f64>,
    pub config: CameraConfig,
}

impl RgbdFrame {
    /// The world point pixel `(u, v)` sees (pixel units, 0 at the image's corner): along the pixel's ray
    /// at the median of the valid depths within `radius_px` pixels. `None` where none is valid.
    pub fn lift(&self, u: f64, v: f64, radius_px: usize) -> Option<Point3<f64>> {
        let (cu, cv) = (u.floor() as i64, v.floor() as i64);
        let r = radius_px as i64;
        let mut depths: Vec<f32> = Vec::new();
        for dv in -r..=r {
            for du in -r..=r {
                let (x, y) = (cu + du, cv + dv);
                if (0..self.width as i64).contains(&x) && (0..self.height as i64).contains(&y) {
                    let d = self.depth_m[y as usize * self.width + x as usize];
                    if d.is_finite() {
                        depths.push(d);
                    }
                }
            }
        }
        if depths.is_empty() {
            return None;
        }
        depths.sort_by(f32::total_cmp);
        let z = f64::from(depths[depths.len() / 2]);
        let p = self.config.rays().at_unit_depth(u, v) * z;
        Some(self.world_from_camera * Point3::from(p))
    }

    /// Valid pixels as points in the world frame.
    pub fn point_cloud_world(&self) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for v in 0..self.height {
            for u in 0..self.width {
                let d = self.depth_m[v * self.width + u];
                if d.is_finite() {
                    let ray = self.config.pixel_ray(u as f64 + 0.5, v as f64 + 0.5);
                    let p = ray * (f64::from(d) / ray.z);
                    out.push(self.world_from_camera * Point3::from(p));
                }
            }
        }
        out
    }
}

/// Areola and nipple radii (m).
pub const AREOLA_RADIUS_M: f64 = 0.018;
pub const NIPPLE_RADIUS_M: f64 = 0.005;
/// The navel's semi-axes along and across the body (m), and its rim's scale.
pub const NAVEL_SEMI_AXES_M: [f64; 2] = [0.008, 0.006];
const NAVEL_RIM: f64 = 1.5;
/// Half-width of the costal margins' shadow (m) and how far it runs from the midline (m).
const COSTAL_SHADOW_HALF_WIDTH_M: f64 = 0.012;
const COSTAL_SHADOW_REACH_M: f64 = 0.12;

/// What marks the skin's colour, so that an RGB keypoint model has something to find: the areolae and
/// nipples, the navel, and on lean subjects the faint shadow of the costal margins meeting at the
/// xiphoid (the infrasternal angle; fat hides it: full below BMI 20, none above 30). The marks sit at
/// the keypoints' top-view (x, y); breathing lifts the skin under them by millimetres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinMarks {
    nipples: [[f64; 2]; 2],
    navel: [f64; 2],
    xiphoid: [f64; 2],
    costal_shadow: f64,
    /// The top-view box outside which no mark tints the skin: `[x_min, x_max, y_min, y_max]`.
    bounds: [f64; 4],
}

impl SkinMarks {
    /// The marks of `world`'s subject; `None` where its keypoints miss the body (a malformed subject).
    pub fn of(world: &SimWorld) -> Option<Self> {
        use sono_sim::patient::landmarks::BodyKeypoints;
        let k = BodyKeypoints::of(&world.subject, &world.body)?;
        let xy = |i: usize| [k.points[i].position_m.x, k.points[i].position_m.y];
        let (nipples, navel, xiphoid) = (
            [xy(2), xy(3)],
            xy(BodyKeypoints::NAVEL),
            xy(BodyKeypoints::XIPHOID),
        );
        let costal_shadow = ((30.0 - world.subject.bmi) / 10.0).clamp(0.0, 1.0);
        let reach = NAVEL_SEMI_AXES_M[0] * NAVEL_RIM;
        let lowest_shadow_x = xiphoid[0]
            - crate::torso::COSTAL_SLOPE * COSTAL_SHADOW_REACH_M
            - COSTAL_SHADOW_HALF_WIDTH_M * (1.0 + crate::torso::COSTAL_SLOPE.powi(2)).sqrt();
        let bounds = [
            (navel[0] - reach).min(lowest_shadow_x),
            nipples[0][0].max(nipples[1][0]) + AREOLA_RADIUS_M,
            nipples[0][1].min(nipples[1][1]).min(-COSTAL_SHADOW_REACH_M) - AREOLA_RADIUS_M,
            nipples[0][1].max(nipples[1][1]).max(COSTAL_SHADOW_REACH_M) + AREOLA_RADIUS_M,
        ];
        Some(Self {
            nipples,
            navel,
            xiphoid,
            costal_shadow,
            bounds,
        })
    }

    /// The colour factors (R, G, B) at a top-view point; 1 is plain skin.
    pub fn tint(&self, x: f64, y: f64) -> [f64; 3] {
        let mut t = [1.0; 3];
        let [x0, x1, y0, y1] = self.bounds;
        if !(x0..=x1).contains(&x) || !(y0..=y1).contains(&y) {
            return t;
        }
        let mut times = |f: [f64; 3]| {
            for (a, b) in t.iter_mut().zip(f) {
                *a *= b;
            }
        };
        for [nx, ny] in self.nipples {
            let d = (x - nx).hypot(y - ny);
            if d < NIPPLE_RADIUS_M {
                times([0.55, 0.45, 0.45]);
            } else if d < AREOLA_RADIUS_M {
                times([0.80, 0.66, 0.62]);
            }
        }
        let [a, b] = NAVEL_SEMI_AXES_M;
        let e = ((x - self.navel[0]) / a).powi(2) + ((y - self.navel[1]) / b).powi(2);
        if e < 1.0 {
            times([0.45, 0.38, 0.38]);
        } else if e < NAVEL_RIM * NAVEL_RIM {
            times([0.85, 0.82, 0.82]);
        }
        if self.costal_shadow > 0.0 && y.abs() < COSTAL_SHADOW_REACH_M && x < self.xiphoid[0] {
            let margin_x = self.xiphoid[0] - crate::torso::COSTAL_SLOPE * y.abs();
            let d = (x - margin_x).abs() / (1.0 + crate::torso::COSTAL_SLOPE.powi(2)).sqrt();
            if d < COSTAL_SHADOW_HALF_WIDTH_M {
                let f = 1.0 - 0.1 * self.costal_shadow * (1.0 - d / COSTAL_SHADOW_HALF_WIDTH_M);
                times([f; 3]);
            }
        }
        t
    }
}

/// What a camera sees of the world at one instant, owned, so that a frame can be formed on another
/// thread while the world steps on: the patient's surfaces at `time_s` and the robot's solids.
#[derive(Clone, Debug)]
pub struct CameraScene {
    pub body: Arc<PatientBody>,
    pub time_s: f64,
    /// The world's step count, which drives the noise with the seed.
    pub step: u64,
    pub solids: Vec<Solid>,
    /// The skin's colour marks (none for a malformed subject).
    pub marks: Option<SkinMarks>,
}

impl CameraScene {
    /// `world` in its current state.
    pub fn of(world: &SimWorld) -> Self {
        let s = world.state();
        Self {
            body: Arc::clone(&world.body),
            time_s: s.time_s,
            step: s.step,
            solids: robot_solids(world),
            marks: SkinMarks::of(world),
        }
    }
}

/// Renders a camera at `world_from_camera` in the world's current state; `seed` and the frame index
/// drive the noise.
pub fn render_rgbd(
    config: &CameraConfig,
    world_from_camera: &Isometry3<f64>,
    world: &SimWorld,
    seed: u64,
) -> RgbdFrame {
    render_scene(config, world_from_camera, &CameraScene::of(world), seed)
}

/// Renders a camera at `world_from_camera` in `scene`; `seed` and the scene's step drive the noise.
pub fn render_scene(
    config: &CameraConfig,
    world_from_camera: &Isometry3<f64>,
    scene_at: &CameraScene,
    seed: u64,
) -> RgbdFrame {
    let (w, h) = (config.width_px, config.height_px);
    let mut depth_m = vec![f32::NAN; w * h];
    let mut rgb = vec![0u8; w * h * 3];
    let light = Vector3::new(0.3, 0.2, 1.0).normalize();
    let stream = mix(seed ^ scene_at.step);
    let mut scene = rasterize(config, world_from_camera, &scene_at.body, scene_at.time_s);
    draw_solids(&mut scene, config, world_from_camera, &scene_at.solids);
    let rays = config.rays();
    for v in 0..h {
        for u in 0..w {
            let idx = v * w + u;
            let z = scene.depth_m[idx];
            if scene.surface[idx] == Surface::Nothing || z > config.max_range_m {
                continue;
            }
            let ray = world_from_camera.rotation * rays.at(u as f64 + 0.5, v as f64 + 0.5);
            let normal = scene.normal[idx];
            let shade = 0.25 + 0.75 * normal.dot(&light).max(0.0);
            let base = match scene.surface[idx] {
                Surface::Bed => [150.0, 160.0, 175.0],
                Surface::Robot => [235.0, 235.0, 240.0],
                _ => [224.0, 172.0, 150.0],
            };
            let tint = match (&scene_at.marks, scene.surface[idx]) {
                (Some(m), Surface::Skin) => {
                    let p = world_from_camera
                        * Point3::from(rays.at_unit_depth(u as f64 + 0.5, v as f64 + 0.5) * z);
                    m.tint(p.x, p.y)
                }
                _ => [1.0; 3],
            };
            for ((c, b), t) in rgb[idx * 3..idx * 3 + 3].iter_mut().zip(base).zip(tint) {
                *c = (b * t * shade).min(255.0) as u8;
            }
            let grazing = normal.dot(&(-ray)) < 0.15;
            let r = mix(stream ^ (idx as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
            if z < config.min_range_m || grazing || unit(r) < config.dropout {
                continue;
            }
            // Unit normal noise as the Irwin-Hall sum of four uniforms (16 bits each of one hash):
            // Gaussian to the eye and in its variance, tails cut at 3.5 sigma, no transcendental calls.
            let bits = mix(r);
            let sum: f64 = (0..4)
                .map(|k| f64::from(((bits >> (16 * k)) & 0xffff) as u16) / 65536.0)
                .sum();
            let n = (sum - 2.0) * 3f64.sqrt();
            let std = config.noise_a_m + config.noise_b_per_m * z * z;
            depth_m[idx] = (z + std * n) as f32;
        }
    }
    RgbdFrame {
        width: w,
        height: h,
        depth_m,
        rgb,
        surface: scene.surface,
        world_from_camera: *world_from_camera,
        config: config.clone(),
    }
}
