//! The liver scan region and the planes' start points, planned from what the overhead camera sees (the
//! abdominal paper's planning; `interpretation.md`): the xiphoid and the navel (body landmarks, in the
//! world frame) and the body's point cloud.
//!
//! In the top view (world x along the body toward the head, y toward the patient's right):
//! - the **costal line** runs from the xiphoid to the point of the body contour (the right flank's
//!   edge in the point cloud) level with the navel;
//! - the **parallel line** is the costal line moved [`RegionConfig::parallel_offset_m`] (6 cm) toward the
//!   feet;
//! - the **medial line** is the body axis through the xiphoid, from the costal line down to the parallel
//!   line. `interpretation.md` reads the paper as "a vertical line through the xiphoid perpendicular to
//!   the costal line"; a line perpendicular to the costal line runs from the xiphoid toward the
//!   patient's *left* and would put the left abdomen into a region meant for the right lobe, so we take
//!   the paper's "vertical" (the body axis, as its figure draws it);
//! - the **region** is the quadrilateral of the three lines and the contour: xiphoid, the costal line's
//!   contour end, the parallel line's contour end, and where the parallel line meets the medial line.
//!
//! Start points (paper): planes 1, 2, 3 and 7 at the xiphoid, 5 and 6 at 1/5 of the costal line from the
//! xiphoid, 8 at 4/5. Plane 4 is not given; ours starts at 2/5, between the hepatic-vein planes (1/5) and
//! the hepatorenal plane (4/5), where the porta hepatis lies below the margin (as the planes' targets in
//! `sono_imaging::planes` place it). The intercostal search starts 8 cm from plane 7's start toward
//! the patient's right (the paper's -y in its robot frame). Each start is lifted to the skin by a plane
//! fitted to the point cloud around it, which also gives the skin normal the probe starts along.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;
use sono_imaging::camera::{CameraConfig, RgbdFrame, render_rgbd, world_from_overhead_camera};
use sono_imaging::raster::{robot_solids, without_robot};
use sono_policies::body::BodyDetector;
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::SkinPoint;
use sono_sim::subject::Subject;
use sono_sim::world::SimWorld;

/// Where the region's lines go.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionConfig {
    /// The parallel line's distance toward the feet from the costal line (m).
    pub parallel_offset_m: f64,
    /// Points this high above the bed top (world z = 0) or higher are the body (m).
    pub body_min_height_m: f64,
    /// Half-width of the band across the body, level with the navel, whose points give the contour (m).
    pub contour_band_m: f64,
    /// The intercostal search's start, from plane 7's toward the patient's right (m).
    pub intercostal_offset_m: f64,
    /// Radius of the point-cloud patch a start point's skin plane is fitted to (m).
    pub skin_patch_radius_m: f64,
}

impl Default for RegionConfig {
    fn default() -> Self {
        Self {
            parallel_offset_m: 0.06,
            body_min_height_m: 0.01,
            contour_band_m: 0.01,
            intercostal_offset_m: 0.08,
            skin_patch_radius_m: 0.02,
        }
    }
}

/// Fraction along the costal line (from the xiphoid) of each plane's start; planes 1, 2, 3 and 7 start
/// at the xiphoid (fraction 0).
pub const START_FRACTIONS: [(u8, f64); 8] = [
    (1, 0.0),
    (2, 0.0),
    (3, 0.0),
    (4, 0.4),
    (5, 0.2),
    (6, 0.2),
    (7, 0.0),
    (8, 0.8),
];

/// The two body landmarks the region is planned from, on the skin (world frame, m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BodyLandmarks {
    pub xiphoid_m: Point3<f64>,
    pub navel_m: Point3<f64>,
}

impl BodyLandmarks {
    /// The subject's true landmarks on the skin at end-exhale: the reference a detector is scored
    /// against (never an input of a run that claims to plan from what it senses).
    pub fn truth(subject: &Subject, body: &PatientBody) -> Option<Self> {
        let k = sono_sim::patient::landmarks::BodyKeypoints::of(subject, body)?;
        Some(Self {
            xiphoid_m: k.xiphoid().position_m,
            navel_m: k.navel().position_m,
        })
    }

    /// The xiphoid and the navel as the body-keypoint detector finds them on an overhead frame,
    /// lifted to 3-D with the depth around each pixel (as the paper does).
    pub fn detected(frame: &RgbdFrame, detector: &BodyDetector) -> Result<Self, RegionError> {
        use sono_sim::patient::landmarks::BodyKeypoints;
        let pixels = detector
            .detect(&frame.rgb, &frame.depth_m, frame.width, frame.height)
            .map_err(|e| RegionError::Detector(e.to_string()))?;
        let lift = |k: usize| {
            let [u, v] = pixels[k];
            frame
                .lift(u, v, LIFT_RADIUS_PX)
                .ok_or(RegionError::NoDepth {
                    keypoint: BodyKeypoints::NAMES[k],
                    u_px: u,
                    v_px: v,
                })
        };
        Ok(Self {
            xiphoid_m: lift(BodyKeypoints::XIPHOID)?,
            navel_m: lift(BodyKeypoints::NAVEL)?,
        })
    }
}

/// Pixels around a detected keypoint whose depths lift it to 3-D (their median).
pub const LIFT_RADIUS_PX: usize = 2;

/// A segment in the top view (world x, y; m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Segment {
    pub from: Point2<f64>,
    pub to: Point2<f64>,
}

impl Segment {
    /// The point at fraction `f` from `from` to `to`.
    pub fn at(&self, f: f64) -> Point2<f64> {
        self.from + (self.to - self.from) * f
    }

