//! Every shipped asset loads, and bad scenario files give errors that name the file and the key.

use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;
use sonodojo_headless::scenario::Scenario;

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
        sonodojo_headless::scan::ScanApp::new(&scenario, None).unwrap_err()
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
