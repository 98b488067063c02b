//! The app under Xvfb with Mesa's software Vulkan: a scripted autonomous scan renders a fixed number of
//! frames, saves a screenshot through Bevy's screenshot API and exits. The ultrasound panel and the 3-D
//! viewport must show something (not a flat fill, not each other) and the simulation must have advanced.

use std::path::Path;
use std::process::Command;

fn region_luma(img: &image::RgbImage, r: [f32; 4]) -> (Vec<f64>, (u32, u32)) {
    let (x0, y0) = (r[0].max(0.0) as u32, r[1].max(0.0) as u32);
    let (x1, y1) = (
        (r[2] as u32).min(img.width()),
        (r[3] as u32).min(img.height()),
    );
    assert!(x1 > x0 + 16 && y1 > y0 + 16, "region {r:?} is too small");
    let mut out = Vec::new();
    for y in y0..y1 {
        for x in x0..x1 {
            let p = img.get_pixel(x, y).0;
            out.push(0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64);
        }
    }
    (out, (x1 - x0, y1 - y0))
}

fn std_dev(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

/// Mean |difference| of two regions sampled on a common 64 x 64 grid.
fn region_difference(a: &(Vec<f64>, (u32, u32)), b: &(Vec<f64>, (u32, u32))) -> f64 {
    let sample = |r: &(Vec<f64>, (u32, u32)), i: u32, j: u32| {
        let (w, h) = r.1;
        r.0[((j * h / 64) * w + i * w / 64) as usize]
    };
    let mut sum = 0.0;
    for j in 0..64 {
        for i in 0..64 {
            sum += (sample(a, i, j) - sample(b, i, j)).abs();
        }
    }
    sum / 4096.0
}

#[test]
fn renders_a_scan_under_xvfb_and_saves_a_screenshot() {
    let xvfb = Command::new("xvfb-run").arg("--help").output();
    assert!(
        xvfb.is_ok(),
        "xvfb-run is not installed: the app smoke test needs xvfb, xauth, libvulkan1 and \
         mesa-vulkan-drivers (.ci/test installs them)"
    );
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("shot.png");
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x720x24"])
        .arg(env!("CARGO_BIN_EXE_sonodojo"))
        .args(["--frames", "40", "--no-devices", "--screenshot"])
        .arg(&shot)
        .arg("--out")
        .arg(dir.path().join("demos"))
        .env("WGPU_BACKEND", "vulkan")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the app failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shot.with_extension("json")).unwrap())
            .unwrap();
    assert!(report["error"].is_null(), "{report}");
    assert!(report["sim_time_s"].as_f64().unwrap() > 0.5, "{report}");
    assert!(report["sim_steps"].as_u64().unwrap() > 500, "{report}");
    assert!(
        report["ultrasound_frames"].as_u64().unwrap() > 0,
        "{report}"
    );
    let img = image::open(Path::new(&shot)).unwrap().to_rgb8();
    let rect = |k: &str| -> [f32; 4] {
        let a = report["panels"][k]
            .as_array()
            .unwrap_or_else(|| panic!("{k}: {report}"));
        [0, 1, 2, 3].map(|i| a[i].as_f64().unwrap() as f32)
    };
    let us = region_luma(&img, rect("ultrasound"));
    let viewport = region_luma(&img, rect("viewport"));
    assert!(
        std_dev(&us.0) > 5.0,
        "ultrasound panel is flat: {}",
        std_dev(&us.0)
    );
    assert!(
        std_dev(&viewport.0) > 5.0,
        "3-D viewport is flat: {}",
        std_dev(&viewport.0)
    );
    let d = region_difference(&us, &viewport);
    assert!(d > 5.0, "ultrasound panel and viewport look alike: {d}");
}
