//! A 3Dconnexion SpaceMouse through hidapi. Reports: id 1 carries the translation (three little-endian
//! i16; newer models send the rotation in the same report, twelve bytes), id 2 the rotation, id 3 the
//! buttons as a bit mask. Axis values are counts (about +-350 at full deflection, the scale robosuite
//! uses); the mapping file divides by `axis_full_scale` and applies its deadzone.
//!
//! A deflected puck streams reports (its sensors are never perfectly still); when none come for
//! [`STALE_AFTER`] while the last reading is deflected (a wireless link dropped mid-push), the reading is
//! zeroed and the poll reports the device lost, rather than pushing on with the last report. An unplugged
//! device is an error from its first failed read.

use std::time::Duration;
#[cfg(feature = "hardware")]
use std::time::Instant;

#[cfg(feature = "hardware")]
use hidapi::{HidApi, HidDevice};

#[cfg(feature = "hardware")]
use crate::error::TeleopError;
use crate::mapping::DeviceState;

/// 3Dconnexion's vendor ids (the older Logitech-made devices, and 3Dconnexion's own).
pub const VENDOR_IDS: [u16; 2] = [0x046d, 0x256f];
/// Known SpaceMouse and SpaceNavigator product ids (Logitech vendor) and any 3Dconnexion-vendor product.
pub const LOGITECH_PRODUCT_IDS: [u16; 8] = [
    0xc626, 0xc627, 0xc628, 0xc62b, 0xc62e, 0xc62f, 0xc631, 0xc632,
];

/// Raw axes and buttons of the last reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SpaceMouseReading {
    pub translation: [i16; 3],
    pub rotation: [i16; 3],
    pub buttons: u32,
}

/// With no report for this long while deflected, the reading is dropped.
pub const STALE_AFTER: Duration = Duration::from_millis(500);

impl SpaceMouseReading {
    /// Any axis off zero.
    pub fn is_deflected(&self) -> bool {
        self.translation
            .iter()
            .chain(&self.rotation)
            .any(|v| *v != 0)
    }

    /// Deflected, with no report for [`STALE_AFTER`]: the push is not to be trusted any more.
    pub fn is_stale(&self, since_last_report: Duration) -> bool {
        self.is_deflected() && since_last_report >= STALE_AFTER
    }
}

/// Why a report was not used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ReportError {
    #[error("empty report")]
    Empty,
    #[error("report {id} has {len} bytes, too short")]
    Short { id: u8, len: usize },
    #[error("unknown report id {0}")]
    UnknownId(u8),
}

fn i16s(b: &[u8]) -> [i16; 3] {
    [
        i16::from_le_bytes([b[0], b[1]]),
        i16::from_le_bytes([b[2], b[3]]),
        i16::from_le_bytes([b[4], b[5]]),
    ]
}

/// Updates `reading` with one HID report (report id first).
pub fn parse_report(report: &[u8], reading: &mut SpaceMouseReading) -> Result<(), ReportError> {
    let (&id, body) = report.split_first().ok_or(ReportError::Empty)?;
    let short = || ReportError::Short {
        id,
        len: report.len(),
    };
    match id {
        1 => {
            if body.len() < 6 {
                return Err(short());
            }
            reading.translation = i16s(&body[..6]);
            if body.len() >= 12 {
                reading.rotation = i16s(&body[6..12]);
            }
        }
        2 => {
            if body.len() < 6 {
                return Err(short());
            }
            reading.rotation = i16s(&body[..6]);
        }
        3 => {
            if body.is_empty() {
                return Err(short());
            }
            let mut mask = 0u32;
            for (i, b) in body.iter().take(4).enumerate() {
                mask |= u32::from(*b) << (8 * i);
            }
            reading.buttons = mask;
        }
        other => return Err(ReportError::UnknownId(other)),
    }
    Ok(())
}

/// The reading by the mapping file's names: axes `tx ty tz rx ry rz` in counts, buttons `button_N`
/// (`button_0` is the left one).
pub fn device_state(r: &SpaceMouseReading) -> DeviceState {
    let mut s = DeviceState::default();
    for (i, n) in ["tx", "ty", "tz"].iter().enumerate() {
        s.axes.insert((*n).into(), f64::from(r.translation[i]));
    }
    for (i, n) in ["rx", "ry", "rz"].iter().enumerate() {
        s.axes.insert((*n).into(), f64::from(r.rotation[i]));
    }
    for bit in 0..32 {
        if r.buttons & (1 << bit) != 0 {
            s.buttons.insert(format!("button_{bit}"));
        }
    }
    s
}

/// An open SpaceMouse.
#[cfg(feature = "hardware")]
pub struct SpaceMouse {
    device: HidDevice,
    pub name: String,
    pub reading: SpaceMouseReading,
    pub bad_reports: u64,
    last_report: Instant,
}

