//! The haptic bridge against its reference client over loopback (motion in, wrench back), its packet
//! checks and session rules (pinning, restarts, the shared key, the e-stop, counters by reason), devices
//! lost mid-push, and the shipped device mappings (and corrupted copies of them).
//!
//! Sockets are real, on 127.0.0.1 only. Nothing sleeps and then asserts: every wait polls until a
//! condition holds and fails the test, naming the condition, once a deadline passes. The bridge's
//! time-outs are either driven by telling it the time (`poll_at`) or shortened and polled for; no
//! assertion is on timing.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::Path;
use std::time::{Duration, Instant};

use bevy::app::App;
use bevy::ecs::message::Messages;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use sono_sim::ft_sensor::Wrench;
use sono_teleop::haptic::{
    BridgeConfig, DEFAULT_ADDRESS, DevicePacket, E_STOP_BIT, FLAG_BYE, FLAG_HELLO, HapticBridge,
    HapticClient, HapticKey, Motion, POSE_BYTES, SessionFlag, SessionState, TWIST_BYTES,
};
use sono_teleop::mapping::{DeviceAction, DeviceMapping, DeviceState, Mapper};
use sono_teleop::plugin::{DeviceLost, Polled, Teleop, TeleopDevices, TeleopPlugin};

/// Long enough for any loopback datagram on a loaded machine; the tests never wait it out unless
/// something is broken.
const DEADLINE: Duration = Duration::from_secs(5);

fn bridge() -> HapticBridge {
    // Port 0: any free loopback port, so tests can run side by side.
    HapticBridge::bind("127.0.0.1:0").unwrap()
}

fn key(text: &str) -> HapticKey {
    HapticKey::from_text(text).unwrap()
}

fn twist(vx: f64) -> Motion {
    Motion::Twist {
        linear_m_per_s: Vector3::new(vx, 0.0, 0.0),
        angular_rad_per_s: Vector3::zeros(),
    }
}

