//! From a device's axes and buttons to the operator's input. Pure: the devices fill a
//! [`DeviceState`], a [`Mapper`] built from a mapping file turns it into six probe-frame channels and
//! button actions, and [`Mapper::operator_input`] scales the channels to a hand wrench (assist mode) or
//! a probe twist (teleop mode).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3, Vector6};
use serde::Deserialize;
use sono_control::target::{DriveMode, OperatorInput};
use sono_sim::ft_sensor::Wrench;
use sono_sim::validate::{Checker, Validate, validate};

use crate::error::TeleopError;

/// A device's readings this frame: axes in [-1, 1] (triggers in [0, 1]) and the buttons held, by name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DeviceState {
    pub axes: BTreeMap<String, f64>,
    pub buttons: BTreeSet<String>,
}

/// What a button does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceAction {
    /// Start recording an episode, or stop and keep it.
    RecordToggle,
    /// Stop and delete the episode being recorded (to record it again).
    Discard,
    /// Mark an event in the recording ("bifurcation seen").
    Mark,
    /// Held: the device moves without moving the probe.
    Clutch,
    /// Emergency stop.
    EStop,
    /// Switch between assist and teleop mode.
    ModeToggle,
    ForceUp,
    ForceDown,
}

/// One of the six probe-frame channels, with a sign.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Channel {
    /// 0-2 translation x (array), y (elevation), z (beam); 3-5 rotation about x, y, z.
    pub index: usize,
    pub sign: f64,
}

impl Channel {
    fn parse(text: &str) -> Option<Self> {
        let (sign, name) = match text.strip_prefix('-') {
            Some(rest) => (-1.0, rest),
            None => (1.0, text.strip_prefix('+').unwrap_or(text)),
        };
        let index = ["x", "y", "z", "rx", "ry", "rz"]
            .iter()
            .position(|n| *n == name)?;
        Some(Self { index, sign })
    }
}

/// What a button is bound to: an action, or a channel pushed fully while held (keys).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ButtonBinding {
    Action(DeviceAction),
    Channel(Channel),
}

/// Full-scale outputs. Each must be positive (a channel that should do nothing is left unmapped) and
/// is bounded by what a hand on a probe does and what the safety supervisor allows.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scales {
    /// Assist mode: hand force at full deflection (N), in (0, 20]: the supervisor warns at 20 N.
    pub force_n: f64,
    /// Assist mode: hand torque at full deflection (N m), in (0, 3]: a wrist turning a probe.
    pub torque_nm: f64,
    /// Teleop mode: probe speed at full deflection (m/s), in (0, 0.3]: the supervisor's speed limit.
    pub speed_m_per_s: f64,
    /// Teleop mode: angular speed at full deflection (rad/s), in (0, 3]: about half a turn a second.
    pub angular_speed_rad_per_s: f64,
}

impl Validate for Scales {
    fn check(&self, c: &mut Checker) {
        c.above(
            "force_n",
            self.force_n,
            0.0,
            20.0,
            "hand push; the supervisor warns at 20 N",
        );
        c.above(
            "torque_nm",
            self.torque_nm,
            0.0,
            3.0,
            "hand torque on a probe",
        );
        let v = self.speed_m_per_s;
        c.above("speed_m_per_s", v, 0.0, 0.3, "the supervisor's speed limit");
        let w = self.angular_speed_rad_per_s;
        c.above("angular_speed_rad_per_s", w, 0.0, 3.0, "probe turn rate");
    }
}

/// Force target steps (N). The target lives in [`ForceSteps::min_n`, `ForceSteps::max_n`].
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSteps {
    /// The target at start (N), in [`min_n`, `max_n`].
    pub default_n: f64,
    /// One force up or down (N), in (0, 5]: a press is a step, not a jump.
    pub step_n: f64,
    /// The lowest target (N), in (0, 20]: above zero so the probe keeps contact.
    pub min_n: f64,
    /// The highest target (N), in [`min_n`, 20]: the supervisor warns at 20 N and stops at 30 N.
    pub max_n: f64,
}

