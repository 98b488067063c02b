//! The data set on disk: [`DatasetWriter`] takes episodes of rows (PNG images and their pixels,
//! state, action, time) one at a time, numbers them, gathers the stats, closes a data file past
//! LeRobot's size, and writes the metadata last. An export and a merge of shard exports both write
//! through it, so a merge is byte for byte the unsharded export.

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
use sono_record::messages::{Image, Pixels};
use sono_record::png_codec::{PngEffort, encode};

use super::{
    ACTION_KEY, ACTION_NAMES, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILES_SIZE_MB, DATA_PATH,
    Provenance, STATE_KEY, STATE_NAMES, ULTRASOUND_KEY, WRIST_KEY,
};

/// An image as the data set holds it: PNG bytes, and the pixels they decode to (for the stats; empty
/// where the episode brings its [`ImageLevels`]).
pub(crate) struct DatasetImage {
    /// Height, width, channels.
    pub shape: [usize; 3],
    pub pixels: Vec<u8>,
    pub png: Vec<u8>,
}

/// An episode's images as their stats need them: per image feature and channel, how many pixels
/// have each 8-bit level. They add up over episodes, so a merge of shards makes the stats of the
/// whole without decoding an image.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageLevels {
    /// One channel of 256 counts.
    pub ultrasound: Vec<Vec<u64>>,
    /// Three channels of 256 counts.
    pub wrist: Vec<Vec<u64>>,
}

impl ImageLevels {
    /// No pixel counted yet.
    fn zeros() -> Self {
        Self {
            ultrasound: vec![vec![0; 256]],
            wrist: vec![vec![0; 256]; 3],
        }
    }

    fn count(channels: &mut [Vec<u64>], pixels: &[u8]) {
        let n = channels.len();
        for (k, &p) in pixels.iter().enumerate() {
            channels[k % n][usize::from(p)] += 1;
        }
    }
}

impl DatasetImage {
    /// An 8-bit image, encoded.
    pub fn encode(width: usize, height: usize, pixels: Pixels) -> Result<Self> {
        let channels = match &pixels {
            Pixels::Rgb8(_) => 3,
            _ => 1,
        };
        let png = png(width, height, pixels.clone())?;
        let (Pixels::Mono8(pixels) | Pixels::Rgb8(pixels)) = pixels else {
            bail!("a data set's image is 8-bit grey or RGB");
        };
        Ok(Self {
            shape: [height, width, channels],
            pixels,
            png,
        })
    }
}

/// One row of the data file.
pub(crate) struct DatasetRow {
    pub ultrasound: DatasetImage,
    pub wrist: DatasetImage,
    pub state: [f32; STATE_NAMES.len()],
    pub action: [f32; ACTION_NAMES.len()],
    /// From the episode's first row (s).
    pub timestamp: f32,
}

/// One episode's rows, with the task string and where it came from.
pub(crate) struct DatasetEpisode {
    /// Its position among the folder's episodes (by name): the order of a data set and its shards.
    pub key: u64,
    /// The episode's file name.
    pub source: String,
    pub task: String,
    pub rows: Vec<DatasetRow>,
    /// The images' levels, where known (a shard's); otherwise counted from the rows' pixels.
    pub levels: Option<ImageLevels>,
}

/// Writes a data set in `out`, episode by episode.
pub(crate) struct DatasetWriter {
    out: PathBuf,
    schema: Arc<Schema>,
    tasks: Vec<String>,
    episodes: Vec<Exported>,
    stats: BTreeMap<&'static str, FeatureStats>,
    /// The first episode's image shapes, and its file.
    shapes: Option<([usize; 3], [usize; 3], String)>,
    file: Option<DataFile>,
    files_written: usize,
    index: usize,
    /// Each episode's image levels, kept for a shard's provenance.
    levels: Option<Vec<ImageLevels>>,
}

/// What a finished data set holds.
pub(crate) struct Written {
    pub episodes: usize,
    pub frames: usize,
    pub tasks: Vec<String>,
    pub data_files: usize,
}

