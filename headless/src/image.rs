//! `image`: still frames of named views or of a probe pose given on the command line, as PNG files
//! (B-mode, label map, both RGB-D cameras) with their ground truth.

use std::path::Path;

use anyhow::{Context, Result, bail};
use sono_imaging::tissue::Label;
use sono_imaging::views::ViewSpec;
use sono_scan::views::render_view;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

/// Saves raw pixels (`P` = Luma or Rgb) as a PNG; errors name the file.
fn save_png<P: image::PixelWithColorType<Subpixel = u8>>(
    path: &Path,
    width: usize,
    height: usize,
    data: Vec<u8>,
) -> Result<String> {
    image::ImageBuffer::<P, Vec<u8>>::from_raw(width as u32, height as u32, data)
        .with_context(|| {
            format!(
                "{}: pixel buffer does not match {width} x {height}",
                path.display()
            )
        })?
        .save(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path.display().to_string())
}

/// Writes the wrist and overhead RGB-D frames (colour and depth PNGs) for `spec`, named `view`.
pub fn write_cameras(
    subject: &Subject,
    view: &str,
    spec: &ViewSpec,
    seed: u64,
    dir: &Path,
) -> Result<Vec<String>> {
    use sono_imaging::camera::{
        CameraConfig, RgbdFrame, probe_from_wrist_camera, render_rgbd, world_from_overhead_camera,
    };
    let robot = sono_sim::robot::config::RobotConfig::load(&sono_sim::assets::robot())?;
    let probe = ProbeSpec::load(&sono_sim::assets::probe(spec.probe))?;
    let mut world =
        sono_sim::world::SimWorld::new(&robot, probe, subject.clone(), Default::default(), seed)?;
    let skin = spec.skin;
    let placed = spec.place(&world.face, &world.body);
    // The arm holds the probe there (so the cameras see it where it is): inverse kinematics from home.
    let kin = sono_control::kinematics::ArmKinematics::of(&world);
    let home = world.state().q_rad;
    let ik = sono_control::ik::IkConfig {
        iterations: 400,
        ..Default::default()
    };
    let (q, err_m) = sono_control::ik::solve_ik(&kin, &ik, &home, &home, &placed.world_from_probe);
    if err_m > 0.005 {
        bail!(
            "view `{view}`: the arm cannot reach the probe pose ({:.1} mm off)",
            err_m * 1e3
        );
    }
    world.set_joint_positions(&q)?;
    let frames = [
        (
            "wrist",
            render_rgbd(
                &CameraConfig::wrist(),
                &(placed.world_from_probe * probe_from_wrist_camera()),
                &world,
                seed,
            ),
        ),
        (
            "overhead",
            render_rgbd(
                &CameraConfig::overhead(),
                &world_from_overhead_camera(skin.position_m.x - 0.15),
                &world,
                seed,
            ),
        ),
    ];
    let mut written = Vec::new();
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, f) in frames {
        let RgbdFrame { width, height, .. } = f;
        let colour = save_png::<image::Rgb<u8>>(
            &dir.join(format!("{view}-{name}-rgb.png")),
            width,
            height,
            f.rgb.clone(),
        )?;
        // Depth as grey, near bright, invalid black, stretched over the depths in view.
        let valid = f.depth_m.iter().filter(|d| d.is_finite());
        let lo = valid.clone().fold(f32::INFINITY, |a, b| a.min(*b));
        let hi = valid
            .fold(f32::NEG_INFINITY, |a, b| a.max(*b))
            .max(lo + 1e-3);
        let grey: Vec<u8> = f
            .depth_m
            .iter()
            .map(|d| {
                if d.is_finite() {
                    (255.0 * (1.0 - (d - lo) / (hi - lo))).clamp(1.0, 255.0) as u8
                } else {
                    0
                }
            })
            .collect();
        let depth = save_png::<image::Luma<u8>>(
            &dir.join(format!("{view}-{name}-depth.png")),
            width,
            height,
            grey,
        )?;
        written.push(colour);
        written.push(depth);
    }
    Ok(written)
}

/// Writes `VIEW.png`, `VIEW-labels.png` and `VIEW-truth.json` of `spec` into `dir`; returns the paths
/// written.
pub fn write_view(
    subject: &Subject,
    view: &str,
    spec: &ViewSpec,
    seed: u64,
    dir: &Path,
) -> Result<Vec<String>> {
    let frame = render_view(subject, spec, seed)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let (w, h) = (frame.width, frame.height);
    let grey =
        save_png::<image::Luma<u8>>(&dir.join(format!("{view}.png")), w, h, frame.pixels.clone())?;
    let colours: Vec<u8> = frame
        .labels
        .iter()
        .flat_map(|l| Label::from_code(*l).colour())
        .collect();
    let labels =
        save_png::<image::Rgb<u8>>(&dir.join(format!("{view}-labels.png")), w, h, colours)?;
    let truth = dir.join(format!("{view}-truth.json"));
    std::fs::write(&truth, serde_json::to_string_pretty(&frame.truth)? + "\n")
        .with_context(|| format!("cannot write {}", truth.display()))?;
    Ok(vec![grey, labels, truth.display().to_string()])
}
