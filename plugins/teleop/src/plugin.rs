//! The Bevy side: polls the devices once per frame, maps them, and in the fixed pipeline's `Decide`
//! writes the operator's command (assist: hand wrench and force target; teleop: the probe twist, which
//! the decision door turns into the target). Button actions go out as [`DeviceActionMessage`]s for the recorder and the UI; the
//! e-stop goes straight to the safety supervisor.
//!
//! # A device lost mid-push
//!
//! A gamepad that disconnects, a SpaceMouse that is unplugged or stops reporting while deflected, a
//! haptic device that says bye or sends nothing for the bridge's timeout: from the poll that notices,
//! the device contributes nothing (its hand wrench and twist are zero in the very next `Decide`), and
//! the plugin reports it once:
//! - a [`DeviceLost`] Bevy message (device, simulation time, whether it was pushing, whether the devices
//!   were driving, why), for the pipeline: the safety supervisor can raise its own event from it;
//! - the same in [`Teleop::lost`] (the session's losses, newest last) and a line in [`Teleop::log`].

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

use bevy::app::{App, FixedUpdate, Plugin, PreUpdate};
use bevy::ecs::message::{Message, MessageWriter};
use bevy::ecs::prelude::*;
use nalgebra::{Isometry3, Vector3};
use sono_control::filters::ProbeMotion;
use sono_control::plugin::{ControlSystems, OperatorCommand, SafetyRequest};
use sono_control::safety::SafetyKind;
use sono_control::target::{DriveMode, OperatorInput};
use sono_sim::ft_sensor::Wrench;
use sono_sim::plugin::{Sim, SimSystems};

#[cfg(feature = "hardware")]
use crate::gamepad::{GamepadSource, GamepadStatus};
use crate::haptic::{BridgeConfig, BridgeEvent, BridgeStatus, HapticBridge};
use crate::mapping::{
    DeviceAction, DeviceMapping, DeviceState, ForceSteps, Mapped, Mapper, Scales, keyboard_state,
    operator_input,
};
#[cfg(feature = "hardware")]
use crate::spacemouse::SpaceMouse;

/// Which devices to open. A device that is absent is reported in [`Teleop::status`], never fatal.
#[derive(Debug, Clone)]
pub struct TeleopPlugin {
    pub gamepad: bool,
    pub keyboard: bool,
    pub spacemouse: bool,
    /// Address of the haptic bridge (loopback by default), or none.
    pub haptic_address: Option<String>,
}

impl Default for TeleopPlugin {
    fn default() -> Self {
        Self {
            gamepad: true,
            keyboard: true,
            spacemouse: true,
            haptic_address: Some(crate::haptic::DEFAULT_ADDRESS.into()),
        }
    }
}

impl TeleopPlugin {
    /// The keyboard alone: no gamepad, SpaceMouse or haptic bridge is opened.
    pub fn keyboard_only() -> Self {
        Self {
            gamepad: false,
            keyboard: true,
            spacemouse: false,
            haptic_address: None,
        }
    }
}

enum SourceKind {
    #[cfg(feature = "hardware")]
    Gamepad(Box<GamepadSource>),
    Keyboard,
    #[cfg(feature = "hardware")]
    SpaceMouse(SpaceMouse),
    Haptic(Box<HapticBridge>),
    Virtual(VirtualDevice),
}

/// A device fed by code (a test, a remote UI, a script): [`VirtualDevice::set`] its reading, or
/// [`VirtualDevice::disconnect`] it, from anywhere; the plugin reads it each frame like any device. Add
/// one with [`TeleopDevices::add_virtual`].
#[derive(Clone, Debug, Default)]
pub struct VirtualDevice(Arc<Mutex<Option<DeviceState>>>);

impl VirtualDevice {
    /// Connected, reading `state` until the next call.
    pub fn set(&self, state: DeviceState) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(state);
    }

    /// Gone: the next poll reads nothing from it and reports it lost.
    pub fn disconnect(&self) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }

    fn read(&self) -> Option<DeviceState> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// What the status says of a device this build cannot use.
