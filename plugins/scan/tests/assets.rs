//! Every shipped asset loads, and bad scenario files give errors that name the file and the key.

use sono_scan::scenario::Scenario;
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

fn files(dir: &str) -> Vec<std::path::PathBuf> {
    let mut out: Vec<_> = std::fs::read_dir(sono_sim::assets::dir().join(dir))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no files in assets/{dir}");
    out
}

#[test]
fn shipped_subjects_probes_and_scenarios_load() {
    for path in files("subjects") {
        let s = Subject::load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            Some(s.id.as_str()),
            path.file_stem().and_then(|f| f.to_str()),
            "preset id matches its file name"
        );
    }
    for path in files("probes") {
        ProbeSpec::load(&path).unwrap_or_else(|e| panic!("{e}"));
    }
    for path in files("scenarios") {
        let scenario = Scenario::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
        let subject = scenario.subject.resolve().unwrap();
        let body = PatientBody::from_subject(&subject);
        scenario
            .landmark
            .skin_point(&subject, &body)
            .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        ProbeSpec::load(&sono_sim::assets::probe(&scenario.probe))
            .unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn bad_scenario_names_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let text =
        std::fs::read_to_string(sono_sim::assets::dir().join("scenarios/default.toml")).unwrap();
    let path = dir.path().join("typo.toml");
    std::fs::write(&path, text.replace("target_force_n", "target_forse_n")).unwrap();
    let err = format!("{:#}", Scenario::load(&path).unwrap_err());
    assert!(
        err.contains("typo.toml") && err.contains("target_forse_n"),
        "{err}"
    );
    std::fs::write(
        &path,
        text.replace("target_force_n = 5.0", "target_force_n = 80.0"),
    )
    .unwrap();
    let err = format!("{:#}", Scenario::load(&path).unwrap_err());
    assert!(
        err.contains("typo.toml") && err.contains("target_force_n"),
        "{err}"
    );
    std::fs::write(
        &path,
        text.replace("probe = \"linear_l11_5\"", "probe = \"no_such_probe\""),
    )
    .unwrap();
    let scenario = Scenario::load(&path).unwrap();
    let err = format!(
        "{:#}",
        sono_scan::scan::ScanApp::new(&scenario, None).unwrap_err()
    );
    assert!(err.contains("no_such_probe.toml"), "{err}");
}

#[test]
fn shipped_controller_files_hold_the_documented_defaults() {
    use sono_control::force_impedance::ForceImpedanceGains;
    use sono_control::force_position::ForcePositionConfig;
    let dir = sono_sim::assets::dir().join("controllers");
    assert_eq!(
        ForceImpedanceGains::load(&dir.join("force_impedance.toml")).unwrap(),
        ForceImpedanceGains::default()
    );
    assert_eq!(
        ForcePositionConfig::load(&dir.join("force_position.toml")).unwrap(),
        ForcePositionConfig::default()
    );
}

/// Corrupted copies of the default scenario that once ran (NaN limits switched the supervisor off, stiff
/// or negative gains pressed thousands of newtons, some never ended): each is refused, naming the file
/// and the key.
#[test]
fn corrupted_scenarios_are_refused_with_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let text =
        std::fs::read_to_string(sono_sim::assets::dir().join("scenarios/default.toml")).unwrap();
    let path = dir.path().join("corrupt.toml");
    let cases = [
        ("[safety]\nforce_stop_n = nan", "safety.force_stop_n"),
        ("[safety]\nforce_warn_n = nan", "safety.force_warn_n"),
        ("[safety]\nforce_stop_n = 1e9", "safety.force_stop_n"),
        (
            "[safety]\nmax_speed_m_per_s = 1e9",
            "safety.max_speed_m_per_s",
        ),
        (
            "[safety]\ntarget_timeout_s = inf",
            "safety.target_timeout_s",
        ),
        (
            "[gains]\ntranslational_stiffness_n_per_m = [1e9, 1e9, 1e9]",
            "gains.translational_stiffness_n_per_m[0]",
        ),
        (
            "[gains]\ntranslational_damping_ns_per_m = [-60.0, 60.0, 60.0]",
            "gains.translational_damping_ns_per_m[0]",
        ),
        ("[gains]\nforce_kp = 1e9", "gains.force_kp"),
        ("[gains]\ntarget_cutoff_hz = nan", "gains.target_cutoff_hz"),
        ("[sim]\ndt_s = 1e-7", "sim.dt_s"),
        ("[sim.contact]\nexponent = -1.5", "sim.contact.exponent"),
        (
            "[routine.sweep]\ndirection_world = [1.0, 0.0, 0.0]\nlength_m = 0.04\nspeed_m_per_s = 0.0",
            "routine.sweep.speed_m_per_s",
        ),
        (
            "[sim.ft_sensor]\nforce_noise_std_n = -0.1",
            "sim.ft_sensor.force_noise_std_n",
        ),
    ];
    for (section, key) in cases {
        std::fs::write(&path, format!("{text}\n{section}\n")).unwrap();
        let err = format!("{:#}", Scenario::load(&path).unwrap_err());
        assert!(
            err.contains("corrupt.toml") && err.contains(&format!("`{key}`")),
            "{section}: {err}"
        );
    }
    for (from, to, key) in [
        (
            "descend_speed_m_per_s = 0.01",
            "descend_speed_m_per_s = nan",
            "routine.descend_speed_m_per_s",
        ),
        ("hold_s = 20.0", "hold_s = inf", "routine.hold_s"),
        ("hold_s = 20.0", "hold_s = 1e12", "routine.hold_s"),
    ] {
        assert!(text.contains(from), "{from}");
        std::fs::write(&path, text.replace(from, to)).unwrap();
        let err = format!("{:#}", Scenario::load(&path).unwrap_err());
        assert!(
            err.contains("corrupt.toml") && err.contains(&format!("`{key}`")),
            "{to}: {err}"
        );
    }
}