impl Validate for ForceSteps {
    fn check(&self, c: &mut Checker) {
        let (d, step, min, max) = (self.default_n, self.step_n, self.min_n, self.max_n);
        c.above("step_n", step, 0.0, 5.0, "one force step");
        let why = "lowest force target; above 0 keeps contact";
        c.above("min_n", min, 0.0, 20.0, why);
        let why = "highest force target; the supervisor warns at 20 N";
        c.above("max_n", max, 0.0, 20.0, why);
        c.above("default_n", d, 0.0, 20.0, "force target at start");
        if [d, step, min, max].iter().all(|v| v.is_finite()) {
            let why = format_args!("= {max}: must be at least min_n = {min}");
            c.require(min <= max, "max_n", why);
            let why = format_args!("= {d}: must be in [min_n, max_n] = [{min}, {max}]");
            c.require(min <= d && d <= max, "default_n", why);
        }
    }
}

impl ForceSteps {
    /// The force target after `action` (force up or down, within the limits); others leave it.
    pub fn after(&self, force_target_n: f64, action: DeviceAction) -> f64 {
        match action {
            DeviceAction::ForceUp => (force_target_n + self.step_n).min(self.max_n),
            DeviceAction::ForceDown => (force_target_n - self.step_n).max(self.min_n),
            _ => force_target_n,
        }
    }
}

/// The haptic bridge's session settings (`[bridge]`, haptic mapping only; see [`crate::haptic`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeSettings {
    /// Silence after which the device is lost and its input dropped (s), in [0.02, 5]: shorter than two
    /// frames of a slow sim would call a live device lost; longer lets a stale push run on.
    #[serde(default = "default_lost_after_s")]
    pub lost_after_s: f64,
    /// Silence after which the pin is released and another address may connect (s), in
    /// [`lost_after_s`, 60].
    #[serde(default = "default_release_after_s")]
    pub release_after_s: f64,
    /// A file holding the shared key (its text, at least 16 bytes), relative to the mapping file's
    /// folder unless absolute. The `SONODOJO_HAPTIC_KEY` environment variable overrides it. Never put
    /// the key itself in a mapping file: they are committed.
    #[serde(default)]
    pub key_file: Option<PathBuf>,
}

fn default_lost_after_s() -> f64 {
    crate::haptic::DEFAULT_LOST_AFTER.as_secs_f64()
}

fn default_release_after_s() -> f64 {
    crate::haptic::DEFAULT_RELEASE_AFTER.as_secs_f64()
}

impl Default for BridgeSettings {
    fn default() -> Self {
        Self {
            lost_after_s: default_lost_after_s(),
            release_after_s: default_release_after_s(),
            key_file: None,
        }
    }
}

impl Validate for BridgeSettings {
    fn check(&self, c: &mut Checker) {
        let lost = self.lost_after_s;
        c.range(
            "lost_after_s",
            lost,
            0.02,
            5.0,
            "silence before the device is lost",
        );
        if lost.is_finite() {
            let lo = lost.max(0.02);
            let why = "silence before the pin is released; at least lost_after_s";
            c.range("release_after_s", self.release_after_s, lo, 60.0, why);
        } else {
            c.finite("release_after_s", self.release_after_s);
        }
    }
}

/// A mapping file (`assets/devices/NAME.toml`), as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MappingFile {
    /// The device's name, not empty.
    device: String,
    /// |axis| below this reads 0; above it the range is rescaled to start at 0. In [0, 0.9]: at 1
    /// nothing would pass (and the rescale divides by zero); above 0.9 a tenth of the travel is left.
    deadzone: f64,
    /// Response curve: output = sign(x) |x|^expo (1 = linear), in [0.2, 5]: beyond, the stick is all
    /// or nothing.
    expo: f64,
    /// Divides raw axis values before the deadzone (SpaceMouse counts, about 350; 1 for normalised
    /// axes), in (0, 100000]: i16 counts top out at 32767.
    #[serde(default = "one")]
    axis_full_scale: f64,
    scales: Scales,
    force: ForceSteps,
    /// Haptic bridge settings (haptic mapping only).
    #[serde(default)]
    bridge: Option<BridgeSettings>,
    /// Device axis name to channel (`x`, `y`, `z`, `rx`, `ry`, `rz`, with an optional `-` or `+`).
    #[serde(default)]
    axes: BTreeMap<String, String>,
    /// Device button name to a channel (pushed fully while held) or an action.
    #[serde(default)]
    buttons: BTreeMap<String, String>,
}

fn one() -> f64 {
    1.0
}