    pub fn length_m(&self) -> f64 {
        (self.to - self.from).norm()
    }
}

/// Where a plane's search starts: its top-view point and the skin there (position and outward normal,
/// from the point cloud).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartPoint {
    /// 1 to 8 for the standard planes, [`INTERCOSTAL`] for the intercostal search.
    pub plane: u8,
    pub top_m: Point2<f64>,
    pub skin: SkinPoint,
}

impl StartPoint {
    /// Top-view distance from this start to its plane's target site (`targets`: plane number and world
    /// position), where `targets` has one.
    pub fn target_distance_m(&self, targets: &[(u8, Point3<f64>)]) -> Option<f64> {
        let (_, t) = targets.iter().find(|(plane, _)| *plane == self.plane)?;
        Some((self.top_m - Point2::new(t.x, t.y)).norm())
    }
}

/// Each standard plane's target site on the skin (`sono_imaging::planes`, placed on the subject's true
/// anatomy): what [`StartPoint::target_distance_m`] measures a start against, for reports.
pub fn plane_targets(subject: &Subject, body: &PatientBody) -> Vec<(u8, Point3<f64>)> {
    sono_imaging::planes::LiverPlanes::new(
        subject,
        body,
        &sono_imaging::torso::TorsoAnatomy::new(subject),
    )
    .targets
    .iter()
    .map(|t| (t.plane, t.skin.position_m))
    .collect()
}

/// How the protocol holds the array at a plane's start: the clinical convention of each view (the
/// paper's Table 1 names the views; their array directions are the usual ones, the same as the planes'
/// targets in `sono_imaging::planes` use), never a subject's anatomy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArrayDirection {
    /// Along the body axis, toward the head (planes 1, 2 and 8).
    Sagittal,
    /// Across the body, toward the patient's right (plane 3).
    Transverse,
    /// Along the costal line, away from the xiphoid (planes 4-7 and the intercostal search: the
    /// subcostal views lie along the margin, and the ribs run with it).
    AlongCostalLine,
}

/// Each plane's (1-8) search start from its start point, toward the head and toward the patient's
/// right (m, top view): the mean offset of the planes' target sites from the paper's start points over
/// train subjects 0-39 (planned as for [`START_TILT_DEG`], by the same example), rounded to 5 mm. The means: 1: -31, -22;
/// 2: -52, 20; 3: -48, -2; 4: 5, -2; 5 and 6: -4, -2; 7: -39, -2 (from the intercostal start); 8: 4, 0.
/// Planes 1-3 lie subxiphoid (below the xiphoid the paper starts them at: the bone hides what is
/// under it) and plane 7 in the first intercostal space below the intercostal start; the others start
/// where the paper says.
pub const START_SHIFT_M: [[f64; 2]; 8] = [
    [-0.03, -0.02],
    [-0.05, 0.02],
    [-0.05, 0.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [-0.04, 0.0],
    [0.0, 0.0],
];

/// Each plane's (1-8) beam at its search's start, turned from the skin's inward normal toward the head
/// and toward the patient's right (deg): the mean of the planes' targets seen from their search starts
/// ([`START_SHIFT_M`]) over train subjects 0-39 (planned from the overhead camera with the shipped body
/// detector), rounded to 5 deg, measured by `cargo run --release -p sono_scan --example start_errors`.
/// A sonographer starts each view at its usual angle and corrects from the image; so does the policy.
/// The means, in that order (cranial, rightward): 1: 18, -2; 2: 37, 4; 3: 21, 0; 4: 19, 15; 5: 27, 1;
/// 6: 35, 26; 7: -2, 1; 8: 21, 28 (the subxiphoid and subcostal views look up under the ribs; the right
/// lobe's dome and the kidney lie lateral).
pub const START_TILT_DEG: [[f64; 2]; 8] = [
    [20.0, 0.0],
    [35.0, 5.0],
    [20.0, 0.0],
    [20.0, 15.0],
    [25.0, 0.0],
    [35.0, 25.0],
    [0.0, 0.0],
    [20.0, 30.0],
];

/// The array direction at the start of `plane` (1-8, or [`INTERCOSTAL`]).
pub fn array_direction(plane: u8) -> ArrayDirection {
    match plane {
        1 | 2 | 8 => ArrayDirection::Sagittal,
        3 => ArrayDirection::Transverse,
        _ => ArrayDirection::AlongCostalLine,
    }
}

/// [`StartPoint::plane`] of the intercostal search.
pub const INTERCOSTAL: u8 = 0;

/// The planned region.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanRegion {
    pub landmarks: BodyLandmarks,
    pub costal: Segment,
    pub parallel: Segment,
    pub medial: Segment,
    /// The region's corners: xiphoid, the costal line's contour end, the parallel line's contour end, the
    /// parallel line's medial end.
    pub corners: [Point2<f64>; 4],
    /// The corners' loop on the skin (world, m; [`OUTLINE_STEP_M`] apart), for drawing the region on
    /// the body.
    pub outline_m: Vec<Point3<f64>>,
    /// Planes 1 to 8 in order, then the intercostal search; a start the cloud has no skin for is left
    /// out, and its reason kept in [`Self::missing`].
    pub starts: Vec<StartPoint>,
    /// Where each plane's search begins (planes 1-8 in order): its start point moved by
    /// [`START_SHIFT_M`], and lifted onto the skin there. Plane 7's begins from the intercostal
    /// search's start ([`INTERCOSTAL`]): the paper starts plane 7 at the xiphoid, but its view
    /// (between the ribs, 8 cm right of the midline) lies 8-9 cm from there.
    pub search_starts: Vec<StartPoint>,
    /// Why a start is missing (a hole in the cloud where it lies): one plane's start lost costs that
    /// plane, not the whole scan.
    pub missing: Vec<RegionError>,
}

