//! Teleoperation through the plugin in the scan app: keys held in the window move the probe in assist
//! mode (hand wrench, the force loop keeps the contact) and in teleop mode (probe twist); with no key
//! held, the resting hand keeps the probe where it was left.

use sono_control::routine::Phase;
use sono_control::target::DriveMode;
use sono_scan::decide::ActiveDecider;
use sono_scan::scan::ScanApp;
use sono_scan::scenario::Scenario;
use sono_scan::task::Task;
use sono_teleop::plugin::{KeyboardKeys, Teleop, TeleopPlugin};

fn app_in_contact() -> ScanApp {
    let scenario = Scenario::find("carotid_demo").unwrap();
    let subject = scenario.subject.resolve().unwrap();
    app_on(scenario, subject)
}

/// `scenario` on `subject` with the keyboard, in contact, the operator behind the door.
fn app_on(scenario: Scenario, subject: sono_sim::subject::Subject) -> ScanApp {
    let id = subject.id.clone();
    let mut scan = ScanApp::with_extras(&scenario, subject, None, |app| {
        app.add_plugins(TeleopPlugin::keyboard_only());
    })
    .unwrap();
    while scan.routine().phase() != Phase::Hold {
        scan.update().unwrap();
        assert!(scan.sim().state().time_s < 60.0, "no contact");
    }
    for _ in 0..100 {
        scan.update().unwrap();
    }
    // The operator behind the decision door from now: it hands over in assist mode at the next step.
    let operator = ActiveDecider::operator(Task::Carotid, id, scenario.seed);
    scan.app.world_mut().insert_resource(operator);
    scan
}

fn hold_keys(scan: &mut ScanApp, keys: &[&str], seconds: f64) -> (f64, f64) {
    scan.app.world_mut().resource_mut::<KeyboardKeys>().0 =
        keys.iter().map(|k| k.to_string()).collect();
    let mut worst_force_error: f64 = 0.0;
    let steps = (seconds / 0.01) as usize;
    for i in 0..steps {
        scan.update().unwrap();
        if i > steps / 4 {
            let f = scan.sim().state().true_pressing_force_n();
            worst_force_error = worst_force_error.max((f - 5.0).abs());
        }
    }
    (worst_force_error, scan.sim().state().time_s)
}

#[test]
fn keys_move_the_probe_in_assist_and_in_teleop_mode() {
    let mut scan = app_in_contact();
    {
        let mut t = scan.app.world_mut().resource_mut::<Teleop>();
        t.enabled = true;
        t.mode = DriveMode::Assist;
    }
    // Assist (the plugin gives the controller zero stiffness and damping but the force loop).
    let p0 = scan.sim().state().world_from_probe;
    let (force_error, _) = hold_keys(&mut scan, &["KeyD"], 1.0);
    let p1 = scan.sim().state().world_from_probe;
    let moved = p0.inverse() * p1;
    eprintln!(
        "assist, KeyD for 1 s: moved {:.1} mm along the array, {:.1} mm across; force within {force_error:.2} N of 5 N",
        moved.translation.x * 1e3,
        moved.translation.y * 1e3
    );
    assert!(moved.translation.x > 0.005, "{:?}", moved.translation);
    assert!(moved.translation.y.abs() < 0.5 * moved.translation.x);
    assert!(force_error < 1.0, "{force_error}");
    hold_keys(&mut scan, &[], 0.5);

    // Teleop: KeyW drives the probe along its elevation axis at 10 mm/s.
    scan.app.world_mut().resource_mut::<Teleop>().mode = DriveMode::Teleop;
    let p0 = scan.sim().state().world_from_probe;
    hold_keys(&mut scan, &["KeyW"], 1.0);
    let moved = p0.inverse() * scan.sim().state().world_from_probe;
    eprintln!(
        "teleop, KeyW for 1 s: moved {:.1} mm along elevation, {:.1} mm along the array",
        moved.translation.y * 1e3,
        moved.translation.x * 1e3
    );
    assert!(moved.translation.y > 0.005, "{:?}", moved.translation);
    // The clutch held: no motion.
    hold_keys(&mut scan, &[], 0.5);
    let p0 = scan.sim().state().world_from_probe;
    hold_keys(&mut scan, &["KeyW", "ShiftLeft"], 1.0);
    let moved = p0.inverse() * scan.sim().state().world_from_probe;
    assert!(
        moved.translation.vector.norm() < 0.002,
        "{:?}",
        moved.translation
    );
}