#[cfg(not(feature = "hardware"))]
const NOT_BUILT_IN: &str =
    "not built in: build with the `hardware` feature (needs libudev-dev), as the app does";

/// A device error without the device's name in front (the status line already names it).
#[cfg(feature = "hardware")]
fn message(e: crate::error::TeleopError) -> String {
    match e {
        crate::error::TeleopError::Device { message, .. } => message,
        other => other.to_string(),
    }
}

struct Source {
    name: &'static str,
    kind: SourceKind,
    mapper: Mapper,
    /// It gave a reading at the last poll.
    connected: bool,
    /// Its channels were off zero (clutch released) at the last poll.
    pushing: bool,
}

/// The open devices. Device handles are not thread-safe, so this is a main-thread (non-send) resource;
/// what they read is copied into [`Teleop`] each frame.
pub struct TeleopDevices {
    sources: Vec<Source>,
}

impl std::fmt::Debug for TeleopDevices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<_> = self.sources.iter().map(|s| s.name).collect();
        f.debug_struct("TeleopDevices")
            .field("sources", &names)
            .finish()
    }
}

/// One device's reading this frame.
#[derive(Clone, Debug)]
struct DeviceFrame {
    scales: Scales,
    mapped: Mapped,
}

/// The keys held in the window (the app fills it from Bevy's keyboard input, by key code names such as
/// `KeyW`).
#[derive(Resource, Debug, Default, Clone)]
pub struct KeyboardKeys(pub BTreeSet<String>);

/// A device button went down.
#[derive(Message, Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceActionMessage {
    pub device: &'static str,
    pub action: DeviceAction,
}

/// A device that was connected is gone (unplugged, silent, or closed its session). Written by the
/// teleop plugin once per loss, in `PreUpdate`; from that frame on the device's input is zero. The same
/// record goes to [`Teleop::lost`].
#[derive(Message, Debug, Clone, PartialEq)]
pub struct DeviceLost {
    /// The device, by its mapping's name (`gamepad`, `spacemouse`, `haptic`, or a virtual device's).
    pub device: String,
    /// Simulation time when the plugin noticed (s; 0 when polled without a simulation).
    pub time_s: f64,
    /// Its channels were off zero when it went: a push was cut.
    pub was_pushing: bool,
    /// The devices were driving the probe ([`Teleop::enabled`]).
    pub driving: bool,
    /// What happened, for the log.
    pub reason: String,
}

impl std::fmt::Display for DeviceLost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = match (self.was_pushing, self.driving) {
            (true, true) => " mid-push (its push is dropped)",
            (true, false) => " while deflected (the devices were not driving)",
            (false, _) => "",
        };
        write!(
            f,
            "{:.2} s: {} lost{what}: {}",
            self.time_s, self.device, self.reason
        )
    }
}

