//! Episodes as a LeRobot v3.0 data set (`export lerobot`): the layout LeRobot's `LeRobotDataset`
//! reads from a local folder, written with the `parquet` and `arrow` crates.
//!
//! ```text
//! meta/info.json                          codebase_version "v3.0", fps, the features
//! meta/tasks.parquet                      task_index, with the task string as the pandas index
//! meta/episodes/chunk-000/file-000.parquet  each episode's length, task and rows
//! meta/stats.json                         per feature: min, max, mean, std, count, q01 ... q99
//! data/chunk-000/file-NNN.parquet         one row per decision (a new file past 100 MB)
//! ```
//!
//! A row is one decision of an episode ([`sono_record::loader::episode_steps`]): the observation a
//! live policy had, and the action it took. Decisions before the first ultrasound and wrist frames
//! (in the approach) have no images and are left out, and counted. The images are inline PNG
//! (`struct<bytes, path>`, the HF `datasets` Image); `observation.state` and `action` are fixed-size
//! float32 lists whose layout [`STATE_NAMES`] and [`ACTION_NAMES`] give (the `names` in
//! `info.json`). SI units, world and probe frames as recorded.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use arrow_array::builder::{FixedSizeListBuilder, Float32Builder, ListBuilder, StringBuilder};
use arrow_array::{
    Array, ArrayRef, BinaryArray, Float32Array, Int64Array, ListArray, RecordBatch, StringArray,
    StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use serde_json::{Value, json};
use sono_decide::{RgbdImage, Task, UltrasoundImage};
use sono_record::loader::{Step, episode_steps};
use sono_record::messages::{Image, Pixels};
use sono_record::png_codec::{PngEffort, encode};
use sono_record::reader::Episode;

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

/// `action` of a step ([`ACTION_NAMES`]).
pub fn action_of(step: &Step) -> [f32; 12] {
    let a = &step.action;
    let t = a.probe_delta.translation.vector;
    let r = a.probe_delta.rotation.scaled_axis();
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
    /// Decisions left out for want of an ultrasound or wrist frame (the approach's).
    pub decisions_without_frames: usize,
    /// Files of the folder with no decision to export, and why.
    pub skipped: Vec<(PathBuf, String)>,
}

impl std::fmt::Display for ExportReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "LeRobot v3.0 data set in {}: {} episodes, {} frames, {} tasks, {} data files ({} decisions \
             before the first frames left out)",
            self.out.display(),
            self.episodes,
            self.frames,
            self.tasks.len(),
            self.data_files,
            self.decisions_without_frames
        )?;
        for (path, why) in &self.skipped {
            writeln!(f, "skipped {}: {why}", path.display())?;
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
    path: PathBuf,
    task: Task,
    rows: Vec<Row>,
    without_frames: usize,
}

/// The decisions of the episode at `path` that have both frames (none: nothing to export).
fn rows_of(path: &Path) -> Result<EpisodeRows> {
    let episode = Episode::open(path)?;
    let task: Task = episode
        .meta
        .task
        .parse()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let steps = episode_steps(&episode)?.steps;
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
    Ok(EpisodeRows {
        path: path.to_path_buf(),
        task,
        without_frames: total - rows.len(),
        rows,
    })
}

/// The image column's type: the HF `datasets` Image (PNG bytes; no path).
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn float_list(n: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, true)),
        n as i32,
    )
}