/// Fault injection: a gamepad unplugged while its stick pushes the probe in assist mode. Its push stops
/// at once, the supervisor logs `DeviceLost` and holds the pose, and the contact stays under the limit.
#[test]
fn a_device_lost_mid_push_holds_the_pose_with_a_safety_event() {
    use sono_control::safety::{SafetyKind, SafetyState};
    use sono_teleop::mapping::{DeviceMapping, DeviceState};
    use sono_teleop::plugin::TeleopDevices;
    let mut scan = app_in_contact();
    {
        let mut t = scan.app.world_mut().resource_mut::<Teleop>();
        t.enabled = true;
        t.mode = DriveMode::Assist;
    }
    let pad = scan
        .app
        .world_mut()
        .non_send_mut::<TeleopDevices>()
        .add_virtual("pad", DeviceMapping::shipped("gamepad").unwrap());
    let mut state = DeviceState::default();
    state.axes.insert("left_stick_x".into(), 1.0);
    pad.set(state);
    hold_keys(&mut scan, &[], 0.5);
    assert!(scan.safety().log.is_empty(), "{:?}", scan.safety().log);
    pad.disconnect();
    let (_, _) = hold_keys(&mut scan, &[], 1.0);
    let log = &scan.safety().log;
    assert_eq!(
        log.iter().map(|e| e.kind).collect::<Vec<_>>(),
        vec![SafetyKind::DeviceLost],
        "{log:?}"
    );
    assert!(matches!(
        scan.safety().supervisor.state(),
        SafetyState::Holding(_)
    ));
    let speed = sono_tests::probe_speed(&scan);
    let force = scan.sim().state().true_pressing_force_n();
    assert!(speed < 0.005 && force < 20.0, "{speed} m/s, {force} N");
    println!("device lost: {}", log[0].message);
}

/// A resting hand: in assist mode with no key held the probe stays where the operator left it, in
/// place and in orientation. On the first carotid exercise's subject the neck slopes under the probe:
/// with the hand's damping alone, the pressing force slid the probe off the neck (11 cm in 10 s, out of
/// the workspace) while the trainee did nothing. A push moves it still, and at rest it holds again.
#[test]
fn a_resting_hand_holds_the_probe_in_assist_mode() {
    let exercise = sono_scan::exercise::Exercise::find("carotid-1-normal").unwrap();
    let (subject, _) = exercise.subject.resolve().unwrap();
    let scenario =
        sono_scan::task::demo_scenario(Task::Carotid, &subject, exercise.setup.seed).unwrap();
    let mut scan = app_on(scenario, subject);
    {
        let mut t = scan.app.world_mut().resource_mut::<Teleop>();
        t.enabled = true;
        t.mode = DriveMode::Assist;
    }
    let still = |scan: &mut ScanApp, seconds: f64| {
        let p0 = scan.sim().state().world_from_probe;
        let (force_error, _) = hold_keys(scan, &[], seconds);
        let moved = p0.inverse() * scan.sim().state().world_from_probe;
        (moved, force_error)
    };
    let (moved, force_error) = still(&mut scan, 8.0);
    eprintln!(
        "at rest 8 s: moved {:.2} mm, turned {:.2} deg; force within {force_error:.2} N of 5 N",
        moved.translation.vector.norm() * 1e3,
        moved.rotation.angle().to_degrees()
    );
    assert!(
        moved.translation.vector.norm() < 0.002,
        "{:?}",
        moved.translation
    );
    assert!(moved.rotation.angle() < 2f64.to_radians(), "{moved}");
    assert!(force_error < 1.0, "{force_error}");
    let p0 = scan.sim().state().world_from_probe;
    hold_keys(&mut scan, &["KeyD"], 1.0);
    let pushed = p0.inverse() * scan.sim().state().world_from_probe;
    assert!(pushed.translation.x > 0.005, "{:?}", pushed.translation);
    hold_keys(&mut scan, &[], 0.5);
    let (moved, _) = still(&mut scan, 4.0);
    assert!(
        moved.translation.vector.norm() < 0.002,
        "after the push: {:?}",
        moved.translation
    );
}
