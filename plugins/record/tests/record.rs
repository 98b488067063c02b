//! Episodes written and read back: values, schemas read by independent decoders, a recorder killed
//! mid-episode and its recovery, the training loader.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use serde::Deserialize;
use sono_control::target::Action;
use sono_record::loader::{DataLoader, LoaderConfig, Part, Steps};
use sono_record::messages::depth_mm;
use sono_record::messages::{
    ContactGuess, ControllerMode, DriveMode, FrameTransform, Image, JointState, LogLevel, LogLine,
    OperatorInput, Pixels, Sample,
};
use sono_record::plugin::Sink;
use sono_record::prelude::*;
use sono_record::reader::RawEpisode;
use sono_record::schema;
use sono_sim::ft_sensor::Wrench;

fn meta(seed: u64) -> EpisodeMeta {
    EpisodeMeta {
        task: "carotid".into(),
        subject: "train-0007".into(),
        split: "train".into(),
        subject_seed: Some(7),
        seed,
        operator: "test".into(),
        device: "scripted".into(),
        probe: "linear_l11_5".into(),
        controller: "force_impedance".into(),
        extra: BTreeMap::from([("scenario".into(), "carotid_demo".into())]),
    }
}

fn pose(i: u64) -> Isometry3<f64> {
    let f = i as f64;
    Isometry3::from_parts(
        Vector3::new(0.6 + 1e-4 * f, 0.03, 0.15 - 1e-5 * f).into(),
        UnitQuaternion::from_euler_angles(3.1, 0.01 * f.sin(), 0.2),
    )
}

/// A sample of every kind, varying with `i`.
fn samples(i: u64) -> Vec<Sample> {
    let mut v = samples_before_observation_topics(i);
    let f = i as f64;
    // Before the action of the same time, as the recorder writes them.
    let at = v
        .iter()
        .position(|s| matches!(s, Sample::Action(_)))
        .unwrap();
    v.splice(
        at..at,
        [
            Sample::ProbePoseKinematic(pose(i) * Isometry3::translation(1e-7, 0.0, 0.0)),
            Sample::FtRaw(Wrench {
                force_n: Vector3::new(0.3, -0.1 * f.cos(), -8.0 - 0.01 * f),
                torque_nm: Vector3::new(0.02, 0.01, -0.003),
            }),
            Sample::Contact((!i.is_multiple_of(3)).then(|| ContactGuess {
                point_probe: Point3::new(0.001 * f.sin(), -0.002, 0.0),
                normal_probe: Vector3::new(0.0, 0.1, 1.0).normalize(),
            })),
            Sample::Breathing(match i % 3 {
                0 => None,
                k => Some(k == 1),
            }),
        ],
    );
    v
}

/// A sample of each kind a recording had before the observation's raw F/T, kinematic pose, contact
/// and breathing topics.
fn samples_before_observation_topics(i: u64) -> Vec<Sample> {
    let f = i as f64;
    let w = Wrench {
        force_n: Vector3::new(0.1 * f.sin(), -0.2, -5.0 - 0.01 * f),
        torque_nm: Vector3::new(0.001, -0.002 * f.cos(), 1e-4),
    };
    vec![
        Sample::Ultrasound(Image {
            width: 16,
            height: 8,
            pixels: Pixels::Mono8((0..128).map(|k| ((k as u64 * 7 + i) % 256) as u8).collect()),
        }),
        Sample::UltrasoundTruth(
            serde_json::json!({ "artery_present": true, "lumens": [[1.5, 2.25]] }),
        ),
        Sample::WristColour(Image {
            width: 4,
            height: 3,
            pixels: Pixels::Rgb8((0..36).map(|k| (k * 5 + i as usize) as u8).collect()),
        }),
        Sample::WristDepth(Image {
            width: 4,
            height: 3,
            pixels: Pixels::Depth32F(
                (0..12)
                    .map(|k| {
                        if k == 5 {
                            f32::NAN
                        } else {
                            0.1 + 0.01 * k as f32
                        }
                    })
                    .collect(),
            ),
        }),
        Sample::ProbePose(pose(i)),
        Sample::Transforms(vec![
            FrameTransform {
                parent: "world".into(),
                child: "base".into(),
                parent_from_child: Isometry3::translation(0.45, 0.55, 0.0),
            },
            FrameTransform {
                parent: "base".into(),
                child: "probe".into(),
                parent_from_child: pose(i),
            },
        ]),
        Sample::Wrench(w),
        Sample::Joints(JointState {
            names: (1..=7).map(|j| format!("panda_joint{j}")).collect(),
            position_rad: (0..7).map(|j| 0.1 * j as f64 + 1e-3 * f).collect(),
            velocity_rad_per_s: vec![0.01; 7],
            effort_nm: (0..7).map(|j| -(j as f64)).collect(),
        }),
        Sample::Action(Action {
            probe_delta: Isometry3::new(
                Vector3::new(0.001, 0.0, -0.0002),
                Vector3::new(0.0, 0.01, 0.0),
            ),
            desired_wrench_probe: w,
        }),
        Sample::Operator(OperatorInput {
            hand_wrench_world: w,
            twist_linear_probe_m_per_s: Vector3::new(0.0, 0.005, 0.0),
            twist_angular_probe_rad_per_s: Vector3::zeros(),
            force_target_n: 5.0,
            clutch: i.is_multiple_of(2),
        }),
        Sample::Mode(ControllerMode {
            controller: "force_impedance".into(),
            mode: DriveMode::Assist,
            force_target_n: 5.0,
        }),
        Sample::Safety(LogLine {
            level: LogLevel::Warning,
            name: "safety".into(),
            message: format!("force 21.{i} N over the 20 N warning"),
        }),
        Sample::Mark(LogLine {
            level: LogLevel::Info,
            name: "operator".into(),
            message: "bifurcation seen".into(),
        }),
    ]
}

fn write_episode(path: &Path, n: u64) -> Vec<(u64, Sample)> {
    let rec = EpisodeRecorder::create(path, &meta(3), RecorderConfig::default()).unwrap();
    let mut written = Vec::new();
    for i in 0..n {
        for s in samples(i) {
            let t = i * 100_000_000;
            rec.record(t, s.clone());
            written.push((t, s));
        }
    }
    let stats = rec
        .finish(EpisodeResult {
            success: true,
            duration_s: n as f64 * 0.1,
            notes: "round trip".into(),
        })
        .unwrap();
    assert_eq!(stats.messages, written.len() as u64);
    written
}

/// Depth as it is recorded: whole millimetres, invalid as 0 (NaN != NaN, so compare those).
fn same(a: &Sample, b: &Sample) -> bool {
    match (a, b) {
        (Sample::WristDepth(x), Sample::WristDepth(y)) => {
            let mm = |i: &Image| match &i.pixels {
                Pixels::Depth32F(v) => v.iter().map(|d| depth_mm(*d)).collect::<Vec<_>>(),
                _ => vec![],
            };
            x.width == y.width && mm(x) == mm(y) && !mm(x).is_empty()
        }
        _ => a == b,
    }
}

#[test]
fn recorded_values_read_back_equal() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    let written = write_episode(&path, 25);
    let ep = Episode::open(&path).unwrap();
    assert!(ep.status.is_complete(), "{}", ep.status);
    assert_eq!(ep.meta, meta(3));
    let result = ep.result.clone().unwrap();
    assert!(result.success && result.notes == "round trip");
    assert_eq!(ep.undecoded, 0);
    assert_eq!(ep.samples.len(), written.len());
    for ((ta, a), (tb, b)) in ep.samples.iter().zip(&written) {
        assert_eq!(ta, tb);
        assert!(same(a, b), "{a:?}\n!=\n{b:?}");
    }
    // Only the ultrasound and the pose decoded: those samples, in the same order, and no others.
    let topics = [
        sono_record::schema::ULTRASOUND.topic,
        sono_record::schema::PROBE_POSE.topic,
    ];
    let some = Episode::open_topics(&path, &topics).unwrap();
    let wanted: Vec<&(u64, Sample)> = written
        .iter()
        .filter(|(_, s)| topics.contains(&s.topic().topic))
        .collect();
    assert!(!wanted.is_empty());
    assert_eq!((some.samples.len(), some.undecoded), (wanted.len(), 0));
    for ((ta, a), (tb, b)) in some.samples.iter().zip(wanted) {
        assert!(ta == tb && same(a, b), "{a:?}\n!=\n{b:?}");
    }
    // Record twice, same stream: the files are identical byte for byte.
    let again = dir.path().join("again.mcap");
    write_episode(&again, 25);
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&again).unwrap()
    );
}