/// The numbers every mapping shares (the file's and the checked mapping's), with their ranges.
fn check_numbers(
    c: &mut Checker,
    deadzone: f64,
    expo: f64,
    axis_full_scale: f64,
    scales: &Scales,
    force: &ForceSteps,
) {
    c.range(
        "deadzone",
        deadzone,
        0.0,
        0.9,
        "fraction of the travel that reads 0",
    );
    c.range(
        "expo",
        expo,
        0.2,
        5.0,
        "response curve exponent; 1 is linear",
    );
    let why = "raw value at full deflection";
    c.above("axis_full_scale", axis_full_scale, 0.0, 1e5, why);
    c.section("scales", scales);
    c.section("force", force);
}

fn parse_action(text: &str) -> Option<DeviceAction> {
    toml::Value::String(text.to_string())
        .try_into::<DeviceAction>()
        .ok()
}

impl Validate for MappingFile {
    fn check(&self, c: &mut Checker) {
        c.require(
            !self.device.trim().is_empty(),
            "device",
            "must name the device",
        );
        check_numbers(
            c,
            self.deadzone,
            self.expo,
            self.axis_full_scale,
            &self.scales,
            &self.force,
        );
        if let Some(b) = &self.bridge {
            c.require(
                self.device == "haptic",
                "bridge",
                "only the haptic device's mapping has bridge settings",
            );
            c.section("bridge", b);
        }
        for (name, ch) in &self.axes {
            if Channel::parse(ch).is_none() {
                c.problem(
                    &format!("axes.{name}"),
                    format_args!(
                        "`{ch}` is not a channel (x, y, z, rx, ry, rz with an optional - or +)"
                    ),
                );
            }
        }
        for (name, b) in &self.buttons {
            if Channel::parse(b).is_none() && parse_action(b).is_none() {
                c.problem(
                    &format!("buttons.{name}"),
                    format_args!(
                        "`{b}` is neither a channel nor an action (record_toggle, discard, mark, clutch, e_stop, mode_toggle, force_up, force_down)"
                    ),
                );
            }
        }
    }
}

/// A checked mapping.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceMapping {
    pub device: String,
    /// In [0, 0.9] (see the mapping file's `deadzone`).
    pub deadzone: f64,
    /// In [0.2, 5].
    pub expo: f64,
    /// In (0, 100000].
    pub axis_full_scale: f64,
    pub scales: Scales,
    pub force: ForceSteps,
    /// The haptic bridge's settings, `key_file` resolved against the mapping file's folder.
    pub bridge: Option<BridgeSettings>,
    pub axes: BTreeMap<String, Channel>,
    pub buttons: BTreeMap<String, ButtonBinding>,
}

impl Validate for DeviceMapping {
    fn check(&self, c: &mut Checker) {
        c.require(
            !self.device.trim().is_empty(),
            "device",
            "must name the device",
        );
        check_numbers(
            c,
            self.deadzone,
            self.expo,
            self.axis_full_scale,
            &self.scales,
            &self.force,
        );
        c.optional("bridge", self.bridge.as_ref());
    }
}

impl DeviceMapping {
    /// Reads and checks a mapping file; errors name the file and the key.
    pub fn load(path: &Path) -> Result<Self, TeleopError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TeleopError::config(path, format!("cannot read: {e}")))?;
        Self::parse(path, &text)
    }

    /// Parses and checks a mapping file's text through [`sono_sim::validate`]: every value out of its
    /// range is reported (not only the first), each with its key, the error naming `path`.
    pub fn parse(path: &Path, text: &str) -> Result<Self, TeleopError> {
        let f: MappingFile =
            toml::from_str(text).map_err(|e| TeleopError::config(path, e.to_string()))?;
        validate(&f).map_err(|e| TeleopError::config(path, e.to_string()))?;
        let mut axes = BTreeMap::new();
        for (name, ch) in &f.axes {
            if let Some(c) = Channel::parse(ch) {
                axes.insert(name.clone(), c);
            }
        }
        let mut buttons = BTreeMap::new();
        for (name, b) in &f.buttons {
            let binding = match Channel::parse(b) {
                Some(c) => Some(ButtonBinding::Channel(c)),
                None => parse_action(b).map(ButtonBinding::Action),
            };
            if let Some(binding) = binding {
                buttons.insert(name.clone(), binding);
            }
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let bridge = f.bridge.map(|b| BridgeSettings {
            key_file: b.key_file.map(|k| dir.join(k)),
            ..b
        });
        Ok(Self {
            device: f.device,
            deadzone: f.deadzone,
            expo: f.expo,
            axis_full_scale: f.axis_full_scale,
            scales: f.scales,
            force: f.force,
            bridge,
            axes,
            buttons,
        })
    }

    /// The shipped mapping of a device (`assets/devices/NAME.toml`).
    pub fn shipped(name: &str) -> Result<Self, TeleopError> {
        Self::load(
            &sono_sim::assets::dir()
                .join("devices")
                .join(format!("{name}.toml")),
        )
    }

    /// Deadzone, rescaling and response curve of one raw axis value.
    pub fn shape(&self, raw: f64) -> f64 {
        let x = (raw / self.axis_full_scale).clamp(-1.0, 1.0);
        if !x.is_finite() || x.abs() <= self.deadzone {
            return 0.0;
        }
        let u = (x.abs() - self.deadzone) / (1.0 - self.deadzone);
        x.signum() * u.powf(self.expo)
    }
}

