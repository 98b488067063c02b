//! The haptic bridge: a small UDP protocol between a haptic device's driver and the sim, bound to
//! loopback by default. The device sends its pose or twist and its buttons; the sim answers each packet
//! with the contact wrench for force feedback. Every packet is checked (size, magic, version, kind,
//! finite values, unit quaternion, speed bounds); bad ones are dropped and counted.
//!
//! All fields little endian.
//!
//! Device to sim (`SDHB`), 24-byte header then values:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `SDHB` |
//! | 4 | u16 | version, 1 |
//! | 6 | u16 | kind: 1 pose (7 f64: position m x y z, quaternion w x y z, device frame), 2 twist (6 f64: m/s and rad/s, probe frame) |
//! | 8 | u32 | sequence number (increasing) |
//! | 12 | u32 | buttons: bit 0 clutch, 1 record toggle, 2 mark, 3 e-stop, 4 mode toggle, 5 discard, 6 force up, 7 force down |
//! | 16 | u64 | device time (ns) |
//! | 24 | f64 x 7 or 6 | values |
//!
//! Sim to device (`SDHW`), 72 bytes: magic, version (u16), flags (u16, bit 0 in contact), the sequence
//! number of the device packet it answers (u32), reserved (u32), simulation time (u64 ns), then the
//! contact wrench on the probe (probe frame: force N x y z, torque N m x y z, f64).

use std::net::{SocketAddr, UdpSocket};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use sono_sim::ft_sensor::Wrench;

use crate::error::TeleopError;
use crate::mapping::DeviceState;

pub const DEVICE_MAGIC: [u8; 4] = *b"SDHB";
pub const SIM_MAGIC: [u8; 4] = *b"SDHW";
pub const VERSION: u16 = 1;
pub const HEADER_BYTES: usize = 24;
pub const POSE_BYTES: usize = HEADER_BYTES + 7 * 8;
pub const TWIST_BYTES: usize = HEADER_BYTES + 6 * 8;
pub const FEEDBACK_BYTES: usize = 72;
/// The default address: loopback only.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:47474";
/// Faster than this a packet is rejected (m/s, rad/s).
pub const MAX_SPEED_M_PER_S: f64 = 2.0;
pub const MAX_ANGULAR_SPEED_RAD_PER_S: f64 = 20.0;
/// The button bits, by the names a mapping file uses.
pub const BUTTON_NAMES: [&str; 8] = [
    "clutch",
    "record_toggle",
    "mark",
    "e_stop",
    "mode_toggle",
    "discard",
    "force_up",
    "force_down",
];

/// What a device packet says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Motion {
    Pose {
        position_m: Vector3<f64>,
        orientation: UnitQuaternion<f64>,
    },
    Twist {
        linear_m_per_s: Vector3<f64>,
        angular_rad_per_s: Vector3<f64>,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DevicePacket {
    pub sequence: u32,
    pub buttons: u32,
    pub time_ns: u64,
    pub motion: Motion,
}

/// Why a packet was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("{0} bytes: a device packet has {POSE_BYTES} (pose) or {TWIST_BYTES} (twist)")]
    Size(usize),
    #[error("bad magic")]
    Magic,
    #[error("protocol version {0}, this sim speaks {VERSION}")]
    Version(u16),
    #[error("unknown kind {0}")]
    Kind(u16),
    #[error("a value is not finite")]
    NonFinite,
    #[error("a value is out of range (quaternion not unit, or too fast)")]
    OutOfRange,
    #[error("sequence {got} not after {last}")]
    Stale { got: u32, last: u32 },
}

fn f64_at(b: &[u8], i: usize) -> f64 {
    let o = HEADER_BYTES + 8 * i;
    f64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}

