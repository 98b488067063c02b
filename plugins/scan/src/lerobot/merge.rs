//! `merge` of `export lerobot --shard I/N` outputs: every shard's episodes, in the folder's order (the
//! position each shard's `meta/sonodojo.json` gives), through the same writer as an export, into the
//! data set one unsharded export writes. The images are taken as they are, never decoded: their
//! stats come from the levels each shard kept; the indices, tasks and stats are made again.

use std::collections::VecDeque;
use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use arrow_array::{
    Array, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray,
    StructArray,
};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::writer::{DatasetEpisode, DatasetImage, DatasetRow, DatasetWriter};
use super::{
    ACTION_KEY, ACTION_NAMES, ExportReport, PROVENANCE_PATH, Provenance, STATE_KEY, STATE_NAMES,
    ULTRASOUND_KEY, WRIST_KEY,
};
use crate::shard::{Shard, check_complete};

/// Puts the data sets of `export lerobot --shard I/N` in `shards` (every shard of one count once,
/// in any order) together into `out`, as the unsharded export writes it.
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<ExportReport> {
    let mut parts: Vec<ShardReader> = shards
        .iter()
        .map(|d| ShardReader::open(d))
        .collect::<Result<_>>()?;
    let Some(first) = parts.first().map(|p| (p.provenance.clone(), p.dir.clone())) else {
        bail!("merge: no shard given");
    };
    check_complete(
        &parts
            .iter()
            .map(|p| p.provenance.shard)
            .collect::<Vec<Shard>>(),
    )
    .map_err(|e| anyhow!("merge: {e}"))?;
    for p in &parts {
        let (a, b) = (&p.provenance, &first.0);
        if (a.fps, a.folder_episodes) != (b.fps, b.folder_episodes) {
            bail!(
                "{} ({} fps, of a folder of {} episodes) and {} ({} fps, of {}) are not shards of \
                 one export",
                p.dir.display(),
                a.fps,
                a.folder_episodes,
                first.1.display(),
                b.fps,
                b.folder_episodes
            );
        }
        let same = |x: &Path, y: &Path| {
            x.canonicalize()
                .ok()
                .is_some_and(|x| y.canonicalize().ok() == Some(x))
        };
        if same(&p.dir, out) {
            bail!(
                "--out {}: is a shard; merge into another folder",
                out.display()
            );
        }
    }
    let mut provenance = Provenance {
        shard: Shard::WHOLE,
        fps: first.0.fps,
        folder_episodes: first.0.folder_episodes,
        ..Provenance::default()
    };
    for p in &parts {
        provenance.rows_without_frames += p.provenance.rows_without_frames;
        provenance
            .skipped
            .extend(p.provenance.skipped.iter().cloned());
    }
    provenance.skipped.sort();
    let mut writer = DatasetWriter::create(out, false)?;
    let mut heads: Vec<Option<DatasetEpisode>> = parts
        .iter_mut()
        .map(ShardReader::next_episode)
        .collect::<Result<_>>()?;
    while let Some((_, i)) = heads
        .iter()
        .enumerate()
        .filter_map(|(i, h)| h.as_ref().map(|e| (e.key, i)))
        .min()
    {
        let Some(episode) = heads[i].take() else {
            unreachable!("the head was just found");
        };
        provenance
            .episodes
            .push((episode.key, episode.source.clone()));
        writer.push(episode)?;
        heads[i] = parts[i].next_episode()?;
    }
    let written = writer.finish(provenance.fps, provenance.clone())?;
    Ok(ExportReport::of(out, written, &provenance))
}

/// An episode as a data file holds it (the images still PNG).
pub(super) struct StoredEpisode {
    index: i64,
    task_index: i64,
    pub rows: Vec<StoredRow>,
}

pub(super) struct StoredRow {
    pub ultrasound: Vec<u8>,
    pub wrist: Vec<u8>,
    pub state: [f32; STATE_NAMES.len()],
    pub action: [f32; ACTION_NAMES.len()],
    pub timestamp: f32,
}

/// One shard's data set, read a data file at a time (episodes are never split across files).
struct ShardReader {
    dir: PathBuf,
    provenance: Provenance,
    /// By task index.
    tasks: Vec<String>,
    /// The image features' shapes (height, width, channels), from its `info.json`.
    shapes: [[usize; 3]; 2],
    files: VecDeque<PathBuf>,
    episodes: VecDeque<StoredEpisode>,
    yielded: usize,
}

