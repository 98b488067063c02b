//! From a device's axes and buttons to the operator's input. Pure: the devices fill a
//! [`DeviceState`], a [`Mapper`] built from a mapping file turns it into six probe-frame channels and
//! button actions, and [`Mapper::operator_input`] scales the channels to a hand wrench (assist mode) or
//! a probe twist (teleop mode).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use nalgebra::{Isometry3, Vector3, Vector6};
use serde::Deserialize;
use sono_control::target::{DriveMode, OperatorInput};
use sono_sim::ft_sensor::Wrench;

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

/// Full-scale outputs.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scales {
    /// Assist mode: hand force (N) and torque (N m) at full deflection.
    pub force_n: f64,
    pub torque_nm: f64,
    /// Teleop mode: probe speed (m/s) and angular speed (rad/s) at full deflection.
    pub speed_m_per_s: f64,
    pub angular_speed_rad_per_s: f64,
}

/// Force target steps.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSteps {
    pub default_n: f64,
    pub step_n: f64,
    pub min_n: f64,
    pub max_n: f64,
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

/// A mapping file (`assets/devices/NAME.toml`), as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MappingFile {
    device: String,
    /// |axis| below this reads 0; above it the range is rescaled to start at 0.
    deadzone: f64,
    /// Response curve: output = sign(x) |x|^expo (1 = linear).
    expo: f64,
    /// Divides raw axis values before the deadzone (SpaceMouse counts; 1 for normalised axes).
    #[serde(default = "one")]
    axis_full_scale: f64,
    scales: Scales,
    force: ForceSteps,
    #[serde(default)]
    axes: BTreeMap<String, String>,
    #[serde(default)]
    buttons: BTreeMap<String, String>,
}

fn one() -> f64 {
    1.0
}

/// A checked mapping.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceMapping {
    pub device: String,
    pub deadzone: f64,
    pub expo: f64,
    pub axis_full_scale: f64,
    pub scales: Scales,
    pub force: ForceSteps,
    pub axes: BTreeMap<String, Channel>,
    pub buttons: BTreeMap<String, ButtonBinding>,
}

impl DeviceMapping {
    /// Reads and checks a mapping file; errors name the file and the key.
    pub fn load(path: &Path) -> Result<Self, TeleopError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TeleopError::config(path, format!("cannot read: {e}")))?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Self, TeleopError> {
        let f: MappingFile =
            toml::from_str(text).map_err(|e| TeleopError::config(path, e.to_string()))?;
        let err = |key: &str, msg: String| TeleopError::config(path, format!("`{key}`: {msg}"));
        if !(0.0..0.9).contains(&f.deadzone) {
            return Err(err(
                "deadzone",
                format!("{} is not in [0, 0.9)", f.deadzone),
            ));
        }
        if !(f.expo >= 0.2 && f.expo <= 5.0) {
            return Err(err("expo", format!("{} is not in [0.2, 5]", f.expo)));
        }
        if !(f.axis_full_scale > 0.0) {
            return Err(err("axis_full_scale", "must be positive".into()));
        }
        let s = &f.scales;
        for (k, v) in [
            ("scales.force_n", s.force_n),
            ("scales.torque_nm", s.torque_nm),
            ("scales.speed_m_per_s", s.speed_m_per_s),
            ("scales.angular_speed_rad_per_s", s.angular_speed_rad_per_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(k, format!("{v} must be finite and >= 0")));
            }
        }
        let fs = &f.force;
        if !(fs.min_n > 0.0
            && fs.min_n <= fs.default_n
            && fs.default_n <= fs.max_n
            && fs.max_n <= 30.0)
        {
            return Err(err(
                "force",
                "needs 0 < min_n <= default_n <= max_n <= 30 N".into(),
            ));
        }
        let mut axes = BTreeMap::new();
        for (name, ch) in &f.axes {
            let c = Channel::parse(ch).ok_or_else(|| {
                err(
                    &format!("axes.{name}"),
                    format!(
                        "`{ch}` is not a channel (x, y, z, rx, ry, rz with an optional - or +)"
                    ),
                )
            })?;
            axes.insert(name.clone(), c);
        }
        let mut buttons = BTreeMap::new();
        for (name, b) in &f.buttons {
            let binding = match Channel::parse(b) {
                Some(c) => ButtonBinding::Channel(c),
                None => ButtonBinding::Action(
                    toml::Value::String(b.clone())
                        .try_into::<DeviceAction>()
                        .map_err(|_| {
                            err(
                                &format!("buttons.{name}"),
                                format!(
                                    "`{b}` is neither a channel nor an action (record_toggle, discard, mark, clutch, e_stop, mode_toggle, force_up, force_down)"
                                ),
                            )
                        })?,
                ),
            };
            buttons.insert(name.clone(), binding);
        }
        Ok(Self {
            device: f.device,
            deadzone: f.deadzone,
            expo: f.expo,
            axis_full_scale: f.axis_full_scale,
            scales: f.scales,
            force: f.force,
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