impl DevicePacket {
    /// Checks and decodes one datagram.
    pub fn decode(b: &[u8]) -> Result<Self, PacketError> {
        if b.len() != POSE_BYTES && b.len() != TWIST_BYTES {
            return Err(PacketError::Size(b.len()));
        }
        if b[0..4] != DEVICE_MAGIC {
            return Err(PacketError::Magic);
        }
        let u16_at = |o: usize| u16::from_le_bytes([b[o], b[o + 1]]);
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let version = u16_at(4);
        if version != VERSION {
            return Err(PacketError::Version(version));
        }
        let kind = u16_at(6);
        let n = match kind {
            1 => 7,
            2 => 6,
            k => return Err(PacketError::Kind(k)),
        };
        if b.len() != HEADER_BYTES + 8 * n {
            return Err(PacketError::Size(b.len()));
        }
        let v: Vec<f64> = (0..n).map(|i| f64_at(b, i)).collect();
        if !v.iter().all(|x| x.is_finite()) {
            return Err(PacketError::NonFinite);
        }
        let motion = if kind == 1 {
            let q = Quaternion::new(v[3], v[4], v[5], v[6]);
            if (q.norm() - 1.0).abs() > 1e-3 {
                return Err(PacketError::OutOfRange);
            }
            Motion::Pose {
                position_m: Vector3::new(v[0], v[1], v[2]),
                orientation: UnitQuaternion::from_quaternion(q),
            }
        } else {
            let (l, a) = (
                Vector3::new(v[0], v[1], v[2]),
                Vector3::new(v[3], v[4], v[5]),
            );
            if l.norm() > MAX_SPEED_M_PER_S || a.norm() > MAX_ANGULAR_SPEED_RAD_PER_S {
                return Err(PacketError::OutOfRange);
            }
            Motion::Twist {
                linear_m_per_s: l,
                angular_rad_per_s: a,
            }
        };
        Ok(Self {
            sequence: u32_at(8),
            buttons: u32_at(12),
            time_ns: u64::from_le_bytes(b[16..24].try_into().unwrap_or([0; 8])),
            motion,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        let (kind, values): (u16, Vec<f64>) = match self.motion {
            Motion::Pose {
                position_m: p,
                orientation: q,
            } => (1, vec![p.x, p.y, p.z, q.w, q.i, q.j, q.k]),
            Motion::Twist {
                linear_m_per_s: l,
                angular_rad_per_s: a,
            } => (2, vec![l.x, l.y, l.z, a.x, a.y, a.z]),
        };
        let mut b = Vec::with_capacity(POSE_BYTES);
        b.extend_from_slice(&DEVICE_MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&self.sequence.to_le_bytes());
        b.extend_from_slice(&self.buttons.to_le_bytes());
        b.extend_from_slice(&self.time_ns.to_le_bytes());
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }
}

/// The sim's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeedbackPacket {
    pub in_contact: bool,
    pub sequence: u32,
    pub sim_time_ns: u64,
    /// Contact wrench on the probe, probe frame.
    pub wrench_probe: Wrench,
}

impl FeedbackPacket {
    pub fn encode(&self) -> [u8; FEEDBACK_BYTES] {
        let mut b = [0u8; FEEDBACK_BYTES];
        b[0..4].copy_from_slice(&SIM_MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&u16::from(self.in_contact).to_le_bytes());
        b[8..12].copy_from_slice(&self.sequence.to_le_bytes());
        b[16..24].copy_from_slice(&self.sim_time_ns.to_le_bytes());
        let w = &self.wrench_probe;
        for (i, v) in w.force_n.iter().chain(w.torque_nm.iter()).enumerate() {
            b[24 + 8 * i..32 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != FEEDBACK_BYTES || b[0..4] != SIM_MAGIC {
            return None;
        }
        let v: Vec<f64> = (0..6).map(|i| f64_at(b, i)).collect();
        Some(Self {
            in_contact: u16::from_le_bytes([b[6], b[7]]) & 1 == 1,
            sequence: u32::from_le_bytes(b[8..12].try_into().ok()?),
            sim_time_ns: u64::from_le_bytes(b[16..24].try_into().ok()?),
            wrench_probe: Wrench {
                force_n: Vector3::new(v[0], v[1], v[2]),
                torque_nm: Vector3::new(v[3], v[4], v[5]),
            },
        })
    }
}

/// Counts of what arrived.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BridgeStats {
    pub accepted: u64,
    pub bad_size: u64,
    pub bad_magic: u64,
    pub bad_version: u64,
    pub bad_kind: u64,
    pub non_finite: u64,
    pub out_of_range: u64,
    pub stale: u64,
}

impl BridgeStats {
    pub fn dropped(&self) -> u64 {
        self.bad_size
            + self.bad_magic
            + self.bad_version
            + self.bad_kind
            + self.non_finite
            + self.out_of_range
            + self.stale
    }

    fn count(&mut self, e: PacketError) {
        match e {
            PacketError::Size(_) => self.bad_size += 1,
            PacketError::Magic => self.bad_magic += 1,
            PacketError::Version(_) => self.bad_version += 1,
            PacketError::Kind(_) => self.bad_kind += 1,
            PacketError::NonFinite => self.non_finite += 1,
            PacketError::OutOfRange => self.out_of_range += 1,
            PacketError::Stale { .. } => self.stale += 1,
        }
    }
}

/// The sim's end of the bridge.
#[derive(Debug)]
pub struct HapticBridge {
    socket: UdpSocket,
    address: SocketAddr,
    peer: Option<SocketAddr>,
    pub stats: BridgeStats,
    pub last_error: Option<PacketError>,
    last: Option<DevicePacket>,
    /// The packet before `last`, for twist from successive poses.
    previous: Option<DevicePacket>,
}

impl HapticBridge {
    /// Binds `address` (use [`DEFAULT_ADDRESS`]; anything but loopback is the caller's explicit choice).
    pub fn bind(address: &str) -> Result<Self, TeleopError> {
        let err = |m: String| TeleopError::Bridge {
            address: address.into(),
            message: m,
        };
        let socket = UdpSocket::bind(address).map_err(|e| err(format!("cannot bind: {e}")))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| err(e.to_string()))?;
        let address = socket.local_addr().map_err(|e| err(e.to_string()))?;
        Ok(Self {
            socket,
            address,
            peer: None,
            stats: BridgeStats::default(),
            last_error: None,
            last: None,
            previous: None,
        })
    }

