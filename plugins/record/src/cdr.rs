//! The ROS 2 messages this recorder writes, in CDR (little endian, with the encapsulation header ROS 2
//! puts first): `geometry_msgs/msg/WrenchStamped`, `sensor_msgs/msg/JointState`, and the images as
//! `sensor_msgs/msg/CompressedImage` (PNG) and `sensor_msgs/msg/Image` (depth). Alignment is counted
//! from the end of the 4-byte header, as the XCDR1 rules say. Byte sequences go in as they are (no
//! base64, unlike JSON).

/// Appends CDR primitives with their natural alignment.
#[derive(Debug)]
struct CdrWriter {
    buf: Vec<u8>,
}

/// Little-endian plain CDR.
const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl CdrWriter {
    fn new() -> Self {
        Self {
            buf: ENCAPSULATION_LE.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - ENCAPSULATION_LE.len()).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// `uint8[]`: the length, then the bytes.
    fn bytes(&mut self, v: &[u8]) {
        self.u32(v.len() as u32);
        self.buf.extend_from_slice(v);
    }

    /// Length including the terminating NUL, the bytes, the NUL.
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn f64_seq(&mut self, v: &[f64]) {
        self.u32(v.len() as u32);
        for x in v {
            self.f64(*x);
        }
    }

    /// `builtin_interfaces/Time` then the frame id.
    fn header(&mut self, stamp_ns: u64, frame_id: &str) {
        let (sec, nanosec) = split_ns(stamp_ns);
        self.i32(sec as i32);
        self.u32(nanosec);
        self.string(frame_id);
    }
}

/// Seconds and nanoseconds of a time in nanoseconds.
pub fn split_ns(t_ns: u64) -> (u32, u32) {
    ((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

/// `geometry_msgs/msg/WrenchStamped`.
pub fn wrench_stamped(
    stamp_ns: u64,
    frame_id: &str,
    force_n: &[f64; 3],
    torque_nm: &[f64; 3],
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp_ns, frame_id);
    for v in force_n.iter().chain(torque_nm) {
        w.f64(*v);
    }
    w.buf
}

/// `sensor_msgs/msg/JointState`.
pub fn joint_state(
    stamp_ns: u64,
    names: &[&str],
    position: &[f64],
    velocity: &[f64],
    effort: &[f64],
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp_ns, "");
    w.u32(names.len() as u32);
    for n in names {
        w.string(n);
    }
    w.f64_seq(position);
    w.f64_seq(velocity);
    w.f64_seq(effort);
    w.buf
}

/// `sensor_msgs/msg/CompressedImage`: `format` (`png`) and the encoded bytes.
pub fn compressed_image(stamp_ns: u64, frame_id: &str, format: &str, data: &[u8]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp_ns, frame_id);
    w.string(format);
    w.bytes(data);
    w.buf
}

/// `sensor_msgs/msg/Image` (little endian rows of `step` bytes).
pub fn raw_image(
    stamp_ns: u64,
    frame_id: &str,
    [width, height]: [u32; 2],
    encoding: &str,
    step: u32,
    data: &[u8],
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp_ns, frame_id);
    w.u32(height);
    w.u32(width);
    w.string(encoding);
    w.u8(0);
    w.u32(step);
    w.bytes(data);
    w.buf
}

