//! The haptic bridge: a small UDP protocol between a haptic device's driver and the sim, bound to
//! loopback by default. The device sends its pose or twist and its buttons; the sim answers each packet
//! with the contact wrench for force feedback.
//!
//! # Datagrams (protocol version 2)
//!
//! All fields little endian.
//!
//! Device to sim (`SDHB`), 24-byte header, the values, then the tag when flag bit 1 is set:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `SDHB` |
//! | 4 | u16 | version, 2 |
//! | 6 | u8 | kind: 1 pose (7 f64: position m x y z, quaternion w x y z, device frame), 2 twist (6 f64: m/s and rad/s, probe frame) |
//! | 7 | u8 | flags: bit 0 hello (this datagram starts a session: its sequence number starts a new count), bit 1 tagged (an HMAC-SHA256 tag follows the values), bit 2 bye (the device ends its session); hello and bye together, or any other bit, is malformed |
//! | 8 | u32 | sequence number (increasing within a session) |
//! | 12 | u32 | buttons: bit 0 clutch, 1 record toggle, 2 mark, 3 e-stop, 4 mode toggle, 5 discard, 6 force up, 7 force down |
//! | 16 | u64 | device time (ns) |
//! | 24 | f64 x 7 or 6 | values |
//! | 80 or 72 | 32 bytes | tag, when flag bit 1: HMAC-SHA256 with the shared key over every byte before it |
//!
//! A datagram is 72 (twist), 80 (pose), 104 or 112 (the same, tagged) bytes. Version 1 (no flags byte,
//! no tag) is refused with "protocol version 1": its sessions cannot be restarted or authenticated.
//!
//! Sim to device (`SDHW`), 72 bytes (104 tagged): magic, version (u16, 2), flags (u16: bit 0 in contact,
//! bit 1 tagged), the sequence number of the device packet it answers (u32), reserved (u32, 0),
//! simulation time (u64 ns), the contact wrench on the probe (probe frame: force N x y z, torque N m
//! x y z, f64), then the tag over the 72 bytes when the bridge has a key. A device with the key must drop
//! feedback whose tag does not check (spoofed feedback would push the operator's hand).
//!
//! # The session
//!
//! - **Pinning.** The first datagram that passes every check (size, magic, version, kind, flags, the
//!   tag when the bridge has a key, finite values, unit quaternion, speed bounds) pins its source
//!   address (IP and port). From then on, datagrams from any other address are dropped and counted as
//!   `wrong_peer`, whatever they say: another process cannot take the session, steer the probe, or get
//!   the feedback. The feedback goes to the pinned address only, and only while the session is active.
//! - **Sequence.** Within a session the sequence number must increase; a datagram at or below the last
//!   accepted one is dropped as `stale` (duplicates, reordering, replays).
//! - **Restart.** The pinned device restarts its count (a driver restart, a wrap-around) either by
//!   setting the hello flag, which is accepted at any sequence number, or simply after a gap: once the
//!   device has been lost (no accepted datagram for `lost_after`, 0.2 s by default) its next datagram
//!   starts a new count whatever its number. The reference client sets hello on its first datagram,
//!   after [`HapticClient::restart`] and after [`HapticClient::close`].
//! - **Lost.** A device must send at least every 100 ms, also while still. With no accepted datagram
//!   for `lost_after` the session is lost: the device's motion and buttons drop to nothing at once (no
//!   stale push continues) and the plugin reports [`crate::plugin::DeviceLost`]. A bye datagram ends the
//!   session the same way at once, and unpins.
//! - **Release.** After `release_after` of silence (2 s by default) the pin is released and the next
//!   valid datagram from any address pins anew (a restarted driver usually has a new port).
//! - **E-stop.** An e-stop (button bit 3) from the pinned device always works: it is honoured from every
//!   datagram whose header is intact (and, with a key, whose tag checks), even one dropped as stale or
//!   for bad values. Only datagrams from another address, with a bad tag, or too mangled to read the
//!   header of, cannot stop the arm.
//! - **Counters.** Every dropped datagram is counted by its reason ([`BridgeStats`]); the bridge's
//!   [`HapticBridge::status`] carries the counts, the session and the last error.
//!
//! # The shared key
//!
//! Without a key the bridge trusts the machine: any local process could pin the session first. With a
//! key (at least 16 bytes; the text of the `SONODOJO_HAPTIC_KEY` environment variable, or of the file
//! named by `[bridge] key_file` in `assets/devices/haptic.toml`, surrounding white space trimmed; the
//! variable wins) every datagram must carry a valid tag, both ways: untagged, wrongly tagged, and (on a
//! bridge without a key) tagged datagrams are dropped as `bad_tag`.
//!
//! A bridge bound to anything but loopback **refuses to start without a key**: off the machine a UDP
//! source address is easy to forge and the first sender pins the session, so an unkeyed network bridge
//! would let anyone on the network drive the probe; a warning in a console is too easy to miss for
//! that. With a key it starts and warns (stderr and [`BridgeStatus::warning`]) that it is reachable from
//! the network. The key authenticates datagrams and the sequence stops replays within a session; it
//! does not hide the traffic, and a recorded hello replayed from the pinned address could restart the
//! session, so keep such a bridge on a trusted network segment.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant};

use hmac::{Hmac, KeyInit, Mac};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use sha2::Sha256;
use sono_sim::ft_sensor::Wrench;

use crate::error::TeleopError;
use crate::mapping::{BridgeSettings, DeviceState};