/// The data files' schema, with the HF `datasets` features in its metadata (so that `datasets`
/// decodes the images without LeRobot's feature list).
fn data_schema() -> Arc<Schema> {
    let image = DataType::Struct(image_fields());
    let fields = vec![
        Field::new(ULTRASOUND_KEY, image.clone(), true),
        Field::new(WRIST_KEY, image, true),
        Field::new(STATE_KEY, float_list(STATE_NAMES.len()), true),
        Field::new(ACTION_KEY, float_list(ACTION_NAMES.len()), true),
        Field::new("timestamp", DataType::Float32, true),
        Field::new("frame_index", DataType::Int64, true),
        Field::new("episode_index", DataType::Int64, true),
        Field::new("index", DataType::Int64, true),
        Field::new("task_index", DataType::Int64, true),
    ];
    let value = |dtype: &str| json!({"dtype": dtype, "_type": "Value"});
    let list = |n: usize| json!({"feature": value("float32"), "length": n, "_type": "List"});
    let hf = json!({"info": {"features": {
        ULTRASOUND_KEY: {"_type": "Image"},
        WRIST_KEY: {"_type": "Image"},
        STATE_KEY: list(STATE_NAMES.len()),
        ACTION_KEY: list(ACTION_NAMES.len()),
        "timestamp": value("float32"),
        "frame_index": value("int64"),
        "episode_index": value("int64"),
        "index": value("int64"),
        "task_index": value("int64"),
    }}});
    Arc::new(Schema::new_with_metadata(
        fields,
        std::collections::HashMap::from([("huggingface".to_string(), hf.to_string())]),
    ))
}

/// The PNG of an 8-bit image.
fn png(width: usize, height: usize, pixels: Pixels) -> Result<Vec<u8>> {
    let image = Image {
        width: width as u32,
        height: height as u32,
        pixels,
    };
    encode(&image, PngEffort::Fast).context("a frame's pixels do not fill its size")
}

/// An image column of PNGs.
fn image_column(pngs: Vec<Vec<u8>>) -> ArrayRef {
    let n = pngs.len();
    Arc::new(StructArray::new(
        image_fields(),
        vec![
            Arc::new(BinaryArray::from_iter_values(pngs)) as ArrayRef,
            Arc::new(StringArray::from(vec![None::<&str>; n])) as ArrayRef,
        ],
        None,
    ))
}

fn float_list_column<const N: usize>(rows: &[[f32; N]]) -> ArrayRef {
    let mut b = FixedSizeListBuilder::new(Float32Builder::new(), N as i32);
    for r in rows {
        b.values().append_slice(r);
        b.append(true);
    }
    Arc::new(b.finish())
}

/// Running statistics of one feature: per channel, every value (vectors) or a histogram of 8-bit
/// levels (images).
#[derive(Default)]
struct FeatureStats {
    values: Vec<Vec<f64>>,
    histograms: Vec<[u64; 256]>,
    count: u64,
}

impl FeatureStats {
    fn push_vector(&mut self, v: &[f64]) {
        if self.values.is_empty() {
            self.values = vec![Vec::new(); v.len()];
        }
        for (c, x) in self.values.iter_mut().zip(v) {
            c.push(*x);
        }
        self.count += 1;
    }

    fn push_image(&mut self, pixels: &[u8], channels: usize) {
        if self.histograms.is_empty() {
            self.histograms = vec![[0; 256]; channels];
        }
        for (k, &p) in pixels.iter().enumerate() {
            self.histograms[k % channels][usize::from(p)] += 1;
        }
        self.count += 1;
    }

