//! Writing an episode: [`EpisodeWriter`] is the synchronous MCAP writer, [`EpisodeRecorder`] runs one
//! on its own thread behind a channel so that the 1 kHz loop never waits on the disk.
//!
//! When writing fails (a full disk, any I/O error) the writer stops touching the file at once, so it
//! stays readable up to its last closed chunk, and says so ([`RecorderStatus::Failed`], and the error
//! `finish` returns). When the file would outgrow [`RecorderConfig::max_file_bytes`], or a sample is
//! too large to read back, it closes the episode properly (indexed, with a result record saying why)
//! and records nothing more ([`RecorderStatus::Stopped`], [`RecordingStats::stopped`]).

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{MessageHeader, Metadata};
use serde::{Deserialize, Serialize};

use crate::budget::{MESSAGE_FRAME_BYTES, SizeBudget};
use crate::error::RecordError;
use crate::limits::{DEFAULT_MAX_FILE_BYTES, MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES};
use crate::messages::{Sample, TimeNs};
use crate::png_codec::PngEffort;
use crate::schema::{TOPICS, TopicSpec};
use crate::sink::{EpisodeSink, FuseSink, SinkMeter};

pub use crate::recorder::EpisodeRecorder;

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

/// Chunking of the file, and its size ceiling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecorderConfig {
    /// Uncompressed chunk size at which a chunk closes (bytes; at most [`MAX_CHUNK_BYTES`], larger
    /// values are clamped to it).
    pub chunk_size_bytes: u64,
    /// A chunk also closes after this much simulated time, so a crash loses at most this much (s).
    pub flush_period_s: f64,
    /// zstd level.
    pub compression_level: u32,
    /// The images' PNG effort.
    pub png: PngEffort,
    /// The file never grows past this (bytes): before a sample would take it there, the recorder
    /// closes the episode (indexed, with a result record saying why) and records nothing more. The
    /// bound holds for result notes up to about 4 KiB (longer notes can pass it by their excess),
    /// and for ceilings above an empty episode's few KB (header, metadata, summary), which any file
    /// holds. Default [`DEFAULT_MAX_FILE_BYTES`] (2 GiB).
    pub max_file_bytes: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_size_bytes: 4 << 20,
            flush_period_s: 1.0,
            compression_level: 3,
            png: PngEffort::Fast,
            max_file_bytes: DEFAULT_MAX_FILE_BYTES,
        }
    }
}

/// Why a recorder closed its episode early (the file is valid and indexed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// The next sample would have taken the file past its ceiling.
    SizeCeiling { max_file_bytes: u64 },
    /// A sample encoded larger than [`MAX_MESSAGE_BYTES`], which the reader would refuse.
    SampleTooLarge { topic: &'static str, bytes: u64 },
}

impl StopReason {
    /// The value of the `stopped` key in the result record.
    pub fn key(&self) -> &'static str {
        match self {
            StopReason::SizeCeiling { .. } => "size_ceiling",
            StopReason::SampleTooLarge { .. } => "sample_too_large",
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StopReason::SizeCeiling { max_file_bytes } => write!(
                f,
                "the file reached its size ceiling of {max_file_bytes} bytes \
                 (RecorderConfig::max_file_bytes)"
            ),
            StopReason::SampleTooLarge { topic, bytes } => write!(
                f,
                "a {topic} sample of {bytes} bytes is over the {} MiB message limit",
                MAX_MESSAGE_BYTES >> 20
            ),
        }
    }
}

/// Where a recorder stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RecorderStatus {
    Recording,
    /// Closed early, valid and indexed, with a result saying why; later samples are dropped (and
    /// counted in [`RecordingStats::dropped`]).
    Stopped(StopReason),
    /// Writing failed: nothing more is written, and the file is readable up to its last closed chunk
    /// (`recover` indexes it). The message names the error and what the file holds.
    Failed(String),
}

/// What was written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecordingStats {
    pub messages: u64,
    pub flushes: u64,
    /// Samples that were not written because the recorder had stopped or failed.
    pub dropped: u64,
    /// Why the recorder closed the episode early, if it did (its result record says so too, and the
    /// result passed to `finish` was not written).
    pub stopped: Option<StopReason>,
}

type McapWriter = mcap::Writer<BufWriter<FuseSink>>;

/// The size of a topic's schema and channel records (written before its first message).
fn channel_records_bytes(spec: &TopicSpec) -> u64 {
    let schema = 9
        + 2
        + (4 + spec.schema_name.len())
        + (4 + spec.schema_encoding.len())
        + (4 + spec.schema.len());
    let channel = 9 + 2 + 2 + (4 + spec.topic.len()) + (4 + spec.message_encoding.len()) + 4;
    (schema + channel) as u64
}

/// A write error: the I/O error itself when there is one.
pub(crate) fn write_error(path: &Path, e: mcap::McapError) -> RecordError {
    match e {
        mcap::McapError::Io(e) => RecordError::io(path, e),
        other => RecordError::Recorder {
            path: path.to_path_buf(),
            message: other.to_string(),
        },
    }
}

