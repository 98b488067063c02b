//! What an episode holds, as typed samples, and their encoding to and from the topics' wire formats.

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
pub use sono_control::target::{Action, DriveMode, OperatorInput};
pub use sono_decide::ContactGuess;
use sono_sim::ft_sensor::Wrench;

use crate::cdr::{CdrReader, compressed_image, joint_state, raw_image, split_ns, wrench_stamped};
use crate::png_codec::PngEffort;
use crate::schema::{self, TopicSpec};

/// Simulation time in nanoseconds (the MCAP log time).
pub type TimeNs = u64;

/// Seconds of simulated time to nanoseconds, rounded (negative times clamp to 0).
pub fn ns_from_s(t_s: f64) -> TimeNs {
    (t_s.max(0.0) * 1e9).round() as u64
}

pub fn s_from_ns(t_ns: TimeNs) -> f64 {
    t_ns as f64 * 1e-9
}

/// An image of an episode: recorded as PNG in a `sensor_msgs/msg/CompressedImage` (8-bit grey and
/// colour) or raw in a `sensor_msgs/msg/Image` (depth).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Pixels,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Pixels {
    Mono8(Vec<u8>),
    Rgb8(Vec<u8>),
    /// Depth in metres; NaN where invalid. Recorded as `16UC1` whole millimetres (ROS's depth
    /// convention, 0 for invalid; see [`depth_mm`]), so it reads back rounded to the millimetre.
    Depth32F(Vec<f32>),
}

impl Pixels {
    fn encoding(&self) -> &'static str {
        match self {
            Pixels::Mono8(_) => "mono8",
            Pixels::Rgb8(_) => "rgb8",
            Pixels::Depth32F(_) => "16UC1",
        }
    }

    fn bytes_per_pixel(&self) -> u32 {
        match self {
            Pixels::Mono8(_) => 1,
            Pixels::Rgb8(_) => 3,
            Pixels::Depth32F(_) => 2,
        }
    }

    fn bytes(&self) -> Vec<u8> {
        match self {
            Pixels::Mono8(v) | Pixels::Rgb8(v) => v.clone(),
            Pixels::Depth32F(v) => v.iter().flat_map(|d| depth_mm(*d).to_le_bytes()).collect(),
        }
    }
}

/// A depth (m) as the recorder stores it: whole millimetres, 0 for invalid (NaN, not positive, or
/// under half a millimetre), at most 65.535 m. The camera's noise at its near limit is 0.2 mm, its
/// range 0.07-0.5 m: the rounding (0.5 mm at most) is of the noise's size, and the frame shrinks
/// from four bytes a pixel to two, which zstd compresses well (depth is smooth).
pub fn depth_mm(depth_m: f32) -> u16 {
    if depth_m.is_finite() && depth_m > 0.0 {
        (f64::from(depth_m) * 1e3).round().min(f64::from(u16::MAX)) as u16
    } else {
        0
    }
}

