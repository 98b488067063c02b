//! Episodes written and read back: values, schemas read by independent decoders, a recorder killed
//! mid-episode and its recovery, the training loader.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::Deserialize;
use sono_control::target::Action;
use sono_record::loader::{DataLoader, LoaderConfig, Part};
use sono_record::messages::{
    ControllerMode, DriveMode, FrameTransform, Image, JointState, LogLevel, LogLine, OperatorInput,
    Pixels, Sample,
};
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

/// NaN != NaN: compare images bit for bit.
fn same(a: &Sample, b: &Sample) -> bool {
    match (a, b) {
        (Sample::WristDepth(x), Sample::WristDepth(y)) => {
            let bits = |i: &Image| match &i.pixels {
                Pixels::Depth32F(v) => v.iter().map(|d| d.to_bits()).collect::<Vec<_>>(),
                _ => vec![],
            };
            x.width == y.width && bits(x) == bits(y)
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
    use base64::Engine;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    write_episode(&path, 12);
    let bytes = std::fs::read(&path).unwrap();

    // The mcap crate's indexed reader: summary, chunk indexes, statistics and metadata index.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, 12 * 13);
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
                    "geometry_msgs/msg/WrenchStamped" => {
                        let w: RosWrenchStamped = cdr::deserialize(&m.data).unwrap();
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
                    "foxglove.RawImage" => {
                        time_ok(&v["timestamp"], t);
                        let (w, h) = (v["width"].as_u64().unwrap(), v["height"].as_u64().unwrap());
                        let step = v["step"].as_u64().unwrap();
                        let data = base64::engine::general_purpose::STANDARD
                            .decode(v["data"].as_str().unwrap())
                            .unwrap();
                        assert_eq!(data.len() as u64, step * h);
                        let bpp = match v["encoding"].as_str().unwrap() {
                            "mono8" => 1,
                            "rgb8" => 3,
                            "32FC1" => 4,
                            e => panic!("encoding {e}"),
                        };
                        assert_eq!(step, w * bpp);
                    }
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
    assert!(w.observations[0].t_ns < w.observations[1].t_ns);
    assert!(w.observations[1].ultrasound.is_some() && w.observations[1].wrench.is_some());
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
    // Measured here (30 steps in 6 chunks, a 39 KB file): 4349 of 4349 flips inside chunk records
    // detected, 4328 of them at the chunk they hit and 21 (zstd frame and block header bits, and a
    // few bits deep in the stream, that decode to the same bytes) by the data section's CRC; 338 of
    // 338 flips outside the chunks detected. (Before chunk CRCs were checked, 19 in 20 flips read as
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
    assert_eq!(stats.messages + stats.dropped, steps * 13);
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
