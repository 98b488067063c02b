//! Writing an episode: [`EpisodeWriter`] is the synchronous MCAP writer, [`EpisodeRecorder`] runs one
//! on its own thread behind a channel so that the 1 kHz loop never waits on the disk.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};

use crate::error::RecordError;
use crate::messages::{Sample, TimeNs};
use crate::schema::TOPICS;

/// Name of the metadata record written when the episode starts.
pub const META_EPISODE: &str = "episode";
/// Name of the metadata record written when it ends.
pub const META_RESULT: &str = "episode_result";
/// The MCAP profile (none of the registered ones fits mixed JSON and CDR channels).
pub const PROFILE: &str = "";

/// What the episode is (written first, so a crashed file still says it).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// `carotid` or `liver`.
    pub task: String,
    pub subject: String,
    /// `train`, `val`, `unseen` or `preset`.
    pub split: String,
    /// Seed of a generated subject.
    pub subject_seed: Option<u64>,
    /// Episode seed (sensor noise, speckle, the demonstrator's variability).
    pub seed: u64,
    /// Who demonstrated: a name, or `scripted-sonographer`.
    pub operator: String,
    /// `gamepad`, `keyboard`, `spacemouse`, `haptic-udp`, `scripted`, `policy:NAME`.
    pub device: String,
    pub probe: String,
    pub controller: String,
    /// Anything else worth keeping (scenario name, versions), as key-value pairs.
    pub extra: BTreeMap<String, String>,
}

impl EpisodeMeta {
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("task".into(), self.task.clone());
        m.insert("subject".into(), self.subject.clone());
        m.insert("split".into(), self.split.clone());
        if let Some(s) = self.subject_seed {
            m.insert("subject_seed".into(), s.to_string());
        }
        m.insert("seed".into(), self.seed.to_string());
        m.insert("operator".into(), self.operator.clone());
        m.insert("device".into(), self.device.clone());
        m.insert("probe".into(), self.probe.clone());
        m.insert("controller".into(), self.controller.clone());
        m
    }

    /// Reads the metadata record back; `path` names the file in errors.
    pub fn from_map(path: &Path, m: &BTreeMap<String, String>) -> Result<Self, RecordError> {
        let get = |k: &str| {
            m.get(k)
                .cloned()
                .ok_or_else(|| RecordError::invalid(path, format!("episode metadata lacks `{k}`")))
        };
        let num = |k: &str, v: &str| {
            v.parse::<u64>().map_err(|_| {
                RecordError::invalid(
                    path,
                    format!("episode metadata `{k}` = `{v}` is not a number"),
                )
            })
        };
        let known = [
            "task",
            "subject",
            "split",
            "subject_seed",
            "seed",
            "operator",
            "device",
            "probe",
            "controller",
        ];
        Ok(Self {
            task: get("task")?,
            subject: get("subject")?,
            split: get("split")?,
            subject_seed: m
                .get("subject_seed")
                .map(|v| num("subject_seed", v))
                .transpose()?,
            seed: num("seed", &get("seed")?)?,
            operator: get("operator")?,
            device: get("device")?,
            probe: get("probe")?,
            controller: get("controller")?,
            extra: m
                .iter()
                .filter(|(k, _)| !known.contains(&k.as_str()))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect(),
        })
    }
}

/// How the episode ended (written last).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub success: bool,
    pub duration_s: f64,
    pub notes: String,
}

impl EpisodeResult {
    pub fn to_map(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("success".into(), self.success.to_string()),
            ("duration_s".into(), format!("{}", self.duration_s)),
            ("notes".into(), self.notes.clone()),
        ])
    }

    pub fn from_map(m: &BTreeMap<String, String>) -> Self {
        Self {
            success: m.get("success").is_some_and(|v| v == "true"),
            duration_s: m
                .get("duration_s")
                .and_then(|v| v.parse().ok())
                .unwrap_or(0.0),
            notes: m.get("notes").cloned().unwrap_or_default(),
        }
    }
}

/// Chunking of the file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecorderConfig {
    /// Uncompressed chunk size at which a chunk closes (bytes).
    pub chunk_size_bytes: u64,
    /// A chunk also closes after this much simulated time, so a crash loses at most this much (s).
    pub flush_period_s: f64,
    /// zstd level.
    pub compression_level: u32,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 4 << 20,
            flush_period_s: 1.0,
            compression_level: 3,
        }
    }
}

/// What was written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecordingStats {
    pub messages: u64,
    pub flushes: u64,
}