    /// LeRobot's stats entry: vectors per dimension; images per channel as `[C, 1, 1]`, in [0, 1].
    fn to_json(&self) -> Value {
        const QUANTILES: [(&str, f64); 5] = [
            ("q01", 0.01),
            ("q10", 0.10),
            ("q50", 0.50),
            ("q90", 0.90),
            ("q99", 0.99),
        ];
        let mut out = serde_json::Map::new();
        if !self.histograms.is_empty() {
            let per_channel = |f: &dyn Fn(&[u64; 256]) -> f64| -> Value {
                json!(
                    self.histograms
                        .iter()
                        .map(|h| vec![vec![f(h)]])
                        .collect::<Vec<_>>()
                )
            };
            let level = |h: &[u64; 256], q: f64| -> f64 {
                let n: u64 = h.iter().sum();
                let rank = ((q * (n.saturating_sub(1)) as f64).round() as u64).min(n - 1);
                let mut seen = 0;
                for (l, c) in h.iter().enumerate() {
                    seen += c;
                    if seen > rank {
                        return l as f64 / 255.0;
                    }
                }
                1.0
            };
            let moments = |h: &[u64; 256]| {
                let n: u64 = h.iter().sum();
                let mean = h
                    .iter()
                    .enumerate()
                    .map(|(l, c)| l as f64 * *c as f64)
                    .sum::<f64>()
                    / n as f64;
                let var = h
                    .iter()
                    .enumerate()
                    .map(|(l, c)| (l as f64 - mean).powi(2) * *c as f64)
                    .sum::<f64>()
                    / n as f64;
                (mean / 255.0, var.sqrt() / 255.0)
            };
            out.insert("min".into(), per_channel(&|h| level(h, 0.0)));
            out.insert("max".into(), per_channel(&|h| level(h, 1.0)));
            out.insert("mean".into(), per_channel(&|h| moments(h).0));
            out.insert("std".into(), per_channel(&|h| moments(h).1));
            for (name, q) in QUANTILES {
                out.insert(name.into(), per_channel(&|h| level(h, q)));
            }
        } else {
            let per_dim = |f: &dyn Fn(&[f64]) -> f64| -> Value {
                json!(self.values.iter().map(|v| f(v)).collect::<Vec<_>>())
            };
            let sorted: Vec<Vec<f64>> = self
                .values
                .iter()
                .map(|v| {
                    let mut s = v.clone();
                    s.sort_by(f64::total_cmp);
                    s
                })
                .collect();
            let quantile = |s: &[f64], q: f64| {
                // Linear between order statistics (numpy's default).
                let x = q * (s.len() - 1) as f64;
                let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
                s[lo] + (s[hi] - s[lo]) * (x - lo as f64)
            };
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            out.insert(
                "min".into(),
                per_dim(&|v| v.iter().copied().fold(f64::INFINITY, f64::min)),
            );
            out.insert(
                "max".into(),
                per_dim(&|v| v.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
            );
            out.insert("mean".into(), per_dim(&mean));
            out.insert(
                "std".into(),
                per_dim(&|v| {
                    let m = mean(v);
                    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
                }),
            );
            for (name, q) in QUANTILES {
                out.insert(
                    name.into(),
                    json!(sorted.iter().map(|s| quantile(s, q)).collect::<Vec<_>>()),
                );
            }
        }
        out.insert("count".into(), json!([self.count]));
        Value::Object(out)
    }
}

/// An episode as written: its index, task string, rows and data file number.
struct Exported {
    index: usize,
    task: String,
    length: usize,
    file: usize,
}

/// A data file being written, and where its rows started.
struct DataFile {
    writer: ArrowWriter<File>,
    path: PathBuf,
    index: usize,
}

fn create_dir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).with_context(|| format!("cannot create {}", p.display()))
}