#[cfg(feature = "hardware")]
impl std::fmt::Debug for SpaceMouse {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpaceMouse")
            .field("name", &self.name)
            .field("reading", &self.reading)
            .finish_non_exhaustive()
    }
}

#[cfg(feature = "hardware")]
impl SpaceMouse {
    /// Opens the first SpaceMouse found; the error says whether none is plugged in or it cannot be
    /// opened (permissions: a udev rule for hidraw).
    pub fn open_first() -> Result<Self, TeleopError> {
        let api = HidApi::new()
            .map_err(|e| TeleopError::device("spacemouse", format!("cannot start hidapi: {e}")))?;
        let info = api
            .device_list()
            .find(|d| {
                (d.vendor_id() == 0x256f)
                    || (d.vendor_id() == VENDOR_IDS[0]
                        && LOGITECH_PRODUCT_IDS.contains(&d.product_id()))
            })
            .ok_or_else(|| {
                TeleopError::device(
                    "spacemouse",
                    "no 3Dconnexion SpaceMouse found (plugged in? its receiver paired?)",
                )
            })?;
        let name = info.product_string().unwrap_or("SpaceMouse").to_string();
        let device = info.open_device(&api).map_err(|e| {
            TeleopError::device(
                "spacemouse",
                format!(
                    "{name} found but cannot be opened ({e}); on Linux allow access to its hidraw device with a udev rule"
                ),
            )
        })?;
        device
            .set_blocking_mode(false)
            .map_err(|e| TeleopError::device("spacemouse", e.to_string()))?;
        Ok(Self {
            device,
            name,
            reading: SpaceMouseReading::default(),
            bad_reports: 0,
            last_report: Instant::now(),
        })
    }

    /// Reads the reports waiting (at most 256 a poll); an unplugged device is an error, and so is a
    /// deflected reading with no report for [`STALE_AFTER`] (the reading is zeroed first).
    pub fn poll(&mut self) -> Result<DeviceState, TeleopError> {
        let mut buf = [0u8; 64];
        for _ in 0..256 {
            let n = match self.device.read(&mut buf) {
                Ok(n) => n,
                Err(e) => {
                    self.reading = SpaceMouseReading::default();
                    return Err(TeleopError::device(&self.name, format!("read failed: {e}")));
                }
            };
            if n == 0 {
                break;
            }
            self.last_report = Instant::now();
            if parse_report(buf.get(..n).unwrap_or(&[]), &mut self.reading).is_err() {
                self.bad_reports += 1;
            }
        }
        if self.reading.is_stale(self.last_report.elapsed()) {
            self.reading = SpaceMouseReading::default();
            return Err(TeleopError::device(
                &self.name,
                format!(
                    "no report for {:.1} s while deflected: the push is dropped (link lost?)",
                    STALE_AFTER.as_secs_f64()
                ),
            ));
        }
        Ok(device_state(&self.reading))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_of_both_layouts_parse() {
        let mut r = SpaceMouseReading::default();
        let t = [1u8, 0x5e, 0x01, 0xa2, 0xfe, 0x00, 0x00]; // 350, -350, 0
        parse_report(&t, &mut r).unwrap();
        assert_eq!(r.translation, [350, -350, 0]);
        let rot = [2u8, 10, 0, 0, 0, 0xff, 0xff];
        parse_report(&rot, &mut r).unwrap();
        assert_eq!(r.rotation, [10, 0, -1]);
        let both = [1u8, 1, 0, 2, 0, 3, 0, 4, 0, 5, 0, 6, 0];
        parse_report(&both, &mut r).unwrap();
        assert_eq!((r.translation, r.rotation), ([1, 2, 3], [4, 5, 6]));
        parse_report(&[3u8, 0b10], &mut r).unwrap();
        let s = device_state(&r);
        assert!(s.buttons.contains("button_1") && !s.buttons.contains("button_0"));
        assert!((s.axes["rz"] - 6.0).abs() < 1e-12);
        assert_eq!(
            parse_report(&[1, 2, 3], &mut r),
            Err(ReportError::Short { id: 1, len: 3 })
        );
        assert_eq!(
            parse_report(&[9, 0], &mut r),
            Err(ReportError::UnknownId(9))
        );
        assert_eq!(parse_report(&[], &mut r), Err(ReportError::Empty));
    }

    #[test]
    fn a_deflected_reading_without_reports_goes_stale() {
        let mut r = SpaceMouseReading::default();
        assert!(
            !r.is_stale(Duration::from_secs(10)),
            "at rest it may be quiet"
        );
        r.rotation[2] = 40;
        assert!(!r.is_stale(Duration::from_millis(100)));
        assert!(r.is_stale(STALE_AFTER));
    }
}
