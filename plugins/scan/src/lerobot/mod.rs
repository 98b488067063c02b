//! Episodes as a LeRobot v3.0 data set (`export lerobot`): the layout LeRobot's `LeRobotDataset`
//! reads from a local folder, written with the `parquet` and `arrow` crates.
//!
//! ```text
//! meta/info.json                          codebase_version "v3.0", fps, the features
//! meta/tasks.parquet                      task_index, with the task string as the pandas index
//! meta/episodes/chunk-000/file-000.parquet  each episode's length, task and rows
//! meta/stats.json                         per feature: min, max, mean, std, count, q01 ... q99
//! data/chunk-000/file-NNN.parquet         one row per decision (a new file past 100 MB)
//! meta/sonodojo.json                      where the episodes came from (LeRobot reads no such file)
//! ```
//!
//! A row is one decision of an episode ([`sono_record::loader::episode_steps`], `--fps 10`): the
//! observation a live policy had, and the action it took; or, `--fps 30`, one instant of a 30 Hz
//! clock from the first decision on ([`sono_record::loader::episode_on_clock`]) with the newest frame
//! and the decision in effect, its move scaled to the row's third of it (episodes recorded with every
//! frame, `--detail full`). Rows before the first ultrasound and wrist frames (in the approach) have
//! no images and are left out, and counted. The images are inline PNG (`struct<bytes, path>`, the HF
//! `datasets` Image); `observation.state` and `action` are fixed-size float32 lists whose layout
//! [`STATE_NAMES`] and [`ACTION_NAMES`] give (the `names` in `info.json`). SI units, world and probe
//! frames as recorded.
//!
//! `--shard I/N` exports the folder's episodes `k` with `k % N == I`; [`merge`] puts the shards' data
//! sets together into the unsharded export, byte for byte (`writer::DatasetWriter` writes both).

mod merge;
mod writer;

pub use merge::merge;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, bail};
use sono_decide::{RgbdImage, Task, UltrasoundImage};
use sono_record::loader::{Step, episode_on_clock, episode_steps};
use sono_record::messages::Pixels;
use sono_record::reader::Episode;
pub use writer::ImageLevels;
use writer::{DatasetEpisode, DatasetImage, DatasetRow, DatasetWriter, Written};

pub const CODEBASE_VERSION: &str = "v3.0";
/// LeRobot's defaults: files per chunk folder, and the size past which a data file is closed.
pub const CHUNKS_SIZE: usize = 1000;
pub const DATA_FILES_SIZE_MB: usize = 100;
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

pub const ULTRASOUND_KEY: &str = "observation.images.ultrasound";
pub const WRIST_KEY: &str = "observation.images.wrist";
pub const STATE_KEY: &str = "observation.state";
pub const ACTION_KEY: &str = "action";

/// `observation.state`: the probe pose from the arm's kinematics (world frame), the compensated
/// contact wrench (probe frame, patient on probe; zeros before the payload is calibrated), the joints.
pub const STATE_NAMES: [&str; 20] = [
    "probe_x_m",
    "probe_y_m",
    "probe_z_m",
    "probe_qx",
    "probe_qy",
    "probe_qz",
    "probe_qw",
    "force_x_n",
    "force_y_n",
    "force_z_n",
    "torque_x_nm",
    "torque_y_nm",
    "torque_z_nm",
    "joint_1_rad",
    "joint_2_rad",
    "joint_3_rad",
    "joint_4_rad",
    "joint_5_rad",
    "joint_6_rad",
    "joint_7_rad",
];

/// `action`: the probe's move in its own frame over the decision (`probe_from_next_probe`: a
/// translation and a rotation vector) and the wrench asked of the contact (probe frame).
pub const ACTION_NAMES: [&str; 12] = [
    "delta_x_m",
    "delta_y_m",
    "delta_z_m",
    "delta_rx_rad",
    "delta_ry_rad",
    "delta_rz_rad",
    "desired_force_x_n",
    "desired_force_y_n",
    "desired_force_z_n",
    "desired_torque_x_nm",
    "desired_torque_y_nm",
    "desired_torque_z_nm",
];

/// The task string of an episode of `task` (LeRobot's language instruction).
pub fn task_text(task: Task) -> &'static str {
    match task {
        Task::Carotid => {
            "Scan the carotid artery transversely from the lower neck to the bifurcation"
        }
        Task::Liver => "Find the eight standard planes of the liver",
    }
}