/// `geometry_msgs/msg/WrenchStamped` and `sensor_msgs/msg/JointState` as the serde CDR crate reads them.
#[derive(Deserialize, Debug)]
struct RosTime {
    sec: i32,
    nanosec: u32,
}
#[derive(Deserialize, Debug)]
struct RosHeader {
    stamp: RosTime,
    frame_id: String,
}
#[derive(Deserialize, Debug)]
struct RosVector3 {
    x: f64,
    y: f64,
    z: f64,
}
#[derive(Deserialize, Debug)]
struct RosWrench {
    force: RosVector3,
    torque: RosVector3,
}
#[derive(Deserialize, Debug)]
struct RosWrenchStamped {
    header: RosHeader,
    wrench: RosWrench,
}
/// `sensor_msgs/msg/CompressedImage`.
#[derive(Deserialize, Debug)]
struct RosCompressedImage {
    header: RosHeader,
    format: String,
    data: Vec<u8>,
}
/// `sensor_msgs/msg/Image`.
#[derive(Deserialize, Debug)]
struct RosImage {
    header: RosHeader,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}
#[derive(Deserialize, Debug)]
struct RosJointState {
    header: RosHeader,
    name: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

fn time_ok(v: &serde_json::Value, t_ns: u64) {
    assert_eq!(v["sec"].as_u64(), Some(t_ns / 1_000_000_000), "{v}");
    assert_eq!(v["nsec"].as_u64(), Some(t_ns % 1_000_000_000), "{v}");
}

#[test]
fn foxglove_and_ros_schemas_decode_with_independent_readers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    write_episode(&path, 12);
    let bytes = std::fs::read(&path).unwrap();

    // The mcap crate's indexed reader: summary, chunk indexes, statistics and metadata index.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, 12 * schema::TOPICS.len() as u64);
    assert!(!summary.chunk_indexes.is_empty());
    assert_eq!(summary.metadata_indexes.len(), 2);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "episode");
    assert_eq!(meta.metadata["subject"], "train-0007");

    let mut seen = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        *seen.entry(m.channel.topic.clone()).or_insert(0) += 1;
        let t = m.log_time;
        match m.channel.message_encoding.as_str() {
            "cdr" => {
                assert_eq!(schema.encoding, "ros2msg");
                match schema.name.as_str() {
                    "geometry_msgs/msg/WrenchStamped" if m.channel.topic == "/ft_sensor/raw" => {
                        let w: RosWrenchStamped = cdr::deserialize(&m.data).unwrap();
                        assert_eq!(w.header.frame_id, "ft_sensor");
                        assert_eq!(w.header.stamp.sec as u64, t / 1_000_000_000);
                        assert_eq!(u64::from(w.header.stamp.nanosec), t % 1_000_000_000);
                        assert!((w.wrench.force.z + 8.0).abs() < 0.2, "{w:?}");
                        assert_eq!(w.wrench.torque.z.to_bits(), (-0.003f64).to_bits());
                    }
                    "geometry_msgs/msg/WrenchStamped" => {
                        let w: RosWrenchStamped = cdr::deserialize(&m.data).unwrap();
                        assert_eq!(m.channel.topic, "/probe/wrench");
                        assert_eq!(w.header.frame_id, "probe");
                        assert_eq!(w.header.stamp.sec as u64, t / 1_000_000_000);
                        assert_eq!(u64::from(w.header.stamp.nanosec), t % 1_000_000_000);
                        assert!((w.wrench.force.z + 5.0).abs() < 0.2, "{w:?}");
                        // Bit-exact: CDR carries the f64 as written.
                        assert_eq!(w.wrench.torque.x.to_bits(), 0.001f64.to_bits());
                        assert_eq!(w.wrench.force.y.to_bits(), (-0.2f64).to_bits());
                        assert!(w.wrench.force.x.abs() <= 0.1 && w.wrench.torque.y.abs() <= 0.002);
                        assert_eq!(w.wrench.torque.z.to_bits(), 1e-4f64.to_bits());
                    }
                    "sensor_msgs/msg/CompressedImage" => {
                        let im: RosCompressedImage = cdr::deserialize(&m.data).unwrap();
                        assert_eq!(im.header.stamp.sec as u64, t / 1_000_000_000);
                        assert_eq!(u64::from(im.header.stamp.nanosec), t % 1_000_000_000);
                        assert_eq!(im.format, "png");
                        // The png crate's decoder, not the recorder's reader.
                        let decoder = png::Decoder::new(std::io::Cursor::new(&im.data[..]));
                        let mut reader = decoder.read_info().unwrap();
                        let mut px = vec![0; reader.output_buffer_size().unwrap()];
                        let info = reader.next_frame(&mut px).unwrap();
                        assert_eq!(info.bit_depth, png::BitDepth::Eight);
                        if m.channel.topic == "/ultrasound/image" {
                            assert_eq!(im.header.frame_id, "probe");
                            assert_eq!((info.width, info.height), (16, 8));
                            assert_eq!(info.color_type, png::ColorType::Grayscale);
                            assert_eq!(px[1], px[0].wrapping_add(7));
                        } else {
                            assert_eq!(m.channel.topic, "/wrist/color");
                            assert_eq!(im.header.frame_id, "wrist_camera");
                            assert_eq!((info.width, info.height), (4, 3));
                            assert_eq!(info.color_type, png::ColorType::Rgb);
                            assert_eq!(px[1], px[0].wrapping_add(5));
                        }
                    }
                    "sensor_msgs/msg/Image" => {
                        let im: RosImage = cdr::deserialize(&m.data).unwrap();
                        assert_eq!(m.channel.topic, "/wrist/depth");
                        assert_eq!(im.header.frame_id, "wrist_camera");
                        assert_eq!(im.header.stamp.sec as u64, t / 1_000_000_000);
                        assert_eq!((im.width, im.height), (4, 3));
                        assert_eq!((im.encoding.as_str(), im.is_bigendian), ("16UC1", 0));
                        assert_eq!(im.step, 8);
                        assert_eq!(im.data.len(), 24);
                        let mm: Vec<u16> = im
                            .data
                            .chunks_exact(2)
                            .map(|c| u16::from_le_bytes(c.try_into().unwrap()))
                            .collect();
                        // Millimetres, 0 where the camera saw nothing.
                        assert_eq!(mm[5], 0);
                        assert_eq!(mm[1] - mm[0], 10, "{mm:?}");
                        assert!((100..=112).contains(&mm[0]), "{mm:?}");
                    }
                    "sensor_msgs/msg/JointState" => {
                        let j: RosJointState = cdr::deserialize(&m.data).unwrap();
                        assert_eq!(j.name.len(), 7);
                        assert_eq!(j.name[6], "panda_joint7");
                        assert_eq!(j.position.len(), 7);
                        assert_eq!(j.velocity, vec![0.01; 7]);
                        assert_eq!(j.effort[3].to_bits(), (-3.0f64).to_bits());
                        assert_eq!(j.header.stamp.sec as u64, t / 1_000_000_000);
                    }
                    other => panic!("unexpected CDR schema {other}"),
                }
            }
            "json" => {
                assert_eq!(schema.encoding, "jsonschema");
                let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                assert_eq!(s["title"], schema.name.as_str());
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                // Every field the message has is declared by its schema.
                if let Some(obj) = v.as_object() {
                    for k in obj.keys() {
                        assert!(
                            s["properties"].get(k).is_some(),
                            "{}: field `{k}` not in its schema",
                            schema.name
                        );
                    }
                }
                match schema.name.as_str() {
                    "foxglove.PoseInFrame" => {
                        time_ok(&v["timestamp"], t);
                        assert_eq!(v["frame_id"], "world");
                        let q = &v["pose"]["orientation"];
                        let n: f64 = ["x", "y", "z", "w"]
                            .iter()
                            .map(|k| q[k].as_f64().unwrap().powi(2))
                            .sum();
                        assert!((n - 1.0).abs() < 1e-9);
                        assert!(v["pose"]["position"]["x"].as_f64().unwrap() > 0.5);
                    }
                    "foxglove.FrameTransforms" => {
                        let ts = v["transforms"].as_array().unwrap();
                        assert_eq!(ts[0]["parent_frame_id"], "world");
                        assert_eq!(ts[1]["child_frame_id"], "probe");
                        time_ok(&ts[1]["timestamp"], t);
                        assert_eq!(ts[0]["translation"]["y"].as_f64(), Some(0.55));
                    }
                    "foxglove.Log" => {
                        time_ok(&v["timestamp"], t);
                        let level = v["level"].as_u64().unwrap();
                        assert!((1..=5).contains(&level));
                        assert!(!v["message"].as_str().unwrap().is_empty());
                    }
                    name => {
                        assert!(name.starts_with("sonodojo."), "{name}");
                        time_ok(&v["timestamp"], t);
                        for r in s["required"].as_array().unwrap() {
                            assert!(v.get(r.as_str().unwrap()).is_some(), "{name} lacks {r}");
                        }
                        match name {
                            // null, or a point and a unit normal, as the schema's `oneOf` says.
                            "sonodojo.ContactEstimate" => {
                                let c = &v["contact"];
                                let fields = &s["properties"]["contact"]["oneOf"][1];
                                assert_eq!(
                                    fields["required"],
                                    serde_json::json!(["point_m", "normal"])
                                );
                                if !c.is_null() {
                                    let n: f64 = ["x", "y", "z"]
                                        .iter()
                                        .map(|k| c["normal"][k].as_f64().unwrap().powi(2))
                                        .sum();
                                    assert!((n - 1.0).abs() < 1e-12, "{c}");
                                    assert!(c["point_m"]["y"].as_f64() == Some(-0.002), "{c}");
                                    assert_eq!(c.as_object().unwrap().len(), 2, "{c}");
                                }
                            }
                            "sonodojo.Breathing" => {
                                let b = &v["inspiration"];
                                assert!(b.is_null() || b.is_boolean(), "{b}");
                                assert_eq!(
                                    s["properties"]["inspiration"]["type"],
                                    serde_json::json!(["boolean", "null"])
                                );
                            }
                            _ => {}
                        }
                    }
                }
            }
            e => panic!("message encoding {e}"),
        }
    }
    assert_eq!(seen.len(), schema::TOPICS.len(), "{seen:?}");
    assert!(seen.values().all(|n| *n == 12));
}