pub const DEVICE_MAGIC: [u8; 4] = *b"SDHB";
pub const SIM_MAGIC: [u8; 4] = *b"SDHW";
pub const VERSION: u16 = 2;
pub const HEADER_BYTES: usize = 24;
/// The HMAC-SHA256 tag that ends a tagged datagram.
pub const TAG_BYTES: usize = 32;
/// An untagged pose datagram (add [`TAG_BYTES`] when tagged).
pub const POSE_BYTES: usize = HEADER_BYTES + 7 * 8;
/// An untagged twist datagram (add [`TAG_BYTES`] when tagged).
pub const TWIST_BYTES: usize = HEADER_BYTES + 6 * 8;
/// Untagged feedback (add [`TAG_BYTES`] when tagged).
pub const FEEDBACK_BYTES: usize = 72;
/// Header flag bits (offset 7).
pub const FLAG_HELLO: u8 = 1 << 0;
pub const FLAG_TAGGED: u8 = 1 << 1;
pub const FLAG_BYE: u8 = 1 << 2;
const KNOWN_FLAGS: u8 = FLAG_HELLO | FLAG_TAGGED | FLAG_BYE;
/// Feedback flag bits (offset 6).
pub const FEEDBACK_IN_CONTACT: u16 = 1 << 0;
pub const FEEDBACK_TAGGED: u16 = 1 << 1;
/// The e-stop button bit.
pub const E_STOP_BIT: u32 = 1 << 3;
/// The default address: loopback only.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:47474";
/// The environment variable holding the shared key (its text, at least [`HapticKey::MIN_BYTES`]).
pub const KEY_ENV: &str = "SONODOJO_HAPTIC_KEY";
/// Faster than this a packet is rejected (m/s, rad/s).
pub const MAX_SPEED_M_PER_S: f64 = 2.0;
pub const MAX_ANGULAR_SPEED_RAD_PER_S: f64 = 20.0;
/// Silence after which the device is lost and its input dropped.
pub const DEFAULT_LOST_AFTER: Duration = Duration::from_millis(200);
/// Silence after which the pin is released.
pub const DEFAULT_RELEASE_AFTER: Duration = Duration::from_secs(2);
/// At most this many datagrams are read per poll (a flood cannot stall the frame); the rest wait.
pub const MAX_DATAGRAMS_PER_POLL: usize = 4096;
/// Events kept until [`HapticBridge::take_events`] (the oldest go first).
const MAX_EVENTS: usize = 256;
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

type HmacSha256 = Hmac<Sha256>;

/// The shared secret of a keyed bridge and its devices. Its `Debug` never shows the key.
#[derive(Clone, PartialEq, Eq)]
pub struct HapticKey(Vec<u8>);

impl std::fmt::Debug for HapticKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HapticKey({} bytes)", self.0.len())
    }
}

impl HapticKey {
    /// Shorter keys are refused (16 bytes of text are guessable only if chosen badly).
    pub const MIN_BYTES: usize = 16;
    pub const MAX_BYTES: usize = 1024;

    /// A key from raw bytes; the error says what is wrong with it.
    pub fn new(bytes: impl Into<Vec<u8>>) -> Result<Self, String> {
        let bytes = bytes.into();
        if bytes.len() < Self::MIN_BYTES || bytes.len() > Self::MAX_BYTES {
            return Err(format!(
                "the shared key has {} bytes; it needs {} to {}",
                bytes.len(),
                Self::MIN_BYTES,
                Self::MAX_BYTES
            ));
        }
        Ok(Self(bytes))
    }

    /// A key from text (an environment variable or a file), surrounding white space trimmed.
    pub fn from_text(text: &str) -> Result<Self, String> {
        Self::new(text.trim().as_bytes().to_vec())
    }

    /// The key in [`KEY_ENV`], if set.
    pub fn from_env() -> Result<Option<Self>, TeleopError> {
        match std::env::var(KEY_ENV) {
            Ok(v) => Self::from_text(&v)
                .map(Some)
                .map_err(|m| TeleopError::device("haptic", format!("{KEY_ENV}: {m}"))),
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(std::env::VarError::NotUnicode(_)) => Err(TeleopError::device(
                "haptic",
                format!("{KEY_ENV} is not valid UTF-8"),
            )),
        }
    }

    /// The key in a file (its text).
    pub fn from_file(path: &Path) -> Result<Self, TeleopError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TeleopError::config(path, format!("cannot read the shared key: {e}")))?;
        Self::from_text(&text).map_err(|m| TeleopError::config(path, m))
    }

    fn mac(&self, data: &[u8]) -> Option<HmacSha256> {
        // HMAC takes keys of any length, so this never fails; if it did, nothing would verify.
        let mut mac = HmacSha256::new_from_slice(&self.0).ok()?;
        mac.update(data);
        Some(mac)
    }

    /// The HMAC-SHA256 tag of `data`.
    pub fn tag(&self, data: &[u8]) -> [u8; TAG_BYTES] {
        let mut out = [0u8; TAG_BYTES];
        if let Some(mac) = self.mac(data) {
            let code = mac.finalize().into_bytes();
            for (o, b) in out.iter_mut().zip(code.iter()) {
                *o = *b;
            }
        }
        out
    }

    /// Whether `tag` is `data`'s tag (constant time).
    pub fn verify(&self, data: &[u8], tag: &[u8]) -> bool {
        self.mac(data).is_some_and(|m| m.verify_slice(tag).is_ok())
    }
}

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

/// The session flag of a device packet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SessionFlag {
    /// An ordinary datagram of the running session.
    #[default]
    Data,
    /// Starts a session: the sequence count starts again here.
    Hello,
    /// Ends the session: the device's input drops to nothing and the pin is released.
    Bye,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DevicePacket {
    pub session: SessionFlag,
    pub sequence: u32,
    pub buttons: u32,
    pub time_ns: u64,
    pub motion: Motion,
}

/// What in a tag was wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TagProblem {
    /// The bridge has a key and the datagram carries no tag.
    Missing,
    /// The datagram carries a tag and the bridge has no key to check it.
    Unexpected,
    /// The tag does not match the datagram (another key, or altered bytes).
    Mismatch,
}

impl std::fmt::Display for TagProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            TagProblem::Missing => "no tag, and this bridge needs one (it has a shared key)",
            TagProblem::Unexpected => {
                "tagged, and this bridge has no key to check it (set SONODOJO_HAPTIC_KEY)"
            }
            TagProblem::Mismatch => "the tag does not match (another key, or altered bytes)",
        })
    }
}