/// `observation.state` of a step ([`STATE_NAMES`]).
pub fn state_of(step: &Step) -> [f32; 20] {
    let s = &step.observation.sensed;
    let t = s.world_from_probe.translation.vector;
    let q = s.world_from_probe.rotation.quaternion();
    let w = s.wrench_probe.unwrap_or_default();
    let mut v = [0.0f32; 20];
    let values = [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
        .into_iter()
        .chain(w.force_n.iter().copied())
        .chain(w.torque_nm.iter().copied())
        .chain(s.q_rad.iter().copied());
    for (slot, x) in v.iter_mut().zip(values) {
        *slot = x as f32;
    }
    v
}

/// `action` of a step ([`ACTION_NAMES`]) over `fraction` of its decision: the move scaled (as at a
/// constant rate: a 30 fps row has a third of its 10 Hz decision's), the wrench asked as it is.
pub fn action_of(step: &Step, fraction: f64) -> [f32; 12] {
    let a = &step.action;
    let t = a.probe_delta.translation.vector * fraction;
    let r = a.probe_delta.rotation.scaled_axis() * fraction;
    let w = &a.desired_wrench_probe;
    let mut v = [0.0f32; 12];
    let values = t
        .iter()
        .chain(r.iter())
        .chain(w.force_n.iter())
        .chain(w.torque_nm.iter())
        .copied();
    for (slot, x) in v.iter_mut().zip(values) {
        *slot = x as f32;
    }
    v
}

/// What an export wrote.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ExportReport {
    pub out: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    pub tasks: Vec<String>,
    pub data_files: usize,
    /// Rows left out for want of an ultrasound or wrist frame (the approach's).
    pub rows_without_frames: usize,
    /// Files of the folder with no decision to export, and why.
    pub skipped: Vec<(String, String)>,
}

impl ExportReport {
    fn of(out: &Path, written: Written, provenance: &Provenance) -> Self {
        Self {
            out: out.to_path_buf(),
            episodes: written.episodes,
            frames: written.frames,
            tasks: written.tasks,
            data_files: written.data_files,
            rows_without_frames: provenance.rows_without_frames,
            skipped: provenance
                .skipped
                .iter()
                .map(|(_, file, why)| (file.clone(), why.clone()))
                .collect(),
        }
    }
}

impl std::fmt::Display for ExportReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "LeRobot v3.0 data set in {}: {} episodes, {} frames, {} tasks, {} data files ({} rows \
             before the first frames left out)",
            self.out.display(),
            self.episodes,
            self.frames,
            self.tasks.len(),
            self.data_files,
            self.rows_without_frames
        )?;
        for (file, why) in &self.skipped {
            writeln!(f, "skipped {file}: {why}")?;
        }
        Ok(())
    }
}

/// A decision with both its frames.
struct Row {
    step: Step,
    ultrasound: Arc<UltrasoundImage>,
    wrist: Arc<RgbdImage>,
}

/// One episode's exportable rows, and the decisions left out for want of a frame.
struct EpisodeRows {
    task: Task,
    rows: Vec<Row>,
    without_frames: usize,
}

/// The rows of the episode at `path` at `fps` that have both frames (none: nothing to export): its
/// decisions (10), or its instants on a clock of the frame rate (30), which must then find a new
/// frame at nearly every instant.
fn rows_of(path: &Path, fps: u32) -> Result<EpisodeRows> {
    let episode = Episode::open(path)?;
    let task: Task = episode
        .meta
        .task
        .parse()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let steps = if fps == 10 {
        episode_steps(&episode)?.steps
    } else {
        episode_on_clock(&episode, f64::from(fps))?.steps
    };
    let total = steps.len();
    let rows: Vec<Row> = steps
        .into_iter()
        .filter_map(|step| {
            let ultrasound = step.observation.ultrasound.clone()?;
            let wrist = step.observation.wrist.clone()?;
            Some(Row {
                step,
                ultrasound,
                wrist,
            })
        })
        .collect();
    if fps != 10 && !rows.is_empty() {
        let mut frames: Vec<u64> = rows.iter().map(|r| r.ultrasound.index).collect();
        frames.dedup();
        // Fewer new frames than 4 rows in 5: the episode holds frames only where a decision saw
        // them, and rows would repeat a frame.
        if frames.len() * 5 < rows.len() * 4 {
            let span_s = rows.len() as f64 / f64::from(fps);
            bail!(
                "{}: --fps {fps} needs a frame per row, and the episode has about {:.0} frames a \
                 second (recorded at `--detail dataset`, which keeps only the frames a decision \
                 sees?); export it at --fps 10, or record with `collect --detail full`",
                path.display(),
                frames.len() as f64 / span_s
            );
        }
    }
    Ok(EpisodeRows {
        task,
        without_frames: total - rows.len(),
        rows,
    })
}