impl ScanRegion {
    /// The start of `plane` (1-8, or [`INTERCOSTAL`]).
    pub fn start(&self, plane: u8) -> Option<&StartPoint> {
        self.starts.iter().find(|s| s.plane == plane)
    }

    /// The horizontal direction (world, unit) the protocol holds the probe's array along at the start of
    /// `plane`'s search ([`array_direction`]), from the plan: the body axis, across it, or the costal
    /// line's direction.
    pub fn array_axis(&self, plane: u8) -> Vector3<f64> {
        match array_direction(plane) {
            ArrayDirection::Sagittal => Vector3::x(),
            ArrayDirection::Transverse => Vector3::y(),
            ArrayDirection::AlongCostalLine => {
                let d = (self.costal.to - self.costal.from).normalize();
                Vector3::new(d.x, d.y, 0.0)
            }
        }
    }

    /// Where the search of `plane` (1-8) begins ([`Self::search_starts`]).
    pub fn search_start(&self, plane: u8) -> Option<&StartPoint> {
        self.search_starts.iter().find(|s| s.plane == plane)
    }

    /// The probe's pose at the start of `plane`'s search: on the start's skin, the beam along its
    /// inward normal turned by the plane's [`START_TILT_DEG`], the array along [`Self::array_axis`] as
    /// far as the beam allows.
    pub fn start_pose(&self, plane: u8) -> Option<Isometry3<f64>> {
        let s = self.search_start(plane)?;
        let inward = -s.skin.normal.normalize();
        let head = (Vector3::x() - inward * inward.x).normalize();
        let right = head.cross(&inward);
        let [cranial, rightward] = START_TILT_DEG
            .get(usize::from(plane).wrapping_sub(1))
            .copied()
            .unwrap_or([0.0; 2])
            .map(f64::to_radians);
        let beam = (inward + head * cranial.tan() + right * rightward.tan()).normalize();
        let mut array = self.array_axis(plane);
        array -= beam * beam.dot(&array);
        let array = array.normalize();
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            array,
            beam.cross(&array),
            beam,
        ]));
        Some(Isometry3::from_parts(
            s.skin.position_m.coords.into(),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }

    /// The turn (probe frame, about the face's centre) from a probe on `plane`'s start along the skin
    /// normal with the array along [`Self::array_axis`] (as the contact routine places it) to
    /// [`Self::start_pose`].
    pub fn start_tilt(&self, plane: u8) -> Option<UnitQuaternion<f64>> {
        let s = self.search_start(plane)?;
        let upright = s.skin.probe_orientation(&self.array_axis(plane));
        Some(upright.inverse() * self.start_pose(plane)?.rotation)
    }

    /// Whether a top-view point lies in the region (the quadrilateral, edges included).
    pub fn contains(&self, p: &Point2<f64>) -> bool {
        let c = &self.corners;
        let side = |a: &Point2<f64>, b: &Point2<f64>| {
            let (e, q) = (b - a, p - a);
            e.x * q.y - e.y * q.x
        };
        let s: Vec<f64> = (0..4).map(|i| side(&c[i], &c[(i + 1) % 4])).collect();
        s.iter().all(|v| *v >= -1e-12) || s.iter().all(|v| *v <= 1e-12)
    }
}

/// Why a region cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegionError {
    #[error("the subject's xiphoid or navel is not on its body surfaces")]
    NoTruth,
    #[error("the body-keypoint detector: {0}")]
    Detector(String),
    #[error(
        "no valid depth within {LIFT_RADIUS_PX} px of the detected {keypoint} at pixel ({u_px:.1}, {v_px:.1})"
    )]
    NoDepth {
        keypoint: &'static str,
        u_px: f64,
        v_px: f64,
    },
    #[error(
        "no body points level with the navel (x = {x_m:.3} m): the point cloud misses the abdomen"
    )]
    NoContour { x_m: f64 },
    #[error(
        "the body contour level with the navel ({contour_y_m:.3} m) is not to the patient's right of the xiphoid ({xiphoid_y_m:.3} m)"
    )]
    ContourNotRight { contour_y_m: f64, xiphoid_y_m: f64 },
    #[error(
        "the navel ({navel_x_m:.3} m) is not below the xiphoid ({xiphoid_x_m:.3} m) along the body axis"
    )]
    LandmarksOutOfOrder { navel_x_m: f64, xiphoid_x_m: f64 },
    #[error(
        "only {points} body points within {radius_m} m of plane {plane}'s start ({x_m:.3}, {y_m:.3}): too few to find the skin"
    )]
    NoSkin {
        plane: u8,
        x_m: f64,
        y_m: f64,
        points: usize,
        radius_m: f64,
    },
}

/// Spacing of the region's outline on the skin (m).
pub const OUTLINE_STEP_M: f64 = 0.01;

/// Fewest points a skin patch is fitted to.
const MIN_PATCH_POINTS: usize = 8;