impl ShardReader {
    fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(PROVENANCE_PATH);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (an `export lerobot` output, with --shard)",
                path.display()
            )
        })?;
        let provenance: Provenance = serde_json::from_str(&text)
            .with_context(|| format!("{}: not an export's provenance", path.display()))?;
        let tasks_path = dir.join("meta/tasks.parquet");
        let mut tasks = Vec::new();
        for batch in read_batches(&tasks_path)? {
            let index = column::<Int64Array>(&batch, "task_index", &tasks_path)?;
            let text = column::<StringArray>(&batch, "task", &tasks_path)?;
            for r in 0..batch.num_rows() {
                tasks.push((index.value(r), text.value(r).to_string()));
            }
        }
        tasks.sort();
        let tasks = tasks.into_iter().map(|(_, t)| t).collect();
        let info_path = dir.join("meta/info.json");
        let info: serde_json::Value = std::fs::read_to_string(&info_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .with_context(|| format!("cannot read {}", info_path.display()))?;
        let shape = |key: &str| -> Result<[usize; 3]> {
            serde_json::from_value(info["features"][key]["shape"].clone())
                .with_context(|| format!("{}: no 3-D shape of {key}", info_path.display()))
        };
        let shapes = [shape(ULTRASOUND_KEY)?, shape(WRIST_KEY)?];
        if provenance.image_levels.len() != provenance.episodes.len() {
            bail!(
                "{}: the levels of {} episodes' images for {} episodes (an export without \
                 --shard has none, and is not a shard)",
                path.display(),
                provenance.image_levels.len(),
                provenance.episodes.len()
            );
        }
        let mut files = Vec::new();
        let data = dir.join("data");
        for chunk in sorted_entries(&data)? {
            files.extend(
                sorted_entries(&chunk)?
                    .into_iter()
                    .filter(|f| f.extension().is_some_and(|e| e == "parquet")),
            );
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            provenance,
            tasks,
            shapes,
            files: files.into(),
            episodes: VecDeque::new(),
            yielded: 0,
        })
    }

    /// The shard's next episode, in its order (the folder's), with its images' levels.
    fn next_episode(&mut self) -> Result<Option<DatasetEpisode>> {
        while self.episodes.is_empty() {
            let Some(file) = self.files.pop_front() else {
                if self.yielded != self.provenance.episodes.len() {
                    bail!(
                        "{}: its data files hold {} episodes, its provenance lists {}",
                        self.dir.display(),
                        self.yielded,
                        self.provenance.episodes.len()
                    );
                }
                return Ok(None);
            };
            self.episodes = read_episodes(&file)?;
        }
        let Some(stored) = self.episodes.pop_front() else {
            unreachable!("the queue was just filled");
        };
        let where_ = || format!("{}: episode {}", self.dir.display(), stored.index);
        if stored.index != self.yielded as i64 {
            bail!("{}: out of order (expected {})", where_(), self.yielded);
        }
        let (key, source) = self
            .provenance
            .episodes
            .get(self.yielded)
            .cloned()
            .ok_or_else(|| anyhow!("{}: not in the provenance", where_()))?;
        let task = usize::try_from(stored.task_index)
            .ok()
            .and_then(|t| self.tasks.get(t))
            .cloned()
            .ok_or_else(|| anyhow!("{}: task {} unknown", where_(), stored.task_index))?;
        let image = |png: Vec<u8>, shape: [usize; 3]| DatasetImage {
            shape,
            pixels: Vec::new(),
            png,
        };
        let [us_shape, wrist_shape] = self.shapes;
        let rows = stored
            .rows
            .into_iter()
            .map(|r| DatasetRow {
                ultrasound: image(r.ultrasound, us_shape),
                wrist: image(r.wrist, wrist_shape),
                state: r.state,
                action: r.action,
                timestamp: r.timestamp,
            })
            .collect();
        let levels = self.provenance.image_levels.get(self.yielded).cloned();
        self.yielded += 1;
        Ok(Some(DatasetEpisode {
            key,
            source,
            task,
            rows,
            levels,
        }))
    }
}

/// A folder's entries, by name.
fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    v.sort();
    Ok(v)
}

fn read_batches(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .with_context(|| format!("{}: not a Parquet file", path.display()))?
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("cannot read {}", path.display()))
}

/// Column `name` of `batch` as `T`, or an error naming the file.
fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| anyhow!("{}: no column {name} of the export's type", path.display()))
}

/// The episodes of one data file, in its order.
pub(super) fn read_episodes(path: &Path) -> Result<VecDeque<StoredEpisode>> {
    let mut episodes: VecDeque<StoredEpisode> = VecDeque::new();
    for batch in read_batches(path)? {
        let png = |key: &str| -> Result<&BinaryArray> {
            column::<StructArray>(&batch, key, path)?
                .column_by_name("bytes")
                .and_then(|c| c.as_any().downcast_ref::<BinaryArray>())
                .ok_or_else(|| anyhow!("{}: {key} holds no image bytes", path.display()))
        };
        let (us, wrist) = (png(ULTRASOUND_KEY)?, png(WRIST_KEY)?);
        let state = column::<FixedSizeListArray>(&batch, STATE_KEY, path)?;
        let action = column::<FixedSizeListArray>(&batch, ACTION_KEY, path)?;
        let timestamp = column::<Float32Array>(&batch, "timestamp", path)?;
        let episode = column::<Int64Array>(&batch, "episode_index", path)?;
        let task = column::<Int64Array>(&batch, "task_index", path)?;
        fn floats<const N: usize>(
            list: &FixedSizeListArray,
            r: usize,
            path: &Path,
        ) -> Result<[f32; N]> {
            let v = list.value(r);
            let v = v
                .as_any()
                .downcast_ref::<Float32Array>()
                .ok_or_else(|| anyhow!("{}: a list of other than float32", path.display()))?;
            v.values()
                .as_ref()
                .try_into()
                .map_err(|_| anyhow!("{}: a list of {} values, not {N}", path.display(), v.len()))
        }
        for r in 0..batch.num_rows() {
            let row = StoredRow {
                ultrasound: us.value(r).to_vec(),
                wrist: wrist.value(r).to_vec(),
                state: floats(state, r, path)?,
                action: floats(action, r, path)?,
                timestamp: timestamp.value(r),
            };
            let index = episode.value(r);
            match episodes.back_mut() {
                Some(e) if e.index == index => e.rows.push(row),
                _ => episodes.push_back(StoredEpisode {
                    index,
                    task_index: task.value(r),
                    rows: vec![row],
                }),
            }
        }
    }
    Ok(episodes)
}