/// What one frame of a device asks for.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mapped {
    /// Probe-frame channels in [-1, 1].
    pub channels: Vector6<f64>,
    pub clutch: bool,
    /// Actions whose button went down this frame.
    pub pressed: Vec<DeviceAction>,
}

/// A mapping with its button history and force target.
#[derive(Clone, Debug)]
pub struct Mapper {
    pub mapping: DeviceMapping,
    held: BTreeSet<String>,
    pub force_target_n: f64,
}

impl Mapper {
    pub fn new(mapping: DeviceMapping) -> Self {
        let force_target_n = mapping.force.default_n;
        Self {
            mapping,
            held: BTreeSet::new(),
            force_target_n,
        }
    }

    /// Channels, clutch and newly pressed actions (edges), and the force target after force up/down.
    pub fn map(&mut self, state: &DeviceState) -> Mapped {
        let m = &self.mapping;
        let mut out = Mapped::default();
        for (name, value) in &state.axes {
            if let Some(c) = m.axes.get(name) {
                out.channels[c.index] += c.sign * m.shape(*value);
            }
        }
        for name in &state.buttons {
            match m.buttons.get(name) {
                Some(ButtonBinding::Channel(c)) => out.channels[c.index] += c.sign,
                Some(ButtonBinding::Action(DeviceAction::Clutch)) => out.clutch = true,
                Some(ButtonBinding::Action(a)) if !self.held.contains(name) => out.pressed.push(*a),
                _ => {}
            }
        }
        out.channels = out.channels.map(|v| v.clamp(-1.0, 1.0));
        self.held = state.buttons.clone();
        for a in &out.pressed {
            self.force_target_n = m.force.after(self.force_target_n, *a);
        }
        out
    }

    /// The operator input for `mode`: the channels as a hand wrench (world frame, from the probe frame)
    /// in assist mode, as a probe twist in teleop mode; nothing while the clutch is held.
    pub fn operator_input(
        &self,
        mapped: &Mapped,
        mode: DriveMode,
        world_from_probe: &Isometry3<f64>,
    ) -> OperatorInput {
        operator_input(
            &self.mapping.scales,
            mapped,
            mode,
            self.force_target_n,
            world_from_probe,
        )
    }
}

/// The channels of `mapped` scaled by `s` for `mode` (see [`Mapper::operator_input`]).
pub fn operator_input(
    s: &Scales,
    mapped: &Mapped,
    mode: DriveMode,
    force_target_n: f64,
    world_from_probe: &Isometry3<f64>,
) -> OperatorInput {
    {
        let c = if mapped.clutch {
            Vector6::zeros()
        } else {
            mapped.channels
        };
        let lin = Vector3::new(c[0], c[1], c[2]);
        let ang = Vector3::new(c[3], c[4], c[5]);
        let r = world_from_probe.rotation;
        let mut input = OperatorInput {
            force_target_n,
            clutch: mapped.clutch,
            ..Default::default()
        };
        match mode {
            DriveMode::Assist => {
                input.hand_wrench_world = Wrench {
                    force_n: r * (lin * s.force_n),
                    torque_nm: r * (ang * s.torque_nm),
                }
            }
            DriveMode::Teleop => {
                input.twist_linear_probe_m_per_s = lin * s.speed_m_per_s;
                input.twist_angular_probe_rad_per_s = ang * s.angular_speed_rad_per_s;
            }
            DriveMode::Autonomous => {}
        }
        input
    }
}