impl DatasetWriter {
    /// A writer into `out` (created; an earlier export there is replaced, a folder of other files
    /// refused); a shard's keeps its episodes' image levels in its provenance (`keep_levels`).
    pub fn create(out: &Path, keep_levels: bool) -> Result<Self> {
        clear_earlier_export(out)?;
        create_dir(&out.join("meta/episodes/chunk-000"))?;
        Ok(Self {
            out: out.to_path_buf(),
            schema: data_schema(),
            tasks: Vec::new(),
            episodes: Vec::new(),
            stats: BTreeMap::new(),
            shapes: None,
            file: None,
            files_written: 0,
            index: 0,
            levels: keep_levels.then(Vec::new),
        })
    }

    /// Appends an episode (of at least one row), numbered next.
    pub fn push(&mut self, episode: DatasetEpisode) -> Result<()> {
        let n = episode.rows.len();
        let task_index = match self.tasks.iter().position(|t| *t == episode.task) {
            Some(i) => i,
            None => {
                self.tasks.push(episode.task.clone());
                self.tasks.len() - 1
            }
        };
        let episode_index = self.episodes.len();
        let (mut us, mut wrist) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut state, mut action) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut timestamp = Vec::with_capacity(n);
        let counted = episode.levels.is_none();
        let mut levels = episode.levels.unwrap_or_else(ImageLevels::zeros);
        for (frame_index, row) in episode.rows.into_iter().enumerate() {
            let these = (row.ultrasound.shape, row.wrist.shape);
            match &self.shapes {
                None => self.shapes = Some((these.0, these.1, episode.source.clone())),
                Some((a, b, first)) if (*a, *b) != these => bail!(
                    "{}: frames of {:?} and {:?} (height, width, channels); {first} has {a:?} and \
                     {b:?}: a data set has one image size per feature",
                    episode.source,
                    these.0,
                    these.1,
                ),
                Some(_) => {}
            }
            if counted {
                ImageLevels::count(&mut levels.ultrasound, &row.ultrasound.pixels);
                ImageLevels::count(&mut levels.wrist, &row.wrist.pixels);
            }
            let stats = &mut self.stats;
            stats
                .entry(STATE_KEY)
                .or_default()
                .push_vector(&row.state.map(f64::from));
            stats
                .entry(ACTION_KEY)
                .or_default()
                .push_vector(&row.action.map(f64::from));
            for (key, v) in [
                ("timestamp", f64::from(row.timestamp)),
                ("frame_index", frame_index as f64),
                ("episode_index", episode_index as f64),
                ("index", (self.index + frame_index) as f64),
                ("task_index", task_index as f64),
            ] {
                stats.entry(key).or_default().push_vector(&[v]);
            }
            us.push(row.ultrasound.png);
            wrist.push(row.wrist.png);
            state.push(row.state);
            action.push(row.action);
            timestamp.push(row.timestamp);
        }
        for (key, channels) in [
            (ULTRASOUND_KEY, &levels.ultrasound),
            (WRIST_KEY, &levels.wrist),
        ] {
            self.stats
                .entry(key)
                .or_default()
                .push_levels(channels, n as u64)
                .with_context(|| format!("{}: its images' levels", episode.source))?;
        }
        if let Some(kept) = self.levels.as_mut() {
            kept.push(levels);
        }
        let range = |from: usize| (from..from + n).map(|i| i as i64);
        let batch = RecordBatch::try_new(
            self.schema.clone(),
            vec![
                image_column(us),
                image_column(wrist),
                float_list_column(&state),
                float_list_column(&action),
                Arc::new(Float32Array::from(timestamp)),
                Arc::new(Int64Array::from_iter_values(range(0))),
                Arc::new(Int64Array::from(vec![episode_index as i64; n])),
                Arc::new(Int64Array::from_iter_values(range(self.index))),
                Arc::new(Int64Array::from(vec![task_index as i64; n])),
            ],
        )?;
        let mut current = match self.file.take() {
            Some(f) => f,
            None => {
                let rel = data_file_path(self.files_written);
                let path = self.out.join(&rel);
                create_dir(path.parent().unwrap_or(&self.out))?;
                let f = File::create(&path)
                    .with_context(|| format!("cannot create {}", path.display()))?;
                self.files_written += 1;
                DataFile {
                    writer: ArrowWriter::try_new(f, self.schema.clone(), None)?,
                    path,
                    index: self.files_written - 1,
                }
            }
        };
        current
            .writer
            .write(&batch)
            .with_context(|| format!("cannot write {}", current.path.display()))?;
        self.episodes.push(Exported {
            index: episode_index,
            task: episode.task,
            length: n,
            file: current.index,
        });
        self.index += n;
        // A new file past LeRobot's size (episodes are not split).
        let full = current.writer.bytes_written() + current.writer.in_progress_size()
            > DATA_FILES_SIZE_MB * 1_000_000;
        if full {
            current
                .writer
                .close()
                .with_context(|| format!("cannot write {}", current.path.display()))?;
        } else {
            self.file = Some(current);
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Closes the data and writes the metadata: tasks, episodes, stats, info at `fps`, and where the
    /// episodes came from.
    pub fn finish(mut self, fps: u32, mut provenance: Provenance) -> Result<Written> {
        provenance.image_levels = self.levels.take().unwrap_or_default();
        let out = self.out.clone();
        if let Some(done) = self.file.take() {
            done.writer
                .close()
                .with_context(|| format!("cannot write {}", done.path.display()))?;
        }
        let (tasks, episodes) = (&self.tasks, &self.episodes);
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
                    Arc::new(StringArray::from_iter_values(tasks)),
                ],
            )?,
        )?;

        // meta/episodes/chunk-000/file-000.parquet.
        let mut from = 0i64;
        let (mut froms, mut tos) = (Vec::new(), Vec::new());
        for e in episodes {
            froms.push(from);
            from += e.length as i64;
            tos.push(from);
        }
        let mut task_lists = ListBuilder::new(StringBuilder::new());
        for e in episodes {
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
        let stats_json: serde_json::Map<String, Value> = self
            .stats
            .iter()
            .map(|(k, s)| ((*k).to_string(), s.to_json()))
            .collect();
        write_json(&out.join("meta/stats.json"), &Value::Object(stats_json))?;
        let Some((us_shape, wrist_shape, _)) = &self.shapes else {
            bail!("{}: no episode to write", out.display());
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
            "total_frames": self.index,
            "total_tasks": tasks.len(),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_MB,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": format!("0:{}", episodes.len())},
            "data_path": DATA_PATH,
            "video_path": null,
            "features": {
                ULTRASOUND_KEY: image(*us_shape),
                WRIST_KEY: image(*wrist_shape),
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
        write_json(
            &out.join(super::PROVENANCE_PATH),
            &serde_json::to_value(&provenance)?,
        )?;
        Ok(Written {
            episodes: self.episodes.len(),
            frames: self.index,
            tasks: self.tasks.clone(),
            data_files: self.files_written,
        })
    }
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

    /// The levels of `images` images, per channel.
    fn push_levels(&mut self, channels: &[Vec<u64>], images: u64) -> Result<()> {
        if self.histograms.is_empty() {
            self.histograms = vec![[0; 256]; channels.len()];
        }
        if channels.len() != self.histograms.len() || channels.iter().any(|c| c.len() != 256) {
            bail!(
                "{} channels of levels, the feature has {} of 256 levels",
                channels.len(),
                self.histograms.len()
            );
        }
        for (h, c) in self.histograms.iter_mut().zip(channels) {
            for (a, b) in h.iter_mut().zip(c) {
                *a += b;
            }
        }
        self.count += images;
        Ok(())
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
    if !earlier && !interrupted_export(out) {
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

/// Whether `out` holds what an export that failed before its metadata leaves: `meta/episodes/` and
/// nothing else in `meta/`, `data/chunk-*/` folders, nothing else at the top.
fn interrupted_export(out: &Path) -> bool {
    let names = |dir: &Path| -> Option<Vec<String>> {
        std::fs::read_dir(dir).ok().map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
    };
    let top_ok = names(out).is_some_and(|n| n.iter().all(|n| n == "meta" || n == "data"));
    let meta_ok = names(&out.join("meta")).is_some_and(|n| n == ["episodes"]);
    let data_ok =
        names(&out.join("data")).is_none_or(|n| n.iter().all(|n| n.starts_with("chunk-")));
    top_ok && meta_ok && data_ok
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?)
        .with_context(|| format!("cannot write {}", path.display()))
}