/// What one poll of the devices gave.
#[derive(Debug, Default, Clone)]
pub struct Polled {
    /// Buttons that went down, by device.
    pub actions: Vec<(&'static str, DeviceAction)>,
    /// Devices lost at this poll.
    pub lost: Vec<DeviceLost>,
}

/// At most this many entries are kept in [`Teleop::lost`] and [`Teleop::log`] (the oldest go).
pub const MAX_LOG: usize = 1024;

fn push_capped<T>(v: &mut Vec<T>, item: T) {
    if v.len() >= MAX_LOG {
        v.remove(0);
    }
    v.push(item);
}

/// The devices, what they say, and whether they drive the probe.
#[derive(Resource)]
pub struct Teleop {
    frames: Vec<DeviceFrame>,
    /// What the devices drive when enabled: assist (hand wrench) or teleop (twist).
    pub mode: DriveMode,
    /// The devices drive the probe (otherwise a policy or routine does, and they only send actions).
    pub enabled: bool,
    /// One line per device, for the status bar: connected, or why not.
    pub status: Vec<(String, String)>,
    /// The haptic bridge's session, counters by drop reason and last error, when it is open.
    pub haptic: Option<BridgeStatus>,
    /// Every device lost this session, newest last (see [`DeviceLost`]).
    pub lost: Vec<DeviceLost>,
    /// What happened to the devices, newest last: losses, the haptic session's pins and restarts,
    /// warnings (at most [`MAX_LOG`]; [`Teleop::log_since`] reads what is new).
    pub log: Vec<String>,
    /// Log lines dropped from the front to keep [`MAX_LOG`].
    log_dropped: usize,
    pub force_target_n: f64,
    /// The probe's velocity as a hand feels it, for the hand's damping.
    motion: ProbeMotion,
    /// Where the hand came to rest on the probe (assist mode, no device pushing): it holds it there.
    rest: Option<Isometry3<f64>>,
}

/// A device stands in for the sonographer's hand, so in assist mode it adds a hand's damping to its
/// push: a held key or a deflected stick then moves the probe at a steady speed instead of
/// accelerating it (the robot itself has no stiffness or damping in assist mode).
pub const HAND_DAMPING_N_S_PER_M: f64 = 100.0;
pub const HAND_ANGULAR_DAMPING_NM_S_PER_RAD: f64 = 0.5;

/// A hand at rest on the probe holds it: with no device pushing, it pulls the probe back to where it
/// came to rest, in place and in orientation, as a sonographer's hand does when it stops moving.
/// Without it the robot's zero stiffness in assist mode let the pressing force slide the probe down a
/// sloped skin while the operator did nothing (11 cm in 10 s on the first carotid exercise's subject).
/// About a human arm's endpoint stiffness at rest (a few hundred to a thousand N/m); with the hand's
/// damping above, overdamped on the arm's effective mass.
pub const HAND_REST_STIFFNESS_N_PER_M: f64 = 500.0;
pub const HAND_REST_STIFFNESS_NM_PER_RAD: f64 = 2.0;

/// The resting hand's pull (world frame, about the probe face centre) back to `rest`, which it sets to
/// the probe's pose when the hand comes to rest; none, and `rest` forgotten, while a device pushes.
pub fn resting_hand(
    rest: &mut Option<Isometry3<f64>>,
    world_from_probe: &Isometry3<f64>,
    pushing: bool,
) -> Wrench {
    if pushing {
        *rest = None;
        return Wrench::ZERO;
    }
    let r = *rest.get_or_insert(*world_from_probe);
    Wrench {
        force_n: -HAND_REST_STIFFNESS_N_PER_M
            * (world_from_probe.translation.vector - r.translation.vector),
        torque_nm: -HAND_REST_STIFFNESS_NM_PER_RAD
            * (world_from_probe.rotation * r.rotation.inverse()).scaled_axis(),
    }
}

impl std::fmt::Debug for Teleop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Teleop")
            .field("mode", &self.mode)
            .field("enabled", &self.enabled)
            .field("status", &self.status)
            .field("haptic", &self.haptic)
            .field("lost", &self.lost)
            .finish_non_exhaustive()
    }
}