/// Plans the region from the landmarks and the body's point cloud (world frame; points of the bed and
/// below [`RegionConfig::body_min_height_m`] are ignored).
pub fn plan_region(
    landmarks: &BodyLandmarks,
    cloud_world: &[Point3<f64>],
    config: &RegionConfig,
) -> Result<ScanRegion, RegionError> {
    let top = |p: &Point3<f64>| Point2::new(p.x, p.y);
    let (xiphoid, navel) = (top(&landmarks.xiphoid_m), top(&landmarks.navel_m));
    if !(navel.x < xiphoid.x) {
        return Err(RegionError::LandmarksOutOfOrder {
            navel_x_m: navel.x,
            xiphoid_x_m: xiphoid.x,
        });
    }
    let body: Vec<&Point3<f64>> = cloud_world
        .iter()
        .filter(|p| p.z >= config.body_min_height_m)
        .collect();
    let contour_y = body
        .iter()
        .filter(|p| (p.x - navel.x).abs() <= config.contour_band_m)
        .map(|p| p.y)
        .reduce(f64::max)
        .ok_or(RegionError::NoContour { x_m: navel.x })?;
    if !(contour_y > xiphoid.y) {
        return Err(RegionError::ContourNotRight {
            contour_y_m: contour_y,
            xiphoid_y_m: xiphoid.y,
        });
    }
    let contour = Point2::new(navel.x, contour_y);
    let costal = Segment {
        from: xiphoid,
        to: contour,
    };
    let down = Vector2::new(-config.parallel_offset_m, 0.0);
    let parallel = Segment {
        from: xiphoid + down,
        to: contour + down,
    };
    let medial = Segment {
        from: xiphoid,
        to: xiphoid + down,
    };
    let intercostal = costal.at(0.0) + Vector2::new(0.0, config.intercostal_offset_m);
    let (mut starts, mut missing) = (Vec::new(), Vec::new());
    for (plane, top) in START_FRACTIONS
        .iter()
        .map(|&(plane, f)| (plane, costal.at(f)))
        .chain([(INTERCOSTAL, intercostal)])
    {
        match start_point(plane, top, &body, config) {
            Ok(s) => starts.push(s),
            Err(e) => missing.push(e),
        }
    }
    if starts.is_empty() {
        // Nothing to scan from: the first reason says why.
        return Err(missing.swap_remove(0));
    }
    let mut search_starts = Vec::new();
    for (plane, f) in START_FRACTIONS {
        let from = if plane == 7 {
            intercostal
        } else {
            costal.at(f)
        };
        let [headward, rightward] = START_SHIFT_M[usize::from(plane - 1)];
        match start_point(
            plane,
            from + Vector2::new(headward, rightward),
            &body,
            config,
        ) {
            Ok(s) => search_starts.push(s),
            // An unshifted start that is missing is already said once.
            Err(e) if missing.contains(&e) => {}
            Err(e) => missing.push(e),
        }
    }
    let corners = [xiphoid, contour, contour + down, xiphoid + down];
    Ok(ScanRegion {
        landmarks: *landmarks,
        costal,
        parallel,
        medial,
        corners,
        outline_m: outline_on_skin(&corners, &body, config),
        starts,
        search_starts,
        missing,
    })
}

/// The overhead camera as planning uses it (and the body-keypoint detector sees the patient through).
pub fn planning_camera() -> Isometry3<f64> {
    world_from_overhead_camera(OVERHEAD_CAMERA_X_M)
}

/// Where along the bed the overhead camera hangs (m): over the upper abdomen of a patient of average
/// height (xiphoid about 0.32 m and navel about 0.15 m from the shoulders' line); it sees the whole
/// torso of every subject generated, and it is fixed, since a run knows nothing of the patient yet.
pub const OVERHEAD_CAMERA_X_M: f64 = 0.24;

/// Distance of the arm's solids within which cloud points are the arm's own (m), as for the breathing map.
pub const ROBOT_MARGIN_M: f64 = 0.02;

/// Where a plan's two landmarks come from.
#[derive(Clone, Copy, Debug)]
pub enum LandmarkSource<'a> {
    /// The subject's true ones (for checks of the planning alone).
    Truth,
    /// The body-keypoint detector on the overhead frame, lifted to 3-D with its depth: what a run does.
    Detected(&'a BodyDetector),
}

/// The world a subject's region is planned in: the arm at home with the curvilinear probe, the
/// subject on the bed.
pub fn planning_world(subject: Subject, seed: u64) -> anyhow::Result<SimWorld> {
    let robot = sono_sim::robot::config::RobotConfig::load(&sono_sim::assets::robot())?;
    let probe = sono_sim::probe::ProbeSpec::load(&sono_sim::assets::probe(
        sono_imaging::views::CURVILINEAR_PROBE,
    ))?;
    Ok(SimWorld::new(
        &robot,
        probe,
        subject,
        Default::default(),
        seed,
    )?)
}

/// Plans the region as a run does: the overhead camera's frame of `world` as it is now ([`planning_camera`],
/// noise from `seed`), the landmarks from `source`, the arm's own points removed (it knows its pose).
/// Returns the frame too, for showing the plan on it.
pub fn plan_from_overhead(
    world: &SimWorld,
    source: LandmarkSource,
    seed: u64,
    config: &RegionConfig,
) -> Result<(ScanRegion, RgbdFrame), RegionError> {
    let frame = render_rgbd(&CameraConfig::overhead(), &planning_camera(), world, seed);
    let landmarks = match source {
        LandmarkSource::Truth => {
            BodyLandmarks::truth(&world.subject, &world.body).ok_or(RegionError::NoTruth)?
        }
        LandmarkSource::Detected(detector) => BodyLandmarks::detected(&frame, detector)?,
    };
    let cloud = without_robot(
        frame.point_cloud_world(),
        &robot_solids(world),
        ROBOT_MARGIN_M,
    );
    Ok((plan_region(&landmarks, &cloud, config)?, frame))
}