/// The child half of the crash test: records until killed, reporting each closed chunk on stdout.
/// Ignored, so a plain run reports it as such rather than as a pass: the parent below runs it alone
/// (`--ignored --exact crash_child`) with `SONO_RECORD_CRASH_CHILD` naming the file to write.
#[test]
#[ignore = "the child half of the crash test, spawned by its parent with SONO_RECORD_CRASH_CHILD set"]
fn crash_child() {
    let path = std::env::var("SONO_RECORD_CRASH_CHILD").expect(
        "crash_child is the child half of \
         a_killed_recorder_leaves_a_file_readable_to_its_last_chunk_and_recover_indexes_it, \
         which runs it with SONO_RECORD_CRASH_CHILD set to the file to record into: run that test",
    );
    let config = RecorderConfig {
        flush_period_s: 0.5,
        ..Default::default()
    };
    let mut w =
        sono_record::writer::EpisodeWriter::create(Path::new(&path), &meta(9), config).unwrap();
    for i in 0.. {
        let t = i * 10_000_000;
        for s in samples(i) {
            w.write(t, &s).unwrap();
        }
        if i % 50 == 49 {
            w.flush().unwrap();
            println!("flushed {t}");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// How long the crash child may take to report its flushes (it needs well under a second).
const CHILD_DEADLINE: Duration = Duration::from_secs(60);

#[test]
fn a_killed_recorder_leaves_a_file_readable_to_its_last_chunk_and_recover_indexes_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crashed.mcap");
    let stderr_path = dir.path().join("child.stderr");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            // `--ignored` runs only the ignored tests, so this is the child alone.
            "--ignored",
            "--exact",
            "crash_child",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("SONO_RECORD_CRASH_CHILD", &path)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    // Lines come through a channel, so a child that hangs fails the test at a deadline instead of
    // blocking it.
    let stdout = child.stdout.take().unwrap();
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + CHILD_DEADLINE;
    let mut last_flushed_ns = 0;
    let mut flushes = 0;
    let mut other_lines = Vec::new();
    while flushes < 4 {
        let line = match lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(line) => line.unwrap(),
            Err(RecvTimeoutError::Timeout) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the crash child reported {flushes} of 4 flushes in {CHILD_DEADLINE:?}");
            }
            Err(RecvTimeoutError::Disconnected) => {
                let status = child.wait().unwrap();
                let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
                panic!(
                    "the crash child exited ({status}) after {flushes} of 4 flushes; \
                     its other output: {other_lines:?}; its stderr:\n{stderr}"
                );
            }
        };
        if let Some(t) = line.strip_prefix("flushed ") {
            last_flushed_ns = t.parse().unwrap();
            flushes += 1;
        } else {
            other_lines.push(line);
        }
    }
    // SIGKILL: no destructor, no footer, perhaps half a chunk on disk.
    child.kill().unwrap();
    child.wait().unwrap();

    let ep = Episode::open(&path).unwrap();
    assert!(
        ep.status.cut_short().is_some() && ep.result.is_none(),
        "{}",
        ep.status
    );
    assert_eq!(ep.meta, meta(9));
    // Everything up to the last reported flush is there, intact.
    assert!(
        ep.end_ns() >= last_flushed_ns,
        "{} < {last_flushed_ns}",
        ep.end_ns()
    );
    let expected: Vec<(u64, Sample)> = (0..=last_flushed_ns / 10_000_000)
        .flat_map(|i| samples(i).into_iter().map(move |s| (i * 10_000_000, s)))
        .collect();
    for ((ta, a), (tb, b)) in ep.samples.iter().zip(&expected) {
        assert_eq!(ta, tb);
        assert!(same(a, b));
    }
    assert!(ep.samples.len() >= expected.len());

    let fixed = dir.path().join("recovered.mcap");
    let report = recover(&path, &fixed).unwrap();
    assert!(report.input.cut_short().is_some() && report.messages == ep.samples.len());
    let bytes = std::fs::read(&fixed).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("indexed");
    assert_eq!(
        summary.stats.unwrap().message_count as usize,
        ep.samples.len()
    );
    let back = Episode::open(&fixed).unwrap();
    assert!(back.status.is_complete(), "{}", back.status);
    let result = back.result.unwrap();
    assert!(!result.success && result.notes.contains("recovered"));
    assert_eq!(back.samples.len(), ep.samples.len());
}

#[test]
fn bad_files_give_errors_that_name_them() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not an mcap file").unwrap();
    let e = Episode::open(&text).unwrap_err().to_string();
    assert!(e.contains("notes.mcap") && e.contains("MCAP"), "{e}");
    let missing = dir.path().join("missing.mcap");
    let e = Episode::open(&missing).unwrap_err().to_string();
    assert!(e.contains("missing.mcap"), "{e}");
    // A valid MCAP that is not an episode.
    let other = dir.path().join("other.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&other).unwrap(),
    ))
    .unwrap();
    w.finish().unwrap();
    drop(w);
    let e = Episode::open(&other).unwrap_err().to_string();
    assert!(e.contains("other.mcap") && e.contains("episode"), "{e}");
    // Recovering onto itself is refused before anything is touched.
    let e = recover(&text, &text).unwrap_err().to_string();
    assert!(e.contains("notes.mcap"), "{e}");
    assert_eq!(std::fs::read_to_string(&text).unwrap(), "not an mcap file");
    // Truncated inside the header: no panic, an error or an empty episode.
    let good = dir.path().join("good.mcap");
    write_episode(&good, 3);
    let bytes = std::fs::read(&good).unwrap();
    // (A cut inside the footer; the end magic alone missing still leaves every record readable.)
    for cut in [4, 9, 40, bytes.len() / 2, bytes.len() - 40] {
        let p = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        if let Ok(raw) = RawEpisode::read(&p) {
            assert!(!raw.status.is_complete());
        }
    }
}