impl TeleopDevices {
    /// Opens what `plugin` asks for with the shipped mappings; absent devices are listed in the status.
    pub fn open(plugin: &TeleopPlugin) -> (Self, Teleop) {
        let mut sources = Vec::new();
        let mut status = Vec::new();
        let mut add = |name: &'static str, kind: Result<SourceKind, String>| {
            let mapping = DeviceMapping::shipped(name).map_err(|e| e.to_string());
            match (kind, mapping) {
                (Ok(kind), Ok(mapping)) => {
                    status.push((name.to_string(), "ready".to_string()));
                    sources.push(Source {
                        name,
                        kind,
                        mapper: Mapper::new(mapping),
                        connected: false,
                        pushing: false,
                    });
                }
                (Err(e), _) | (_, Err(e)) => status.push((name.to_string(), e)),
            }
        };
        if plugin.gamepad {
            #[cfg(feature = "hardware")]
            add(
                "gamepad",
                GamepadSource::new()
                    .map(|g| SourceKind::Gamepad(Box::new(g)))
                    .map_err(message),
            );
            #[cfg(not(feature = "hardware"))]
            add("gamepad", Err(NOT_BUILT_IN.into()));
        }
        if plugin.keyboard {
            add("keyboard", Ok(SourceKind::Keyboard));
        }
        if plugin.spacemouse {
            #[cfg(feature = "hardware")]
            add(
                "spacemouse",
                SpaceMouse::open_first()
                    .map(SourceKind::SpaceMouse)
                    .map_err(message),
            );
            #[cfg(not(feature = "hardware"))]
            add("spacemouse", Err(NOT_BUILT_IN.into()));
        }
        if let Some(address) = &plugin.haptic_address {
            // The bridge's timeouts and key come from the haptic mapping (and SONODOJO_HAPTIC_KEY).
            let bridge = DeviceMapping::shipped("haptic")
                .and_then(|m| BridgeConfig::from_settings(m.bridge.as_ref()))
                .and_then(|config| HapticBridge::bind_with(address, config))
                .map(|b| SourceKind::Haptic(Box::new(b)))
                .map_err(|e| e.to_string());
            add("haptic", bridge);
        }
        let mut log = Vec::new();
        let mut haptic = None;
        for s in &sources {
            if let SourceKind::Haptic(h) = &s.kind {
                let st = h.status();
                if let Some(w) = &st.warning {
                    log.push(format!("haptic: warning: {w}"));
                }
                haptic = Some(st);
            }
        }
        (
            Self { sources },
            Teleop {
                frames: Vec::new(),
                mode: DriveMode::Assist,
                enabled: false,
                status,
                haptic,
                lost: Vec::new(),
                log,
                log_dropped: 0,
                force_target_n: 5.0,
                motion: ProbeMotion::new(0.02),
                rest: None,
            },
        )
    }

    /// Polls every device, maps it into `teleop`, and returns the actions pressed this frame (for
    /// callers without a simulation: losses are stamped 0 s; see [`TeleopDevices::poll_at`]).
    pub fn poll(
        &mut self,
        teleop: &mut Teleop,
        keys: &BTreeSet<String>,
    ) -> Vec<(&'static str, DeviceAction)> {
        self.poll_at(teleop, keys, 0.0).actions
    }

    /// Polls every device at simulation time `time_s`, maps it into `teleop`, and returns the actions
    /// pressed and the devices lost (also recorded in [`Teleop::lost`] and [`Teleop::log`]). A lost
    /// device's input is zero from this poll on.
    pub fn poll_at(&mut self, teleop: &mut Teleop, keys: &BTreeSet<String>, time_s: f64) -> Polled {
        let mut out = Polled::default();
        teleop
            .status
            .retain(|(n, _)| !self.sources.iter().any(|s| s.name == n));
        teleop.frames.clear();
        for s in &mut self.sources {
            // The reading (none: not connected), the status line, whether it is connected, and why it
            // was lost if it was.
            let mut lost_because: Option<String> = None;
            let (state, line, connected): (Option<DeviceState>, String, bool) = match &mut s.kind {
                #[cfg(feature = "hardware")]
                SourceKind::Gamepad(g) => {
                    let status = g.poll();
                    if let Some(pad) = g.take_lost() {
                        lost_because = Some(format!("{pad} disconnected"));
                    }
                    match status {
                        GamepadStatus::Connected { name } => {
                            let st = g.state();
                            let connected = st.is_some();
                            (st, format!("connected: {name}"), connected)
                        }
                        GamepadStatus::NotConnected(why) => (None, why, false),
                    }
                }
                SourceKind::Keyboard => (
                    Some(keyboard_state(keys.iter().map(String::as_str))),
                    "ready".into(),
                    true,
                ),
                #[cfg(feature = "hardware")]
                SourceKind::SpaceMouse(m) => match m.poll() {
                    Ok(st) => (Some(st), format!("connected: {}", m.name), true),
                    Err(e) => (None, message(e), false),
                },
                SourceKind::Haptic(h) => {
                    h.poll();
                    for e in h.take_events() {
                        if matches!(e, BridgeEvent::Lost { .. } | BridgeEvent::Closed { .. }) {
                            // Logged below as the loss, when the device was connected.
                            if let Some(earlier) = lost_because.replace(e.to_string()) {
                                teleop.note(format!("{time_s:.2} s: haptic: {earlier}"));
                            }
                        } else {
                            teleop.note(format!("{time_s:.2} s: haptic: {e}"));
                        }
                    }
                    let status = h.status();
                    let line = status.to_string();
                    teleop.haptic = Some(status);
                    // Without an active session the state is empty but for an e-stop the pinned
                    // device sent: that still goes through.
                    (Some(h.state()), line, h.is_active())
                }
                SourceKind::Virtual(v) => match v.read() {
                    Some(st) => (Some(st), "connected".into(), true),
                    None => (None, "disconnected".into(), false),
                },
            };
            if s.connected && (!connected || lost_because.is_some()) {
                let lost = DeviceLost {
                    device: s.name.to_string(),
                    time_s,
                    was_pushing: s.pushing,
                    driving: teleop.enabled,
                    reason: lost_because.unwrap_or_else(|| line.clone()),
                };
                teleop.note(lost.to_string());
                push_capped(&mut teleop.lost, lost.clone());
                out.lost.push(lost);
            } else if let Some(why) = lost_because {
                // Closed before it was ever read as connected: only the log.
                teleop.note(format!("{time_s:.2} s: {}: {why}", s.name));
            }
            s.connected = connected;
            teleop.status.push((s.name.to_string(), line));
            let mapped = state.map_or_else(Mapped::default, |st| s.mapper.map(&st));
            s.pushing = !mapped.clutch && mapped.channels.iter().any(|v| v.abs() > 0.0);
            for a in &mapped.pressed {
                // The target is shared by all devices; each steps it by its own mapping.
                teleop.press(*a, &s.mapper.mapping.force);
                out.actions.push((s.name, *a));
            }
            teleop.frames.push(DeviceFrame {
                scales: s.mapper.mapping.scales,
                mapped,
            });
        }
        out
    }

    /// Adds a device fed by code, read with `mapping` (e.g. `DeviceMapping::shipped("gamepad")`);
    /// the returned handle sets its reading or disconnects it.
    pub fn add_virtual(&mut self, name: &'static str, mapping: DeviceMapping) -> VirtualDevice {
        let device = VirtualDevice::default();
        self.sources.push(Source {
            name,
            kind: SourceKind::Virtual(device.clone()),
            mapper: Mapper::new(mapping),
            connected: false,
            pushing: false,
        });
        device
    }

    /// The haptic bridge, when open.
    pub fn haptic_bridge(&self) -> Option<&HapticBridge> {
        self.sources.iter().find_map(|s| match &s.kind {
            SourceKind::Haptic(h) => Some(&**h),
            _ => None,
        })
    }

    /// The haptic bridge, when open (to change its timeouts).
    pub fn haptic_bridge_mut(&mut self) -> Option<&mut HapticBridge> {
        self.sources.iter_mut().find_map(|s| match &mut s.kind {
            SourceKind::Haptic(h) => Some(&mut **h),
            _ => None,
        })
    }

    /// Sends the contact wrench to a connected haptic device.
    pub fn send_feedback(&self, wrench_probe: &Wrench, sim_time_ns: u64) {
        for s in &self.sources {
            if let SourceKind::Haptic(h) = &s.kind {
                h.send_feedback(wrench_probe, wrench_probe.force_n.norm() > 0.2, sim_time_ns);
            }
        }
    }
}

