//! RGB-D cameras see the patient and the bed where they are, with the configured noise; the overhead
//! cloud rebuilds the body's height map for the breathing detector.

use nalgebra::Point3;
use sono_imaging::camera::{
    CameraConfig, probe_from_wrist_camera, render_rgbd, world_from_overhead_camera,
};
use sono_imaging::raster::{Surface, robot_solids, without_robot};
use sono_imaging::views::named_view;
use sono_sim::world::shipped_world;

#[test]
fn overhead_camera_sees_the_body_and_the_bed_at_their_heights() {
    let world = shipped_world("linear_l11_5", "default", 0).unwrap();
    let camera = world_from_overhead_camera(0.3);
    let frame = render_rgbd(&CameraConfig::overhead(), &camera, &world, 1);
    // The arm at home reaches over the chest: leave its pixels out (by the frame's ground truth).
    let robot: Vec<bool> = frame.surface.iter().map(|s| *s == Surface::Robot).collect();
    let robot_px = robot.iter().filter(|r| **r).count();
    assert!(robot_px > 50, "the arm is in view ({robot_px} px)");
    let mut masked = frame.clone();
    for (d, r) in masked.depth_m.iter_mut().zip(&robot) {
        if *r {
            *d = f32::NAN;
        }
    }
    let cloud = masked.point_cloud_world();
    assert!(
        cloud.len() > (frame.width * frame.height - robot_px) * 9 / 10,
        "{} valid of {}",
        cloud.len(),
        frame.width * frame.height
    );
    // Every point lies on the body surface or on the bed (z = 0), within the depth noise.
    let (mut on_body, mut on_bed, mut worst) = (0, 0, 0.0f64);
    for p in &cloud {
        match world.body.surface_height_m(p.x, p.y, 0.0) {
            Some(h) if p.z > 0.017 => {
                // Where the flanks fall steeply, and at the step where the chest meets the neck, a few
                // millimetres of depth noise move a point onto another height; compare where the skin
                // faces the camera and is locally smooth.
                let facing = world
                    .body
                    .query(&Point3::new(p.x, p.y, 10.0), 0.0)
                    .is_some_and(|hit| hit.surface.normal.z > 0.7);
                let around: Vec<f64> = [(0.005, 0.0), (-0.005, 0.0), (0.0, 0.005), (0.0, -0.005)]
                    .iter()
                    .filter_map(|(dx, dy)| world.body.surface_height_m(p.x + dx, p.y + dy, 0.0))
                    .collect();
                let smooth = around.len() == 4 && around.iter().all(|a| (a - h).abs() < 0.005);
                if facing && smooth {
                    worst = worst.max((p.z - h).abs());
                }
                on_body += 1;
            }
            _ => {
                // Depth noise at 1.2 m is 3.4 mm (1 sigma): 5 sigma.
                assert!(
                    p.z.abs() < 0.017,
                    "a point off the body should be on the bed: {p}"
                );
                on_bed += 1;
            }
        }
    }
    eprintln!(
        "overhead: {on_body} body points (worst {:.2} mm off the surface), {on_bed} bed points",
        worst * 1e3
    );
    assert!(on_body > 1000 && on_bed > 1000);
    assert!(worst < 0.02, "body points up to {worst} m off the surface");
}