impl ScanRegion {
    /// The plan as JSON (metres, world frame), with each plane start's distance from that plane's
    /// target site on the skin (`targets`: plane number and world position), where one is given.
    pub fn report(&self, targets: &[(u8, Point3<f64>)]) -> serde_json::Value {
        let xy = |p: &Point2<f64>| [p.x, p.y];
        let seg = |s: &Segment| serde_json::json!({ "from_m": xy(&s.from), "to_m": xy(&s.to) });
        let starts: Vec<serde_json::Value> = self
            .starts
            .iter()
            .map(|s| {
                let what = if s.plane == INTERCOSTAL {
                    "intercostal search"
                } else {
                    "standard plane"
                };
                serde_json::json!({
                    "plane": s.plane,
                    "what": what,
                    "top_m": xy(&s.top_m),
                    "skin_m": [s.skin.position_m.x, s.skin.position_m.y, s.skin.position_m.z],
                    "normal": [s.skin.normal.x, s.skin.normal.y, s.skin.normal.z],
                    "target_distance_m": s.target_distance_m(targets),
                })
            })
            .collect();
        let l = &self.landmarks;
        serde_json::json!({
            "landmarks": {
                "xiphoid_m": [l.xiphoid_m.x, l.xiphoid_m.y, l.xiphoid_m.z],
                "navel_m": [l.navel_m.x, l.navel_m.y, l.navel_m.z],
            },
            "costal": seg(&self.costal),
            "parallel": seg(&self.parallel),
            "medial": seg(&self.medial),
            "corners_m": self.corners.iter().map(xy).collect::<Vec<_>>(),
            "starts": starts,
            "missing_starts": self.missing.iter().map(ToString::to_string).collect::<Vec<_>>(),
        })
    }
}

/// The skin at a top-view point: a plane `z = a + b x + c y` fitted to the body points around it.
fn start_point(
    plane: u8,
    top_m: Point2<f64>,
    body: &[&Point3<f64>],
    config: &RegionConfig,
) -> Result<StartPoint, RegionError> {
    let skin = fit_skin(&top_m, body, config).map_err(|points| RegionError::NoSkin {
        plane,
        x_m: top_m.x,
        y_m: top_m.y,
        points,
        radius_m: config.skin_patch_radius_m,
    })?;
    Ok(StartPoint { plane, top_m, skin })
}

/// The skin under the top-view point `top_m`: a plane fitted to the body's points within
/// [`RegionConfig::skin_patch_radius_m`], or how few points there were.
fn fit_skin(
    top_m: &Point2<f64>,
    body: &[&Point3<f64>],
    config: &RegionConfig,
) -> Result<SkinPoint, usize> {
    let r2 = config.skin_patch_radius_m.powi(2);
    let patch: Vec<&Point3<f64>> = body
        .iter()
        .copied()
        .filter(|p| (p.x - top_m.x).powi(2) + (p.y - top_m.y).powi(2) <= r2)
        .collect();
    if patch.len() < MIN_PATCH_POINTS {
        return Err(patch.len());
    }
    // Least squares in coordinates about the start point (well conditioned).
    let mut ata = Matrix3::zeros();
    let mut atz = Vector3::zeros();
    for p in &patch {
        let row = Vector3::new(1.0, p.x - top_m.x, p.y - top_m.y);
        ata += row * row.transpose();
        atz += row * p.z;
    }
    let coef = ata.lu().solve(&atz).ok_or(patch.len())?;
    Ok(SkinPoint {
        position_m: Point3::new(top_m.x, top_m.y, coef.x),
        normal: Vector3::new(-coef.y, -coef.z, 1.0).normalize(),
    })
}

