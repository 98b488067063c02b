//! Episodes written and read back: values, schemas read by independent decoders, a recorder killed
//! mid-episode and its recovery, the training loader.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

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
    assert!(ep.complete && ep.truncated.is_none(), "{:?}", ep.truncated);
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
#[test]
fn crash_child() {
    let Ok(path) = std::env::var("SONO_RECORD_CRASH_CHILD") else {
        return;
    };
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
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

#[test]
fn a_killed_recorder_leaves_a_file_readable_to_its_last_chunk_and_recover_indexes_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crashed.mcap");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "crash_child",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("SONO_RECORD_CRASH_CHILD", &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut last_flushed_ns = 0;
    let mut flushes = 0;
    while flushes < 4 {
        let line = lines
            .next()
            .expect("the child reports its flushes")
            .unwrap();
        if let Some(t) = line.strip_prefix("flushed ") {
            last_flushed_ns = t.parse().unwrap();
            flushes += 1;
        }
    }
    // SIGKILL: no destructor, no footer, perhaps half a chunk on disk.
    child.kill().unwrap();
    child.wait().unwrap();

    let ep = Episode::open(&path).unwrap();
    assert!(!ep.complete && ep.truncated.is_some() && ep.result.is_none());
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
    assert!(!report.was_complete && report.messages == ep.samples.len());
    let bytes = std::fs::read(&fixed).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("indexed");
    assert_eq!(
        summary.stats.unwrap().message_count as usize,
        ep.samples.len()
    );
    let back = Episode::open(&fixed).unwrap();
    assert!(back.complete && back.truncated.is_none());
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
            assert!(!raw.complete);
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