#[test]
fn overhead_cloud_rebuilds_the_body_height_map() {
    use sono_control_free::cell_heights;
    let world = shipped_world("linear_l11_5", "default", 0).unwrap();
    let frame = render_rgbd(
        &CameraConfig::overhead(),
        &world_from_overhead_camera(0.3),
        &world,
        2,
    );
    // The robot's own points removed by its known geometry, as the scans do.
    let cloud = without_robot(frame.point_cloud_world(), &robot_solids(&world), 0.02);
    let cells = cell_heights(&cloud, 0.01);
    let mut errors: Vec<f64> = cells
        .iter()
        .filter_map(|((x, y), z)| {
            world
                .body
                .surface_height_m(*x, *y, 0.0)
                .filter(|h| *h > 0.05)
                .map(|h| (z - h).abs())
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    eprintln!(
        "height map from the overhead cloud: {} cells, median error {:.2} mm",
        errors.len(),
        median * 1e3
    );
    assert!(
        errors.len() > 300 && median < 0.003,
        "median cell error {median} m"
    );
}

/// A minimal mean-height-per-cell map (the control crate has the detector's own; this test only checks
/// the cloud, without depending on it).
mod sono_control_free {
    use std::collections::BTreeMap;

    use nalgebra::Point3;

    pub fn cell_heights(points: &[Point3<f64>], cell_m: f64) -> Vec<((f64, f64), f64)> {
        let mut sums: BTreeMap<(i64, i64), (f64, u32)> = BTreeMap::new();
        for p in points {
            let k = ((p.x / cell_m).floor() as i64, (p.y / cell_m).floor() as i64);
            let e = sums.entry(k).or_insert((0.0, 0));
            e.0 += p.z;
            e.1 += 1;
        }
        sums.into_iter()
            .map(|((i, j), (s, n))| {
                (
                    ((i as f64 + 0.5) * cell_m, (j as f64 + 0.5) * cell_m),
                    s / f64::from(n),
                )
            })
            .collect()
    }
}

#[test]
fn wrist_camera_sees_the_skin_in_front_of_the_probe_with_its_noise() {
    let world = shipped_world("linear_l11_5", "default", 0).unwrap();
    let face = world.face.clone();
    let placed = named_view(&world.subject, &world.body, "carotid-low")
        .unwrap()
        .place(&face, &world.body);
    let camera = placed.world_from_probe * probe_from_wrist_camera();
    let config = CameraConfig::wrist();
    let centre = (config.height_px / 2) * config.width_px + config.width_px / 2;
    let mut samples = Vec::new();
    for seed in 0..40 {
        let f = render_rgbd(&config, &camera, &world, seed);
        if f.depth_m[centre].is_finite() {
            samples.push(f64::from(f.depth_m[centre]));
        }
    }
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let std = (samples.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    // The optical axis meets the skin near the probe face: the camera sits 60 mm beside and 90 mm above it.
    let expected_std = config.noise_a_m + config.noise_b_per_m * mean * mean;
    eprintln!(
        "wrist camera: centre depth {:.1} mm, noise {:.3} mm (model {:.3} mm)",
        mean * 1e3,
        std * 1e3,
        expected_std * 1e3
    );
    assert!((0.08..0.13).contains(&mean), "centre depth {mean} m");
    assert!(
        std > 0.5 * expected_std && std < 2.0 * expected_std,
        "noise {std} m against {expected_std} m"
    );
    let bits = |f: &sono_imaging::camera::RgbdFrame| {
        f.depth_m.iter().map(|d| d.to_bits()).collect::<Vec<_>>()
    };
    let (f, g) = (
        render_rgbd(&config, &camera, &world, 3),
        render_rgbd(&config, &camera, &world, 3),
    );
    assert!(
        bits(&f) == bits(&g) && f.rgb == g.rgb,
        "deterministic per seed"
    );
}

/// The rasteriser against Rapier's ray casts on the same colliders, pixel by pixel (no noise): (median,
/// 95th percentile) of |depth difference| where both hit (m); the share of pixels the rasteriser leaves
/// empty where a ray cast hits (holes); the share the ray casts miss where the rasteriser draws skin;
/// and the worst distance of a drawn skin point from the body surface (m).
fn raster_against_ray_casts(
    config: &CameraConfig,
    world_from_camera: &nalgebra::Isometry3<f64>,
    world: &sono_sim::world::SimWorld,
) -> (f64, f64, f64, f64, f64) {
    use sono_imaging::raster::{Surface, rasterize};
    let t = world.state().time_s;
    let scene = rasterize(config, world_from_camera, &world.body, t);
    let origin = world_from_camera.translation.vector;
    let mut diffs = Vec::new();
    let (mut holes, mut ray_misses) = (0usize, 0usize);
    let mut worst_off_surface: f64 = 0.0;
    for v in 0..config.height_px {
        for u in 0..config.width_px {
            let idx = v * config.width_px + u;
            let ray_cam = config.pixel_ray(u as f64 + 0.5, v as f64 + 0.5);
            let ray = world_from_camera.rotation * ray_cam;
            let hit = world.cast_ray(&origin, &ray, config.max_range_m / ray_cam.z);
            let depth = scene.depth_m[idx];
            let drawn = scene.surface[idx] != Surface::Nothing && depth <= config.max_range_m;
            if scene.surface[idx] == Surface::Skin && drawn {
                let p = Point3::from(origin + ray * (depth / ray_cam.z));
                // On some region's surface (the body is their union), measured along the normal:
                // steep sides are far vertically from points just beside them.
                let off = world
                    .body
                    .regions
                    .iter()
                    .filter_map(|r| {
                        let (o, _) = world.body.region_offset(r, t);
                        r.map
                            .sample(p.x - o.x, p.y - o.y)
                            .map(|s| ((p.z - s.height_m - o.z) * s.normal.z).abs())
                    })
                    .fold(1.0, f64::min);
                worst_off_surface = worst_off_surface.max(off);
            }
            match (hit, drawn) {
                (Some(h), true) => diffs.push((h.distance_m * ray_cam.z - depth).abs()),
                (Some(_), false) => holes += 1,
                (None, true) => ray_misses += 1,
                (None, false) => {}
            }
        }
    }
    diffs.sort_by(f64::total_cmp);
    let at = |q: f64| diffs[((diffs.len() - 1) as f64 * q) as usize];
    let n = (config.width_px * config.height_px) as f64;
    (
        at(0.5),
        at(0.95),
        holes as f64 / n,
        ray_misses as f64 / n,
        worst_off_surface,
    )
}

#[test]
fn the_rasterised_depth_matches_ray_casts_on_the_colliders() {
    let world = shipped_world("linear_l11_5", "default", 0).unwrap();
    let face = world.face.clone();
    let placed = named_view(&world.subject, &world.body, "carotid-low")
        .unwrap()
        .place(&face, &world.body);
    for (name, config, pose) in [
        (
            "wrist",
            CameraConfig::wrist(),
            placed.world_from_probe * probe_from_wrist_camera(),
        ),
        (
            "overhead",
            CameraConfig::overhead(),
            world_from_overhead_camera(0.3),
        ),
    ] {
        let (median, p95, holes, ray_misses, off) =
            raster_against_ray_casts(&config, &pose, &world);
        eprintln!(
            "{name}: |raster - ray cast| median {:.3} mm, 95th {:.3} mm; holes {:.2} %, ray-cast misses \
             {:.2} %; drawn skin within {:.2} mm of the body surface",
            median * 1e3,
            p95 * 1e3,
            holes * 100.0,
            ray_misses * 100.0,
            off * 1e3
        );
        // Same triangles where both see the skin; far blocks are drawn coarser (chord error under a
        // millimetre where a pixel spans several).
        assert!(median < 2e-4 && p95 < 3e-3, "{name}");
        assert!(holes < 0.002, "{name}: the rasteriser leaves holes");
        // Where Rapier's grazing ray casts slip through, the drawn point is still on the body.
        assert!(off < 2e-3, "{name}: drawn skin {off} m off the surface");
    }
}