/// The keyboard as a device: the keys held (by the window's key names, e.g. `KeyW`, `Space`) are its
/// buttons.
pub fn keyboard_state<'a>(held: impl IntoIterator<Item = &'a str>) -> DeviceState {
    DeviceState {
        axes: BTreeMap::new(),
        buttons: held.into_iter().map(str::to_string).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping(extra: &str) -> Result<DeviceMapping, TeleopError> {
        let text = format!(
            r#"
device = "test"
deadzone = 0.1
expo = 1.0
[scales]
force_n = 8.0
torque_nm = 0.5
speed_m_per_s = 0.02
angular_speed_rad_per_s = 0.3
[force]
default_n = 5.0
step_n = 0.5
min_n = 1.0
max_n = 6.0
{extra}
"#
        );
        DeviceMapping::parse(Path::new("test.toml"), &text)
    }

    #[test]
    fn deadzone_rescales_and_buttons_fire_once_per_press() {
        let m = mapping(
            "[axes]\nstick_x = \"x\"\nstick_y = \"-y\"\n[buttons]\na = \"mark\"\nb = \"clutch\"\nup = \"force_up\"\nk = \"+rz\"",
        )
        .unwrap();
        assert!(m.shape(0.05).abs() < 1e-12);
        assert!((m.shape(0.55) - 0.5).abs() < 1e-12);
        assert!((m.shape(-1.0) + 1.0).abs() < 1e-12);
        let mut mapper = Mapper::new(m);
        let mut s = DeviceState::default();
        s.axes.insert("stick_x".into(), 1.0);
        s.axes.insert("stick_y".into(), 0.55);
        s.buttons.insert("a".into());
        s.buttons.insert("k".into());
        let first = mapper.map(&s);
        assert_eq!(first.pressed, vec![DeviceAction::Mark]);
        assert!((first.channels[0] - 1.0).abs() < 1e-12 && (first.channels[1] + 0.5).abs() < 1e-12);
        assert!((first.channels[5] - 1.0).abs() < 1e-12);
        assert!(mapper.map(&s).pressed.is_empty(), "held, not pressed again");
        // Force up clamps at the maximum.
        for _ in 0..5 {
            let mut down = s.clone();
            down.buttons.insert("up".into());
            mapper.map(&down);
            mapper.map(&s);
        }
        assert!((mapper.force_target_n - 6.0).abs() < 1e-12);
        // The clutch zeroes the output.
        s.buttons.insert("b".into());
        let held = mapper.map(&s);
        let input = mapper.operator_input(&held, DriveMode::Assist, &Isometry3::identity());
        assert!(held.clutch && input.hand_wrench_world.force_n.norm() < 1e-12);
    }

    #[test]
    fn assist_maps_to_a_world_wrench_and_teleop_to_a_probe_twist() {
        let mut mapper = Mapper::new(mapping("[axes]\nsx = \"x\"").unwrap());
        let mut s = DeviceState::default();
        s.axes.insert("sx".into(), 1.0);
        let mapped = mapper.map(&s);
        let quarter = Isometry3::new(Vector3::zeros(), Vector3::z() * std::f64::consts::FRAC_PI_2);
        let a = mapper.operator_input(&mapped, DriveMode::Assist, &quarter);
        // Probe x is world y after a quarter turn about z.
        assert!((a.hand_wrench_world.force_n - Vector3::new(0.0, 8.0, 0.0)).norm() < 1e-9);
        let t = mapper.operator_input(&mapped, DriveMode::Teleop, &quarter);
        assert!((t.twist_linear_probe_m_per_s - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-12);
        assert!(t.hand_wrench_world.force_n.norm() < 1e-12);
    }

    #[test]
    fn bad_mappings_name_the_key() {
        let e = mapping("[axes]\nsx = \"sideways\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("test.toml") && e.contains("axes.sx"), "{e}");
        let e = mapping("[buttons]\na = \"launch\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("buttons.a") && e.contains("launch"), "{e}");
        let e = DeviceMapping::parse(Path::new("x.toml"), "device = 1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml"), "{e}");
    }
}