/// Reads back what [`CdrWriter`] wrote (for the recorder's own reader).
#[derive(Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(buf: &'a [u8]) -> Option<Self> {
        (buf.len() >= 4 && buf[..4] == ENCAPSULATION_LE).then_some(Self { buf, pos: 4 })
    }

    fn align(&mut self, n: usize) {
        while !(self.pos - 4).is_multiple_of(n) {
            self.pos += 1;
        }
    }

    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.buf.get(self.pos..self.pos + n)?;
        self.pos += n;
        Some(s)
    }

    pub fn u32(&mut self) -> Option<u32> {
        self.align(4);
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }

    pub fn f64(&mut self) -> Option<f64> {
        self.align(8);
        Some(f64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }

    pub fn string(&mut self) -> Option<String> {
        let n = self.u32()? as usize;
        let bytes = self.take(n)?;
        let text = bytes.strip_suffix(&[0])?;
        String::from_utf8(text.to_vec()).ok()
    }

    pub fn u8(&mut self) -> Option<u8> {
        Some(self.take(1)?[0])
    }

    /// A `uint8[]`, borrowed.
    pub fn bytes(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }

    pub fn f64_seq(&mut self) -> Option<Vec<f64>> {
        let n = self.u32()? as usize;
        if n > self.buf.len() / 8 {
            return None;
        }
        (0..n).map(|_| self.f64()).collect()
    }

    /// Stamp (ns) and frame id.
    pub fn header(&mut self) -> Option<(u64, String)> {
        let sec = self.u32()?;
        let nanosec = self.u32()?;
        let frame = self.string()?;
        Some((u64::from(sec) * 1_000_000_000 + u64::from(nanosec), frame))
    }
}

/// `std_msgs/Header` and what it uses, as a `ros2msg` dependency block.
macro_rules! header_definitions {
    () => {
        "================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"
    };
}

/// The ROS 2 message definitions, as the `ros2msg` schema encoding wants them (dependencies after
/// `MSG:` separators).
pub const WRENCH_STAMPED_SCHEMA: &str = concat!(
    "std_msgs/Header header
geometry_msgs/Wrench wrench
",
    header_definitions!(),
    "================================================================================
MSG: geometry_msgs/Wrench
geometry_msgs/Vector3 force
geometry_msgs/Vector3 torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"
);

pub const JOINT_STATE_SCHEMA: &str = concat!(
    "std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
",
    header_definitions!()
);

/// `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE_SCHEMA: &str = concat!(
    "std_msgs/Header header
string format
uint8[] data
",
    header_definitions!()
);

/// `sensor_msgs/msg/Image`.
pub const IMAGE_SCHEMA: &str = concat!(
    "std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
",
    header_definitions!()
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrench_reads_back_with_its_alignment() {
        let b = wrench_stamped(1_500_000_000, "probe", &[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]);
        // header 4 + sec 4 + nsec 4 + len 4 + "probe\0" 6 = 22 -> pad to 8 from the header's end.
        assert_eq!(b.len(), 4 + 24 + 48);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.header(), Some((1_500_000_000, "probe".into())));
        let v: Vec<f64> = (0..6).map(|_| r.f64().unwrap()).collect();
        assert_eq!(v, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn images_read_back() {
        let b = raw_image(3, "cam", [2, 1], "32FC1", 8, &[1, 2, 3, 4, 5, 6, 7, 8]);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.header(), Some((3, "cam".into())));
        assert_eq!((r.u32(), r.u32()), (Some(1), Some(2)));
        assert_eq!(r.string().as_deref(), Some("32FC1"));
        assert_eq!((r.u8(), r.u32()), (Some(0), Some(8)));
        assert_eq!(r.bytes(), Some(&[1, 2, 3, 4, 5, 6, 7, 8][..]));
        let b = compressed_image(3, "probe", "png", &[9; 5]);
        let mut r = CdrReader::new(&b).unwrap();
        r.header().unwrap();
        assert_eq!(r.string().as_deref(), Some("png"));
        assert_eq!(r.bytes(), Some(&[9; 5][..]));
        // A length past the end reads as none.
        let mut r = CdrReader::new(&b[..b.len() - 1]).unwrap();
        r.header().unwrap();
        r.string().unwrap();
        assert!(r.bytes().is_none());
    }

    #[test]
    fn truncated_cdr_reads_as_none() {
        let b = joint_state(7, &["a", "b"], &[1.0, 2.0], &[0.0; 2], &[0.5; 2]);
        let mut r = CdrReader::new(&b[..b.len() - 3]).unwrap();
        r.header().unwrap();
        assert_eq!(r.u32(), Some(2));
        r.string().unwrap();
        r.string().unwrap();
        r.f64_seq().unwrap();
        r.f64_seq().unwrap();
        assert!(r.f64_seq().is_none());
    }
}