/// Where a data set's episodes came from (`meta/sonodojo.json`; LeRobot reads no such file): the
/// shard, each episode's file and its position in the folder, the files left out. A merge of shard
/// exports orders their episodes by that position.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    pub shard: crate::shard::Shard,
    pub fps: u32,
    /// Episode files in the exported folder (every shard's).
    pub folder_episodes: usize,
    /// Each exported episode's position in the folder and its file name, by episode index.
    pub episodes: Vec<(u64, String)>,
    /// Files with nothing to export (position, file name, why).
    pub skipped: Vec<(u64, String, String)>,
    /// Rows left out for want of an ultrasound or wrist frame (before the first ones).
    pub rows_without_frames: usize,
    /// A shard's: each episode's image levels, so that a merge makes the stats without decoding.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub image_levels: Vec<ImageLevels>,
}

/// The provenance file, relative to the data set.
pub const PROVENANCE_PATH: &str = "meta/sonodojo.json";

/// The rates an export writes: the decisions (10 Hz), or the ultrasound frames of a full recording
/// (30 Hz).
pub const EXPORT_FPS: [u32; 2] = [10, 30];

/// Writes the episodes of `dir` (its `.mcap` files, by name) of shard `shard` (episode `k` of the
/// folder is shard `k % N`'s) as a LeRobot v3.0 data set into `out` (created; an earlier export there
/// is replaced, a folder of other files refused), one row per decision (`fps` 10) or per ultrasound
/// frame (`fps` 30, of episodes recorded with every frame: `--detail full`).
pub fn export(
    dir: &Path,
    out: &Path,
    fps: u32,
    shard: crate::shard::Shard,
) -> Result<ExportReport> {
    if !EXPORT_FPS.contains(&fps) {
        bail!(
            "--fps {fps}: a row is a decision (--fps 10) or an ultrasound frame (--fps 30); no other \
             rate is built"
        );
    }
    let files = sono_record::reader::episode_paths(dir)?;
    let mut provenance = Provenance {
        shard,
        fps,
        folder_episodes: files.len(),
        ..Provenance::default()
    };
    let mut writer = DatasetWriter::create(out, !shard.is_whole())?;
    for (key, path) in files.iter().enumerate() {
        let key = key as u64;
        if !shard.holds(key) {
            continue;
        }
        let source = file_name(path);
        let rows = rows_of(path, fps)?;
        provenance.rows_without_frames += rows.without_frames;
        if rows.rows.is_empty() {
            let why = if rows.without_frames == 0 {
                "no decision recorded"
            } else {
                "no decision with frames"
            };
            provenance.skipped.push((key, source, why.into()));
            continue;
        }
        let t0 = rows.rows[0].step.observation.sensed.time_s;
        // The share of a decision's move that falls in one row.
        let fraction = 1.0 / (f64::from(fps) * sono_decide::DECISION_PERIOD_S);
        let dataset_rows = rows
            .rows
            .iter()
            .map(|row| {
                let (u, w) = (&row.ultrasound, &row.wrist);
                Ok(DatasetRow {
                    ultrasound: DatasetImage::encode(
                        u.width,
                        u.height,
                        Pixels::Mono8(u.pixels.clone()),
                    )?,
                    wrist: DatasetImage::encode(w.width, w.height, Pixels::Rgb8(w.rgb.clone()))?,
                    state: state_of(&row.step),
                    action: action_of(&row.step, fraction),
                    timestamp: (row.step.observation.sensed.time_s - t0) as f32,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        provenance.episodes.push((key, source.clone()));
        writer.push(DatasetEpisode {
            key,
            source,
            task: task_text(rows.task).to_string(),
            rows: dataset_rows,
            levels: None,
        })?;
    }
    if writer.is_empty() {
        bail!(
            "{}: no episode with decisions to export in shard {shard} ({} files skipped)",
            dir.display(),
            provenance.skipped.len()
        );
    }
    let written = writer.finish(fps, provenance.clone())?;
    Ok(ExportReport::of(out, written, &provenance))
}

/// A file's name, as the provenance keeps it.
fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EvalPlan, evaluate};
    use crate::policies::PolicyRegistry;
    use crate::shard::Shard;
    use serde_json::{Value, json};
    use sono_sim::subject::Split;

    /// Two carotid episodes of the `hold` policy on validation subjects (1 s driven each), recorded
    /// by `eval --record` into `dir`.
    fn record_two(dir: &Path) {
        let plan = EvalPlan {
            task: Task::Carotid,
            methods: vec!["hold".into()],
            split: Split::Val,
            trials: 2,
            first_subject_seed: 5,
            max_driven_s: 1.0,
            record: Some(dir.to_path_buf()),
            shard: crate::shard::Shard::WHOLE,
        };
        evaluate(&plan, &PolicyRegistry::builtin(), 1, |_| {}).unwrap();
    }

    fn f32_of(v: &Value) -> f32 {
        v.as_f64().unwrap() as f32
    }

    #[test]
    fn episodes_export_to_lerobot_v3_and_read_back_in_pyarrow_equal_to_the_mcap() {
        let dir = tempfile::tempdir().unwrap();
        let episodes_dir = dir.path().join("episodes");
        record_two(&episodes_dir);
        let out = dir.path().join("dataset");
        let report = export(&episodes_dir, &out, 10, Shard::WHOLE).unwrap();
        assert_eq!((report.episodes, report.data_files), (2, 1), "{report}");
        assert!(report.skipped.is_empty(), "{report}");

        let read = crate::read_with_python(
            "read_lerobot.py",
            "pyarrow, pandas, PIL",
            "pyarrow pandas pillow",
            &out,
        );

        // The layout.
        let files: Vec<&str> = read["files"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f.as_str().unwrap())
            .collect();
        assert_eq!(
            files,
            [
                "data/chunk-000/file-000.parquet",
                "meta/episodes/chunk-000/file-000.parquet",
                "meta/info.json",
                "meta/sonodojo.json",
                "meta/stats.json",
                "meta/tasks.parquet",
            ]
        );
        let info = &read["info"];
        assert_eq!(info["codebase_version"], "v3.0");
        assert_eq!(info["fps"], 10);
        assert_eq!(info["total_episodes"], 2);
        assert_eq!(info["total_tasks"], 1);
        assert_eq!(info["total_frames"].as_u64(), Some(report.frames as u64));
        assert_eq!(info["features"][STATE_KEY]["names"][0], "probe_x_m");
        assert_eq!(info["features"][ACTION_KEY]["shape"], json!([12]));

        // The tasks as LeRobot loads them: the string is the pandas index.
        let text = task_text(Task::Carotid);
        assert_eq!(read["tasks"]["index_name"], "task");
        assert_eq!(read["tasks"]["by_index"], json!([text]));
        assert_eq!(read["tasks"]["task_index"], json!([0]));

        // The schema.
        let fields = &read["data"]["data/chunk-000/file-000.parquet"]["fields"];
        assert_eq!(
            fields[ULTRASOUND_KEY],
            "struct<bytes: binary, path: string>"
        );
        assert_eq!(fields[STATE_KEY], "fixed_size_list<item: float>[20]");
        assert_eq!(fields[ACTION_KEY], "fixed_size_list<item: float>[12]");
        assert_eq!(fields["timestamp"], "float");
        assert_eq!(fields["index"], "int64");
        let hf = &read["data"]["data/chunk-000/file-000.parquet"]["huggingface"];
        assert_eq!(hf["info"]["features"][WRIST_KEY]["_type"], "Image");

        // Every row against the MCAP's decisions: values, images, indices.
        let rows = read["rows"].as_array().unwrap();
        let episode_rows = read["episodes"]["rows"].as_array().unwrap();
        let mut global = 0usize;
        for (e, path) in sono_record::reader::episode_paths(&episodes_dir)
            .unwrap()
            .iter()
            .enumerate()
        {
            let exported = rows_of(path, 10).unwrap();
            let n = exported.rows.len();
            assert!(n >= 5, "{n} decisions with frames");
            let meta = &episode_rows[e];
            assert_eq!(meta["episode_index"], e);
            assert_eq!(meta["length"], n);
            assert_eq!(meta["tasks"], json!([text]));
            assert_eq!(meta["dataset_from_index"], global);
            assert_eq!(meta["dataset_to_index"], global + n);
            assert_eq!(read["rows_per_episode"][e.to_string()], n);
            let t0 = exported.rows[0].step.observation.sensed.time_s;
            for (
                k,
                Row {
                    step,
                    ultrasound: u,
                    wrist: w,
                },
            ) in exported.rows.iter().enumerate()
            {
                let row = &rows[global + k];
                assert_eq!(row["episode_index"], e);
                assert_eq!(row["frame_index"], k);
                assert_eq!(row["index"], global + k);
                assert_eq!(row["task_index"], 0);
                let state: Vec<f32> = row[STATE_KEY]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(f32_of)
                    .collect();
                assert_eq!(state, state_of(step));
                let action: Vec<f32> = row[ACTION_KEY]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(f32_of)
                    .collect();
                assert_eq!(action, action_of(step, 1.0));
                // Bit for bit, as written.
                assert_eq!(
                    f32_of(&row["timestamp"]).to_bits(),
                    ((step.observation.sensed.time_s - t0) as f32).to_bits()
                );
                let sum = |p: &[u8]| p.iter().map(|&v| u64::from(v)).sum::<u64>();
                let us = &row[ULTRASOUND_KEY];
                assert_eq!(
                    (us["format"].as_str(), us["mode"].as_str()),
                    (Some("PNG"), Some("L"))
                );
                assert_eq!(us["size"], json!([u.width, u.height]));
                assert_eq!(us["sum"].as_u64(), Some(sum(&u.pixels)));
                let wr = &row[WRIST_KEY];
                assert_eq!(wr["mode"], "RGB");
                assert_eq!(wr["size"], json!([w.width, w.height]));
                assert_eq!(wr["sum"].as_u64(), Some(sum(&w.rgb)));
            }
            global += n;
        }
        assert_eq!(rows.len(), global);

        // The stats: every feature, the images per channel in [0, 1].
        let stats = &read["stats"];
        for key in [
            ULTRASOUND_KEY,
            WRIST_KEY,
            STATE_KEY,
            ACTION_KEY,
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
        ] {
            for stat in ["min", "max", "mean", "std", "count", "q01", "q50", "q99"] {
                assert!(!stats[key][stat].is_null(), "{key} {stat}");
            }
        }
        assert_eq!(stats[WRIST_KEY]["mean"].as_array().unwrap().len(), 3);
        assert_eq!(stats[ULTRASOUND_KEY]["count"], json!([global]));
        let mean = stats[ULTRASOUND_KEY]["mean"][0][0][0].as_f64().unwrap();
        assert!((0.0..1.0).contains(&mean), "{mean}");
        assert_eq!(stats["index"]["max"], json!([(global - 1) as f64]));

        // Shards of the export, merged in either order, are the unsharded export byte for byte.
        let shard = |i: u64| {
            let dir_i = dir.path().join(format!("shard-{i}"));
            let r = export(&episodes_dir, &dir_i, 10, Shard::new(i, 2).unwrap()).unwrap();
            assert_eq!(r.episodes, 1);
            dir_i
        };
        let (s0, s1) = (shard(0), shard(1));
        let merged = dir.path().join("merged");
        let m = merge(&[s1.clone(), s0.clone()], &merged).unwrap();
        assert_eq!((m.episodes, m.frames), (report.episodes, report.frames));
        let bytes = |root: &Path| -> Vec<(String, Vec<u8>)> {
            files
                .iter()
                .map(|f| (f.to_string(), std::fs::read(root.join(f)).unwrap()))
                .collect()
        };
        for ((name, a), (_, b)) in bytes(&out).into_iter().zip(bytes(&merged)) {
            assert!(
                a == b,
                "{name} differs between the export and the merged shards"
            );
        }
        let err = format!(
            "{:#}",
            merge(std::slice::from_ref(&s0), &dir.path().join("m2")).unwrap_err()
        );
        assert!(err.contains("shard 1/2 is missing"), "{err}");
        let err = format!("{:#}", merge(&[s0.clone(), s1.clone()], &s0).unwrap_err());
        assert!(err.contains("is a shard"), "{err}");

        // At 30 fps (the episodes hold every frame): three rows a decision on the 30 Hz clock, each
        // with the newest frame and a third of the decision in effect.
        let at_30 = dir.path().join("at-30");
        let r30 = export(&episodes_dir, &at_30, 30, Shard::WHOLE).unwrap();
        assert!(
            r30.frames > 5 * report.frames / 2,
            "{} rows at 30 fps, {} at 10",
            r30.frames,
            report.frames
        );
        let info: Value =
            serde_json::from_str(&std::fs::read_to_string(at_30.join("meta/info.json")).unwrap())
                .unwrap();
        assert_eq!(info["fps"], 30);
        let stored = merge::read_episodes(&at_30.join("data/chunk-000/file-000.parquet")).unwrap();
        let first = &sono_record::reader::episode_paths(&episodes_dir).unwrap()[0];
        let e0 = &stored[0];
        let mut new_frames = 0;
        let mut previous = None;
        for (k, row) in e0.rows.iter().enumerate() {
            assert!(
                (f64::from(row.timestamp) - k as f64 / 30.0).abs() < 1e-5,
                "row {k}: {}",
                row.timestamp
            );
            if previous != Some(&row.ultrasound) {
                new_frames += 1;
            }
            previous = Some(&row.ultrasound);
        }
        assert!(
            new_frames * 10 > e0.rows.len() * 9,
            "{new_frames} frames in {} rows",
            e0.rows.len()
        );
        // Each row holds a third of the decision in effect at its instant.
        let clock = rows_of(first, 30).unwrap();
        let every_decision = episode_steps(&Episode::open(first).unwrap()).unwrap().steps;
        assert_eq!(clock.rows.len(), e0.rows.len());
        for (k, (row, stored)) in clock.rows.iter().zip(&e0.rows).enumerate() {
            let t = row.step.observation.sensed.time_s;
            let in_effect = every_decision
                .iter()
                .rfind(|d| d.observation.sensed.time_s <= t + 1e-9)
                .unwrap();
            assert_eq!(
                stored.action.map(f32::to_bits),
                action_of(in_effect, 1.0 / 3.0).map(f32::to_bits),
                "row {k}"
            );
        }

        // Exporting again into the same folder replaces the export (here with one episode: no
        // row of the earlier one is left); a folder of other files is refused.
        let one = dir.path().join("one");
        std::fs::create_dir(&one).unwrap();
        let first = &sono_record::reader::episode_paths(&episodes_dir).unwrap()[0];
        std::fs::copy(first, one.join(first.file_name().unwrap())).unwrap();
        let again = export(&one, &out, 10, Shard::WHOLE).unwrap();
        assert_eq!(again.episodes, 1);
        let info: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("meta/info.json")).unwrap())
                .unwrap();
        assert_eq!(info["total_episodes"], 1);
        let err = export(&one, &episodes_dir, 10, Shard::WHOLE).unwrap_err();
        assert!(err.to_string().contains("other files"), "{err}");

        // Another rate is refused with the reason; so is a folder without episodes or a bad file.
        let err = export(&episodes_dir, &dir.path().join("x"), 15, Shard::WHOLE).unwrap_err();
        assert!(err.to_string().contains("--fps 15"), "{err}");
        let empty = dir.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        let err = export(&empty, &dir.path().join("y"), 10, Shard::WHOLE).unwrap_err();
        assert!(err.to_string().contains("no .mcap"), "{err}");
        std::fs::write(empty.join("junk.mcap"), b"not an mcap").unwrap();
        let err = format!(
            "{:#}",
            export(&empty, &dir.path().join("z"), 10, Shard::WHOLE).unwrap_err()
        );
        assert!(err.contains("junk.mcap"), "{err}");
        // What the failed export left in its folder does not stop the next one.
        let again = export(&one, &dir.path().join("z"), 10, Shard::WHOLE).unwrap();
        assert_eq!(again.episodes, 1);
    }
}