/// Why a packet was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("from {from}, not the pinned device {pinned}")]
    WrongPeer {
        from: SocketAddr,
        pinned: SocketAddr,
    },
    #[error("bad tag: {0}")]
    Tag(TagProblem),
    #[error(
        "{0} bytes: a device packet has {POSE_BYTES} (pose) or {TWIST_BYTES} (twist), {TAG_BYTES} more when tagged"
    )]
    Size(usize),
    #[error("bad magic")]
    Magic,
    #[error("protocol version {0}, this sim speaks {VERSION}")]
    Version(u16),
    #[error("unknown kind {0}")]
    Kind(u8),
    #[error("flags {0:#04x}: unknown bits, or hello and bye together")]
    Flags(u8),
    #[error("a value is not finite")]
    NonFinite,
    #[error("a value is out of range (quaternion not unit, or too fast)")]
    OutOfRange,
    #[error("sequence {got} not after {last}")]
    Stale { got: u32, last: u32 },
}

fn bytes_at<const N: usize>(b: &[u8], o: usize) -> [u8; N] {
    b.get(o..o + N)
        .and_then(|s| s.try_into().ok())
        .unwrap_or([0; N])
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes(bytes_at(b, o))
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(bytes_at(b, o))
}

fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(bytes_at(b, o))
}

fn f64_at(b: &[u8], i: usize) -> f64 {
    f64::from_le_bytes(bytes_at(b, HEADER_BYTES + 8 * i))
}

/// A device datagram's header, checked (and its tag, when keyed) before the values are.
#[derive(Clone, Copy, Debug)]
struct Header {
    kind: u8,
    flags: u8,
    sequence: u32,
    buttons: u32,
    time_ns: u64,
}

fn read_header(b: &[u8], key: Option<&HapticKey>) -> Result<Header, PacketError> {
    let sizes = [
        TWIST_BYTES,
        POSE_BYTES,
        TWIST_BYTES + TAG_BYTES,
        POSE_BYTES + TAG_BYTES,
    ];
    if !sizes.contains(&b.len()) {
        return Err(PacketError::Size(b.len()));
    }
    if b.get(0..4) != Some(&DEVICE_MAGIC[..]) {
        return Err(PacketError::Magic);
    }
    let version = u16_at(b, 4);
    if version != VERSION {
        return Err(PacketError::Version(version));
    }
    let kind = b.get(6).copied().unwrap_or(0);
    let n = match kind {
        1 => 7,
        2 => 6,
        k => return Err(PacketError::Kind(k)),
    };
    let flags = b.get(7).copied().unwrap_or(0);
    if flags & !KNOWN_FLAGS != 0 || flags & (FLAG_HELLO | FLAG_BYE) == FLAG_HELLO | FLAG_BYE {
        return Err(PacketError::Flags(flags));
    }
    let tagged = flags & FLAG_TAGGED != 0;
    let body = HEADER_BYTES + 8 * n;
    if b.len() != body + if tagged { TAG_BYTES } else { 0 } {
        return Err(PacketError::Size(b.len()));
    }
    match (key, tagged) {
        (Some(k), true) => {
            let (data, tag) = b.split_at(body);
            if !k.verify(data, tag) {
                return Err(PacketError::Tag(TagProblem::Mismatch));
            }
        }
        (Some(_), false) => return Err(PacketError::Tag(TagProblem::Missing)),
        (None, true) => return Err(PacketError::Tag(TagProblem::Unexpected)),
        (None, false) => {}
    }
    Ok(Header {
        kind,
        flags,
        sequence: u32_at(b, 8),
        buttons: u32_at(b, 12),
        time_ns: u64_at(b, 16),
    })
}

fn read_motion(b: &[u8], h: &Header) -> Result<Motion, PacketError> {
    let n = if h.kind == 1 { 7 } else { 6 };
    let v: Vec<f64> = (0..n).map(|i| f64_at(b, i)).collect();
    if !v.iter().all(|x| x.is_finite()) {
        return Err(PacketError::NonFinite);
    }
    let at = |i: usize| v.get(i).copied().unwrap_or(0.0);
    if h.kind == 1 {
        let q = Quaternion::new(at(3), at(4), at(5), at(6));
        if (q.norm() - 1.0).abs() > 1e-3 {
            return Err(PacketError::OutOfRange);
        }
        Ok(Motion::Pose {
            position_m: Vector3::new(at(0), at(1), at(2)),
            orientation: UnitQuaternion::from_quaternion(q),
        })
    } else {
        let (l, a) = (
            Vector3::new(at(0), at(1), at(2)),
            Vector3::new(at(3), at(4), at(5)),
        );
        if l.norm() > MAX_SPEED_M_PER_S || a.norm() > MAX_ANGULAR_SPEED_RAD_PER_S {
            return Err(PacketError::OutOfRange);
        }
        Ok(Motion::Twist {
            linear_m_per_s: l,
            angular_rad_per_s: a,
        })
    }
}

impl DevicePacket {
    /// An ordinary datagram of the running session.
    pub fn new(sequence: u32, buttons: u32, time_ns: u64, motion: Motion) -> Self {
        Self {
            session: SessionFlag::Data,
            sequence,
            buttons,
            time_ns,
            motion,
        }
    }

    /// Checks and decodes one untagged datagram.
    pub fn decode(b: &[u8]) -> Result<Self, PacketError> {
        Self::decode_keyed(b, None)
    }

    /// Checks and decodes one datagram; with `key` it must carry a valid tag, without one none.
    pub fn decode_keyed(b: &[u8], key: Option<&HapticKey>) -> Result<Self, PacketError> {
        let h = read_header(b, key)?;
        let motion = read_motion(b, &h)?;
        Ok(Self::from_header(&h, motion))
    }