#[test]
fn the_loader_yields_windows_split_by_episode() {
    let dir = tempfile::tempdir().unwrap();
    for k in 0..10 {
        write_episode(&dir.path().join(format!("ep{k:02}.mcap")), 30);
    }
    let config = LoaderConfig {
        history: 2,
        horizon: 4,
        validation_fraction: 0.3,
        seed: 1,
    };
    let loader = DataLoader::open(dir.path(), config).unwrap();
    let (nt, nv) = (
        loader.episode_count(Part::Train),
        loader.episode_count(Part::Validation),
    );
    assert_eq!(nt + nv, 10);
    assert_eq!((nt, nv), (7, 3));
    // 30 decisions, 2 back and 4 ahead: 30 - 1 - 3 = 26 windows per episode.
    let train: Vec<_> = loader.windows(Part::Train).collect();
    assert_eq!(train.len(), 26 * nt);
    let w = &train[0];
    assert_eq!((w.observations.len(), w.actions.len()), (2, 4));
    assert!(w.observations[0].time_s() < w.observations[1].time_s());
    assert!(
        w.observations[1].ultrasound.is_some() && w.observations[1].sensed.wrench_probe.is_some()
    );
    assert!(w.observations[1].wrist.is_some() && w.truths[1].is_some());
    assert_eq!(
        w.truths[1].unwrap()["lumens"],
        serde_json::json!([[1.5, 2.25]])
    );
    assert!(loader.episodes.iter().all(|e| e.skipped == 0));
    let val_eps: Vec<_> = loader
        .windows(Part::Validation)
        .map(|w| w.episode)
        .collect();
    assert!(train.iter().all(|w| !val_eps.contains(&w.episode)));
    // Same seed, same split.
    let again = DataLoader::open(dir.path(), config).unwrap();
    let parts = |l: &DataLoader| l.episodes.iter().map(|e| e.part).collect::<Vec<_>>();
    assert_eq!(parts(&loader), parts(&again));
    let e = DataLoader::open(&dir.path().join("none"), config).unwrap_err();
    assert!(e.to_string().contains("none"), "{e}");
}

#[test]
fn a_recording_older_than_the_observation_topics_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("old.mcap");
    let rec = EpisodeRecorder::create(&old, &meta(3), RecorderConfig::default()).unwrap();
    for i in 0..5 {
        for s in samples_before_observation_topics(i) {
            rec.record(i * 100_000_000, s);
        }
    }
    rec.finish(EpisodeResult::default()).unwrap();
    let ep = Episode::open(&old).unwrap();
    let e = sono_record::loader::episode_steps(&ep)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("old.mcap")
            && e.contains(
                "/probe/pose_kinematic, /ft_sensor/raw, /probe/contact, /probe/breathing"
            )
            && !e.contains("/joint_states"),
        "{e}"
    );
    write_episode(&dir.path().join("new.mcap"), 5);
    let e = DataLoader::open(dir.path(), LoaderConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("old.mcap") && e.contains("/ft_sensor/raw"),
        "{e}"
    );
    // A joint state that does not fit the arm, and an ultrasound frame in colour: errors, no panic.
    for (k, bad) in [
        Sample::Joints(JointState {
            names: vec!["panda_joint1".into()],
            position_rad: vec![0.0],
            velocity_rad_per_s: vec![0.0],
            effort_nm: vec![0.0],
        }),
        Sample::Ultrasound(Image {
            width: 1,
            height: 1,
            pixels: Pixels::Rgb8(vec![1, 2, 3]),
        }),
    ]
    .into_iter()
    .enumerate()
    {
        let path = dir.path().join(format!("bad{k}.mcap"));
        let rec = EpisodeRecorder::create(&path, &meta(3), RecorderConfig::default()).unwrap();
        for s in samples(0).into_iter().chain([bad]).chain(samples(1)) {
            rec.record(0, s);
        }
        rec.finish(EpisodeResult::default()).unwrap();
        let e = sono_record::loader::episode_steps(&Episode::open(&path).unwrap())
            .unwrap_err()
            .to_string();
        let what = ["1 joint positions, the arm has 7", "is not mono8"][k];
        assert!(
            e.contains(&format!("bad{k}.mcap")) && e.contains(what),
            "{e}"
        );
    }
}

// ---- The recorder's rules (`Recording::record_step`, what `record_samples` runs each step) ----

mod pipeline {
    use super::*;
    use sono_control::normal::ContactPointEstimate;
    use sono_control::plugin::ContactSense;
    use sono_decide::observation::Sensed;
    use sono_record::loader::episode_steps;
    use sono_record::messages::{TimeNs, s_from_ns};
    use sono_record::plugin::{NewFrame, Recording, StepInputs, step_ns};
    use sono_sim::plugin::Sensors;
    use sono_sim::robot::model::JointVector;

    pub const DT_S: f64 = 0.001;

    /// What `Sense` had at the start of step `k` (the world's count after it), varying with `k`; the
    /// compensated wrench from step 150 on (the payload calibrated then).
    pub fn sensed(k: u64) -> (Sensors, ContactSense) {
        let f = k as f64;
        let sensors = Sensors {
            time_s: s_from_ns(step_ns(k - 1, DT_S)),
            q_rad: JointVector::from_fn(|j, _| 0.1 * j as f64 + 1e-4 * f),
            qd_rad_per_s: JointVector::from_element(0.01),
            ft_raw_sensor: Wrench {
                force_n: Vector3::new(0.3, 1e-3 * f, -8.0),
                torque_nm: Vector3::new(0.02, 0.0, -1e-5 * f),
            },
            external_wrench_probe: Wrench::default(),
            world_from_probe: pose(k),
            contact_wrench_probe: (k >= 150).then(|| Wrench {
                force_n: Vector3::new(0.0, 0.1, -5.0 - 1e-4 * f),
                torque_nm: Vector3::zeros(),
            }),
        };
        let sense = ContactSense {
            contact_point: (!k.is_multiple_of(7)).then(|| ContactPointEstimate {
                point_probe: Point3::new(1e-5 * f, 0.0, 0.0),
                normal_probe: Vector3::new(0.0, (1e-3 * f).sin(), 1.0).normalize(),
                facet: 0,
                k_nm: 0.0,
            }),
            inspiration_detected: (k >= 120).then_some((k / 230).is_multiple_of(2)),
        };
        (sensors, sense)
    }

    /// What the recorded observation at a decision sensed at step `k` must hold.
    pub fn expected(k: u64) -> Sensed {
        let (s, c) = sensed(k);
        Sensed {
            time_s: s.time_s,
            q_rad: s.q_rad,
            world_from_probe: s.world_from_probe,
            ft_raw_sensor: s.ft_raw_sensor,
            wrench_probe: s.contact_wrench_probe,
            contact: c.contact_point.map(|p| ContactGuess {
                point_probe: p.point_probe,
                normal_probe: p.normal_probe,
            }),
            inspiration: c.inspiration_detected,
        }
    }

    /// Ultrasound frame `n` (16 x 8) and its wrist frames (4 x 3), formed at step 33 n.
    fn frame(n: u64) -> NewFrame {
        NewFrame {
            time_s: s_from_ns(step_ns(33 * n, DT_S)),
            ultrasound: Image {
                width: 16,
                height: 8,
                pixels: Pixels::Mono8(vec![n as u8; 128]),
            },
            truth: serde_json::json!({ "frame": n }),
            wrist: Some((
                Image {
                    width: 4,
                    height: 3,
                    pixels: Pixels::Rgb8(vec![n as u8; 36]),
                },
                Image {
                    width: 4,
                    height: 3,
                    pixels: Pixels::Depth32F(vec![0.2; 12]),
                },
            )),
            transforms: vec![],
        }
    }

    /// Runs steps `steps` through the recorder: `mode`, the door's action at a step if `door` gives
    /// one, a frame every 33 steps; the simulation's pose is the kinematic one shifted by 1 mm.
    pub fn run(
        rec: &mut Recording,
        steps: std::ops::RangeInclusive<u64>,
        mode: DriveMode,
        door: impl Fn(u64) -> Option<(f64, Action)>,
    ) {
        let operator = OperatorInput {
            force_target_n: 5.0,
            ..Default::default()
        };
        let torque = JointVector::from_element(0.5);
        for k in steps {
            let (sensors, sense) = sensed(k);
            let inputs = StepInputs {
                step: k,
                dt_s: DT_S,
                mode,
                operator: &operator,
                sensors: &sensors,
                sense: &sense,
                decision: door(k),
                force_target_n: 5.0,
                torque_nm: &torque,
                world_from_probe: pose(k) * Isometry3::translation(0.0, 0.0, 1e-3),
                frames_rendered: k / 33,
                safety_log: &[],
            };
            rec.record_step(&inputs, || Some(frame(k / 33)), &mut Vec::new());
        }
    }

    /// The door's action begun at step `k` (sensed then): nothing like the motion.
    pub fn door_action(k: u64) -> Action {
        Action::new(
            Isometry3::new(
                Vector3::new(1e-4 * k as f64, -2e-4, 0.0),
                Vector3::new(0.0, 0.0, 0.01),
            ),
            4.0 + 1e-3 * k as f64,
        )
    }

    pub fn steps_of(path: &Path) -> (Episode, Steps) {
        let ep = Episode::open(path).unwrap();
        assert!(
            ep.status.is_complete() && ep.undecoded == 0,
            "{}",
            ep.status
        );
        let steps = episode_steps(&ep).unwrap();
        (ep, steps)
    }

    pub fn first_time(ep: &Episode, topic: &str) -> Option<TimeNs> {
        ep.topic(topic).map(|(t, _)| t).min()
    }