/// What [`depth_mm`] stored, back in metres (NaN for 0).
pub fn depth_m_from_mm(mm: u16) -> f32 {
    if mm == 0 {
        f32::NAN
    } else {
        (f64::from(mm) * 1e-3) as f32
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerMode {
    /// `force_impedance` or `force_position`.
    pub controller: String,
    pub mode: DriveMode,
    pub force_target_n: f64,
}

/// Severity of a log line (Foxglove's `LogLevel`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogLevel {
    Info = 2,
    Warning = 3,
    Error = 4,
}

impl LogLevel {
    fn from_code(c: u64) -> Option<Self> {
        match c {
            2 => Some(LogLevel::Info),
            3 => Some(LogLevel::Warning),
            4 => Some(LogLevel::Error),
            _ => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct LogLine {
    pub level: LogLevel,
    /// Who logged it (`safety`, `operator`).
    pub name: String,
    pub message: String,
}

/// One named transform of the kinematic tree.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameTransform {
    pub parent: String,
    pub child: String,
    pub parent_from_child: Isometry3<f64>,
}

/// Joint positions, velocities and torques of the arm.
#[derive(Clone, Debug, PartialEq)]
pub struct JointState {
    pub names: Vec<String>,
    pub position_rad: Vec<f64>,
    pub velocity_rad_per_s: Vec<f64>,
    pub effort_nm: Vec<f64>,
}

/// One message of an episode.
#[derive(Clone, Debug, PartialEq)]
pub enum Sample {
    Ultrasound(Image),
    /// Ground truth of the ultrasound frame with the same time (JSON of `FrameTruth`).
    UltrasoundTruth(Value),
    WristColour(Image),
    WristDepth(Image),
    /// The simulation's probe pose (world frame): what replay compares with.
    ProbePose(Isometry3<f64>),
    /// The probe pose from the arm's own kinematics (world frame): what a policy is given.
    ProbePoseKinematic(Isometry3<f64>),
    Transforms(Vec<FrameTransform>),
    /// Compensated contact wrench, probe frame (patient on probe, about the face centre).
    Wrench(Wrench),
    /// The raw F/T reading, sensor frame (about the sensor origin; payload, bias and noise included).
    FtRaw(Wrench),
    /// The contact point and normal estimated from the wrench (probe frame); `None`: no estimate.
    Contact(Option<ContactGuess>),
    /// Breathing detection: inspiration under the probe; `None`: detection does not run (or has not
    /// decided yet).
    Breathing(Option<bool>),
    Joints(JointState),
    Action(Action),
    Operator(OperatorInput),
    Mode(ControllerMode),
    Safety(LogLine),
    Mark(LogLine),
}

impl Sample {
    pub fn topic(&self) -> &'static TopicSpec {
        match self {
            Sample::Ultrasound(_) => &schema::ULTRASOUND,
            Sample::UltrasoundTruth(_) => &schema::ULTRASOUND_TRUTH,
            Sample::WristColour(_) => &schema::WRIST_COLOUR,
            Sample::WristDepth(_) => &schema::WRIST_DEPTH,
            Sample::ProbePose(_) => &schema::PROBE_POSE,
            Sample::ProbePoseKinematic(_) => &schema::PROBE_POSE_KINEMATIC,
            Sample::Transforms(_) => &schema::TF,
            Sample::Wrench(_) => &schema::WRENCH,
            Sample::FtRaw(_) => &schema::FT_RAW,
            Sample::Contact(_) => &schema::CONTACT,
            Sample::Breathing(_) => &schema::BREATHING,
            Sample::Joints(_) => &schema::JOINTS,
            Sample::Action(_) => &schema::ACTION,
            Sample::Operator(_) => &schema::OPERATOR,
            Sample::Mode(_) => &schema::MODE,
            Sample::Safety(_) => &schema::SAFETY,
            Sample::Mark(_) => &schema::MARKS,
        }
    }

    /// The wire bytes of this sample at time `t_ns`, its PNGs encoded with `effort`.
    pub fn encode(&self, t_ns: TimeNs, effort: PngEffort) -> Vec<u8> {
        let stamp = time_json(t_ns);
        let value = match self {
            Sample::Ultrasound(im) => return image_cdr(t_ns, "probe", im, effort),
            Sample::WristColour(im) | Sample::WristDepth(im) => {
                return image_cdr(t_ns, "wrist_camera", im, effort);
            }
            Sample::UltrasoundTruth(truth) => json!({ "timestamp": stamp, "truth": truth }),
            Sample::ProbePose(p) | Sample::ProbePoseKinematic(p) => json!({
                "timestamp": stamp,
                "frame_id": "world",
                "pose": { "position": vec3_json(&p.translation.vector), "orientation": quat_json(&p.rotation) },
            }),
            Sample::Transforms(ts) => json!({
                "transforms": ts.iter().map(|t| json!({
                    "timestamp": stamp,
                    "parent_frame_id": t.parent,
                    "child_frame_id": t.child,
                    "translation": vec3_json(&t.parent_from_child.translation.vector),
                    "rotation": quat_json(&t.parent_from_child.rotation),
                })).collect::<Vec<_>>(),
            }),
            Sample::Wrench(w) => {
                return wrench_stamped(t_ns, "probe", &w.force_n.into(), &w.torque_nm.into());
            }
            Sample::FtRaw(w) => {
                return wrench_stamped(t_ns, "ft_sensor", &w.force_n.into(), &w.torque_nm.into());
            }
            Sample::Contact(c) => json!({
                "timestamp": stamp,
                "contact": c.map(|c| json!({
                    "point_m": vec3_json(&c.point_probe.coords),
                    "normal": vec3_json(&c.normal_probe),
                })),
            }),
            Sample::Breathing(b) => json!({ "timestamp": stamp, "inspiration": b }),
            Sample::Joints(j) => {
                let names: Vec<&str> = j.names.iter().map(String::as_str).collect();
                return joint_state(
                    t_ns,
                    &names,
                    &j.position_rad,
                    &j.velocity_rad_per_s,
                    &j.effort_nm,
                );
            }
            Sample::Action(a) => json!({
                "timestamp": stamp,
                "translation_m": vec3_json(&a.probe_delta.translation.vector),
                "rotation": quat_json(&a.probe_delta.rotation),
                "force_n": vec3_json(&a.desired_wrench_probe.force_n),
                "torque_nm": vec3_json(&a.desired_wrench_probe.torque_nm),
            }),
            Sample::Operator(o) => json!({
                "timestamp": stamp,
                "hand_force_world_n": vec3_json(&o.hand_wrench_world.force_n),
                "hand_torque_world_nm": vec3_json(&o.hand_wrench_world.torque_nm),
                "twist_linear_probe_m_per_s": vec3_json(&o.twist_linear_probe_m_per_s),
                "twist_angular_probe_rad_per_s": vec3_json(&o.twist_angular_probe_rad_per_s),
                "force_target_n": o.force_target_n,
                "clutch": o.clutch,
            }),
            Sample::Mode(m) => json!({
                "timestamp": stamp,
                "controller": m.controller,
                "mode": m.mode,
                "force_target_n": m.force_target_n,
            }),
            Sample::Safety(l) | Sample::Mark(l) => json!({
                "timestamp": stamp,
                "level": l.level as u8,
                "message": l.message,
                "name": l.name,
                "file": "",
                "line": 0,
            }),
        };
        serde_json::to_vec(&value).unwrap_or_default()
    }

    /// Decodes a message of `topic`; `None` for an unknown topic or a malformed payload.
    pub fn decode(topic: &str, data: &[u8]) -> Option<Sample> {
        if topic == schema::WRENCH.topic {
            return wrench_from_cdr(data).map(Sample::Wrench);
        }
        if topic == schema::FT_RAW.topic {
            return wrench_from_cdr(data).map(Sample::FtRaw);
        }
        let image_topic = [
            schema::ULTRASOUND,
            schema::WRIST_COLOUR,
            schema::WRIST_DEPTH,
        ]
        .iter()
        .position(|t| t.topic == topic);
        if let Some(k) = image_topic
            && data.first() != Some(&b'{')
        {
            let im = image_from_cdr(data)?;
            return Some(match k {
                0 => Sample::Ultrasound(im),
                1 => Sample::WristColour(im),
                _ => Sample::WristDepth(im),
            });
        }
        if topic == schema::JOINTS.topic {
            let mut r = CdrReader::new(data)?;
            r.header()?;
            let n = r.u32()? as usize;
            let names = (0..n.min(64))
                .map(|_| r.string())
                .collect::<Option<Vec<_>>>()?;
            return Some(Sample::Joints(JointState {
                names,
                position_rad: r.f64_seq()?,
                velocity_rad_per_s: r.f64_seq()?,
                effort_nm: r.f64_seq()?,
            }));
        }
        let v: Value = serde_json::from_slice(data).ok()?;
        let s = match topic {
            t if t == schema::ULTRASOUND.topic => Sample::Ultrasound(image_from_json(&v)?),
            t if t == schema::WRIST_COLOUR.topic => Sample::WristColour(image_from_json(&v)?),
            t if t == schema::WRIST_DEPTH.topic => Sample::WristDepth(image_from_json(&v)?),
            t if t == schema::ULTRASOUND_TRUTH.topic => Sample::UltrasoundTruth(v["truth"].clone()),
            t if t == schema::PROBE_POSE.topic => Sample::ProbePose(pose_from_json(&v)?),
            t if t == schema::PROBE_POSE_KINEMATIC.topic => {
                Sample::ProbePoseKinematic(pose_from_json(&v)?)
            }
            t if t == schema::CONTACT.topic => Sample::Contact(match &v["contact"] {
                Value::Null => None,
                c => Some(ContactGuess {
                    point_probe: Point3::from(vec3(&c["point_m"])?),
                    normal_probe: vec3(&c["normal"])?,
                }),
            }),
            t if t == schema::BREATHING.topic => Sample::Breathing(match &v["inspiration"] {
                Value::Null => None,
                b => Some(b.as_bool()?),
            }),
            t if t == schema::TF.topic => Sample::Transforms(
                v["transforms"]
                    .as_array()?
                    .iter()
                    .map(|t| {
                        Some(FrameTransform {
                            parent: t["parent_frame_id"].as_str()?.to_string(),
                            child: t["child_frame_id"].as_str()?.to_string(),
                            parent_from_child: Isometry3::from_parts(
                                Translation3::from(vec3(&t["translation"])?),
                                quat(&t["rotation"])?,
                            ),
                        })
                    })
                    .collect::<Option<_>>()?,
            ),
            t if t == schema::ACTION.topic => Sample::Action(Action {
                probe_delta: Isometry3::from_parts(
                    Translation3::from(vec3(&v["translation_m"])?),
                    quat(&v["rotation"])?,
                ),
                desired_wrench_probe: Wrench {
                    force_n: vec3(&v["force_n"])?,
                    torque_nm: vec3(&v["torque_nm"])?,
                },
            }),
            t if t == schema::OPERATOR.topic => Sample::Operator(OperatorInput {
                hand_wrench_world: Wrench {
                    force_n: vec3(&v["hand_force_world_n"])?,
                    torque_nm: vec3(&v["hand_torque_world_nm"])?,
                },
                twist_linear_probe_m_per_s: vec3(&v["twist_linear_probe_m_per_s"])?,
                twist_angular_probe_rad_per_s: vec3(&v["twist_angular_probe_rad_per_s"])?,
                force_target_n: v["force_target_n"].as_f64()?,
                clutch: v["clutch"].as_bool()?,
            }),
            t if t == schema::MODE.topic => Sample::Mode(ControllerMode {
                controller: v["controller"].as_str()?.to_string(),
                mode: serde_json::from_value(v["mode"].clone()).ok()?,
                force_target_n: v["force_target_n"].as_f64()?,
            }),
            t if t == schema::SAFETY.topic => Sample::Safety(log_from_json(&v)?),
            t if t == schema::MARKS.topic => Sample::Mark(log_from_json(&v)?),
            _ => return None,
        };
        Some(s)
    }
}

/// A `WrenchStamped` as [`wrench_stamped`] wrote it.
fn wrench_from_cdr(data: &[u8]) -> Option<Wrench> {
    let mut r = CdrReader::new(data)?;
    r.header()?;
    let v: Vec<f64> = (0..6).map(|_| r.f64()).collect::<Option<_>>()?;
    Some(Wrench {
        force_n: Vector3::new(v[0], v[1], v[2]),
        torque_nm: Vector3::new(v[3], v[4], v[5]),
    })
}

/// A `PoseInFrame`'s pose.
fn pose_from_json(v: &Value) -> Option<Isometry3<f64>> {
    Some(Isometry3::from_parts(
        Translation3::from(vec3(&v["pose"]["position"])?),
        quat(&v["pose"]["orientation"])?,
    ))
}

fn time_json(t_ns: TimeNs) -> Value {
    let (sec, nsec) = split_ns(t_ns);
    json!({ "sec": sec, "nsec": nsec })
}

fn vec3_json(v: &Vector3<f64>) -> Value {
    json!({ "x": v.x, "y": v.y, "z": v.z })
}

fn quat_json(q: &UnitQuaternion<f64>) -> Value {
    json!({ "x": q.i, "y": q.j, "z": q.k, "w": q.w })
}

fn vec3(v: &Value) -> Option<Vector3<f64>> {
    Some(Vector3::new(
        v["x"].as_f64()?,
        v["y"].as_f64()?,
        v["z"].as_f64()?,
    ))
}

/// The quaternion as written (a unit quaternion stays bit-exact through JSON, so no renormalising).
fn quat(v: &Value) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(
        v["w"].as_f64()?,
        v["x"].as_f64()?,
        v["y"].as_f64()?,
        v["z"].as_f64()?,
    );
    let n = q.norm();
    ((n - 1.0).abs() < 1e-6).then(|| UnitQuaternion::new_unchecked(q))
}

/// An 8-bit image as a PNG `CompressedImage`, depth as a raw `Image`.
fn image_cdr(t_ns: TimeNs, frame_id: &str, im: &Image, effort: PngEffort) -> Vec<u8> {
    match crate::png_codec::encode(im, effort) {
        Some(png) => compressed_image(t_ns, frame_id, "png", &png),
        None => raw_image(
            t_ns,
            frame_id,
            [im.width, im.height],
            im.pixels.encoding(),
            im.width * im.pixels.bytes_per_pixel(),
            &im.pixels.bytes(),
        ),
    }
}

/// What [`image_cdr`] wrote: a PNG `CompressedImage` or a raw `Image`, told apart by the field after
/// the header (a format string, or the height).
fn image_from_cdr(data: &[u8]) -> Option<Image> {
    let mut r = CdrReader::new(data)?;
    r.header()?;
    let mut peek = CdrReader::new(data)?;
    peek.header()?;
    if peek.string().as_deref() == Some("png") {
        r.string()?;
        return crate::png_codec::decode(r.bytes()?);
    }
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?;
    if r.u8()? != 0 {
        return None;
    }
    let _step = r.u32()?;
    pixels_from_raw(width, height, &encoding, r.bytes()?.to_vec())
}

/// Episodes recorded before the images went to CDR: `foxglove.RawImage` in JSON, base64 data.
fn image_from_json(v: &Value) -> Option<Image> {
    let width = u32::try_from(v["width"].as_u64()?).ok()?;
    let height = u32::try_from(v["height"].as_u64()?).ok()?;
    let data = BASE64.decode(v["data"].as_str()?).ok()?;
    pixels_from_raw(width, height, v["encoding"].as_str()?, data)
}

fn pixels_from_raw(width: u32, height: u32, encoding: &str, data: Vec<u8>) -> Option<Image> {
    let n = (width as usize).checked_mul(height as usize)?;
    let pixels = match encoding {
        "mono8" if data.len() == n => Pixels::Mono8(data),
        "rgb8" if data.len() == 3 * n => Pixels::Rgb8(data),
        "16UC1" if data.len() == 2 * n => Pixels::Depth32F(
            data.chunks_exact(2)
                .map(|c| depth_m_from_mm(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        ),
        // Episodes recorded before depth went to millimetres.
        "32FC1" if data.len() == 4 * n => Pixels::Depth32F(
            data.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        ),
        _ => return None,
    };
    Some(Image {
        width,
        height,
        pixels,
    })
}

fn log_from_json(v: &Value) -> Option<LogLine> {
    Some(LogLine {
        level: LogLevel::from_code(v["level"].as_u64()?)?,
        name: v["name"].as_str()?.to_string(),
        message: v["message"].as_str()?.to_string(),
    })
}