impl Teleop {
    /// How many log lines there have been this session (kept or not).
    pub fn log_total(&self) -> usize {
        self.log_dropped + self.log.len()
    }

    /// The log lines after the first `seen` of the session (those still kept): print them, then
    /// remember [`Teleop::log_total`].
    pub fn log_since(&self, seen: usize) -> &[String] {
        let from = seen.saturating_sub(self.log_dropped);
        self.log.get(from..).unwrap_or(&[])
    }

    fn note(&mut self, line: String) {
        if self.log.len() >= MAX_LOG {
            self.log.remove(0);
            self.log_dropped += 1;
        }
        self.log.push(line);
    }

    /// A button went down (on a device, or in the app's window): the mode switch and the force steps
    /// act here; the other actions go to whoever listens for [`DeviceActionMessage`]s.
    pub fn press(&mut self, action: DeviceAction, force: &ForceSteps) {
        self.force_target_n = force.after(self.force_target_n, action);
        if action == DeviceAction::ModeToggle {
            self.mode = match self.mode {
                DriveMode::Teleop => DriveMode::Assist,
                _ => DriveMode::Teleop,
            };
        }
    }

    /// All devices' inputs summed (wrenches and twists add), with the shared force target.
    pub fn operator_input(&self, world_from_probe: &Isometry3<f64>) -> OperatorInput {
        let mut total = OperatorInput {
            force_target_n: self.force_target_n,
            ..Default::default()
        };
        for f in &self.frames {
            let i = operator_input(
                &f.scales,
                &f.mapped,
                self.mode,
                self.force_target_n,
                world_from_probe,
            );
            total.hand_wrench_world.force_n += i.hand_wrench_world.force_n;
            total.hand_wrench_world.torque_nm += i.hand_wrench_world.torque_nm;
            total.twist_linear_probe_m_per_s += i.twist_linear_probe_m_per_s;
            total.twist_angular_probe_rad_per_s += i.twist_angular_probe_rad_per_s;
            total.clutch |= i.clutch;
        }
        total
    }
}

