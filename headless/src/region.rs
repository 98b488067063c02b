//! `region`: the liver scan region planned from the overhead camera on one subject, as JSON and drawn
//! on the camera's colour image.

use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::Point3;
use sono_imaging::camera::RgbdFrame;
use sono_policies::body::BodyDetector;
use sono_scan::region::{
    BodyLandmarks, INTERCOSTAL, LandmarkSource, RegionConfig, ScanRegion, plan_from_overhead,
    plane_targets,
};
use sono_sim::subject::Subject;

/// Upscaling of the 160 x 120 overhead frame in `region.png`.
const SCALE: u32 = 4;

/// Plans the region for `subject`, writes `region.json` and `region.png` into `out`, and returns a
/// one-line summary.
pub fn run(subject: Subject, seed: u64, truth: bool, out: &Path) -> Result<String> {
    let world = sono_scan::region::planning_world(subject, seed)?;
    let detector = if truth {
        None
    } else {
        Some(BodyDetector::shipped()?)
    };
    let source = detector
        .as_ref()
        .map_or(LandmarkSource::Truth, LandmarkSource::Detected);
    let (region, frame) = plan_from_overhead(&world, source, seed, &RegionConfig::default())
        .with_context(|| format!("subject {}: no scan region", world.subject.id))?;
    let true_landmarks = BodyLandmarks::truth(&world.subject, &world.body);
    let targets = plane_targets(&world.subject, &world.body);
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let png = out.join("region.png");
    draw(&frame, &region, &png)?;
    let json = out.join("region.json");
    let mut report = region.report(&targets);
    report["subject"] = world.subject.id.clone().into();
    report["bmi"] = world.subject.bmi.into();
    let source_name = if truth { "truth" } else { "detected" };
    report["landmarks"]["source"] = source_name.into();
    if let (Some(t), false) = (true_landmarks, truth) {
        report["landmarks"]["xiphoid_error_mm"] =
            (1e3 * (region.landmarks.xiphoid_m - t.xiphoid_m).norm()).into();
        report["landmarks"]["navel_error_mm"] =
            (1e3 * (region.landmarks.navel_m - t.navel_m).norm()).into();
    }
    report["target_distance"] =
        "from each plane's target site on the true anatomy (sono_imaging::planes), top view".into();
    report["files"] = serde_json::json!([json.display().to_string(), png.display().to_string()]);
    std::fs::write(&json, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    let farthest = region
        .starts
        .iter()
        .filter_map(|s| Some((s.plane, s.target_distance_m(&targets)?)))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    Ok(format!(
        "region: subject {} (BMI {:.1}), costal line {:.0} mm, {} starts{}, the farthest from its \
         target plane {} at {:.0} mm (landmarks: {source_name}); wrote {} and {}",
        world.subject.id,
        world.subject.bmi,
        1e3 * region.costal.length_m(),
        region.starts.len(),
        region
            .missing
            .iter()
            .map(|e| format!(" (missing: {e})"))
            .collect::<String>(),
        farthest.0,
        1e3 * farthest.1,
        json.display(),
        png.display()
    ))
}

/// The plan on the overhead camera's colour image: the costal line red, the parallel line orange, the
/// medial line yellow, the contour edge cyan, the planes' starts green, the intercostal start blue.
fn draw(frame: &RgbdFrame, region: &ScanRegion, path: &Path) -> Result<()> {
    let (w, h) = (frame.width as u32 * SCALE, frame.height as u32 * SCALE);
    let mut img = image::RgbImage::from_fn(w, h, |x, y| {
        let i = 3 * ((y / SCALE) as usize * frame.width + (x / SCALE) as usize);
        image::Rgb([frame.rgb[i], frame.rgb[i + 1], frame.rgb[i + 2]])
    });
    let camera_from_world = frame.world_from_camera.inverse();
    // The lines drawn at the xiphoid's height (from 1.2 m up, a few centimetres of height move them
    // by a pixel or less).
    let z = region.landmarks.xiphoid_m.z;
    let pixel = |x: f64, y: f64| {
        frame
            .config
            .project(&(camera_from_world * Point3::new(x, y, z)))
            .map(|[u, v]| (u * f64::from(SCALE), v * f64::from(SCALE)))
    };
    let dot = |img: &mut image::RgbImage, (u, v): (f64, f64), r: i64, c: [u8; 3]| {
        for dv in -r..=r {
            for du in -r..=r {
                let (x, y) = (u as i64 + du, v as i64 + dv);
                if (0..i64::from(w)).contains(&x) && (0..i64::from(h)).contains(&y) {
                    img.put_pixel(x as u32, y as u32, image::Rgb(c));
                }
            }
        }
    };
    let segments = [
        (region.costal.from, region.costal.to, [230, 30, 30]),
        (region.parallel.from, region.parallel.to, [240, 140, 20]),
        (region.medial.from, region.medial.to, [240, 220, 30]),
        (region.corners[1], region.corners[2], [30, 200, 220]),
    ];
    for (a, b, colour) in segments {
        let (Some(pa), Some(pb)) = (pixel(a.x, a.y), pixel(b.x, b.y)) else {
            continue;
        };
        let steps = (2.0 * (pb.0 - pa.0).hypot(pb.1 - pa.1)).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let f = k as f64 / steps as f64;
            dot(
                &mut img,
                (pa.0 + f * (pb.0 - pa.0), pa.1 + f * (pb.1 - pa.1)),
                1,
                colour,
            );
        }
    }
    for s in &region.starts {
        let colour = if s.plane == INTERCOSTAL {
            [40, 90, 240]
        } else {
            [30, 200, 60]
        };
        if let Some(p) = pixel(s.top_m.x, s.top_m.y) {
            dot(&mut img, p, 4, colour);
        }
    }
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}