    pub fn recording(path: &Path) -> Recording {
        let rec = EpisodeRecorder::create(path, &meta(3), RecorderConfig::default()).unwrap();
        Recording::new(Sink::Episode(Some(rec)), "force_impedance".into())
    }

    pub fn finish(rec: Recording) {
        match rec.sink {
            Sink::Episode(Some(r)) => {
                r.finish(EpisodeResult::default()).unwrap();
            }
            _ => unreachable!(),
        }
    }
}

#[test]
fn a_policy_episode_records_the_door_actions_verbatim_and_the_observations_it_had() {
    use pipeline::*;
    use sono_record::plugin::step_ns;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.mcap");
    let mut rec = recording(&path);
    // The door begins an action 104 ms in (sensed then, off the 100 Hz grid), then every 100 ms, one
    // mid-chunk at 254 ms; at 304 ms it leaves its decision set on the next step too (written once).
    // After 500 ms the policy drives on without a new action until the episode ends at 700 ms.
    let door_steps = [105, 205, 255, 305, 405, 505];
    let door = |k: u64| {
        let k0 = if k == 306 { 305 } else { k };
        door_steps
            .contains(&k0)
            .then(|| (s_of(k0 - 1), door_action(k0)))
    };
    fn s_of(step: u64) -> f64 {
        sono_record::messages::s_from_ns(step_ns(step, DT_S))
    }
    run(&mut rec, 1..=700, DriveMode::Autonomous, door);
    finish(rec);

    let (ep, Steps { steps, skipped }) = steps_of(&path);
    // The routine's autonomous steps before the door's first action are not recorded.
    assert_eq!(first_time(&ep, "/joint_states"), Some(step_ns(104, DT_S)));
    assert_eq!(
        first_time(&ep, "/controller/mode"),
        Some(step_ns(104, DT_S))
    );
    // The policy drives to the end: the last step's sensed values are there.
    assert_eq!(
        ep.topic("/joint_states").map(|(t, _)| t).max(),
        Some(step_ns(699, DT_S))
    );
    assert_eq!(ep.topic("/joint_states").count(), 700 - 104);
    assert_eq!(ep.topic("/operator/input").count(), 0);
    // Exactly the door's actions, verbatim, at their starts: none derived from the motion.
    let actions: Vec<(u64, Action)> = ep
        .topic("/action")
        .map(|(t, s)| match s {
            Sample::Action(a) => (t, *a),
            _ => unreachable!(),
        })
        .collect();
    let door_actions: Vec<(u64, Action)> = door_steps
        .iter()
        .map(|&k| (step_ns(k - 1, DT_S), door_action(k)))
        .collect();
    assert_eq!(actions, door_actions);
    // The observation of each is the one the policy had: what Sense held at that step, the newest
    // frame (formed at 33 n steps: the one at 99 ms predates the recording) with its wrist frames.
    assert_eq!((steps.len(), skipped), (door_steps.len(), 0));
    for (step, &k) in steps.iter().zip(&door_steps) {
        let o = &step.observation;
        assert_eq!(step.action, door_action(k));
        assert_eq!(o.sensed, expected(k), "step {k}");
        let n = (k - 1) / 33;
        let us = o.ultrasound.as_ref().unwrap();
        assert_eq!((us.width, us.height, us.pixels[0]), (16, 8, n as u8));
        assert_eq!(us.time_s.to_bits(), s_of(33 * n).to_bits());
        let wrist = o.wrist.as_ref().unwrap();
        assert_eq!((wrist.width, wrist.height, wrist.rgb.len()), (4, 3, 36));
        assert_eq!((wrist.time_s, wrist.depth_m[11]), (us.time_s, 0.2));
        assert_eq!(
            step.truth.as_deref(),
            Some(&serde_json::json!({ "frame": n }))
        );
    }
    // The frames are counted from the episode's first (at 99 ms).
    assert_eq!(steps[0].observation.ultrasound.as_ref().unwrap().index, 1);
    // What the options held: no wrench before calibration (step 150), a contact estimate missing on
    // multiples of 7 (step 105), breathing from step 120.
    assert_eq!(steps[0].observation.sensed.wrench_probe, None);
    assert_eq!(steps[0].observation.sensed.contact, None);
    assert_eq!(steps[0].observation.sensed.inspiration, None);
    assert!(
        steps[1].observation.sensed.wrench_probe.is_some()
            && steps[1].observation.sensed.contact.is_some()
    );
    assert_eq!(steps[1].observation.sensed.inspiration, Some(true));
    assert_eq!(steps[3].observation.sensed.inspiration, Some(false));
    // Breathing is written when it changes: at the start, at 119, 229, 459 and 689 ms.
    assert_eq!(ep.topic("/probe/breathing").count(), 5);
}

#[test]
fn a_hand_episode_records_motion_derived_actions_and_a_door_episode_stays_its_own() {
    use pipeline::*;
    use sono_record::plugin::step_ns;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hand.mcap");
    let mut rec = recording(&path);
    // Autonomous first (the routine: not recorded), then a hand in assist mode from step 51.
    run(&mut rec, 1..=50, DriveMode::Autonomous, |_| None);
    run(&mut rec, 51..=450, DriveMode::Assist, |_| None);
    finish(rec);

    let (ep, Steps { steps, skipped }) = steps_of(&path);
    assert_eq!(first_time(&ep, "/joint_states"), Some(step_ns(50, DT_S)));
    // Every 100 ms (steps 100, 200, 300, 400), the increment of the simulation's pose since the last
    // decision, with the force target: three actions, the first at 100 ms.
    let sim_pose = |k: u64| pose(k) * Isometry3::translation(0.0, 0.0, 1e-3);
    let actions: Vec<(u64, Sample)> = ep.topic("/action").map(|(t, s)| (t, s.clone())).collect();
    assert_eq!(actions.len(), 3);
    for (i, (t, a)) in actions.iter().enumerate() {
        let k0 = 100 * (i as u64 + 1);
        assert_eq!(*t, step_ns(k0, DT_S));
        let Sample::Action(a) = a else { unreachable!() };
        let delta = sim_pose(k0).inverse() * sim_pose(k0 + 100);
        assert_eq!(a.probe_delta, delta);
        assert_eq!(a.pressing_force_n().to_bits(), 5.0f64.to_bits());
    }
    // The observation at a hand's decision: what Sense read at its start (the next step's), on the
    // 100 Hz grid.
    assert_eq!((steps.len(), skipped), (3, 0));
    for (i, step) in steps.iter().enumerate() {
        assert_eq!(step.observation.sensed, expected(100 * (i as u64 + 1) + 1));
    }
    // The same steps driven by the door instead: recorded from its first action, and the hand's rule
    // (motion-derived actions) does not apply once the door drives, even in assist mode.
    let door_path = dir.path().join("door.mcap");
    let mut rec = recording(&door_path);
    run(&mut rec, 1..=120, DriveMode::Autonomous, |k| {
        (k == 101).then(|| (0.1, door_action(101)))
    });
    run(&mut rec, 121..=350, DriveMode::Assist, |_| None);
    // The next episode, in autonomous mode without the door: nothing goes to it, though the door drove
    // the last one (the rule is per episode).
    let next = dir.path().join("next.mcap");
    rec.sink = Sink::Episode(Some(
        EpisodeRecorder::create(&next, &meta(4), RecorderConfig::default()).unwrap(),
    ));
    run(&mut rec, 351..=500, DriveMode::Autonomous, |_| None);
    finish(rec);
    let (ep, Steps { steps, .. }) = steps_of(&door_path);
    assert_eq!(first_time(&ep, "/joint_states"), Some(step_ns(100, DT_S)));
    assert_eq!(ep.topic("/joint_states").count(), 350 - 100);
    assert_eq!(steps.len(), 1);
    assert_eq!(steps[0].action, door_action(101));
    let next = Episode::open(&next).unwrap();
    assert!(next.samples.is_empty(), "{:?}", next.samples.first());
}