    fn from_header(h: &Header, motion: Motion) -> Self {
        let session = if h.flags & FLAG_HELLO != 0 {
            SessionFlag::Hello
        } else if h.flags & FLAG_BYE != 0 {
            SessionFlag::Bye
        } else {
            SessionFlag::Data
        };
        Self {
            session,
            sequence: h.sequence,
            buttons: h.buttons,
            time_ns: h.time_ns,
            motion,
        }
    }

    /// The untagged datagram.
    pub fn encode(&self) -> Vec<u8> {
        self.encode_keyed(None)
    }

    /// The datagram, tagged with `key` when given.
    pub fn encode_keyed(&self, key: Option<&HapticKey>) -> Vec<u8> {
        let (kind, values): (u8, Vec<f64>) = match self.motion {
            Motion::Pose {
                position_m: p,
                orientation: q,
            } => (1, vec![p.x, p.y, p.z, q.w, q.i, q.j, q.k]),
            Motion::Twist {
                linear_m_per_s: l,
                angular_rad_per_s: a,
            } => (2, vec![l.x, l.y, l.z, a.x, a.y, a.z]),
        };
        let mut flags = match self.session {
            SessionFlag::Data => 0,
            SessionFlag::Hello => FLAG_HELLO,
            SessionFlag::Bye => FLAG_BYE,
        };
        if key.is_some() {
            flags |= FLAG_TAGGED;
        }
        let mut b = Vec::with_capacity(POSE_BYTES + TAG_BYTES);
        b.extend_from_slice(&DEVICE_MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.push(kind);
        b.push(flags);
        b.extend_from_slice(&self.sequence.to_le_bytes());
        b.extend_from_slice(&self.buttons.to_le_bytes());
        b.extend_from_slice(&self.time_ns.to_le_bytes());
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(k) = key {
            let tag = k.tag(&b);
            b.extend_from_slice(&tag);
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
    /// The untagged datagram.
    pub fn encode(&self) -> Vec<u8> {
        self.encode_keyed(None)
    }

    /// The datagram, tagged with `key` when given.
    pub fn encode_keyed(&self, key: Option<&HapticKey>) -> Vec<u8> {
        let mut b = vec![0u8; FEEDBACK_BYTES];
        let mut flags = if self.in_contact {
            FEEDBACK_IN_CONTACT
        } else {
            0
        };
        if key.is_some() {
            flags |= FEEDBACK_TAGGED;
        }
        let mut put = |o: usize, bytes: &[u8]| {
            if let Some(dst) = b.get_mut(o..o + bytes.len()) {
                dst.copy_from_slice(bytes);
            }
        };
        put(0, &SIM_MAGIC);
        put(4, &VERSION.to_le_bytes());
        put(6, &flags.to_le_bytes());
        put(8, &self.sequence.to_le_bytes());
        put(16, &self.sim_time_ns.to_le_bytes());
        let w = &self.wrench_probe;
        for (i, v) in w.force_n.iter().chain(w.torque_nm.iter()).enumerate() {
            put(24 + 8 * i, &v.to_le_bytes());
        }
        if let Some(k) = key {
            let tag = k.tag(&b);
            b.extend_from_slice(&tag);
        }
        b
    }

    /// Decodes untagged feedback.
    pub fn decode(b: &[u8]) -> Option<Self> {
        Self::decode_keyed(b, None)
    }

    /// Decodes feedback; with `key` it must carry a valid tag, without one none.
    pub fn decode_keyed(b: &[u8], key: Option<&HapticKey>) -> Option<Self> {
        if b.len() < FEEDBACK_BYTES || b.get(0..4) != Some(&SIM_MAGIC[..]) {
            return None;
        }
        if u16_at(b, 4) != VERSION {
            return None;
        }
        let flags = u16_at(b, 6);
        let tagged = flags & FEEDBACK_TAGGED != 0;
        let expected = FEEDBACK_BYTES + if tagged { TAG_BYTES } else { 0 };
        if b.len() != expected {
            return None;
        }
        match (key, tagged) {
            (Some(k), true) => {
                let (data, tag) = b.split_at(FEEDBACK_BYTES);
                if !k.verify(data, tag) {
                    return None;
                }
            }
            (None, false) => {}
            _ => return None,
        }
        let v: Vec<f64> = (0..6).map(|i| f64_at(b, i)).collect();
        let at = |i: usize| v.get(i).copied().unwrap_or(0.0);
        Some(Self {
            in_contact: flags & FEEDBACK_IN_CONTACT != 0,
            sequence: u32_at(b, 8),
            sim_time_ns: u64_at(b, 16),
            wrench_probe: Wrench {
                force_n: Vector3::new(at(0), at(1), at(2)),
                torque_nm: Vector3::new(at(3), at(4), at(5)),
            },
        })
    }
}

/// Counts of what arrived: accepted datagrams, dropped ones by reason, and session events.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BridgeStats {
    pub accepted: u64,
    /// Dropped: from an address other than the pinned device's.
    pub wrong_peer: u64,
    /// Dropped: the tag was missing (keyed bridge), unexpected (unkeyed bridge) or wrong.
    pub bad_tag: u64,
    /// Dropped, malformed: size, magic, version, kind, flags.
    pub bad_size: u64,
    pub bad_magic: u64,
    pub bad_version: u64,
    pub bad_kind: u64,
    pub bad_flags: u64,
    /// Dropped, malformed: a value not finite, a quaternion not unit, a speed too high.
    pub non_finite: u64,
    pub out_of_range: u64,
    /// Dropped: the sequence number was not after the last accepted one.
    pub stale: u64,
    /// Sessions started (a device pinned).
    pub sessions: u64,
    /// Restarts of the pinned device's sequence (a hello, or the first datagram after it was lost).
    pub restarts: u64,
    /// Times the device was lost (no datagram for the timeout).
    pub lost: u64,
    /// Datagrams from the pinned device with the e-stop bit, accepted or not (each one stops the arm).
    pub e_stops: u64,
}

impl BridgeStats {
    /// Every dropped datagram, whatever the reason.
    pub fn dropped(&self) -> u64 {
        self.by_reason().iter().map(|(_, n)| n).sum()
    }

    /// The malformed ones (size, magic, version, kind, flags, values).
    pub fn malformed(&self) -> u64 {
        self.bad_size
            + self.bad_magic
            + self.bad_version
            + self.bad_kind
            + self.bad_flags
            + self.non_finite
            + self.out_of_range
    }

    /// The drop counters by reason, in a fixed order.
    pub fn by_reason(&self) -> [(&'static str, u64); 10] {
        [
            ("wrong peer", self.wrong_peer),
            ("bad tag", self.bad_tag),
            ("bad size", self.bad_size),
            ("bad magic", self.bad_magic),
            ("bad version", self.bad_version),
            ("bad kind", self.bad_kind),
            ("bad flags", self.bad_flags),
            ("non-finite", self.non_finite),
            ("out of range", self.out_of_range),
            ("stale", self.stale),
        ]
    }

    fn count(&mut self, e: PacketError) {
        let n = match e {
            PacketError::WrongPeer { .. } => &mut self.wrong_peer,
            PacketError::Tag(_) => &mut self.bad_tag,
            PacketError::Size(_) => &mut self.bad_size,
            PacketError::Magic => &mut self.bad_magic,
            PacketError::Version(_) => &mut self.bad_version,
            PacketError::Kind(_) => &mut self.bad_kind,
            PacketError::Flags(_) => &mut self.bad_flags,
            PacketError::NonFinite => &mut self.non_finite,
            PacketError::OutOfRange => &mut self.out_of_range,
            PacketError::Stale { .. } => &mut self.stale,
        };
        *n += 1;
    }
}

impl std::fmt::Display for BridgeStats {
    /// `12 accepted, 3 dropped (wrong peer 2, stale 1)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} accepted, {} dropped", self.accepted, self.dropped())?;
        let reasons: Vec<String> = self
            .by_reason()
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(r, n)| format!("{r} {n}"))
            .collect();
        if !reasons.is_empty() {
            write!(f, " ({})", reasons.join(", "))?;
        }
        Ok(())
    }
}

/// Where the session stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SessionState {
    /// No device pinned: the next valid datagram pins its sender.
    Waiting,
    /// A device is pinned and sending: its motion drives.
    Active,
    /// The pinned device went silent: its input is dropped; its next datagram restarts the session,
    /// another sender's only after the release.
    Lost,
}