/// A synchronous episode writer: channels are added as their first message arrives.
pub struct EpisodeWriter {
    path: PathBuf,
    /// Present while recording; taken when the file is closed or writing fails.
    mcap: Option<McapWriter>,
    meter: Arc<SinkMeter>,
    status: RecorderStatus,
    channels: [Option<u16>; TOPICS.len()],
    sequence: u32,
    last_flush_ns: TimeNs,
    last_time_ns: TimeNs,
    config: RecorderConfig,
    budget: SizeBudget,
    stats: RecordingStats,
    /// Chunks closed, and the messages in them: what a reader is sure to find after a failure.
    closed_chunks: u64,
    closed_messages: u64,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("path", &self.path)
            .field("status", &self.status)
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
        Self::with_sink(path, Box::new(file), meta, config)
    }

    /// Writes the episode to `sink` (a file, or a test's stand-in for one); `path` names it.
    pub fn with_sink(
        path: &Path,
        sink: Box<dyn EpisodeSink>,
        meta: &EpisodeMeta,
        config: RecorderConfig,
    ) -> Result<Self, RecordError> {
        let config = RecorderConfig {
            chunk_size_bytes: config.chunk_size_bytes.clamp(1, MAX_CHUNK_BYTES),
            ..config
        };
        let (sink, meter) = FuseSink::new(sink);
        // Chunks are closed here (by size and by simulated time), not by the MCAP writer, so that the
        // size budget knows what the open chunk holds.
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(config.compression_level)
            .chunk_size(None)
            .profile(PROFILE)
            .library(concat!("sonodojo ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(sink))
            .map_err(|e| write_error(path, e))?;
        mcap.write_metadata(&Metadata {
            name: META_EPISODE.into(),
            metadata: meta.to_map(),
        })
        .and_then(|()| mcap.flush())
        .map_err(|e| write_error(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            mcap: Some(mcap),
            budget: SizeBudget::new(config.max_file_bytes, meter.len_bytes()),
            meter,
            status: RecorderStatus::Recording,
            channels: [None; TOPICS.len()],
            sequence: 0,
            last_flush_ns: 0,
            last_time_ns: 0,
            config,
            stats: RecordingStats::default(),
            closed_chunks: 0,
            closed_messages: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn status(&self) -> &RecorderStatus {
        &self.status
    }

    pub fn stats(&self) -> RecordingStats {
        self.stats
    }

    /// The error for a call once the writer no longer records.
    fn not_recording(&self) -> RecordError {
        match &self.status {
            RecorderStatus::Stopped(reason) => RecordError::Stopped {
                path: self.path.clone(),
                reason: *reason,
            },
            RecorderStatus::Failed(message) => RecordError::Recorder {
                path: self.path.clone(),
                message: message.clone(),
            },
            RecorderStatus::Recording => RecordError::Recorder {
                path: self.path.clone(),
                message: "the episode is closed".into(),
            },
        }
    }

    /// Writes one sample at simulated time `t_ns`; closes the chunk when it is full or the flush
    /// period has passed. Once the writer has stopped or failed, the sample is counted as dropped and
    /// the error says why.
    pub fn write(&mut self, t_ns: TimeNs, sample: &Sample) -> Result<(), RecordError> {
        if self.status != RecorderStatus::Recording {
            self.stats.dropped += 1;
            return Err(self.not_recording());
        }
        let spec = sample.topic();
        let topic = TOPICS
            .iter()
            .position(|t| t.topic == spec.topic)
            .unwrap_or_default();
        let data = sample.encode(t_ns, self.config.png);
        let message_bytes = MESSAGE_FRAME_BYTES + data.len() as u64;
        let new_channel_bytes = match self.channels[topic] {
            Some(_) => 0,
            None => channel_records_bytes(spec),
        };
        let key = topic as u16;
        let stop = if data.len() as u64 > MAX_MESSAGE_BYTES {
            Some(StopReason::SampleTooLarge {
                topic: spec.topic,
                bytes: data.len() as u64,
            })
        } else if !self.budget.fits(key, message_bytes, new_channel_bytes) {
            Some(StopReason::SizeCeiling {
                max_file_bytes: self.config.max_file_bytes,
            })
        } else {
            None
        };
        if let Some(reason) = stop {
            self.stats.dropped += 1;
            return Err(self.stop(reason));
        }
        let channel_id = self.channel(topic, spec)?;
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        let written = match self.mcap.as_mut() {
            Some(mcap) => mcap.write_to_known_channel(&header, &data),
            None => Err(mcap::McapError::AttemptedWriteAfterFailure),
        };
        if let Err(e) = written {
            return Err(self.fail(e));
        }
        self.budget.add(key, message_bytes, new_channel_bytes);
        self.sequence = self.sequence.wrapping_add(1);
        self.stats.messages += 1;
        self.last_time_ns = self.last_time_ns.max(t_ns);
        let period_ns = (self.config.flush_period_s * 1e9) as u64;
        if t_ns.saturating_sub(self.last_flush_ns) >= period_ns
            || self.budget.open_chunk_bytes() >= self.config.chunk_size_bytes
        {
            self.flush()?;
            self.last_flush_ns = t_ns;
        }
        Ok(())
    }

    /// The channel of a topic, added (with its schema) before its first message.
    fn channel(&mut self, topic: usize, spec: &TopicSpec) -> Result<u16, RecordError> {
        if let Some(id) = self.channels[topic] {
            return Ok(id);
        }
        let added = match self.mcap.as_mut() {
            Some(mcap) => mcap
                .add_schema(
                    spec.schema_name,
                    spec.schema_encoding,
                    spec.schema.as_bytes(),
                )
                .and_then(|schema| {
                    mcap.add_channel(schema, spec.topic, spec.message_encoding, &BTreeMap::new())
                }),
            None => Err(mcap::McapError::AttemptedWriteAfterFailure),
        };
        match added {
            Ok(id) => {
                self.channels[topic] = Some(id);
                Ok(id)
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    /// Closes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        let Some(mcap) = self.mcap.as_mut() else {
            return Err(self.not_recording());
        };
        self.stats.flushes += 1;
        if let Err(e) = mcap.flush() {
            return Err(self.fail(e));
        }
        if self.budget.open_chunk_bytes() > 0 {
            self.closed_chunks += 1;
            self.closed_messages = self.stats.messages;
        }
        self.budget.chunk_closed(self.meter.len_bytes());
        Ok(())
    }

    /// Writes the result metadata, the index and the summary. After an early stop the file is
    /// already closed (with a result saying why): the stats say so, and `result` is not written.
    pub fn finish(mut self, result: &EpisodeResult) -> Result<RecordingStats, RecordError> {
        match self.status {
            RecorderStatus::Recording => {
                self.close(Some(result.to_map()))?;
                Ok(self.stats)
            }
            RecorderStatus::Stopped(_) => Ok(self.stats),
            RecorderStatus::Failed(_) => Err(self.not_recording()),
        }
    }

    /// Closes the file with its index but no result record (read as an episode that did not finish).
    pub fn close_without_result(mut self) -> Result<RecordingStats, RecordError> {
        match self.status {
            RecorderStatus::Recording => {
                self.close(None)?;
                Ok(self.stats)
            }
            RecorderStatus::Stopped(_) => Ok(self.stats),
            RecorderStatus::Failed(_) => Err(self.not_recording()),
        }
    }

    /// Writes the result record (if any), the summary and the footer, and flushes them to the file.
    fn close(&mut self, result: Option<BTreeMap<String, String>>) -> Result<(), RecordError> {
        let Some(mut mcap) = self.mcap.take() else {
            return Err(self.not_recording());
        };
        let closed = result
            .map_or(Ok(()), |metadata| {
                mcap.write_metadata(&Metadata {
                    name: META_RESULT.into(),
                    metadata,
                })
            })
            .and_then(|()| mcap.finish().map(drop))
            .and_then(|()| Ok(mcap.into_inner().flush()?));
        closed.map_err(|e| self.fail(e))
    }

    /// Closes the episode early, with a result record saying why.
    fn stop(&mut self, reason: StopReason) -> RecordError {
        let result = EpisodeResult {
            success: false,
            duration_s: self.last_time_ns as f64 * 1e-9,
            notes: format!(
                "recording stopped at {:.3} s of simulated time: {reason}",
                self.last_time_ns as f64 * 1e-9
            ),
        };
        let mut map = result.to_map();
        map.insert("stopped".into(), reason.key().into());
        match self.close(Some(map)) {
            Ok(()) => {
                self.status = RecorderStatus::Stopped(reason);
                self.stats.stopped = Some(reason);
                RecordError::Stopped {
                    path: self.path.clone(),
                    reason,
                }
            }
            Err(e) => e,
        }
    }

    /// Writing failed: nothing more reaches the file (no summary is attempted after a failure, which
    /// could land after a half-written chunk), and the status says what the file holds.
    fn fail(&mut self, e: mcap::McapError) -> RecordError {
        self.meter.blow();
        if let Some(mcap) = self.mcap.take() {
            // Unwraps the writer without writing a summary; the fuse stops its buffer's last flush.
            drop(mcap.into_inner());
        }
        // The I/O error itself (the MCAP error's own words hide it).
        let e = match e {
            mcap::McapError::Io(e) => e.to_string(),
            other => other.to_string(),
        };
        let message = format!(
            "writing failed at byte {}: {e}; nothing more is written, and the file is readable up to \
             its last closed chunk ({} chunks, {} messages; `recover` indexes it)",
            self.meter.len_bytes(),
            self.closed_chunks,
            self.closed_messages
        );
        self.status = RecorderStatus::Failed(message.clone());
        RecordError::Recorder {
            path: self.path.clone(),
            message,
        }
    }
}