/// The region's outline on the skin: its four edges sampled every [`OUTLINE_STEP_M`] and lifted onto
/// the skin fitted there (a point with no skin under it is left out).
fn outline_on_skin(
    corners: &[Point2<f64>; 4],
    body: &[&Point3<f64>],
    config: &RegionConfig,
) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for (i, from) in corners.iter().enumerate() {
        let edge = Segment {
            from: *from,
            to: corners[(i + 1) % 4],
        };
        // Less a hair: an edge of a whole number of steps is not given one more.
        let parts = (edge.length_m() / OUTLINE_STEP_M - 1e-9).ceil().max(1.0) as usize;
        out.extend(
            (0..parts)
                .filter_map(|k| fit_skin(&edge.at(k as f64 / parts as f64), body, config).ok())
                .map(|skin| skin.position_m),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use sono_sim::patient::landmarks::skin_point;

    /// A flat body top 0.2 m over the bed, x in [0, 0.5], y in [-0.15, 0.15], on a 5 mm grid.
    fn box_cloud() -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for i in 0..=100 {
            for j in 0..=60 {
                out.push(Point3::new(i as f64 * 0.005, -0.15 + j as f64 * 0.005, 0.2));
            }
        }
        // The bed around it.
        out.push(Point3::new(0.2, 0.3, 0.0));
        out
    }

    /// The box's landmarks: the xiphoid at x = 0.4 m, the navel at 0.2 m, on the midline.
    fn box_landmarks() -> BodyLandmarks {
        BodyLandmarks {
            xiphoid_m: Point3::new(0.4, 0.0, 0.2),
            navel_m: Point3::new(0.2, 0.0, 0.2),
        }
    }

    fn close(a: &Point2<f64>, b: [f64; 2]) -> bool {
        (a.x - b[0]).abs() < 1e-9 && (a.y - b[1]).abs() < 1e-9
    }

    #[test]
    fn a_box_gives_the_hand_computed_lines_and_starts() {
        let landmarks = box_landmarks();
        let r = plan_region(&landmarks, &box_cloud(), &RegionConfig::default()).unwrap();
        // Contour level with the navel: the box's right edge, y = 0.15 (the bed point is lower).
        assert!(close(&r.costal.from, [0.4, 0.0]) && close(&r.costal.to, [0.2, 0.15]));
        assert!((r.costal.length_m() - 0.25).abs() < 1e-12);
        assert!(close(&r.parallel.from, [0.34, 0.0]) && close(&r.parallel.to, [0.14, 0.15]));
        assert!(close(&r.medial.from, [0.4, 0.0]) && close(&r.medial.to, [0.34, 0.0]));
        // Starts along the costal line X + f (C - X), C - X = (-0.2, 0.15).
        let expect = [
            (1, [0.4, 0.0]),
            (2, [0.4, 0.0]),
            (3, [0.4, 0.0]),
            (4, [0.32, 0.06]),
            (5, [0.36, 0.03]),
            (6, [0.36, 0.03]),
            (7, [0.4, 0.0]),
            (8, [0.24, 0.12]),
            (INTERCOSTAL, [0.4, 0.08]),
        ];
        assert_eq!(r.starts.len(), expect.len());
        for (plane, xy) in expect {
            let s = r.start(plane).unwrap();
            assert!(close(&s.top_m, xy), "plane {plane}: {:?}", s.top_m);
            assert!((s.skin.position_m.z - 0.2).abs() < 1e-9);
            assert!((s.skin.normal - Vector3::z()).norm() < 1e-9);
        }
        assert!(r.contains(&Point2::new(0.3, 0.05)));
        assert!(!r.contains(&Point2::new(0.3, -0.01)), "left of the midline");
        assert!(
            !r.contains(&Point2::new(0.39, 0.1)),
            "above the costal line"
        );
    }

    #[test]
    fn each_plane_starts_with_its_array_direction_and_tilt() {
        let r = plan_region(&box_landmarks(), &box_cloud(), &RegionConfig::default()).unwrap();
        // The box's costal line runs (-0.2, 0.15) from the xiphoid: (-0.8, 0.6) as a unit vector.
        let costal = Vector3::new(-0.8, 0.6, 0.0);
        assert!((r.array_axis(5) - costal).norm() < 1e-12);
        assert_eq!(r.array_axis(2), Vector3::x());
        assert_eq!(r.array_axis(3), Vector3::y());
        // Plane 7 begins where the intercostal search does.
        let s7 = r.start(INTERCOSTAL).unwrap().top_m;
        let shifted = |from: Point2<f64>, plane: usize| {
            let [x, y] = START_SHIFT_M[plane - 1];
            Point2::new(from.x + x, from.y + y)
        };
        assert!((r.search_start(7).unwrap().top_m - shifted(s7, 7)).norm() < 1e-12);
        for plane in [1u8, 2, 3, 4, 5, 6, 8] {
            let paper = r.start(plane).unwrap().top_m;
            let s = r.search_start(plane).unwrap().top_m;
            assert!(
                (s - shifted(paper, usize::from(plane))).norm() < 1e-12,
                "plane {plane}"
            );
        }
        for plane in 1..=8 {
            let pose = r.start_pose(plane).unwrap();
            let beam = pose.rotation * Vector3::z();
            let array = pose.rotation * Vector3::x();
            // Flat skin, normal +z: the beam goes down, leaning tan(cranial) toward +x (the head) and
            // tan(rightward) toward +y per unit of depth.
            let [cranial, rightward] = START_TILT_DEG[usize::from(plane - 1)].map(f64::to_radians);
            let lean = Vector3::new(cranial.tan(), rightward.tan(), -1.0).normalize();
            assert!((beam - lean).norm() < 1e-9, "plane {plane}: beam {beam:?}");
            // The array is square to the beam, as close to the plane's direction as the beam allows.
            assert!(array.dot(&beam).abs() < 1e-9);
            let hint = r.array_axis(plane);
            let expect = (hint - beam * beam.dot(&hint)).normalize();
            assert!((array - expect).norm() < 1e-9, "plane {plane}");
            assert_eq!(
                pose.translation.vector,
                r.search_start(plane).unwrap().skin.position_m.coords
            );
            // The tilt turns the contact routine's upright probe into the start.
            let upright = r.search_start(plane).unwrap().skin.probe_orientation(&hint);
            let turned = upright * r.start_tilt(plane).unwrap();
            assert!(turned.angle_to(&pose.rotation) < 1e-9);
        }
    }

    #[test]
    fn a_tilted_skin_gives_its_normal() {
        // z = 0.2 + 0.1 y: the skin rises toward the right; the normal leans left.
        let cloud: Vec<Point3<f64>> = box_cloud()
            .into_iter()
            .map(|p| {
                if p.z > 0.1 {
                    Point3::new(p.x, p.y, 0.2 + 0.1 * p.y)
                } else {
                    p
                }
            })
            .collect();
        let landmarks = box_landmarks();
        let r = plan_region(&landmarks, &cloud, &RegionConfig::default()).unwrap();
        let s = r.start(8).unwrap();
        assert!((s.skin.position_m.z - (0.2 + 0.1 * 0.12)).abs() < 1e-9);
        let n = Vector3::new(0.0, -0.1, 1.0).normalize();
        assert!((s.skin.normal - n).norm() < 1e-9);
        // The outline runs the corners' loop on that skin, 1 cm apart: the edges are 25, 6, 25 and
        // 6 cm long, so 25 + 6 + 25 + 6 points, the first at each corner.
        assert_eq!(r.outline_m.len(), 62);
        for p in &r.outline_m {
            assert!((p.z - (0.2 + 0.1 * p.y)).abs() < 1e-9, "{p:?}");
            assert!(r.contains(&Point2::new(p.x, p.y)), "{p:?}");
        }
        for (k, c) in [
            (0, r.corners[0]),
            (25, r.corners[1]),
            (31, r.corners[2]),
            (56, r.corners[3]),
        ] {
            assert!(
                close(&Point2::new(r.outline_m[k].x, r.outline_m[k].y), [c.x, c.y]),
                "{k}"
            );
        }
        let steps: Vec<f64> = r
            .outline_m
            .windows(2)
            .map(|w| (w[1].xy() - w[0].xy()).norm())
            .collect();
        assert!(
            steps.iter().all(|d| *d <= OUTLINE_STEP_M + 1e-9),
            "{steps:?}"
        );
    }

    fn shipped_subject(name: &str) -> Subject {
        Subject::load(&sono_sim::assets::subject(name)).unwrap()
    }

    /// The body's surfaces at end-exhale on a 5 mm grid over the abdomen and lower chest.
    fn surface_cloud(subject: &Subject, body: &PatientBody) -> Vec<Point3<f64>> {
        let t = &subject.torso;
        let mut out = Vec::new();
        let (x0, x1) = (t.navel_x_m - 0.15, t.xiphoid_x_m + 0.05);
        let n = ((x1 - x0) / 0.005) as usize;
        for i in 0..=n {
            for j in 0..=120 {
                let (x, y) = (x0 + i as f64 * 0.005, -0.3 + j as f64 * 0.005);
                if let Some(z) = body.surface_height_m(x, y, 0.0) {
                    out.push(Point3::new(x, y, z));
                }
            }
        }
        out
    }

    #[test]
    fn two_subjects_give_the_lines_their_anatomy_says() {
        for name in ["default", "high_bmi"] {
            let subject = shipped_subject(name);
            let body = PatientBody::from_subject(&subject);
            let t = &subject.torso;
            let lm = BodyLandmarks::truth(&subject, &body).unwrap();
            let r = plan_region(
                &lm,
                &surface_cloud(&subject, &body),
                &RegionConfig::default(),
            )
            .unwrap();
            // By hand: the abdomen's surface ends at 0.95 of its half-width (`PatientBody`; its height
            // map's last cell reaches a little past), where the superellipse still stands 0.43 of its
            // height (about 8 cm) over the bed, so the contour level with the navel is that edge, to the
            // 5 mm grid.
            let edge_y = 0.95 * t.abdomen_half_width_m;
            assert!(close(&r.costal.from, [t.xiphoid_x_m, 0.0]), "{name}");
            assert!((r.costal.to.x - t.navel_x_m).abs() < 1e-12, "{name}");
            assert!(
                (r.costal.to.y - edge_y).abs() <= 0.005,
                "{name}: contour {} m, edge {edge_y} m",
                r.costal.to.y
            );
            assert!(
                close(&r.parallel.from, [t.xiphoid_x_m - 0.06, 0.0]),
                "{name}"
            );
            // Each start on the skin, facing out as the surface does there. A plane over a 2 cm patch:
            // toward the flank the skin curves within it (millimetres of sagitta), and where the chest's
            // surface meets the abdomen's below the xiphoid it bends.
            for s in &r.starts {
                let truth = skin_point(&body, s.top_m.x, s.top_m.y).unwrap();
                let dz = s.skin.position_m.z - truth.position_m.z;
                assert!(dz.abs() < 3e-3, "{name} plane {}: {dz} m", s.plane);
                let angle_deg = s.skin.normal.angle(&truth.normal).to_degrees();
                assert!(angle_deg < 8.0, "{name} plane {}: {angle_deg} deg", s.plane);
            }
            // How far each start is from the plane's target site (`sono_imaging::planes`, placed on the
            // true anatomy): the distance a plane's search has to cover (printed, not bounded).
            let targets = plane_targets(&subject, &body);
            assert_eq!(targets.len(), 8);
            for (plane, _) in &targets {
                let d = r
                    .start(*plane)
                    .unwrap()
                    .target_distance_m(&targets)
                    .unwrap();
                eprintln!(
                    "{name} plane {plane}: start {:.0} mm from the target site",
                    1e3 * d
                );
            }
            let s8 = r.start(8).unwrap().top_m;
            let c = r.costal;
            assert!((s8 - (c.from + (c.to - c.from) * 0.8)).norm() < 1e-12);
            // Every plane's start lies in the region or on its edge; the intercostal start above it.
            for s in r.starts.iter().filter(|s| s.plane != INTERCOSTAL) {
                assert!(r.contains(&s.top_m), "{name} plane {}", s.plane);
            }
        }
    }

    /// The shipped body-keypoint detector on the shipped subjects (no generated subject it trained
    /// on): the xiphoid and the navel it finds, lifted with the camera's depth, near the true ones,
    /// and the region planned from them near the one the true landmarks give.
    #[test]
    fn the_shipped_detector_finds_the_landmarks_the_region_is_planned_from() {
        let detector = BodyDetector::shipped().unwrap();
        let config = RegionConfig::default();
        for name in ["default", "high_bmi"] {
            let world = sono_sim::world::shipped_world("curvilinear_c5_2", name, 0).unwrap();
            let truth = BodyLandmarks::truth(&world.subject, &world.body).unwrap();
            let (found, _) =
                plan_from_overhead(&world, LandmarkSource::Detected(&detector), 1, &config)
                    .unwrap();
            let (planned, _) =
                plan_from_overhead(&world, LandmarkSource::Truth, 1, &config).unwrap();
            let xiphoid_mm = 1e3 * (found.landmarks.xiphoid_m - truth.xiphoid_m).norm();
            let navel_mm = 1e3 * (found.landmarks.navel_m - truth.navel_m).norm();
            let start_mm = found
                .starts
                .iter()
                .zip(&planned.starts)
                .map(|(a, b)| 1e3 * (a.top_m - b.top_m).norm())
                .fold(0.0, f64::max);
            eprintln!(
                "{name}: xiphoid {xiphoid_mm:.1} mm, navel {navel_mm:.1} mm, starts within {start_mm:.1} mm of the truth's plan"
            );
            assert!(
                xiphoid_mm < DETECTED_WITHIN_MM,
                "{name}: xiphoid {xiphoid_mm} mm off"
            );
            assert!(
                navel_mm < DETECTED_WITHIN_MM,
                "{name}: navel {navel_mm} mm off"
            );
            assert!(
                start_mm < 2.0 * DETECTED_WITHIN_MM,
                "{name}: a start {start_mm} mm off"
            );
        }
    }

    /// What the detector must reach on a subject: a bound above its unseen p95 (README, "The body
    /// keypoints"), so that the test fails for a detector that lost its way, not for one subject's
    /// noise.
    const DETECTED_WITHIN_MM: f64 = 40.0;

    #[test]
    fn the_overhead_camera_gives_the_region_the_surfaces_give() {
        for name in ["default", "high_bmi"] {
            let world = sono_sim::world::shipped_world("curvilinear_c5_2", name, 0).unwrap();
            let lm = BodyLandmarks::truth(&world.subject, &world.body).unwrap();
            let config = RegionConfig::default();
            let (seen, frame) =
                plan_from_overhead(&world, LandmarkSource::Truth, 1, &config).unwrap();
            assert_eq!(frame.width, CameraConfig::overhead().width_px);
            let exact =
                plan_region(&lm, &surface_cloud(&world.subject, &world.body), &config).unwrap();
            // The camera's pixels are about 1 cm apart on the body; the flank is seen at a grazing angle.
            let contour_err = (seen.costal.to - exact.costal.to).norm();
            eprintln!(
                "{name}: contour {:.1} mm from the surfaces' ",
                1e3 * contour_err
            );
            assert!(contour_err < 0.025, "{name}: contour {contour_err} m off");
            for (a, b) in seen.starts.iter().zip(&exact.starts) {
                // The start moves with the contour; on the skin there, the camera's patch fit against
                // the surfaces.
                let truth = skin_point(&world.body, a.top_m.x, a.top_m.y).unwrap();
                let moved = (a.top_m - b.top_m).norm();
                let dz = a.skin.position_m.z - truth.position_m.z;
                let deg = a.skin.normal.angle(&truth.normal).to_degrees();
                eprintln!(
                    "{name} plane {}: start {:.1} mm from the surfaces' plan; on the skin {:.1} mm, normal {deg:.1} deg",
                    a.plane,
                    1e3 * moved,
                    1e3 * dz
                );
                assert!(moved <= contour_err + 1e-9, "{name} plane {}", a.plane);
                assert!(dz.abs() < 0.005, "{name} plane {}: {dz} m", a.plane);
                assert!(deg < 15.0, "{name} plane {}: {deg} deg", a.plane);
            }
        }
    }

    #[test]
    fn the_report_holds_every_line_and_start_with_its_distance_to_a_target() {
        let landmarks = box_landmarks();
        let r = plan_region(&landmarks, &box_cloud(), &RegionConfig::default()).unwrap();
        let j = r.report(&[(8, Point3::new(0.24, 0.15, 0.2))]);
        assert_eq!(j["costal"]["to_m"], serde_json::json!([0.2, 0.15]));
        let starts = j["starts"].as_array().unwrap();
        assert_eq!(starts.len(), 9);
        let eight = starts.iter().find(|s| s["plane"] == 8).unwrap();
        let d = eight["target_distance_m"].as_f64().unwrap();
        assert!((d - 0.03).abs() < 1e-9, "{d}");
        assert!(starts[0]["target_distance_m"].is_null());
        assert_eq!(starts[8]["what"], "intercostal search");
    }

    #[test]
    fn bad_input_gives_errors_that_say_what_is_missing() {
        let landmarks = box_landmarks();
        let config = RegionConfig::default();
        let swapped = BodyLandmarks {
            xiphoid_m: landmarks.navel_m,
            navel_m: landmarks.xiphoid_m,
        };
        assert!(matches!(
            plan_region(&swapped, &box_cloud(), &config),
            Err(RegionError::LandmarksOutOfOrder { .. })
        ));
        let far: Vec<Point3<f64>> = box_cloud().into_iter().filter(|p| p.x > 0.3).collect();
        let e = plan_region(&landmarks, &far, &config).unwrap_err();
        assert!(e.to_string().contains("level with the navel"), "{e}");
        let left: Vec<Point3<f64>> = box_cloud().into_iter().filter(|p| p.y < -0.01).collect();
        assert!(matches!(
            plan_region(&landmarks, &left, &config),
            Err(RegionError::ContourNotRight { .. })
        ));
        // A hole where plane 8 starts.
        let holed: Vec<Point3<f64>> = box_cloud()
            .into_iter()
            .filter(|p| (p.x - 0.24).hypot(p.y - 0.12) > 0.03)
            .collect();
        let r = plan_region(&landmarks, &holed, &config).unwrap();
        assert!(r.start(8).is_none() && r.start(7).is_some());
        assert!(
            matches!(r.missing[..], [RegionError::NoSkin { plane: 8, .. }]),
            "{:?}",
            r.missing
        );
        // No skin anywhere: the region itself fails.
        let bare: Vec<Point3<f64>> = box_cloud().into_iter().filter(|p| p.x < 0.21).collect();
        assert!(matches!(
            plan_region(&landmarks, &bare, &config),
            Err(RegionError::NoSkin { .. })
        ));
    }
}