/// Polls `b` until `done` holds, or fails the test, naming what it waited for, once the deadline
/// passes.
#[track_caller]
fn poll_until(b: &mut HapticBridge, what: &str, mut done: impl FnMut(&HapticBridge) -> bool) {
    let end = Instant::now() + DEADLINE;
    loop {
        b.poll();
        if done(b) {
            return;
        }
        assert!(
            Instant::now() <= end,
            "waited {DEADLINE:?} for {what}: session {:?}, peer {:?}, stats {:?}",
            b.session(),
            b.peer(),
            b.stats
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Polls `b` until a packet is accepted, or fails the test once the deadline passes.
#[track_caller]
fn wait_for(b: &mut HapticBridge) -> DevicePacket {
    let end = Instant::now() + DEADLINE;
    loop {
        if let Some(p) = b.poll() {
            return p;
        }
        assert!(
            Instant::now() <= end,
            "waited {DEADLINE:?} for a packet to be accepted: session {:?}, stats {:?}",
            b.session(),
            b.stats
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn vx(b: &HapticBridge) -> Option<f64> {
    b.state().axes.get("vx").copied()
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
    let p = wait_for(&mut b);
    assert_eq!(p.buttons, 0b101);
    assert_eq!(
        p.session,
        SessionFlag::Hello,
        "the first datagram says hello"
    );
    assert_eq!(b.peer(), Some(client.local_address().unwrap()));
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
    let fb = client.receive(DEADLINE).unwrap().expect("feedback arrives");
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
    poll_until(&mut b, "three packets accepted", |b| b.stats.accepted == 3);
    let s = b.state();
    assert!(
        (s.axes["vx"] - 0.1).abs() < 1e-9 && (s.axes["wz"] - 1.0).abs() < 1e-6,
        "{s:?}"
    );
}

#[test]
fn bad_packets_are_dropped_and_counted_by_reason() {
    let mut b = bridge();
    let client = HapticClient::connect(b.local_address()).unwrap();
    let good = DevicePacket::new(10, 0, 5, twist(0.01));
    let bytes = good.encode();
    assert_eq!(bytes.len(), TWIST_BYTES);
    let mut bad = Vec::new();
    bad.push(bytes[..20].to_vec()); // short
    bad.push(vec![0u8; POSE_BYTES + 1]); // long
    let mut magic = bytes.clone();
    magic[0] = b'X';
    bad.push(magic);
    let mut version = bytes.clone();
    version[4] = 1; // the old protocol
    bad.push(version);
    let mut kind = bytes.clone();
    kind[6] = 9;
    bad.push(kind);
    let mut flags = bytes.clone();
    flags[7] = FLAG_HELLO | FLAG_BYE;
    bad.push(flags);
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
    // Tagged, and this bridge has no key.
    bad.push(good.encode_keyed(Some(&key("a key the bridge lacks"))));
    for b in &bad {
        client.send_raw(b).unwrap();
    }
    client.send_raw(&bytes).unwrap(); // sequence 10: accepted, pins the client
    client.send_raw(&bytes).unwrap(); // sequence 10 again: stale
    // Another local socket, once the client is pinned: the wrong peer.
    let other = HapticClient::connect(b.local_address()).unwrap();
    other
        .send_packet(&DevicePacket::new(11, 0, 6, twist(0.02)))
        .unwrap();
    let total = bad.len() as u64 + 3;
    poll_until(&mut b, "every datagram accepted or dropped", |b| {
        b.stats.accepted + b.stats.dropped() == total
    });
    let s = b.stats;
    assert_eq!(s.accepted, 1, "{s:?}");
    assert_eq!(
        (
            s.bad_size,
            s.bad_magic,
            s.bad_version,
            s.bad_kind,
            s.bad_flags
        ),
        (2, 1, 1, 1, 1),
        "{s:?}"
    );
    assert_eq!((s.non_finite, s.out_of_range, s.stale), (1, 2, 1), "{s:?}");
    assert_eq!((s.bad_tag, s.wrong_peer), (1, 1), "{s:?}");
    assert_eq!(s.malformed(), 9);
    assert_eq!(s.dropped(), bad.len() as u64 + 2);
    assert_eq!(
        s.by_reason().iter().map(|(_, n)| n).sum::<u64>(),
        s.dropped()
    );
    // The status says it all, by reason.
    let status = b.status().to_string();
    assert!(
        status.contains("wrong peer 1")
            && status.contains("stale 1")
            && status.contains("bad tag 1"),
        "{status}"
    );
    assert!(
        b.last_error
            .unwrap()
            .to_string()
            .contains("not the pinned device")
    );
    let e = DevicePacket::decode(&{
        let mut v = bytes.clone();
        v[4] = 7;
        v
    })
    .unwrap_err();
    assert!(e.to_string().contains("version 7"), "{e}");
    // The good packet still drives.
    assert!((vx(&b).unwrap() - 0.01).abs() < 1e-12);
}

/// The attack of the issue: a second local socket sends sequence 0xFFFFFFFF (with and without a
/// hello) once the device is pinned.
#[test]
fn a_takeover_from_a_second_socket_does_not_take_the_session() {
    let mut b = bridge();
    let mut device = HapticClient::connect(b.local_address()).unwrap();
    let mut m = Mapper::new(DeviceMapping::shipped("haptic").unwrap());
    device.send(twist(0.05), 0, 1_000).unwrap();
    poll_until(&mut b, "the device's session", |b| b.is_active());
    let pinned = device.local_address().unwrap();

    let attacker = HapticClient::connect(b.local_address()).unwrap();
    for session in [SessionFlag::Hello, SessionFlag::Data] {
        attacker
            .send_packet(&DevicePacket {
                session,
                ..DevicePacket::new(u32::MAX, 0, 2_000, twist(-0.08))
            })
            .unwrap();
    }
    // The attacker's e-stop does not count either.
    attacker
        .send_packet(&DevicePacket::new(u32::MAX, E_STOP_BIT, 2_000, twist(0.0)))
        .unwrap();
    poll_until(
        &mut b,
        "the attacker's three datagrams dropped as the wrong peer",
        |b| b.stats.wrong_peer == 3,
    );
    assert_eq!(b.peer(), Some(pinned));
    assert!(!b.state().buttons.contains("e_stop"));
    assert!((vx(&b).unwrap() - 0.05).abs() < 1e-12, "the device's push");

    // The pinned device goes on with its own count and still drives.
    device.send(twist(0.04), 0, 3_000).unwrap();
    poll_until(&mut b, "the pinned device's second packet accepted", |b| {
        b.stats.accepted == 2
    });
    assert!((vx(&b).unwrap() - 0.04).abs() < 1e-12);
    let mapped = m.map(&b.state());
    assert!(
        (mapped.channels[0] - 0.4).abs() < 1e-9,
        "{:?}",
        mapped.channels
    );

    // Its feedback goes to it, not to the attacker (which the end of the test checks without
    // waiting out a timeout).
    let w = Wrench {
        force_n: Vector3::new(0.0, 0.0, -5.0),
        torque_nm: Vector3::zeros(),
    };
    b.send_feedback(&w, true, 7);
    let fb = device.receive(DEADLINE).unwrap().expect("feedback");
    assert_eq!((fb.wrench_probe, fb.sequence), (w, device.sequence()));

    // Its e-stop works even with a stale sequence number (and is counted as stale).
    device
        .send_packet(&DevicePacket::new(1, E_STOP_BIT, 4_000, twist(0.0)))
        .unwrap();
    poll_until(&mut b, "the stale e-stop counted as stale", |b| {
        b.stats.stale == 1
    });
    assert!(b.state().buttons.contains("e_stop"));
    assert!(m.map(&b.state()).pressed.contains(&DeviceAction::EStop));
    assert_eq!(b.stats.e_stops, 1);
    // And with a value the bridge drops (NaN), too.
    let mut nan = DevicePacket::new(2, E_STOP_BIT, 5_000, twist(0.0)).encode();
    nan[24..32].copy_from_slice(&f64::NAN.to_le_bytes());
    device.send_raw(&nan).unwrap();
    poll_until(&mut b, "the NaN e-stop dropped as non-finite", |b| {
        b.stats.non_finite == 1
    });
    assert!(b.state().buttons.contains("e_stop"));
    assert_eq!(b.peer(), Some(pinned), "still the device's session");

    // Nothing reached the attacker meanwhile. Once the pin is released (the bridge is told the time)
    // the attacker may take a session of its own; the first datagram it then reads must be the
    // feedback sent to it now, as loopback keeps the datagrams from one socket to another in order.
    // Feedback meant for the device would be read first.
    b.poll_at(Instant::now() + Duration::from_secs(10));
    assert_eq!((b.session(), b.peer()), (SessionState::Waiting, None));
    attacker
        .send_packet(&DevicePacket {
            session: SessionFlag::Hello,
            ..DevicePacket::new(1, 0, 6_000, twist(0.0))
        })
        .unwrap();
    let attacker_address = attacker.local_address().unwrap();
    poll_until(
        &mut b,
        "the attacker's session once the pin is released",
        |b| b.is_active() && b.peer() == Some(attacker_address),
    );
    b.send_feedback(&Wrench::default(), false, 8);
    let first = attacker
        .receive(DEADLINE)
        .unwrap()
        .expect("feedback reaches the attacker once it holds the session");
    assert_eq!(
        first.sim_time_ns, 8,
        "the attacker had feedback meant for the pinned device: {first:?}"
    );
}

#[test]
fn a_pinned_device_restarting_its_sequence_is_accepted() {
    let mut b = bridge();
    let mut device = HapticClient::connect(b.local_address()).unwrap();
    for i in 0..5 {
        device.send(twist(0.01), 0, i).unwrap();
    }
    poll_until(&mut b, "five packets accepted", |b| b.stats.accepted == 5);
    // The driver restarts: its count starts again at 1, with a hello.
    device.restart();
    device.send(twist(0.03), 0, 10).unwrap();
    poll_until(
        &mut b,
        "the restarted driver's first packet accepted",
        |b| b.stats.accepted == 6,
    );
    assert_eq!((b.stats.restarts, b.stats.stale), (1, 0));
    assert!((vx(&b).unwrap() - 0.03).abs() < 1e-12);
    let events = b.take_events();
    assert!(
        events.iter().any(|e| e.to_string().contains("restarted")),
        "{events:?}"
    );

    // Without a hello, after a gap: once lost, the next datagram starts a new count. (The bridge is
    // told the time: no waiting.)
    let later = Instant::now() + Duration::from_secs(1);
    b.poll_at(later);
    assert_eq!(b.session(), SessionState::Lost);
    assert!(vx(&b).is_none(), "a lost device pushes nothing");
    device
        .send_packet(&DevicePacket::new(1, 0, 20, twist(0.02)))
        .unwrap();
    poll_until(&mut b, "the packet after the loss accepted", |b| {
        b.stats.accepted == 7
    });
    assert_eq!(b.session(), SessionState::Active);
    assert_eq!(b.stats.restarts, 2);
    assert!((vx(&b).unwrap() - 0.02).abs() < 1e-12);

    // A driver restarted on a new port is another address: refused while the pin holds, accepted
    // once the pin is released after the silence.
    let mut restarted = HapticClient::connect(b.local_address()).unwrap();
    restarted.send(twist(0.01), 0, 30).unwrap();
    poll_until(&mut b, "the new port dropped as the wrong peer", |b| {
        b.stats.wrong_peer == 1
    });
    assert_eq!(b.peer(), Some(device.local_address().unwrap()));
    b.poll_at(Instant::now() + Duration::from_secs(10));
    assert_eq!((b.session(), b.peer()), (SessionState::Waiting, None));
    restarted.send(twist(0.01), 0, 40).unwrap();
    poll_until(&mut b, "the new port's session", |b| b.is_active());
    assert_eq!(b.peer(), Some(restarted.local_address().unwrap()));
    assert_eq!(b.stats.sessions, 2);
}

#[test]
fn a_wrong_key_or_tag_is_dropped_and_counted() {
    let shared = key("correct horse battery staple");
    let mut b = HapticBridge::bind_with(
        "127.0.0.1:0",
        BridgeConfig {
            key: Some(shared.clone()),
            ..BridgeConfig::default()
        },
    )
    .unwrap();
    assert!(
        b.status().keyed && b.status().warning.is_none(),
        "loopback: no warning"
    );
    // Before any device is pinned: another key, and no tag at all.
    let mut wrong =
        HapticClient::connect_with(b.local_address(), Some(key("the wrong key, long enough")))
            .unwrap();
    wrong.send(twist(0.05), 0, 1).unwrap();
    let mut plain = HapticClient::connect(b.local_address()).unwrap();
    plain.send(twist(0.05), E_STOP_BIT, 1).unwrap();
    poll_until(&mut b, "the wrong key and the missing tag dropped", |b| {
        b.stats.bad_tag == 2
    });
    assert_eq!((b.session(), b.stats.accepted), (SessionState::Waiting, 0));
    assert!(!b.state().buttons.contains("e_stop"), "unauthenticated");

    let mut device = HapticClient::connect_with(b.local_address(), Some(shared.clone())).unwrap();
    device.send(twist(0.02), 0, 2).unwrap();
    poll_until(&mut b, "the keyed device's session", |b| b.is_active());
    // Tagged feedback, checked by the client.
    b.send_feedback(&Wrench::default(), false, 3);
    device
        .receive(DEADLINE)
        .unwrap()
        .expect("tagged feedback arrives and checks with the device's key");

    // From the pinned socket: a byte altered after tagging, and another key's tag; an e-stop among them
    // does not count.
    let mut altered =
        DevicePacket::new(100, E_STOP_BIT, 4, twist(0.02)).encode_keyed(Some(&shared));
    altered[24..32].copy_from_slice(&0.9f64.to_le_bytes());
    device.send_raw(&altered).unwrap();
    let other =
        DevicePacket::new(101, 0, 5, twist(0.9)).encode_keyed(Some(&key("another key entirely")));
    device.send_raw(&other).unwrap();
    poll_until(
        &mut b,
        "the altered and the wrongly keyed datagrams dropped",
        |b| b.stats.bad_tag == 4,
    );
    assert!(!b.state().buttons.contains("e_stop"));
    assert!(
        (vx(&b).unwrap() - 0.02).abs() < 1e-12,
        "the tagged push holds"
    );
    assert_eq!(b.stats.dropped(), 4);
    assert!(b.last_error.unwrap().to_string().contains("tag"));
    // A well-tagged stale e-stop from the device works.
    device
        .send_packet(&DevicePacket::new(1, E_STOP_BIT, 6, twist(0.0)))
        .unwrap();
    poll_until(&mut b, "the stale e-stop counted as stale", |b| {
        b.stats.stale == 1
    });
    assert!(b.state().buttons.contains("e_stop"));
}

fn haptic_only() -> TeleopPlugin {
    TeleopPlugin {
        gamepad: false,
        keyboard: false,
        spacemouse: false,
        haptic_address: Some("127.0.0.1:0".into()),
    }
}

/// The hand force the devices ask for (assist mode, probe frame = world).
fn push_n(teleop: &Teleop) -> f64 {
    teleop
        .operator_input(&Isometry3::identity())
        .hand_wrench_world
        .force_n
        .norm()
}

/// Polls the devices until `done` holds, or fails the test, naming what it waited for, once the
/// deadline passes.
#[track_caller]
fn poll_devices_until(
    devices: &mut TeleopDevices,
    teleop: &mut Teleop,
    what: &str,
    mut done: impl FnMut(&Teleop, &Polled) -> bool,
) {
    let end = Instant::now() + DEADLINE;
    let mut t = 0.0;
    loop {
        t += 0.01;
        let polled = devices.poll_at(teleop, &BTreeSet::new(), t);
        if done(teleop, &polled) {
            return;
        }
        assert!(
            Instant::now() <= end,
            "waited {DEADLINE:?} for {what}: push {} N, haptic {:?}, status {:?}, lost {:?}",
            push_n(teleop),
            teleop.haptic,
            teleop.status,
            teleop.lost
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_haptic_device_lost_mid_push_drops_to_zero_and_is_reported() {
    let (mut devices, mut teleop) = TeleopDevices::open(&haptic_only());
    let address: SocketAddr = devices.haptic_bridge().expect("bridge").local_address();
    assert!(teleop.haptic.is_some(), "{:?}", teleop.status);
    teleop.enabled = true;

    // Closed mid-push (bye): zero from the poll that reads it.
    let mut device = HapticClient::connect(address).unwrap();
    device.send(twist(0.05), 0, 1).unwrap();
    poll_devices_until(&mut devices, &mut teleop, "the device's push", |t, _| {
        push_n(t) > 1.0
    });
    device.close(2).unwrap();
    let mut lost = Vec::new();
    poll_devices_until(
        &mut devices,
        &mut teleop,
        "the closed device reported lost, its push zero",
        |t, p| {
            lost = p.lost.clone();
            !lost.is_empty() && push_n(t) == 0.0
        },
    );
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert!(lost[0].device == "haptic" && lost[0].was_pushing && lost[0].driving);
    assert!(lost[0].reason.contains("closed"), "{}", lost[0].reason);

    // Silent mid-push: lost after the (shortened) timeout, zero at once, reported once.
    if let Some(b) = devices.haptic_bridge_mut() {
        b.set_timeouts(Duration::from_millis(50), Duration::from_secs(2));
    }
    device.send(twist(0.05), 0, 3).unwrap();
    poll_devices_until(
        &mut devices,
        &mut teleop,
        "the device's push again",
        |t, _| push_n(t) > 1.0,
    );
    let mut lost = Vec::new();
    poll_devices_until(
        &mut devices,
        &mut teleop,
        "the silent device reported lost, its push zero",
        |t, p| {
            lost = p.lost.clone();
            !lost.is_empty() && push_n(t) == 0.0
        },
    );
    assert!(
        lost[0].was_pushing && lost[0].reason.contains("no datagram"),
        "{lost:?}"
    );
    assert_eq!(teleop.lost.len(), 2);
    assert!(
        teleop
            .log
            .iter()
            .any(|l| l.contains("haptic lost mid-push")),
        "{:?}",
        teleop.log
    );
    let status = teleop.haptic.clone().unwrap();
    assert_eq!((status.session, status.stats.lost), (SessionState::Lost, 1));

    // The pinned device's stale e-stop still reaches the actions while lost.
    device
        .send_packet(&DevicePacket::new(1, E_STOP_BIT, 4, twist(0.0)))
        .unwrap();
    poll_devices_until(
        &mut devices,
        &mut teleop,
        "the lost device's e-stop among the actions",
        |_, p| p.actions.contains(&("haptic", DeviceAction::EStop)),
    );
}

#[test]
fn a_device_disconnected_mid_push_zeroes_the_input_on_the_next_update_and_sends_device_lost() {
    let mut app = App::new();
    app.add_plugins(TeleopPlugin::keyboard_only());
    app.finish();
    app.cleanup();
    let pad = {
        let mut devices = app.world_mut().non_send_mut::<TeleopDevices>();
        devices.add_virtual("pad", DeviceMapping::shipped("gamepad").unwrap())
    };
    app.world_mut().resource_mut::<Teleop>().enabled = true;
    let mut state = DeviceState::default();
    state.axes.insert("left_stick_x".into(), 1.0);
    pad.set(state);
    app.update();
    assert!(push_n(app.world().resource::<Teleop>()) > 1.0);
    assert_eq!(app.world().resource::<Messages<DeviceLost>>().len(), 0);

    pad.disconnect();
    app.update();
    assert!(
        push_n(app.world().resource::<Teleop>()) == 0.0,
        "no stale push"
    );
    let lost: Vec<DeviceLost> = app
        .world_mut()
        .resource_mut::<Messages<DeviceLost>>()
        .drain()
        .collect();
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert!(lost[0].device == "pad" && lost[0].was_pushing && lost[0].driving);
    let teleop = app.world().resource::<Teleop>();
    assert_eq!(teleop.lost, lost);
    assert!(
        teleop
            .status
            .iter()
            .any(|(n, s)| n == "pad" && s == "disconnected")
    );
    // Once only.
    app.update();
    assert!(app.world().resource::<Teleop>().lost.len() == 1);
}

#[test]
fn shipped_mappings_load_and_unknown_devices_are_named() {
    for name in ["gamepad", "keyboard", "spacemouse", "haptic"] {
        let m = DeviceMapping::shipped(name).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.device, name);
    }
    let haptic = DeviceMapping::shipped("haptic").unwrap();
    let config = BridgeConfig::with_key(haptic.bridge.as_ref(), None).unwrap();
    assert!(config.key.is_none() && config.lost_after < config.release_after);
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

#[test]
fn the_shared_key_comes_from_the_key_file_beside_the_mapping() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(sono_sim::assets::dir().join("devices/haptic.toml"))
        .unwrap()
        .replace("[bridge]", "[bridge]\nkey_file = \"haptic.key\"");
    let path = dir.path().join("haptic.toml");
    std::fs::write(&path, text).unwrap();
    std::fs::write(dir.path().join("haptic.key"), "a secret of twenty bytes\n").unwrap();
    let m = DeviceMapping::load(&path).unwrap();
    let config = BridgeConfig::with_key(m.bridge.as_ref(), None).unwrap();
    assert_eq!(config.key, Some(key("a secret of twenty bytes")));
    // The environment's key wins over the file.
    let config =
        BridgeConfig::with_key(m.bridge.as_ref(), Some(key("the environment's key"))).unwrap();
    assert_eq!(config.key, Some(key("the environment's key")));
    // A key too short is refused, naming the file.
    std::fs::write(dir.path().join("haptic.key"), "short").unwrap();
    let e = BridgeConfig::with_key(m.bridge.as_ref(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("haptic.key") && e.contains("16"), "{e}");
    // Bridge settings are for the haptic mapping only, and checked.
    let pad = std::fs::read_to_string(sono_sim::assets::dir().join("devices/gamepad.toml"))
        .unwrap()
        + "[bridge]\nlost_after_s = 0.001\n";
    let e = DeviceMapping::parse(Path::new("pad.toml"), &pad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("pad.toml") && e.contains("`bridge`") && e.contains("`bridge.lost_after_s`"),
        "{e}"
    );
}

/// Every numeric key of a table, dotted (`scales.force_n`).
fn numeric_keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Float(_) | toml::Value::Integer(_) => out.push(key),
            toml::Value::Table(inner) => numeric_keys(inner, &key, out),
            _ => {}
        }
    }
}

fn set_key(t: &mut toml::Table, key: &str, value: f64) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap();
    let mut table = t;
    for p in parts {
        table = table
            .get_mut(p)
            .and_then(toml::Value::as_table_mut)
            .unwrap();
    }
    table.insert(last.into(), toml::Value::Float(value));
}

#[test]
fn corrupted_copies_of_each_shipped_mapping_name_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for name in ["gamepad", "keyboard", "spacemouse", "haptic"] {
        let shipped = sono_sim::assets::dir().join(format!("devices/{name}.toml"));
        let table: toml::Table = std::fs::read_to_string(&shipped).unwrap().parse().unwrap();
        let mut keys = Vec::new();
        numeric_keys(&table, "", &mut keys);
        assert!(keys.len() >= 9, "{name}: {keys:?}");
        for key in &keys {
            for bad in [f64::NAN, -1.0, 1e9, f64::INFINITY] {
                let mut t = table.clone();
                set_key(&mut t, key, bad);
                let file = format!("corrupt-{name}.toml");
                let path = dir.path().join(&file);
                std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
                let e = match DeviceMapping::load(&path) {
                    Ok(_) => panic!("{name}: `{key}` = {bad} was accepted"),
                    Err(e) => e.to_string(),
                };
                assert!(
                    e.contains(&file) && e.contains(&format!("`{key}`")),
                    "{name}: `{key}` = {bad}: {e}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "{checked}");
}