/// `data/chunk-CCC/file-FFF.parquet` of file number `index` (relative to the data set).
fn data_file_path(index: usize) -> PathBuf {
    PathBuf::from(format!(
        "data/chunk-{:03}/file-{:03}.parquet",
        index / CHUNKS_SIZE,
        index % CHUNKS_SIZE
    ))
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = ArrowWriter::try_new(file, batch.schema(), None)?;
    w.write(batch)?;
    w.close()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// An earlier export in `out` is removed (its `data/` and `meta/`, so that no file of it is left for
/// LeRobot to load with the new one); a folder that holds anything else is refused.
fn clear_earlier_export(out: &Path) -> Result<()> {
    let Ok(mut entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    if entries.next().is_none() {
        return Ok(());
    }
    let earlier = std::fs::read_to_string(out.join("meta/info.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .is_some_and(|v| v["codebase_version"].is_string());
    if !earlier {
        bail!(
            "{}: the folder holds other files, not an earlier export; give an empty or new --out",
            out.display()
        );
    }
    for sub in ["data", "meta"] {
        let p = out.join(sub);
        if p.exists() {
            std::fs::remove_dir_all(&p)
                .with_context(|| format!("cannot remove the earlier export's {}", p.display()))?;
        }
    }
    Ok(())
}

/// Writes the episodes of `dir` (its `.mcap` files, by name) as a LeRobot v3.0 data set into `out`
/// (created; an earlier export there is replaced, a folder of other files refused). `fps` must be the episodes' decision
/// rate (10 Hz): a row is a decision.
pub fn export(dir: &Path, out: &Path, fps: u32) -> Result<ExportReport> {
    let decision_hz = (1.0 / sono_decide::DECISION_PERIOD_S).round() as u32;
    if fps != decision_hz {
        bail!(
            "--fps {fps}: the episodes decide at {decision_hz} Hz and a row is a decision; resampling \
             to another rate is not built (use --fps {decision_hz})"
        );
    }
    let files = sono_record::reader::episode_paths(dir)?;
    let mut report = ExportReport {
        out: out.to_path_buf(),
        ..ExportReport::default()
    };
    clear_earlier_export(out)?;
    create_dir(&out.join("meta/episodes/chunk-000"))?;
    let schema = data_schema();
    let mut tasks: Vec<String> = Vec::new();
    let mut episodes: Vec<Exported> = Vec::new();
    let mut stats: BTreeMap<&'static str, FeatureStats> = BTreeMap::new();
    let mut shapes: Option<([usize; 3], [usize; 3], PathBuf)> = None;
    let mut file: Option<DataFile> = None;
    let mut files_written = 0usize;
    let mut index = 0usize;
    for path in &files {
        let rows = rows_of(path)?;
        report.decisions_without_frames += rows.without_frames;
        if rows.rows.is_empty() {
            let why = if rows.without_frames == 0 {
                "no decision recorded"
            } else {
                "no decision with frames"
            };
            report.skipped.push((path.clone(), why.into()));
            continue;
        }
        let text = task_text(rows.task).to_string();
        let task_index = match tasks.iter().position(|t| *t == text) {
            Some(i) => i,
            None => {
                tasks.push(text.clone());
                tasks.len() - 1
            }
        };
        let episode_index = episodes.len();
        let n = rows.rows.len();
        let t0 = rows.rows[0].step.observation.sensed.time_s;
        let (mut us, mut wrist) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut state, mut action) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut timestamp = Vec::with_capacity(n);
        for (frame_index, row) in rows.rows.iter().enumerate() {
            let (step, u, w) = (&row.step, &row.ultrasound, &row.wrist);
            let these = ([u.height, u.width, 1], [w.height, w.width, 3]);
            match &shapes {
                None => shapes = Some((these.0, these.1, rows.path.clone())),
                Some((a, b, first)) if (*a, *b) != these => bail!(
                    "{}: frames of {:?} and {:?} (height, width, channels); {} has {a:?} and {b:?}: a \
                     data set has one image size per feature",
                    rows.path.display(),
                    these.0,
                    these.1,
                    first.display()
                ),
                Some(_) => {}
            }
            us.push(png(u.width, u.height, Pixels::Mono8(u.pixels.clone()))?);
            wrist.push(png(w.width, w.height, Pixels::Rgb8(w.rgb.clone()))?);
            stats
                .entry(ULTRASOUND_KEY)
                .or_default()
                .push_image(&u.pixels, 1);
            stats.entry(WRIST_KEY).or_default().push_image(&w.rgb, 3);
            let s = state_of(step);
            let a = action_of(step);
            stats
                .entry(STATE_KEY)
                .or_default()
                .push_vector(&s.map(f64::from));
            stats
                .entry(ACTION_KEY)
                .or_default()
                .push_vector(&a.map(f64::from));
            state.push(s);
            action.push(a);
            let t = (step.observation.sensed.time_s - t0) as f32;
            timestamp.push(t);
            for (key, v) in [
                ("timestamp", f64::from(t)),
                ("frame_index", frame_index as f64),
                ("episode_index", episode_index as f64),
                ("index", (index + frame_index) as f64),
                ("task_index", task_index as f64),
            ] {
                stats.entry(key).or_default().push_vector(&[v]);
            }
        }
        let range = |from: usize| (from..from + n).map(|i| i as i64);
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                image_column(us),
                image_column(wrist),
                float_list_column(&state),
                float_list_column(&action),
                Arc::new(Float32Array::from(timestamp)),
                Arc::new(Int64Array::from_iter_values(range(0))),
                Arc::new(Int64Array::from(vec![episode_index as i64; n])),
                Arc::new(Int64Array::from_iter_values(range(index))),
                Arc::new(Int64Array::from(vec![task_index as i64; n])),
            ],
        )?;
        if file.is_none() {
            let rel = data_file_path(files_written);
            let path = out.join(&rel);
            create_dir(path.parent().unwrap_or(out))?;
            let f =
                File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
            file = Some(DataFile {
                writer: ArrowWriter::try_new(f, schema.clone(), None)?,
                path,
                index: files_written,
            });
            files_written += 1;
        }
        let Some(current) = file.as_mut() else {
            unreachable!("a data file was just opened");
        };
        current
            .writer
            .write(&batch)
            .with_context(|| format!("cannot write {}", current.path.display()))?;
        episodes.push(Exported {
            index: episode_index,
            task: text,
            length: n,
            file: current.index,
        });
        index += n;
        // A new file past LeRobot's size (episodes are not split).
        let full = current.writer.bytes_written() + current.writer.in_progress_size()
            > DATA_FILES_SIZE_MB * 1_000_000;
        if full && let Some(done) = file.take() {
            done.writer
                .close()
                .with_context(|| format!("cannot write {}", done.path.display()))?;
        }
    }
    if let Some(done) = file.take() {
        done.writer
            .close()
            .with_context(|| format!("cannot write {}", done.path.display()))?;
    }
    if episodes.is_empty() {
        bail!(
            "{}: no episode with decisions to export ({} files skipped)",
            dir.display(),
            report.skipped.len()
        );
    }

    // meta/tasks.parquet: task_index, and the task as the pandas index (how LeRobot reads it).
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
                "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "sonodojo", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3",
    });
    let task_schema = Arc::new(Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("task", DataType::Utf8, true),
        ],
        std::collections::HashMap::from([("pandas".to_string(), pandas.to_string())]),
    ));
    write_parquet(
        &out.join("meta/tasks.parquet"),
        &RecordBatch::try_new(
            task_schema,
            vec![
                Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
                Arc::new(StringArray::from_iter_values(&tasks)),
            ],
        )?,
    )?;

    // meta/episodes/chunk-000/file-000.parquet.
    let mut from = 0i64;
    let (mut froms, mut tos) = (Vec::new(), Vec::new());
    for e in &episodes {
        froms.push(from);
        from += e.length as i64;
        tos.push(from);
    }
    let mut task_lists = ListBuilder::new(StringBuilder::new());
    for e in &episodes {
        task_lists.values().append_value(&e.task);
        task_lists.append(true);
    }
    let task_lists: ListArray = task_lists.finish();
    let item = match task_lists.data_type() {
        DataType::List(item) => item.clone(),
        _ => unreachable!("a list builder builds a list"),
    };
    let ints = |f: &dyn Fn(&Exported) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(episodes.iter().map(f)))
    };
    let zeros = || -> ArrayRef { Arc::new(Int64Array::from(vec![0i64; episodes.len()])) };
    let int_field = |name: &str| Field::new(name, DataType::Int64, true);
    let episode_schema = Arc::new(Schema::new(vec![
        int_field("episode_index"),
        Field::new("tasks", DataType::List(item), true),
        int_field("length"),
        int_field("data/chunk_index"),
        int_field("data/file_index"),
        int_field("dataset_from_index"),
        int_field("dataset_to_index"),
        int_field("meta/episodes/chunk_index"),
        int_field("meta/episodes/file_index"),
    ]));
    write_parquet(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &RecordBatch::try_new(
            episode_schema,
            vec![
                ints(&|e| e.index as i64),
                Arc::new(task_lists),
                ints(&|e| e.length as i64),
                ints(&|e| (e.file / CHUNKS_SIZE) as i64),
                ints(&|e| (e.file % CHUNKS_SIZE) as i64),
                Arc::new(Int64Array::from(froms)),
                Arc::new(Int64Array::from(tos)),
                zeros(),
                zeros(),
            ],
        )?,
    )?;

    // meta/stats.json and meta/info.json.
    let stats_json: serde_json::Map<String, Value> = stats
        .iter()
        .map(|(k, s)| ((*k).to_string(), s.to_json()))
        .collect();
    write_json(&out.join("meta/stats.json"), &Value::Object(stats_json))?;
    let Some((us_shape, wrist_shape, _)) = shapes else {
        unreachable!("an exported episode has frames");
    };
    let image = |shape: [usize; 3]| {
        json!({"dtype": "image", "shape": shape, "names": ["height", "width", "channels"],
            "info": {"is_depth_map": false}})
    };
    let scalar = |dtype: &str| json!({"dtype": dtype, "shape": [1], "names": null});
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "franka_panda",
        "total_episodes": episodes.len(),
        "total_frames": index,
        "total_tasks": tasks.len(),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": format!("0:{}", episodes.len())},
        "data_path": DATA_PATH,
        "video_path": null,
        "features": {
            ULTRASOUND_KEY: image(us_shape),
            WRIST_KEY: image(wrist_shape),
            STATE_KEY: {"dtype": "float32", "shape": [STATE_NAMES.len()], "names": STATE_NAMES},
            ACTION_KEY: {"dtype": "float32", "shape": [ACTION_NAMES.len()], "names": ACTION_NAMES},
            "timestamp": scalar("float32"),
            "frame_index": scalar("int64"),
            "episode_index": scalar("int64"),
            "index": scalar("int64"),
            "task_index": scalar("int64"),
        },
    });
    write_json(&out.join("meta/info.json"), &info)?;
    report.episodes = episodes.len();
    report.frames = index;
    report.tasks = tasks;
    report.data_files = files_written;
    Ok(report)
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EvalPlan, evaluate};
    use crate::policies::PolicyRegistry;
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
        let report = export(&episodes_dir, &out, 10).unwrap();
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
            let exported = rows_of(path).unwrap();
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
                assert_eq!(action, action_of(step));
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

        // Exporting again into the same folder replaces the export (here with one episode: no
        // row of the earlier one is left); a folder of other files is refused.
        let one = dir.path().join("one");
        std::fs::create_dir(&one).unwrap();
        let first = &sono_record::reader::episode_paths(&episodes_dir).unwrap()[0];
        std::fs::copy(first, one.join(first.file_name().unwrap())).unwrap();
        let again = export(&one, &out, 10).unwrap();
        assert_eq!(again.episodes, 1);
        let info: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("meta/info.json")).unwrap())
                .unwrap();
        assert_eq!(info["total_episodes"], 1);
        let err = export(&one, &episodes_dir, 10).unwrap_err();
        assert!(err.to_string().contains("other files"), "{err}");

        // Another rate is refused with the reason; so is a folder without episodes or a bad file.
        let err = export(&episodes_dir, &dir.path().join("x"), 30).unwrap_err();
        assert!(err.to_string().contains("--fps 30"), "{err}");
        let empty = dir.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        let err = export(&empty, &dir.path().join("y"), 10).unwrap_err();
        assert!(err.to_string().contains("no .mcap"), "{err}");
        std::fs::write(empty.join("junk.mcap"), b"not an mcap").unwrap();
        let err = format!(
            "{:#}",
            export(&empty, &dir.path().join("z"), 10).unwrap_err()
        );
        assert!(err.contains("junk.mcap"), "{err}");
    }
}