/// A change in the session, for the log.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BridgeEvent {
    Pinned { peer: SocketAddr },
    Restarted { peer: SocketAddr, sequence: u32 },
    Lost { peer: SocketAddr, silent_s: f64 },
    Closed { peer: SocketAddr },
    Released { peer: SocketAddr },
}

impl std::fmt::Display for BridgeEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BridgeEvent::Pinned { peer } => write!(f, "device {peer} pinned"),
            BridgeEvent::Restarted { peer, sequence } => {
                write!(f, "device {peer} restarted its sequence at {sequence}")
            }
            BridgeEvent::Lost { peer, silent_s } => {
                write!(f, "device {peer} lost: no datagram for {silent_s:.2} s")
            }
            BridgeEvent::Closed { peer } => write!(f, "device {peer} closed its session"),
            BridgeEvent::Released { peer } => {
                write!(f, "device {peer} released: another may connect")
            }
        }
    }
}

/// How the bridge runs.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// The shared key; without one the bridge binds loopback only.
    pub key: Option<HapticKey>,
    /// Silence after which the device is lost and its input dropped.
    pub lost_after: Duration,
    /// Silence after which the pin is released (at least `lost_after`).
    pub release_after: Duration,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            key: None,
            lost_after: DEFAULT_LOST_AFTER,
            release_after: DEFAULT_RELEASE_AFTER,
        }
    }
}

impl BridgeConfig {
    /// The configuration the haptic mapping's `[bridge]` section asks for; the key from
    /// [`KEY_ENV`] when set, else from the section's `key_file`, else none.
    pub fn from_settings(settings: Option<&BridgeSettings>) -> Result<Self, TeleopError> {
        Self::with_key(settings, HapticKey::from_env()?)
    }

    /// As [`BridgeConfig::from_settings`] with `key` in place of the environment's.
    pub fn with_key(
        settings: Option<&BridgeSettings>,
        key: Option<HapticKey>,
    ) -> Result<Self, TeleopError> {
        let defaults = BridgeSettings::default();
        let s = settings.unwrap_or(&defaults);
        let key = match (key, &s.key_file) {
            (Some(k), _) => Some(k),
            (None, Some(path)) => Some(HapticKey::from_file(path)?),
            (None, None) => None,
        };
        let secs = |v: f64, d: Duration| Duration::try_from_secs_f64(v).unwrap_or(d);
        let lost_after = secs(s.lost_after_s, DEFAULT_LOST_AFTER);
        Ok(Self {
            key,
            lost_after,
            release_after: secs(s.release_after_s, DEFAULT_RELEASE_AFTER).max(lost_after),
        })
    }
}

/// What the status bar and the headless runner show of the bridge.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeStatus {
    pub address: SocketAddr,
    pub keyed: bool,
    pub peer: Option<SocketAddr>,
    pub session: SessionState,
    pub stats: BridgeStats,
    pub last_error: Option<PacketError>,
    /// Set when the bridge listens on a network address.
    pub warning: Option<String>,
}

impl std::fmt::Display for BridgeStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "listening on {} ({})",
            self.address,
            if self.keyed { "keyed" } else { "no key" }
        )?;
        match (self.session, self.peer) {
            (SessionState::Active, Some(p)) => write!(f, ", device {p}")?,
            (SessionState::Lost, Some(p)) => write!(f, ", device {p} lost")?,
            _ => write!(f, ", no device")?,
        }
        write!(f, "; {}", self.stats)?;
        if let Some(e) = self.last_error {
            write!(f, "; last: {e}")?;
        }
        Ok(())
    }
}