#[test]
fn a_data_set_episode_rebuilds_the_decisions_of_the_full_one_from_a_fraction_of_it() {
    use pipeline::*;
    use sono_record::plugin::{Detail, Recording, step_ns};
    // Distinct frames the decisions see.
    fn frames(steps: &Steps) -> usize {
        let mut seen: Vec<u64> = steps
            .steps
            .iter()
            .filter_map(|s| s.observation.ultrasound.as_ref().map(|u| u.index))
            .collect();
        seen.dedup();
        seen.len()
    }
    let dir = tempfile::tempdir().unwrap();
    let record = |name: &str, detail: Detail, drive: &dyn Fn(&mut Recording)| {
        let path = dir.path().join(name);
        let mut rec = recording(&path).with_detail(detail);
        drive(&mut rec);
        finish(rec);
        path
    };
    // The door: an action sensed at the step a frame was formed (198: it sees that frame), one at a
    // frame's step (264: it does not), several frames between two actions, one action mid-frame.
    let door_steps = [105, 199, 264, 505, 520, 700];
    let door = |rec: &mut Recording| {
        run(rec, 1..=760, DriveMode::Autonomous, |k| {
            door_steps.contains(&k).then(|| {
                let t_s = sono_record::messages::s_from_ns(step_ns(k - 1, DT_S));
                (t_s, door_action(k))
            })
        })
    };
    // A hand: decisions every 100 steps; the one at 3 300 falls on a frame's step (it sees it).
    let hand = |rec: &mut Recording| {
        run(rec, 1..=50, DriveMode::Autonomous, |_| None);
        run(rec, 51..=3450, DriveMode::Assist, |_| None);
    };
    for (name, drive, decisions_expected) in [
        ("door", &door as &dyn Fn(&mut Recording), door_steps.len()),
        ("hand", &hand, 33),
    ] {
        let full = record(&format!("{name}-full.mcap"), Detail::Full, drive);
        let data = record(&format!("{name}-data.mcap"), Detail::Dataset, drive);
        let (full_steps, data_steps) = (steps_of(&full).1, steps_of(&data).1);
        assert_eq!(full_steps.steps.len(), decisions_expected, "{name}");
        assert_eq!(data_steps.first_difference(&full_steps), None, "{name}");
        let seen = frames(&data_steps);
        // Only the frames a decision begins with, and the sensors at 100 Hz; the operator's input
        // at every step.
        let (f, d) = (Episode::open(&full).unwrap(), Episode::open(&data).unwrap());
        let count = |ep: &Episode, topic: &str| ep.topic(topic).count();
        // (A hand's last decision, ended by the episode before its action is written, has its frame.)
        let kept = seen + usize::from(name == "hand");
        for topic in [
            "/ultrasound/image",
            "/ultrasound/truth",
            "/wrist/depth",
            "/tf",
        ] {
            assert_eq!(count(&d, topic), kept, "{name} {topic}");
        }
        assert!(count(&f, "/ultrasound/image") > seen, "{name}");
        for topic in ["/joint_states", "/ft_sensor/raw"] {
            let (nf, nd) = (count(&f, topic), count(&d, topic));
            assert!(nd * 9 < nf && nd * 11 > nf, "{name} {topic}: {nd} of {nf}");
        }
        assert_eq!(
            count(&d, "/operator/input"),
            count(&f, "/operator/input"),
            "{name}"
        );
        assert_eq!(count(&d, "/probe/pose"), count(&f, "/probe/pose"));

        // On a clock: at the decision rate, the hand's decisions (which fall on it); at 30 Hz, three
        // instants a decision, each with the decision in effect and the newest frame then.
        if name == "hand" {
            use sono_record::loader::episode_on_clock;
            let at_10 = episode_on_clock(&f, 10.0).unwrap();
            assert_eq!(at_10.first_difference(&full_steps), None);
            let at_30 = episode_on_clock(&f, 30.0).unwrap();
            assert_eq!(at_30.steps.len() + at_30.skipped, 3 * decisions_expected);
            let t0 = full_steps.steps[0].observation.sensed.time_s;
            for (i, s) in at_30.steps.iter().enumerate() {
                let t = s.observation.sensed.time_s;
                let k = i + at_30.skipped;
                assert!(
                    (t - t0 - k as f64 / 30.0).abs() < 1e-9,
                    "instant {k} at {t}"
                );
                let in_effect = full_steps
                    .steps
                    .iter()
                    .rfind(|d| d.observation.sensed.time_s <= t + 1e-12)
                    .unwrap();
                assert_eq!(s.action, in_effect.action, "instant {k}");
                let u = s.observation.ultrasound.as_ref().unwrap();
                assert!(u.time_s <= t + 1e-12, "instant {k}: a frame from after it");
            }
            assert!(
                frames(&at_30) > frames(&full_steps),
                "30 Hz sees more frames"
            );
        }
    }
}

// ---- Integrity: corrupt files, recovery's output, unbounded input, a full disk, the size ceiling ----

/// Records `n` steps of every sample kind, 100 ms apart, closing a chunk every 0.5 s.
fn write_chunked_episode(path: &Path, n: u64) -> Vec<(u64, Sample)> {
    let config = RecorderConfig {
        flush_period_s: 0.5,
        ..Default::default()
    };
    let rec = EpisodeRecorder::create(path, &meta(3), config).unwrap();
    let mut written = Vec::new();
    for i in 0..n {
        for s in samples(i) {
            rec.record(i * 100_000_000, s.clone());
            written.push((i * 100_000_000, s));
        }
    }
    rec.finish(EpisodeResult {
        success: true,
        duration_s: n as f64 * 0.1,
        notes: "chunked".into(),
    })
    .unwrap();
    written
}

/// The top-level records of an MCAP file, read here independently of the reader under test:
/// (opcode, byte range).
fn top_level_records(bytes: &[u8]) -> Vec<(u8, std::ops::Range<usize>)> {
    let mut records = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        records.push((bytes[at], at..at + 9 + len));
        if bytes[at] == 0x02 {
            break;
        }
        at += 9 + len;
    }
    records
}

/// Messages in each chunk, counted with the mcap crate's own chunk reader.
fn messages_per_chunk(bytes: &[u8], chunks: &[std::ops::Range<usize>]) -> Vec<usize> {
    chunks
        .iter()
        .map(|r| {
            let mcap::records::Record::Chunk { header, data } =
                mcap::parse_record(0x06, &bytes[r.start + 9..r.end]).unwrap()
            else {
                panic!("not a chunk")
            };
            mcap::read::ChunkReader::new(header, &data)
                .unwrap()
                .filter(|r| matches!(r, Ok(mcap::records::Record::Message { .. })))
                .count()
        })
        .collect()
}

#[test]
fn single_bit_flips_are_detected_and_nothing_from_a_corrupt_chunk_is_kept() {
    use sono_record::reader::CorruptPlace;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    write_chunked_episode(&path, 30);
    let bytes = std::fs::read(&path).unwrap();
    let original = RawEpisode::parse(&path, &bytes).unwrap();
    assert!(original.status.is_complete(), "{}", original.status);
    let records = top_level_records(&bytes);
    let chunks: Vec<_> = records
        .iter()
        .filter(|(op, _)| *op == 0x06)
        .map(|(_, r)| r.clone())
        .collect();
    assert!(chunks.len() >= 5, "{} chunks", chunks.len());
    let per_chunk = messages_per_chunk(&bytes, &chunks);
    let before = |k: usize| per_chunk[..k].iter().sum::<usize>();
    assert_eq!(before(chunks.len()), original.messages.len());

    // Every bit of the first 64 bytes of chunks 0 and 3 (record prefix, header, zstd frame and block
    // headers), every 53rd bit of the chunk records and every 401st bit of the rest (both odd, so
    // all eight bit positions come up).
    let in_a_chunk = |byte: usize| chunks.iter().any(|r| r.contains(&byte));
    let mut flips: Vec<usize> = [0, 3]
        .iter()
        .flat_map(|&k| chunks[k].start * 8..(chunks[k].start + 64) * 8)
        .chain(
            (0..bytes.len() * 8)
                .step_by(53)
                .filter(|b| in_a_chunk(b / 8)),
        )
        .chain(
            (0..bytes.len() * 8)
                .step_by(401)
                .filter(|b| !in_a_chunk(b / 8)),
        )
        .collect();
    flips.sort_unstable();
    flips.dedup();

    let (mut in_chunks, mut chunk_localised, mut chunk_by_file_crc) = (0, 0, 0);
    let (mut outside, mut outside_detected) = (0, 0);
    for bit in flips {
        let mut flipped = bytes.clone();
        flipped[bit / 8] ^= 1 << (bit % 8);
        let read = RawEpisode::parse(&path, &flipped);
        let Some(k) = chunks.iter().position(|r| r.contains(&(bit / 8))) else {
            outside += 1;
            if read.map_or(true, |raw| !raw.status.is_complete()) {
                outside_detected += 1;
            }
            continue;
        };
        in_chunks += 1;
        // A flip inside chunk k: the file still opens (its header and metadata come first) ...
        let raw = read.unwrap_or_else(|e| panic!("bit {bit} in chunk {k}: {e}"));
        let corruption = raw
            .status
            .corruption()
            .unwrap_or_else(|| panic!("bit {bit} in chunk {k} not detected: {}", raw.status));
        match corruption.place {
            // ... and either the chunk it hit (or, for a flipped opcode read as the previous chunk's
            // message index, that chunk) is named, and exactly the messages before it are kept ...
            CorruptPlace::Chunk { index, .. } => {
                assert!(
                    index == k || index + 1 == k,
                    "bit {bit}: chunk {index} for {k}"
                );
                assert_eq!(
                    raw.messages[..],
                    original.messages[..before(index)],
                    "bit {bit}"
                );
                chunk_localised += 1;
            }
            // ... or a flipped opcode makes it another kind of record, and nothing from it is kept ...
            CorruptPlace::Record { .. } => {
                assert_eq!(corruption.offset_bytes, chunks[k].start as u64, "bit {bit}");
                assert_eq!(
                    raw.messages[..],
                    original.messages[..before(k)],
                    "bit {bit}"
                );
                chunk_localised += 1;
            }
            // ... or the flip left every message as written (zstd framing that decodes the same),
            // and only the data section's CRC tells.
            CorruptPlace::DataSection => {
                assert_eq!(raw.messages, original.messages, "bit {bit}");
                chunk_by_file_crc += 1;
            }
            CorruptPlace::Summary => panic!("bit {bit} in chunk {k} blamed on the summary"),
        }
    }
    // Measured here (30 steps of the 17 topics in 6 chunks, a 47 KB file): 4932 of 4932 flips inside
    // chunk records detected, 4905 of them at the chunk they hit and 27 (zstd frame and block header
    // bits, and a few bits deep in the stream, that decode to the same bytes) by the data section's
    // CRC; 423 of 423 flips outside the chunks detected. (Before chunk CRCs were checked, 19 in 20 flips read as
    // good, as the issue measured.)
    println!(
        "{} bytes, {} chunks: {in_chunks} flips inside chunk records, {chunk_localised} localised \
         to their chunk, {chunk_by_file_crc} by the data-section CRC; {outside_detected} of \
         {outside} outside chunks detected",
        bytes.len(),
        chunks.len()
    );
    assert_eq!(chunk_localised + chunk_by_file_crc, in_chunks);
    assert!(chunk_by_file_crc * 100 < in_chunks, "{chunk_by_file_crc}");
    assert_eq!(outside_detected, outside);
}