    pub fn local_address(&self) -> SocketAddr {
        self.address
    }

    /// Reads every datagram waiting; returns the newest valid packet, if a new one came.
    pub fn poll(&mut self) -> Option<DevicePacket> {
        let mut buf = [0u8; 256];
        let mut newest = None;
        while let Ok((n, from)) = self.socket.recv_from(&mut buf) {
            let decoded = DevicePacket::decode(&buf[..n]).and_then(|p| match self.last {
                Some(l) if p.sequence <= l.sequence => Err(PacketError::Stale {
                    got: p.sequence,
                    last: l.sequence,
                }),
                _ => Ok(p),
            });
            match decoded {
                Ok(p) => {
                    self.stats.accepted += 1;
                    self.peer = Some(from);
                    self.previous = self.last;
                    self.last = Some(p);
                    newest = Some(p);
                }
                Err(e) => {
                    self.stats.count(e);
                    self.last_error = Some(e);
                }
            }
        }
        newest
    }

    /// The device's motion as axes `vx vy vz wx wy wz` (m/s, rad/s: a pose device's by differencing its
    /// last two poses) and its buttons by name.
    pub fn state(&self) -> DeviceState {
        let mut s = DeviceState::default();
        let Some(last) = self.last else { return s };
        let twist = match (last.motion, self.previous.map(|p| (p.motion, p.time_ns))) {
            (
                Motion::Twist {
                    linear_m_per_s,
                    angular_rad_per_s,
                },
                _,
            ) => Some((linear_m_per_s, angular_rad_per_s)),
            (
                Motion::Pose {
                    position_m,
                    orientation,
                },
                Some((
                    Motion::Pose {
                        position_m: p0,
                        orientation: q0,
                    },
                    t0,
                )),
            ) if last.time_ns > t0 => {
                let dt = (last.time_ns - t0) as f64 * 1e-9;
                Some((
                    (position_m - p0) / dt,
                    (q0.inverse() * orientation).scaled_axis() / dt,
                ))
            }
            _ => None,
        };
        if let Some((l, a)) = twist {
            for (i, n) in ["vx", "vy", "vz"].iter().enumerate() {
                s.axes.insert((*n).into(), l[i]);
            }
            for (i, n) in ["wx", "wy", "wz"].iter().enumerate() {
                s.axes.insert((*n).into(), a[i]);
            }
        }
        for (bit, name) in BUTTON_NAMES.iter().enumerate() {
            if last.buttons & (1 << bit) != 0 {
                s.buttons.insert((*name).into());
            }
        }
        s
    }

    /// Sends the contact wrench to the device that spoke last (nothing before one has).
    pub fn send_feedback(&self, wrench_probe: &Wrench, in_contact: bool, sim_time_ns: u64) {
        let (Some(peer), Some(last)) = (self.peer, self.last) else {
            return;
        };
        let p = FeedbackPacket {
            in_contact,
            sequence: last.sequence,
            sim_time_ns,
            wrench_probe: *wrench_probe,
        };
        // A lost datagram is the next one's to make up: UDP feedback is best effort by design.
        let _ = self.socket.send_to(&p.encode(), peer);
    }
}

/// The reference client: what a haptic device's driver does (the tests use it; so can a driver's
/// author, as a model).
#[derive(Debug)]
pub struct HapticClient {
    socket: UdpSocket,
    sequence: u32,
}

impl HapticClient {
    /// Connects to the bridge at `server`.
    pub fn connect(server: SocketAddr) -> std::io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.connect(server)?;
        Ok(Self {
            socket,
            sequence: 0,
        })
    }

    /// Sends one motion with the buttons held.
    pub fn send(&mut self, motion: Motion, buttons: u32, time_ns: u64) -> std::io::Result<()> {
        self.sequence += 1;
        let p = DevicePacket {
            sequence: self.sequence,
            buttons,
            time_ns,
            motion,
        };
        self.socket.send(&p.encode()).map(|_| ())
    }

    /// Sends arbitrary bytes (for testing the bridge's checks).
    pub fn send_raw(&self, bytes: &[u8]) -> std::io::Result<()> {
        self.socket.send(bytes).map(|_| ())
    }

    /// Waits up to `timeout` for the sim's feedback.
    pub fn receive(&self, timeout: std::time::Duration) -> std::io::Result<Option<FeedbackPacket>> {
        self.socket.set_read_timeout(Some(timeout))?;
        let mut buf = [0u8; 128];
        match self.socket.recv(&mut buf) {
            Ok(n) => Ok(FeedbackPacket::decode(&buf[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }
}