/// The sim's end of the bridge.
#[derive(Debug)]
pub struct HapticBridge {
    socket: UdpSocket,
    address: SocketAddr,
    config: BridgeConfig,
    peer: Option<SocketAddr>,
    session: SessionState,
    /// When the pinned device's last datagram was accepted.
    last_rx: Option<Instant>,
    pub stats: BridgeStats,
    pub last_error: Option<PacketError>,
    warning: Option<String>,
    last: Option<DevicePacket>,
    /// The packet before `last`, for twist from successive poses.
    previous: Option<DevicePacket>,
    /// The pinned device sent the e-stop bit during the last poll.
    e_stop: bool,
    events: Vec<BridgeEvent>,
}

impl HapticBridge {
    /// Binds `address` without a key: loopback only (use [`DEFAULT_ADDRESS`]).
    pub fn bind(address: &str) -> Result<Self, TeleopError> {
        Self::bind_with(address, BridgeConfig::default())
    }

    /// Binds `address`. Anything but loopback needs `config.key`, and warns.
    pub fn bind_with(address: &str, config: BridgeConfig) -> Result<Self, TeleopError> {
        let err = |m: String| TeleopError::Bridge {
            address: address.into(),
            message: m,
        };
        let socket = UdpSocket::bind(address).map_err(|e| err(format!("cannot bind: {e}")))?;
        let local = socket.local_addr().map_err(|e| err(e.to_string()))?;
        let warning = if local.ip().is_loopback() {
            None
        } else if config.key.is_none() {
            return Err(err(format!(
                "refusing to listen on {local}, which is not loopback, without a shared key: anyone who can \
                 reach it could pin the session and drive the probe. Set {KEY_ENV} (or `[bridge] key_file` in \
                 assets/devices/haptic.toml), or bind 127.0.0.1"
            )));
        } else {
            let w = format!(
                "the haptic bridge listens on {local}, reachable from other machines: every datagram must carry \
                 a valid HMAC-SHA256 tag made with the shared key"
            );
            eprintln!("warning: {w}");
            Some(w)
        };
        socket
            .set_nonblocking(true)
            .map_err(|e| err(e.to_string()))?;
        let release_after = config.release_after.max(config.lost_after);
        Ok(Self {
            socket,
            address: local,
            config: BridgeConfig {
                release_after,
                ..config
            },
            peer: None,
            session: SessionState::Waiting,
            last_rx: None,
            stats: BridgeStats::default(),
            last_error: None,
            warning,
            last: None,
            previous: None,
            e_stop: false,
            events: Vec::new(),
        })
    }

    pub fn local_address(&self) -> SocketAddr {
        self.address
    }