#[test]
fn recover_of_a_corrupt_file_keeps_exactly_the_chunks_before_the_corrupt_one() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    write_chunked_episode(&good, 30);
    let bytes = std::fs::read(&good).unwrap();
    let chunks: Vec<_> = top_level_records(&bytes)
        .into_iter()
        .filter(|(op, _)| *op == 0x06)
        .map(|(_, r)| r)
        .collect();
    let per_chunk = messages_per_chunk(&bytes, &chunks);
    let kept: usize = per_chunk[..2].iter().sum();
    // One bit of chunk 2's CRC (after the record prefix, its start and end time and its size).
    let mut bad_bytes = bytes.clone();
    bad_bytes[chunks[2].start + 9 + 24] ^= 0x10;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bad_bytes).unwrap();

    // Replay, the app and the loader open episodes with Episode::open: refused, in one line naming
    // the file, the chunk, where it is and what it claimed.
    let e = Episode::open(&bad).unwrap_err().to_string();
    assert!(
        e.contains("bad.mcap")
            && e.contains("chunk 2 (log time")
            && e.contains(&format!("at byte {}", chunks[2].start))
            && e.contains("CRC mismatch")
            && !e.contains('\n'),
        "{e}"
    );
    let e = DataLoader::open(dir.path(), LoaderConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.mcap") && e.contains("chunk 2"), "{e}");

    let out = dir.path().join("fixed.mcap");
    let report = recover(&bad, &out).unwrap();
    assert_eq!((report.messages, report.chunks), (kept, 2));
    assert!(report.input.corruption().is_some(), "{}", report.input);
    assert!(report.to_string().contains("chunk 2"), "{report}");
    let fixed = Episode::open(&out).unwrap();
    let whole = Episode::open(&good).unwrap();
    assert!(fixed.status.is_complete(), "{}", fixed.status);
    assert_eq!(fixed.samples.len(), kept);
    for ((ta, a), (tb, b)) in fixed.samples.iter().zip(&whole.samples) {
        assert_eq!(ta, tb);
        assert!(same(a, b));
    }
    let result = fixed.result.unwrap();
    assert!(
        !result.success && result.notes.contains("chunk 2"),
        "{result:?}"
    );
}

