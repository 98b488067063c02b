//! The haptic bridge against its reference client over loopback, its packet checks, and the shipped
//! device mappings.

use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use sono_sim::ft_sensor::Wrench;
use sono_teleop::haptic::{
    DEFAULT_ADDRESS, DevicePacket, HapticBridge, HapticClient, Motion, POSE_BYTES, TWIST_BYTES,
};
use sono_teleop::mapping::{DeviceAction, DeviceMapping, Mapper};

fn bridge() -> HapticBridge {
    // Port 0: any free loopback port, so tests can run side by side.
    HapticBridge::bind("127.0.0.1:0").unwrap()
}

fn wait_for(bridge: &mut HapticBridge) -> Option<DevicePacket> {
    for _ in 0..200 {
        if let Some(p) = bridge.poll() {
            return Some(p);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

#[test]
fn the_reference_client_drives_the_bridge_and_gets_the_wrench_back() {
    assert!(
        DEFAULT_ADDRESS.starts_with("127.0.0.1:"),
        "loopback by default"
    );
    let mut b = bridge();
    let mut client = HapticClient::connect(b.local_address()).unwrap();
    client
        .send(
            Motion::Twist {
                linear_m_per_s: Vector3::new(0.05, -0.02, 0.0),
                angular_rad_per_s: Vector3::new(0.0, 0.0, 0.3),
            },
            0b101, // clutch and mark
            1_000,
        )
        .unwrap();
    let p = wait_for(&mut b).expect("the packet arrives");
    assert_eq!(p.buttons, 0b101);
    let s = b.state();
    assert!((s.axes["vx"] - 0.05).abs() < 1e-12 && (s.axes["wz"] - 0.3).abs() < 1e-12);
    assert!(s.buttons.contains("clutch") && s.buttons.contains("mark"));

    // Mapped with the shipped haptic mapping: full scale 0.1 m/s, so half the channel.
    let mut m = Mapper::new(DeviceMapping::shipped("haptic").unwrap());
    let mapped = m.map(&s);
    assert!(
        (mapped.channels[0] - 0.5).abs() < 1e-9,
        "{:?}",
        mapped.channels
    );
    assert!(mapped.clutch && mapped.pressed.contains(&DeviceAction::Mark));

    let w = Wrench {
        force_n: Vector3::new(0.1, -0.2, -5.0),
        torque_nm: Vector3::new(0.01, 0.0, -0.02),
    };
    b.send_feedback(&w, true, 42_000_000);
    let fb = client
        .receive(Duration::from_secs(2))
        .unwrap()
        .expect("feedback arrives");
    assert_eq!(fb.wrench_probe, w);
    assert!(fb.in_contact && fb.sequence == p.sequence && fb.sim_time_ns == 42_000_000);

    // A pose device: its twist comes from successive poses.
    let q0 = UnitQuaternion::identity();
    client
        .send(
            Motion::Pose {
                position_m: Vector3::new(0.0, 0.0, 0.0),
                orientation: q0,
            },
            0,
            10_000_000,
        )
        .unwrap();
    client
        .send(
            Motion::Pose {
                position_m: Vector3::new(0.001, 0.0, 0.0),
                orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01),
            },
            0,
            20_000_000,
        )
        .unwrap();
    std::thread::sleep(Duration::from_millis(20));
    b.poll();
    let s = b.state();
    assert!(
        (s.axes["vx"] - 0.1).abs() < 1e-9 && (s.axes["wz"] - 1.0).abs() < 1e-6,
        "{s:?}"
    );
}

#[test]
fn bad_packets_are_dropped_and_counted_by_reason() {
    let mut b = bridge();
    let mut client = HapticClient::connect(b.local_address()).unwrap();
    let good = DevicePacket {
        sequence: 10,
        buttons: 0,
        time_ns: 5,
        motion: Motion::Twist {
            linear_m_per_s: Vector3::new(0.01, 0.0, 0.0),
            angular_rad_per_s: Vector3::zeros(),
        },
    };
    let bytes = good.encode();
    assert_eq!(bytes.len(), TWIST_BYTES);
    let mut bad = Vec::new();
    bad.push(bytes[..20].to_vec()); // short
    bad.push(vec![0u8; POSE_BYTES + 1]); // long
    let mut magic = bytes.clone();
    magic[0] = b'X';
    bad.push(magic);
    let mut version = bytes.clone();
    version[4] = 2;
    bad.push(version);
    let mut kind = bytes.clone();
    kind[6] = 9;
    bad.push(kind);
    let mut nan = bytes.clone();
    nan[24..32].copy_from_slice(&f64::NAN.to_le_bytes());
    bad.push(nan);
    let mut fast = bytes.clone();
    fast[24..32].copy_from_slice(&5.0f64.to_le_bytes());
    bad.push(fast);
    let pose = DevicePacket {
        motion: Motion::Pose {
            position_m: Vector3::zeros(),
            orientation: UnitQuaternion::identity(),
        },
        ..good
    };
    let mut not_unit = pose.encode();
    not_unit[48..56].copy_from_slice(&2.0f64.to_le_bytes()); // w = 2
    bad.push(not_unit);
    for b in &bad {
        client.send_raw(b).unwrap();
    }
    client.send_raw(&bytes).unwrap(); // sequence 10: accepted
    client.send_raw(&bytes).unwrap(); // sequence 10 again: stale
    std::thread::sleep(Duration::from_millis(30));
    b.poll();
    let s = b.stats;
    assert_eq!(s.accepted, 1, "{s:?}");
    assert_eq!(
        (s.bad_size, s.bad_magic, s.bad_version, s.bad_kind),
        (2, 1, 1, 1),
        "{s:?}"
    );
    assert_eq!((s.non_finite, s.out_of_range, s.stale), (1, 2, 1), "{s:?}");
    assert_eq!(s.dropped(), bad.len() as u64 + 1);
    // The last error says what was wrong.
    assert!(b.last_error.unwrap().to_string().contains("sequence"));
    let e = DevicePacket::decode(&{
        let mut v = bytes.clone();
        v[4] = 7;
        v
    })
    .unwrap_err();
    assert!(e.to_string().contains("version 7"), "{e}");
    // The good packet still drives; the client's own sequence goes on.
    assert!((b.state().axes["vx"] - 0.01).abs() < 1e-12);
    client.send(good.motion, 0, 6).unwrap();
}

#[test]
fn shipped_mappings_load_and_unknown_devices_are_named() {
    for name in ["gamepad", "keyboard", "spacemouse", "haptic"] {
        let m = DeviceMapping::shipped(name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.device, name);
    }
    let e = DeviceMapping::shipped("joystick9").unwrap_err().to_string();
    assert!(
        e.contains("joystick9.toml") && e.contains("cannot read"),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pad.toml");
    let text = std::fs::read_to_string(sono_sim::assets::dir().join("devices/gamepad.toml"))
        .unwrap()
        .replace("deadzone = 0.12", "deadzone = 1.5");
    std::fs::write(&path, text).unwrap();
    let e = DeviceMapping::load(&path).unwrap_err().to_string();
    assert!(e.contains("pad.toml") && e.contains("deadzone"), "{e}");
    let e = HapticBridge::bind("127.0.0.1:99999")
        .unwrap_err()
        .to_string();
    assert!(e.contains("127.0.0.1:99999"), "{e}");
}