/// A synchronous episode writer: channels are added as their first message arrives.
pub struct EpisodeWriter {
    path: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    channels: [Option<u16>; TOPICS.len()],
    sequence: u32,
    last_flush_ns: TimeNs,
    config: RecorderConfig,
    stats: RecordingStats,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("path", &self.path)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl EpisodeWriter {
    /// Creates `path` (and its folder) and writes the header and the episode metadata.
    pub fn create(
        path: &Path,
        meta: &EpisodeMeta,
        config: RecorderConfig,
    ) -> Result<Self, RecordError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        }
        let file = File::create(path).map_err(|e| RecordError::io(path, e))?;
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(config.compression_level)
            .chunk_size(Some(config.chunk_size_bytes))
            .profile(PROFILE)
            .library(concat!("sonodojo ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| RecordError::mcap(path, e))?;
        mcap.write_metadata(&Metadata {
            name: META_EPISODE.into(),
            metadata: meta.to_map(),
        })
        .map_err(|e| RecordError::mcap(path, e))?;
        mcap.flush().map_err(|e| RecordError::mcap(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            mcap,
            channels: [None; TOPICS.len()],
            sequence: 0,
            last_flush_ns: 0,
            config,
            stats: RecordingStats::default(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn channel(&mut self, sample: &Sample) -> Result<u16, RecordError> {
        let spec = sample.topic();
        let index = TOPICS
            .iter()
            .position(|t| t.topic == spec.topic)
            .unwrap_or_default();
        if let Some(id) = self.channels[index] {
            return Ok(id);
        }
        let err = |e| RecordError::mcap(&self.path, e);
        let schema = self
            .mcap
            .add_schema(
                spec.schema_name,
                spec.schema_encoding,
                spec.schema.as_bytes(),
            )
            .map_err(err)?;
        let id = self
            .mcap
            .add_channel(schema, spec.topic, spec.message_encoding, &BTreeMap::new())
            .map_err(|e| RecordError::mcap(&self.path, e))?;
        self.channels[index] = Some(id);
        Ok(id)
    }

    /// Writes one sample at simulated time `t_ns`; closes the chunk when the flush period has passed.
    pub fn write(&mut self, t_ns: TimeNs, sample: &Sample) -> Result<(), RecordError> {
        let channel_id = self.channel(sample)?;
        let data = sample.encode(t_ns);
        self.mcap
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                &data,
            )
            .map_err(|e| RecordError::mcap(&self.path, e))?;
        self.sequence = self.sequence.wrapping_add(1);
        self.stats.messages += 1;
        let period_ns = (self.config.flush_period_s * 1e9) as u64;
        if t_ns.saturating_sub(self.last_flush_ns) >= period_ns {
            self.flush()?;
            self.last_flush_ns = t_ns;
        }
        Ok(())
    }

    /// Closes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.stats.flushes += 1;
        self.mcap
            .flush()
            .map_err(|e| RecordError::mcap(&self.path, e))
    }

    /// Writes the result metadata, the index and the summary.
    pub fn finish(mut self, result: &EpisodeResult) -> Result<RecordingStats, RecordError> {
        self.mcap
            .write_metadata(&Metadata {
                name: META_RESULT.into(),
                metadata: result.to_map(),
            })
            .map_err(|e| RecordError::mcap(&self.path, e))?;
        self.mcap
            .finish()
            .map_err(|e| RecordError::mcap(&self.path, e))?;
        Ok(self.stats)
    }
}

enum Command {
    Sample(TimeNs, Box<Sample>),
    Flush,
    Finish(EpisodeResult),
}

/// An [`EpisodeWriter`] on its own thread. Sending never blocks (the queue is unbounded; at the
/// rates recorded here the writer keeps up with room to spare, see README's performance section).
#[derive(Debug)]
pub struct EpisodeRecorder {
    path: PathBuf,
    tx: Option<Sender<Command>>,
    thread: Option<JoinHandle<Result<RecordingStats, RecordError>>>,
}

impl EpisodeRecorder {
    /// Opens the file here (so a bad path fails now, not later) and starts the writer thread.
    pub fn create(
        path: &Path,
        meta: &EpisodeMeta,
        config: RecorderConfig,
    ) -> Result<Self, RecordError> {
        let writer = EpisodeWriter::create(path, meta, config)?;
        let (tx, rx) = channel();
        let thread = std::thread::Builder::new()
            .name("episode-recorder".into())
            .spawn(move || run_writer(writer, rx))
            .map_err(|e| RecordError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues a sample. A writer that has failed is reported by [`EpisodeRecorder::finish`].
    pub fn record(&self, t_ns: TimeNs, sample: Sample) {
        if let Some(tx) = &self.tx {
            // A send fails only when the writer has stopped on an error; finish() returns it.
            let _ = tx.send(Command::Sample(t_ns, Box::new(sample)));
        }
    }

    /// Asks the writer to close its chunk now (for example when the operator marks an event).
    pub fn flush(&self) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Command::Flush);
        }
    }

    /// Waits for the queue to drain, then writes the result and the index.
    pub fn finish(mut self, result: EpisodeResult) -> Result<RecordingStats, RecordError> {
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Command::Finish(result));
        }
        self.join()
    }

    /// Stops recording and deletes the file (discard and re-record).
    pub fn discard(mut self) -> Result<(), RecordError> {
        drop(self.tx.take());
        let _ = self.join();
        std::fs::remove_file(&self.path).map_err(|e| RecordError::io(&self.path, e))
    }

    fn join(&mut self) -> Result<RecordingStats, RecordError> {
        let Some(thread) = self.thread.take() else {
            return Ok(RecordingStats::default());
        };
        thread.join().unwrap_or_else(|_| {
            Err(RecordError::Recorder {
                path: self.path.clone(),
                message: "the writer thread panicked".into(),
            })
        })
    }
}

impl Drop for EpisodeRecorder {
    /// Dropped without `finish`: what was queued is written and the file closed with its index but
    /// without a result record (read as an episode that did not finish).
    fn drop(&mut self) {
        drop(self.tx.take());
        let _ = self.join();
    }
}

fn run_writer(
    mut writer: EpisodeWriter,
    rx: Receiver<Command>,
) -> Result<RecordingStats, RecordError> {
    while let Ok(cmd) = rx.recv() {
        match cmd {
            Command::Sample(t, s) => writer.write(t, &s)?,
            Command::Flush => writer.flush()?,
            Command::Finish(result) => return writer.finish(&result),
        }
    }
    // The sender went away without a result: keep what was written (the MCAP writer closes the file
    // with its index when dropped), with no result record.
    writer.flush()?;
    Ok(writer.stats)
}