    /// The pinned device's address.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    pub fn session(&self) -> SessionState {
        self.session
    }

    /// A device is pinned and sending.
    pub fn is_active(&self) -> bool {
        self.session == SessionState::Active
    }

    pub fn is_keyed(&self) -> bool {
        self.config.key.is_some()
    }

    /// The loss and release timeouts (the release is at least the loss).
    pub fn set_timeouts(&mut self, lost_after: Duration, release_after: Duration) {
        self.config.lost_after = lost_after;
        self.config.release_after = release_after.max(lost_after);
    }

    /// The counters, the session and the last error.
    pub fn status(&self) -> BridgeStatus {
        BridgeStatus {
            address: self.address,
            keyed: self.is_keyed(),
            peer: self.peer,
            session: self.session,
            stats: self.stats,
            last_error: self.last_error,
            warning: self.warning.clone(),
        }
    }

    /// The session's changes since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<BridgeEvent> {
        std::mem::take(&mut self.events)
    }

    fn event(&mut self, e: BridgeEvent) {
        if self.events.len() >= MAX_EVENTS {
            self.events.remove(0);
        }
        self.events.push(e);
    }

    fn drop_with(&mut self, e: PacketError) {
        self.stats.count(e);
        self.last_error = Some(e);
    }

    fn silent_for(&self, now: Instant) -> Duration {
        self.last_rx
            .map_or(Duration::MAX, |t| now.saturating_duration_since(t))
    }

    fn release(&mut self) {
        self.peer = None;
        self.session = SessionState::Waiting;
        self.last = None;
        self.previous = None;
    }

    /// Reads every datagram waiting (up to [`MAX_DATAGRAMS_PER_POLL`]); returns the newest accepted
    /// packet, if a new one came. Then a silent device is lost, or released.
    pub fn poll(&mut self) -> Option<DevicePacket> {
        self.poll_at(Instant::now())
    }

    /// [`HapticBridge::poll`] with the time given (tests step it past the timeouts).
    pub fn poll_at(&mut self, now: Instant) -> Option<DevicePacket> {
        self.e_stop = false;
        let mut buf = [0u8; 512];
        let mut newest = None;
        for _ in 0..MAX_DATAGRAMS_PER_POLL {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let bytes = buf.get(..n).unwrap_or(&[]);
                    if let Some(p) = self.receive(bytes, from, now) {
                        newest = Some(p);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                // Other errors (an ICMP "unreachable" from a departed device on some systems) say
                // nothing about the next datagram: go on, within the bound.
                Err(_) => {}
            }
        }
        self.expire(now);
        newest
    }

    /// One datagram from `from`: the session rules of the module docs.
    fn receive(&mut self, b: &[u8], from: SocketAddr, now: Instant) -> Option<DevicePacket> {
        if let Some(pinned) = self.peer
            && pinned != from
        {
            if self.silent_for(now) < self.config.release_after {
                self.drop_with(PacketError::WrongPeer { from, pinned });
                return None;
            }
            self.event(BridgeEvent::Released { peer: pinned });
            self.release();
        }
        let header = match read_header(b, self.config.key.as_ref()) {
            Ok(h) => h,
            Err(e) => {
                self.drop_with(e);
                return None;
            }
        };
        // The header is the pinned device's (or, with none pinned, the would-be device's), and
        // authentic when keyed: its e-stop counts whatever becomes of the rest.
        if header.buttons & E_STOP_BIT != 0 {
            self.e_stop = true;
            self.stats.e_stops += 1;
        }
        let p = match read_motion(b, &header) {
            Ok(m) => DevicePacket::from_header(&header, m),
            Err(e) => {
                self.drop_with(e);
                return None;
            }
        };
        if self.peer.is_none() {
            self.peer = Some(from);
            self.stats.sessions += 1;
            self.event(BridgeEvent::Pinned { peer: from });
            self.last = None;
            self.previous = None;
        } else if p.session == SessionFlag::Hello || self.session == SessionState::Lost {
            self.stats.restarts += 1;
            self.event(BridgeEvent::Restarted {
                peer: from,
                sequence: p.sequence,
            });
            self.last = None;
            self.previous = None;
        }
        if let Some(l) = self.last
            && p.sequence <= l.sequence
        {
            self.drop_with(PacketError::Stale {
                got: p.sequence,
                last: l.sequence,
            });
            return None;
        }
        self.stats.accepted += 1;
        self.last_rx = Some(now);
        if p.session == SessionFlag::Bye {
            self.event(BridgeEvent::Closed { peer: from });
            self.release();
            return Some(p);
        }
        self.previous = self.last;
        self.last = Some(p);
        self.session = SessionState::Active;
        Some(p)
    }

    /// A silent device is lost (its input dropped), then released.
    fn expire(&mut self, now: Instant) {
        let Some(peer) = self.peer else { return };
        let silent = self.silent_for(now);
        if self.session == SessionState::Active && silent >= self.config.lost_after {
            self.session = SessionState::Lost;
            self.last = None;
            self.previous = None;
            self.stats.lost += 1;
            self.event(BridgeEvent::Lost {
                peer,
                silent_s: silent.as_secs_f64(),
            });
        }
        if self.session == SessionState::Lost && silent >= self.config.release_after {
            self.event(BridgeEvent::Released { peer });
            self.release();
        }
    }

    /// The device's motion as axes `vx vy vz wx wy wz` (m/s, rad/s: a pose device's by differencing its
    /// last two poses) and its buttons by name; nothing unless the session is active, but the e-stop
    /// whenever the pinned device sent it during the last poll.
    pub fn state(&self) -> DeviceState {
        let mut s = DeviceState::default();
        if self.e_stop {
            s.buttons.insert("e_stop".into());
        }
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
        if let Some((l, a)) = twist
            && l.iter().chain(a.iter()).all(|v| v.is_finite())
        {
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

    /// Sends the contact wrench to the pinned device while its session is active (tagged when keyed).
    pub fn send_feedback(&self, wrench_probe: &Wrench, in_contact: bool, sim_time_ns: u64) {
        let (Some(peer), Some(last), SessionState::Active) = (self.peer, self.last, self.session)
        else {
            return;
        };
        let p = FeedbackPacket {
            in_contact,
            sequence: last.sequence,
            sim_time_ns,
            wrench_probe: *wrench_probe,
        };
        // A lost datagram is the next one's to make up: UDP feedback is best effort by design.
        let _ = self
            .socket
            .send_to(&p.encode_keyed(self.config.key.as_ref()), peer);
    }
}

/// The reference client: what a haptic device's driver does (the tests use it; so can a driver's
/// author, as a model). Its first datagram, and the first after [`HapticClient::restart`] or
/// [`HapticClient::close`], says hello; with a key every datagram is tagged and feedback is checked.
#[derive(Debug)]
pub struct HapticClient {
    socket: UdpSocket,
    sequence: u32,
    key: Option<HapticKey>,
    hello: bool,
}

impl HapticClient {
    /// Connects to the bridge at `server`, without a key.
    pub fn connect(server: SocketAddr) -> std::io::Result<Self> {
        Self::connect_with(server, None)
    }

    /// Connects to the bridge at `server`, tagging with `key` when given.
    pub fn connect_with(server: SocketAddr, key: Option<HapticKey>) -> std::io::Result<Self> {
        let ip = match (server.ip(), server.ip().is_loopback()) {
            (IpAddr::V4(_), true) => IpAddr::V4(Ipv4Addr::LOCALHOST),
            (IpAddr::V4(_), false) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            (IpAddr::V6(_), true) => IpAddr::V6(Ipv6Addr::LOCALHOST),
            (IpAddr::V6(_), false) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
        };
        let socket = UdpSocket::bind(SocketAddr::new(ip, 0))?;
        socket.connect(server)?;
        Ok(Self {
            socket,
            sequence: 0,
            key,
            hello: true,
        })
    }

    /// The client's own address (what the bridge pins).
    pub fn local_address(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The sequence number of the last datagram sent.
    pub fn sequence(&self) -> u32 {
        self.sequence
    }

    fn next(&mut self, session: SessionFlag) -> (u32, SessionFlag) {
        let mut session = if self.hello && session == SessionFlag::Data {
            SessionFlag::Hello
        } else {
            session
        };
        self.sequence = match self.sequence.checked_add(1) {
            Some(s) => s,
            // Wrapped: start again at 1 with a hello.
            None => {
                if session == SessionFlag::Data {
                    session = SessionFlag::Hello;
                }
                1
            }
        };
        self.hello = false;
        (self.sequence, session)
    }

    /// Sends one motion with the buttons held.
    pub fn send(&mut self, motion: Motion, buttons: u32, time_ns: u64) -> std::io::Result<()> {
        let (sequence, session) = self.next(SessionFlag::Data);
        self.send_packet(&DevicePacket {
            session,
            sequence,
            buttons,
            time_ns,
            motion,
        })
    }

    /// What a driver does after it restarts: the count starts again at 1, with a hello.
    pub fn restart(&mut self) {
        self.sequence = 0;
        self.hello = true;
    }

    /// Ends the session (a bye): the sim drops this device's input at once and unpins it. The next
    /// [`HapticClient::send`] says hello again.
    pub fn close(&mut self, time_ns: u64) -> std::io::Result<()> {
        let (sequence, _) = self.next(SessionFlag::Bye);
        self.hello = true;
        self.send_packet(&DevicePacket {
            session: SessionFlag::Bye,
            sequence,
            buttons: 0,
            time_ns,
            motion: Motion::Twist {
                linear_m_per_s: Vector3::zeros(),
                angular_rad_per_s: Vector3::zeros(),
            },
        })
    }

    /// Sends `packet` as it is (tagged with the client's key), leaving the client's count alone.
    pub fn send_packet(&self, packet: &DevicePacket) -> std::io::Result<()> {
        self.socket
            .send(&packet.encode_keyed(self.key.as_ref()))
            .map(|_| ())
    }

    /// Sends arbitrary bytes (for testing the bridge's checks).
    pub fn send_raw(&self, bytes: &[u8]) -> std::io::Result<()> {
        self.socket.send(bytes).map(|_| ())
    }

    /// Waits up to `timeout` for the sim's feedback; feedback that does not check (or a tag that does
    /// not match the client's key) reads as none.
    pub fn receive(&self, timeout: std::time::Duration) -> std::io::Result<Option<FeedbackPacket>> {
        self.socket.set_read_timeout(Some(timeout))?;
        let mut buf = [0u8; 256];
        match self.socket.recv(&mut buf) {
            Ok(n) => Ok(FeedbackPacket::decode_keyed(
                buf.get(..n).unwrap_or(&[]),
                self.key.as_ref(),
            )),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn twist() -> Motion {
        Motion::Twist {
            linear_m_per_s: Vector3::new(0.01, 0.0, 0.0),
            angular_rad_per_s: Vector3::zeros(),
        }
    }

    #[test]
    fn tagged_datagrams_round_trip_and_any_flipped_byte_fails() {
        let key = HapticKey::from_text("  a shared secret for tests \n").unwrap();
        let p = DevicePacket {
            session: SessionFlag::Hello,
            ..DevicePacket::new(7, E_STOP_BIT, 9, twist())
        };
        let b = p.encode_keyed(Some(&key));
        assert_eq!(b.len(), TWIST_BYTES + TAG_BYTES);
        assert_eq!(DevicePacket::decode_keyed(&b, Some(&key)), Ok(p));
        for i in 0..b.len() {
            let mut c = b.clone();
            c[i] ^= 0x40;
            assert!(
                DevicePacket::decode_keyed(&c, Some(&key)).is_err(),
                "byte {i}"
            );
        }
        let other = HapticKey::from_text("another secret of enough bytes").unwrap();
        assert_eq!(
            DevicePacket::decode_keyed(&b, Some(&other)),
            Err(PacketError::Tag(TagProblem::Mismatch))
        );
        assert_eq!(
            DevicePacket::decode(&b),
            Err(PacketError::Tag(TagProblem::Unexpected))
        );
        assert_eq!(
            DevicePacket::decode_keyed(&p.encode(), Some(&key)),
            Err(PacketError::Tag(TagProblem::Missing))
        );
        // Feedback too.
        let f = FeedbackPacket {
            in_contact: true,
            sequence: 3,
            sim_time_ns: 4,
            wrench_probe: Wrench::default(),
        };
        let fb = f.encode_keyed(Some(&key));
        assert_eq!(FeedbackPacket::decode_keyed(&fb, Some(&key)), Some(f));
        assert_eq!(FeedbackPacket::decode_keyed(&fb, Some(&other)), None);
        assert_eq!(FeedbackPacket::decode(&fb), None);
        assert_eq!(FeedbackPacket::decode(&f.encode()), Some(f));
        // Keys: too short is refused, and Debug never shows it.
        assert!(HapticKey::from_text("short").is_err());
        assert!(!format!("{key:?}").contains("secret"));
    }

    #[test]
    fn flags_and_sizes_are_checked_without_panicking() {
        let b = DevicePacket::new(1, 0, 0, twist()).encode();
        let mut both = b.clone();
        both[7] = FLAG_HELLO | FLAG_BYE;
        assert_eq!(DevicePacket::decode(&both), Err(PacketError::Flags(5)));
        let mut unknown = b.clone();
        unknown[7] = 0x80;
        assert_eq!(
            DevicePacket::decode(&unknown),
            Err(PacketError::Flags(0x80))
        );
        // Tagged flag on an untagged length: the size is wrong.
        let mut short = b.clone();
        short[7] = FLAG_TAGGED;
        assert_eq!(
            DevicePacket::decode(&short),
            Err(PacketError::Size(TWIST_BYTES))
        );
        for n in 0..200 {
            let _ = DevicePacket::decode(&vec![0xff; n]);
            let _ = FeedbackPacket::decode(&vec![0xff; n]);
        }
        let mut v1 = b.clone();
        v1[4] = 1;
        assert_eq!(DevicePacket::decode(&v1), Err(PacketError::Version(1)));
    }

    #[test]
    fn a_bridge_off_loopback_needs_a_key() {
        let e = HapticBridge::bind("0.0.0.0:0").unwrap_err().to_string();
        assert!(
            e.contains("refusing") && e.contains(KEY_ENV) && e.contains("0.0.0.0"),
            "{e}"
        );
        let keyed = HapticBridge::bind_with(
            "0.0.0.0:0",
            BridgeConfig {
                key: Some(HapticKey::from_text("a shared secret for tests").unwrap()),
                ..BridgeConfig::default()
            },
        )
        .unwrap();
        let status = keyed.status();
        assert!(status.keyed && status.warning.is_some_and(|w| w.contains("reachable")));
    }
}
