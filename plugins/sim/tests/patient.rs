//! The patient's Rapier colliders carry the same surfaces as the contact model's height maps and move
//! with breathing by the subject's amplitudes.

use sono_sim::patient::body::Region;
use sono_sim::prelude::*;
use sono_sim::world::shipped_world;

#[test]
fn colliders_match_height_maps_and_breathe_with_the_subjects_amplitudes() {
    let mut world = shipped_world("linear_l11_5", "default", 3).unwrap();
    let s = world.subject.clone();
    let points = [
        (
            Region::Neck,
            s.torso.clavicle_x_m + 0.05,
            0.01,
            s.breathing.neck_rise_mm,
        ),
        (
            Region::Chest,
            s.torso.xiphoid_x_m + 0.08,
            0.03,
            s.breathing.chest_rise_mm,
        ),
        (
            Region::Abdomen,
            s.torso.navel_x_m,
            -0.05,
            s.breathing.abdomen_rise_mm,
        ),
    ];
    let period_s = 60.0 / s.breathing.rate_per_min;
    let steps = (period_s / world.config.dt_s).round() as usize + 1;
    let mut lo = [f64::MAX; 3];
    let mut hi = [f64::MIN; 3];
    for _ in 0..steps {
        world.step();
        let t = world.state().time_s;
        for (i, (region, x, y, _)) in points.iter().enumerate() {
            let ray = world
                .collider_height_m(*x, *y)
                .expect("a collider under the point");
            let map = world.body.surface_height_m(*x, *y, t).unwrap();
            // Parry triangulates the grid that the contact model interpolates bilinearly.
            assert!(
                (ray - map).abs() < 2e-4,
                "{region:?} at t = {t:.3}: collider {ray} vs map {map}"
            );
            lo[i] = lo[i].min(map);
            hi[i] = hi[i].max(map);
        }
    }
    for (i, (region, _, _, rise_mm)) in points.iter().enumerate() {
        let amplitude_mm = (hi[i] - lo[i]) * 1e3;
        assert!(
            (amplitude_mm - rise_mm).abs() < 0.01 * rise_mm + 1e-3,
            "{region:?}: breathing amplitude {amplitude_mm:.3} mm, subject says {rise_mm} mm"
        );
    }
    assert!(s.breathing.abdomen_rise_mm > s.breathing.chest_rise_mm);
}

#[test]
fn bad_subject_file_names_the_file_and_the_key() {
    let dir = std::env::temp_dir().join(format!("sono-subject-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    let text = std::fs::read_to_string(sono_sim::assets::subject("default")).unwrap();
    std::fs::write(&path, text.replace("bmi = 24.5", "bmi = \"heavy\"")).unwrap();
    let err = Subject::load(&path).unwrap_err().to_string();
    assert!(err.contains("bad.toml") && err.contains("bmi"), "{err}");
    std::fs::write(&path, text.replace("bmi = 24.5", "bmi = 95.0")).unwrap();
    let err = Subject::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("bad.toml") && err.contains("`bmi`: = 95: must be in [10, 70]"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Corrupted copies of the default subject that the simulation once took (some panicked inside the
/// physics library, some gave NaN radii in the frame truth): each is refused, naming the file and key.
#[test]
fn corrupted_subjects_are_refused_with_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("corrupt.toml");
    let text = std::fs::read_to_string(sono_sim::assets::subject("default")).unwrap();
    let cases = [
        (
            "subcutaneous_fat_mm = 12.0",
            "subcutaneous_fat_mm = -4.0",
            "subcutaneous_fat_mm",
        ),
        (
            "cca_diameter_mm = 6.5",
            "cca_diameter_mm = -6.5",
            "carotid.cca_diameter_mm",
        ),
        ("height_m = 1.75", "height_m = 0.0", "height_m"),
        (
            "rib_spacing_m = 0.022",
            "rib_spacing_m = 0.0",
            "organs.rib_spacing_m",
        ),
        (
            "heart_rate_bpm = 68.0",
            "heart_rate_bpm = nan",
            "heart_rate_bpm",
        ),
        (
            "abdomen_rise_mm = 7.0",
            "abdomen_rise_mm = 2000.0",
            "breathing.abdomen_rise_mm",
        ),
        (
            "rate_per_min = 15.0",
            "rate_per_min = 1e6",
            "breathing.rate_per_min",
        ),
        (
            "chest_half_width_m = 0.162",
            "chest_half_width_m = 0.0",
            "torso.chest_half_width_m",
        ),
        (
            "chest_height_m = 0.218",
            "chest_height_m = inf",
            "torso.chest_height_m",
        ),
    ];
    for (from, to, key) in cases {
        assert!(text.contains(from), "the default subject has `{from}`");
        std::fs::write(&path, text.replace(from, to)).unwrap();
        let err = Subject::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("corrupt.toml") && err.contains(&format!("`{key}`")),
            "{to}: {err}"
        );
    }
}

#[test]
fn bad_urdf_is_an_error_not_a_panic() {
    let text = std::fs::read_to_string(sono_sim::assets::dir().join("robots/panda.urdf")).unwrap();
    let err = RobotModel::from_urdf_str(&text.replace("type=\"revolute\"", "type=\"prismatic\""))
        .unwrap_err()
        .to_string();
    assert!(err.contains("only revolute and fixed"), "{err}");
    let err = RobotModel::from_urdf_str("<robot name=\"x\"><link name=")
        .unwrap_err()
        .to_string();
    assert!(err.contains("not valid URDF"), "{err}");
}
