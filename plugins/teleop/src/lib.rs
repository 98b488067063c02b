//! # sono_teleop
//!
//! Devices for demonstrations, all mapped the same way ([`mapping`]): each device reads as named axes
//! and buttons ([`mapping::DeviceState`]); a mapping file in `assets/devices/` turns axes into the six
//! probe-frame channels (with deadzone and response curve) and buttons into actions (record, discard,
//! mark, clutch, e-stop, mode, force up and down). In assist mode the channels scale to a hand wrench
//! on the probe, in teleop mode to a probe twist.
//!
//! Devices: a gamepad through gilrs with hot-plug ([`gamepad`]), the keyboard (key names from the
//! window, [`mapping::keyboard_state`]), a 3Dconnexion SpaceMouse through hidapi ([`spacemouse`]) and
//! haptic devices through a small UDP protocol bound to loopback ([`haptic`], with its reference
//! client). [`plugin::TeleopPlugin`] polls them and writes the operator's command for the controllers.
//!
//! The gamepad and the SpaceMouse need the `hardware` feature (they link libudev on Linux); without it
//! they are reported as not built in, and the mapping, keyboard and haptic bridge work as ever.

pub mod error;
#[cfg(feature = "hardware")]
pub mod gamepad;
pub mod haptic;
pub mod mapping;
pub mod plugin;
pub mod spacemouse;

pub mod prelude {
    pub use crate::error::TeleopError;
    pub use crate::mapping::{DeviceAction, DeviceMapping, DeviceState, Mapper};
    pub use crate::plugin::TeleopPlugin;
}