/// This crate's systems, for the other crates to order against.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TeleopSystems {
    /// `Decide`, after the routine: the devices' input to the operator command (or the moved target).
    Drive,
}

impl Plugin for TeleopPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<KeyboardKeys>()
            .add_message::<DeviceActionMessage>()
            .add_message::<DeviceLost>()
            .add_message::<SafetyRequest>()
            .add_systems(PreUpdate, poll_devices)
            .configure_sets(
                FixedUpdate,
                TeleopSystems::Drive
                    .in_set(SimSystems::Decide)
                    .after(ControlSystems::Routine),
            )
            .add_systems(FixedUpdate, drive_probe.in_set(TeleopSystems::Drive));
    }

    fn finish(&self, app: &mut App) {
        let (devices, teleop) = TeleopDevices::open(self);
        app.insert_non_send(devices).insert_resource(teleop);
    }
}

/// Once a frame: read the devices, send their actions and losses, press the e-stop, feed the haptic
/// device back.
fn poll_devices(
    mut devices: NonSendMut<TeleopDevices>,
    mut teleop: ResMut<Teleop>,
    keys: Res<KeyboardKeys>,
    // Devices work without a simulation (device checks): losses are then stamped 0 s, no feedback.
    sim: Option<Res<Sim>>,
    mut messages: MessageWriter<DeviceActionMessage>,
    mut lost: MessageWriter<DeviceLost>,
    mut safety: MessageWriter<SafetyRequest>,
) {
    let time_s = sim.as_ref().map_or(0.0, |s| s.0.state().time_s);
    let polled = devices.poll_at(&mut teleop, &keys.0, time_s);
    for l in polled.lost {
        // The operator's hand is gone from the controls: the supervisor holds the pose and logs it.
        if l.driving {
            safety.write(SafetyRequest::Report(SafetyKind::DeviceLost, l.to_string()));
        }
        lost.write(l);
    }
    for (device, action) in polled.actions {
        if action == DeviceAction::EStop {
            safety.write(SafetyRequest::EStop);
        }
        messages.write(DeviceActionMessage { device, action });
    }
    if let Some(sim) = sim {
        let s = sim.0.state();
        devices.send_feedback(&s.true_contact_probe, (s.time_s * 1e9) as u64);
    }
}

