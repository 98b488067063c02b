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
        err.contains("bad.toml") && err.contains("bmi must be in"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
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