#[test]
fn recover_refuses_to_write_onto_its_input_by_any_name() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("x.mcap");
    write_episode(&input, 3);
    let original = std::fs::read(&input).unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    let symlink = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&input, &symlink).unwrap();
    let hard = dir.path().join("hard.mcap");
    std::fs::hard_link(&input, &hard).unwrap();
    let names = [
        input.clone(),
        dir.path().join(".").join("x.mcap"),
        dir.path().join("sub").join("..").join("x.mcap"),
        symlink.clone(),
        hard.clone(),
    ];
    for output in &names {
        let e = recover(&input, output).unwrap_err().to_string();
        assert!(
            e.contains("never onto its input"),
            "{}: {e}",
            output.display()
        );
        // And the other way round: the link as input, the file as output.
        let e = recover(output, &input).unwrap_err().to_string();
        assert!(
            e.contains("never onto its input"),
            "{}: {e}",
            output.display()
        );
    }
    assert_eq!(std::fs::read(&input).unwrap(), original);
    assert!(std::fs::symlink_metadata(&symlink).unwrap().is_symlink());
    // Nothing else was left in the folder (no temporary file).
    let mut left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    left.sort();
    assert_eq!(left, ["hard.mcap", "link.mcap", "sub", "x.mcap"]);
    // A recovery that fails leaves what was at the output as it was, and no temporary file: here the
    // rename onto a folder fails once the new file is complete, and a text file fails at once.
    let e = recover(&input, &dir.path().join("sub"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sub"), "{e}");
    assert!(dir.path().join("sub").is_dir());
    let copy = dir.path().join("copy.mcap");
    std::fs::write(&copy, "keep me").unwrap();
    let text = dir.path().join("sub").join("notes.txt");
    std::fs::write(&text, "not an mcap file").unwrap();
    assert!(recover(&text, &copy).is_err());
    assert_eq!(std::fs::read_to_string(&copy).unwrap(), "keep me");
    let names = |d: &Path| {
        let mut v: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        names(dir.path()),
        ["copy.mcap", "hard.mcap", "link.mcap", "sub", "x.mcap"]
    );
    assert_eq!(names(&dir.path().join("sub")), ["notes.txt"]);
    // Another name is fine, and replaces what was there.
    recover(&symlink, &copy).unwrap();
    assert!(Episode::open(&copy).unwrap().status.is_complete());
}

#[test]
fn an_endless_or_lying_input_ends_promptly_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    // /dev/zero never ends: its first 8 bytes are not the magic, and that is as far as it is read.
    let zero = Path::new("/dev/zero");
    let e = Episode::open(zero).unwrap_err().to_string();
    assert!(e.contains("/dev/zero") && e.contains("bad magic"), "{e}");
    let out = dir.path().join("out.mcap");
    let e = recover(zero, &out).unwrap_err().to_string();
    assert!(e.contains("bad magic"), "{e}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no output, no temporary file"
    );

    // A length field claiming a terabyte, and a metadata string claiming 4 GB inside a short record:
    // refused (corrupt) without allocating them; what came before is kept.
    let good = dir.path().join("good.mcap");
    write_episode(&good, 3);
    let bytes = std::fs::read(&good).unwrap();
    let records = top_level_records(&bytes);
    let first_chunk = records
        .iter()
        .find(|(op, _)| *op == 0x06)
        .unwrap()
        .1
        .clone();
    let mut huge = bytes.clone();
    huge[first_chunk.start + 1..first_chunk.start + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let raw = RawEpisode::parse(&good, &huge).unwrap();
    let c = raw.status.corruption().expect("corrupt");
    assert!(c.reason.contains("limit") && c.verified_chunks == 0, "{c}");
    let metadata = records
        .iter()
        .find(|(op, _)| *op == 0x0C)
        .unwrap()
        .1
        .clone();
    let mut long_name = bytes.clone();
    long_name[metadata.start + 9..metadata.start + 13]
        .copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    let raw = RawEpisode::parse(&good, &long_name).unwrap();
    let c = raw.status.corruption().expect("corrupt");
    assert!(c.reason.contains("runs past the record"), "{c}");
}

/// A disk that fills after `capacity` bytes: a write past it writes what fits, then fails with
/// ENOSPC; rewriting bytes already there (the chunk header the writer patches) works.
#[derive(Clone)]
struct FullDisk {
    bytes: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
    position: usize,
    capacity: usize,
}

impl FullDisk {
    fn new(capacity: usize) -> Self {
        Self {
            bytes: Default::default(),
            position: 0,
            capacity,
        }
    }

    fn contents(&self) -> Vec<u8> {
        self.bytes.lock().unwrap().clone()
    }
}

impl std::io::Write for FullDisk {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = buf.len().min(self.capacity.saturating_sub(self.position));
        if n == 0 && !buf.is_empty() {
            return Err(std::io::Error::from_raw_os_error(28));
        }
        let mut bytes = self.bytes.lock().unwrap();
        if bytes.len() < self.position + n {
            bytes.resize(self.position + n, 0);
        }
        bytes[self.position..self.position + n].copy_from_slice(&buf[..n]);
        self.position += n;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl std::io::Seek for FullDisk {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        let len = self.bytes.lock().unwrap().len() as i64;
        self.position = match pos {
            std::io::SeekFrom::Start(p) => p as i64,
            std::io::SeekFrom::End(d) => len + d,
            std::io::SeekFrom::Current(d) => self.position as i64 + d,
        } as usize;
        Ok(self.position as u64)
    }
}

/// Writes steps to `w` until it fails, closing a chunk every 4 steps. Returns the messages written,
/// how many were in closed chunks, and the error.
fn write_until_full(
    w: &mut sono_record::writer::EpisodeWriter,
) -> (Vec<(u64, Sample)>, usize, Option<RecordError>) {
    let mut written = Vec::new();
    let mut closed = 0;
    for i in 0..60 {
        for s in samples(i) {
            if let Err(e) = w.write(i * 100_000_000, &s) {
                return (written, closed, Some(e));
            }
            written.push((i * 100_000_000, s));
        }
        if i % 4 == 3 {
            if let Err(e) = w.flush() {
                return (written, closed, Some(e));
            }
            closed = written.len();
        }
    }
    (written, closed, None)
}

#[test]
fn a_full_disk_stops_the_recorder_and_leaves_every_closed_chunk_readable() {
    use sono_record::writer::{EpisodeWriter, RecorderStatus};
    let dir = tempfile::tempdir().unwrap();
    let label = dir.path().join("full.mcap");
    let config = RecorderConfig {
        flush_period_s: 1e9,
        ..Default::default()
    };
    // How large the file is on a disk with room to spare.
    let roomy = FullDisk::new(usize::MAX);
    let mut w =
        EpisodeWriter::with_sink(&label, Box::new(roomy.clone()), &meta(5), config).unwrap();
    let (all, _, error) = write_until_full(&mut w);
    assert!(error.is_none());
    w.finish(&EpisodeResult::default()).unwrap();
    let full_bytes = roomy.contents().len();

    // Disks that fill at 24 points through the file: inside chunks, their headers, their indexes,
    // the summary.
    let mut cut_inside_a_chunk = 0;
    for k in 1..=24 {
        let capacity = 2000 + (full_bytes - 2000) * k / 25;
        let disk = FullDisk::new(capacity);
        let mut w =
            EpisodeWriter::with_sink(&label, Box::new(disk.clone()), &meta(5), config).unwrap();
        let (written, closed, error) = write_until_full(&mut w);
        let error = match error {
            Some(e) => {
                // The writer stopped and says so; later calls fail, and do not panic.
                let RecorderStatus::Failed(_) = w.status() else {
                    panic!("{:?}", w.status())
                };
                assert!(w.write(0, &samples(0)[0]).is_err() && w.flush().is_err());
                assert!(w.finish(&EpisodeResult::default()).is_err());
                e
            }
            // The disk filled while the summary was written.
            None => w.finish(&EpisodeResult::default()).unwrap_err(),
        }
        .to_string();
        assert!(
            error.contains("full.mcap") && error.contains("No space left on device"),
            "{error}"
        );

        let bytes = disk.contents();
        assert!(bytes.len() <= capacity);
        let raw = RawEpisode::parse(&label, &bytes).unwrap();
        let cut = raw
            .status
            .cut_short()
            .unwrap_or_else(|| panic!("capacity {capacity}: {}", raw.status));
        cut_inside_a_chunk += usize::from(cut.reason.contains("chunk"));
        // Every closed chunk is there (and perhaps the chunk whose index was being written), in order.
        assert!(
            raw.messages.len() >= closed && raw.messages.len() <= written.len(),
            "capacity {capacity}: {} of {closed} closed",
            raw.messages.len()
        );
        for (m, (t, _)) in raw.messages.iter().zip(&all) {
            assert_eq!(m.log_time_ns, *t);
        }
        // And recover indexes them.
        let file = dir.path().join(format!("full{k}.mcap"));
        std::fs::write(&file, &bytes).unwrap();
        let out = dir.path().join(format!("fixed{k}.mcap"));
        let report = recover(&file, &out).unwrap();
        assert_eq!(report.messages, raw.messages.len());
        assert!(Episode::open(&out).unwrap().status.is_complete());
    }
    assert!(cut_inside_a_chunk > 6, "{cut_inside_a_chunk}");

    // The recorder thread: the pipeline sees the failure in finish (and in status while recording).
    let disk = FullDisk::new(full_bytes / 2);
    let rec = EpisodeRecorder::with_sink(&label, Box::new(disk), &meta(5), config).unwrap();
    assert_eq!(rec.status(), RecorderStatus::Recording);
    for i in 0..60 {
        for s in samples(i) {
            rec.record(i * 100_000_000, s);
        }
        rec.flush();
    }
    let e = rec
        .finish(EpisodeResult::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("No space left on device") && e.contains("readable up to its last closed chunk"),
        "{e}"
    );
}

#[test]
fn the_size_ceiling_closes_a_valid_indexed_file_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.mcap");
    // Small ceilings: the file stays within each; the reserve for the open chunk (bounded as if
    // incompressible) and the summary is a larger share of a small file.
    for max_file_bytes in [12_000, 25_000, 40_000] {
        let config = RecorderConfig {
            flush_period_s: 0.25,
            max_file_bytes,
            ..Default::default()
        };
        let rec = EpisodeRecorder::create(&path, &meta(4), config).unwrap();
        for i in 0..100 {
            for s in samples(i) {
                rec.record(i * 100_000_000, s);
            }
        }
        let stats = rec.finish(EpisodeResult::default()).unwrap();
        assert!(stats.stopped.is_some() && stats.dropped > 0);
        assert!(std::fs::metadata(&path).unwrap().len() <= max_file_bytes);
        assert!(Episode::open(&path).unwrap().status.is_complete());
    }
    let max_file_bytes = 60_000;
    let config = RecorderConfig {
        flush_period_s: 0.25,
        max_file_bytes,
        ..Default::default()
    };
    let rec = EpisodeRecorder::create(&path, &meta(4), config).unwrap();
    let steps = 400;
    for i in 0..steps {
        for s in samples(i) {
            rec.record(i * 100_000_000, s);
        }
    }
    let stats = rec
        .finish(EpisodeResult {
            success: true,
            duration_s: 40.0,
            notes: "not written: the ceiling closed the file first".into(),
        })
        .unwrap();
    assert_eq!(
        stats.stopped,
        Some(StopReason::SizeCeiling { max_file_bytes })
    );
    assert_eq!(
        stats.messages + stats.dropped,
        steps * samples(0).len() as u64
    );
    assert!(stats.dropped > 0);
    let bytes = std::fs::read(&path).unwrap();
    // Within the ceiling, and not far below it.
    assert!(
        bytes.len() as u64 <= max_file_bytes && bytes.len() as u64 > max_file_bytes * 3 / 4,
        "{} bytes",
        bytes.len()
    );
    let summary = mcap::Summary::read(&bytes).unwrap().expect("indexed");
    assert_eq!(summary.stats.unwrap().message_count, stats.messages);
    let raw = RawEpisode::parse(&path, &bytes).unwrap();
    assert!(raw.status.is_complete(), "{}", raw.status);
    assert_eq!(
        raw.metadata("episode_result").unwrap()["stopped"],
        "size_ceiling"
    );
    let ep = Episode::open(&path).unwrap();
    assert_eq!(ep.samples.len() as u64, stats.messages);
    let result = ep.result.unwrap();
    assert!(
        !result.success && result.notes.contains("size ceiling"),
        "{result:?}"
    );
}