/// `Decide`: when the devices drive, the operator command: the mode, and the hand wrench (assist) or
/// the twist (teleop). The decision door (`sono_scan::decide`) turns a twist into the target Control
/// tracks.
fn drive_probe(mut teleop: ResMut<Teleop>, sim: Res<Sim>, mut operator: ResMut<OperatorCommand>) {
    if !teleop.enabled {
        teleop.rest = None;
        return;
    }
    // The mode goes to Control, which picks the gains for it (assist: every stiffness and damping zero
    // but the force loop; teleop: tracking the moved target).
    let s = sim.0.state();
    let dt = sim.0.config.dt_s;
    teleop.motion.update(s.time_s, &s.world_from_probe, dt);
    let mut input = teleop.operator_input(&s.world_from_probe);
    if teleop.mode == DriveMode::Assist && !input.clutch {
        let pushing = input.hand_wrench_world.force_n.norm() > 0.0
            || input.hand_wrench_world.torque_nm.norm() > 0.0;
        let hold = resting_hand(&mut teleop.rest, &s.world_from_probe, pushing);
        input.hand_wrench_world.force_n += hold.force_n;
        input.hand_wrench_world.torque_nm += hold.torque_nm;
        let omega_world = s.world_from_probe.rotation * teleop.motion.omega_probe;
        input.hand_wrench_world.force_n -= HAND_DAMPING_N_S_PER_M * teleop.motion.velocity_world;
        input.hand_wrench_world.torque_nm -= HAND_ANGULAR_DAMPING_NM_S_PER_RAD * omega_world;
        // The hand pushes along the skin; the force loop owns the probe axis.
        let z = s.world_from_probe.rotation * Vector3::z();
        let f = input.hand_wrench_world.force_n;
        input.hand_wrench_world.force_n = f - z * z.dot(&f);
    } else {
        teleop.rest = None;
    }
    operator.mode = teleop.mode;
    operator.input = input;
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn the_resting_hand_pulls_back_to_where_it_came_to_rest_and_lets_go_to_a_push() {
        let mut rest = None;
        let at = |x: f64, yaw: f64| {
            Isometry3::from_parts(
                Translation3::new(x, 0.2, 0.1),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            )
        };
        // Coming to rest: no pull where it rests.
        let w = resting_hand(&mut rest, &at(0.0, 0.0), false);
        assert!(w.force_n.norm() < 1e-12 && w.torque_nm.norm() < 1e-12);
        // Slid 2 mm along x and turned 0.1 rad about z: pulled back along -x and about -z.
        let w = resting_hand(&mut rest, &at(0.002, 0.1), false);
        assert!(
            (w.force_n - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-9,
            "{w:?}"
        );
        assert!(
            (w.torque_nm - Vector3::new(0.0, 0.0, -0.2)).norm() < 1e-9,
            "{w:?}"
        );
        // A push: no pull, and the rest forgotten; the next rest is where the push left it.
        assert_eq!(resting_hand(&mut rest, &at(0.01, 0.0), true), Wrench::ZERO);
        assert!(rest.is_none());
        let w = resting_hand(&mut rest, &at(0.02, 0.0), false);
        assert!(w.force_n.norm() < 1e-12);
        assert!((rest.unwrap().translation.x - 0.02).abs() < 1e-12);
    }
}
