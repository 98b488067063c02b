//! A gamepad through gilrs, with hot-plug: the first connected pad is used; when it goes, the next one
//! that connects takes over. A pad in use that disconnects reads as nothing from that poll on (its last
//! stick position does not linger), and [`GamepadSource::take_lost`] says so once.

use gilrs::{Axis, Button, EventType, GamepadId, Gilrs};

use crate::error::TeleopError;
use crate::mapping::DeviceState;

/// The axis and button names a mapping file uses for a gamepad.
const AXES: [(Axis, &str); 4] = [
    (Axis::LeftStickX, "left_stick_x"),
    (Axis::LeftStickY, "left_stick_y"),
    (Axis::RightStickX, "right_stick_x"),
    (Axis::RightStickY, "right_stick_y"),
];
const TRIGGERS: [(Button, &str); 2] = [
    (Button::LeftTrigger2, "left_trigger"),
    (Button::RightTrigger2, "right_trigger"),
];
const BUTTONS: [(Button, &str); 15] = [
    (Button::South, "south"),
    (Button::East, "east"),
    (Button::North, "north"),
    (Button::West, "west"),
    (Button::LeftTrigger, "left_bumper"),
    (Button::RightTrigger, "right_bumper"),
    (Button::Select, "select"),
    (Button::Start, "start"),
    (Button::Mode, "mode"),
    (Button::LeftThumb, "left_thumb"),
    (Button::RightThumb, "right_thumb"),
    (Button::DPadUp, "dpad_up"),
    (Button::DPadDown, "dpad_down"),
    (Button::DPadLeft, "dpad_left"),
    (Button::DPadRight, "dpad_right"),
];

/// What the UI shows about the gamepad.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GamepadStatus {
    Connected {
        name: String,
    },
    /// No pad: the message says what to do.
    NotConnected(String),
}

pub const NO_GAMEPAD: &str =
    "no gamepad connected: plug one in (it is picked up while running) or use the keyboard";

/// The gamepad input.
pub struct GamepadSource {
    gilrs: Gilrs,
    active: Option<GamepadId>,
    /// The active pad's name, as of the last poll.
    active_name: Option<String>,
    /// The pad in use disconnected (its name), not yet taken.
    lost: Option<String>,
}

impl std::fmt::Debug for GamepadSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GamepadSource")
            .field("active", &self.active)
            .finish_non_exhaustive()
    }
}

impl GamepadSource {
    /// Opens gilrs; an error says why gamepads cannot be used on this machine.
    pub fn new() -> Result<Self, TeleopError> {
        let gilrs = match Gilrs::new() {
            Ok(g) => g,
            Err(gilrs::Error::NotImplemented(_)) => {
                return Err(TeleopError::device(
                    "gamepad",
                    "gamepads are not supported on this platform",
                ));
            }
            Err(e) => {
                return Err(TeleopError::device(
                    "gamepad",
                    format!("cannot open the gamepad subsystem: {e}"),
                ));
            }
        };
        let active = gilrs.gamepads().map(|(id, _)| id).next();
        Ok(Self {
            gilrs,
            active,
            active_name: None,
            lost: None,
        })
    }

    /// Drains gilrs' events (hot-plug included) and says which pad is in use.
    pub fn poll(&mut self) -> GamepadStatus {
        while let Some(ev) = self.gilrs.next_event() {
            match ev.event {
                EventType::Connected if self.active.is_none() => self.active = Some(ev.id),
                EventType::Disconnected if self.active == Some(ev.id) => {
                    self.lost = Some(
                        self.active_name
                            .take()
                            .unwrap_or_else(|| "the gamepad".into()),
                    );
                    self.active = self
                        .gilrs
                        .gamepads()
                        .map(|(id, _)| id)
                        .find(|id| *id != ev.id);
                }
                _ => {}
            }
        }
        match self.active.and_then(|id| self.gilrs.connected_gamepad(id)) {
            Some(pad) => {
                let name = pad.name().to_string();
                self.active_name = Some(name.clone());
                GamepadStatus::Connected { name }
            }
            None => GamepadStatus::NotConnected(NO_GAMEPAD.into()),
        }
    }

    /// The name of the pad in use if it disconnected since the last call (another pad may have taken
    /// over already).
    pub fn take_lost(&mut self) -> Option<String> {
        self.lost.take()
    }

    /// The active pad's axes and buttons, by the mapping file's names.
    pub fn state(&self) -> Option<DeviceState> {
        let pad = self.gilrs.connected_gamepad(self.active?)?;
        let mut s = DeviceState::default();
        for (axis, name) in AXES {
            s.axes.insert(name.into(), f64::from(pad.value(axis)));
        }
        for (button, name) in TRIGGERS {
            let v = pad.button_data(button).map_or(0.0, |d| d.value());
            s.axes.insert(name.into(), f64::from(v));
        }
        for (button, name) in BUTTONS {
            if pad.is_pressed(button) {
                s.buttons.insert(name.into());
            }
        }
        Some(s)
    }
}
