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
//! Mapping files are checked through [`sono_sim::validate`]: every number has a documented range
//! (beside its field in [`mapping`]) and a bad file is refused with its name and each bad key.
//!
//! Safety under any input:
//! - the haptic bridge pins the first device that speaks; other senders are dropped and counted, the
//!   pinned device can restart its sequence (a hello, or after a gap), its e-stop always goes through,
//!   and an optional shared key (HMAC-SHA256, required off loopback) authenticates every datagram
//!   ([`haptic`] has the protocol and the session rules);
//! - a device lost mid-push (unplugged, silent, or closing its session) contributes nothing from the
//!   poll that notices, and is reported as a [`plugin::DeviceLost`] message and in
//!   [`plugin::Teleop::lost`].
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
    pub use crate::plugin::{DeviceLost, TeleopPlugin};
}
