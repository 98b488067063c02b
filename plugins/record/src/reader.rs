//! Reading an episode: [`RawEpisode`] collects what [`McapStream`] reads and verifies (the one reader,
//! shared with recovery), and [`Episode`] decodes it. A file cut short (recorder killed, disk full) is
//! read up to its last intact chunk; a corrupt file is refused by [`Episode::open`] (and so by replay
//! and the training loader) with one line naming the file and the first corrupt chunk, while
//! [`RawEpisode::read`] keeps what came before it (for `recover`).

use std::collections::BTreeMap;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};

use crate::error::RecordError;
use crate::messages::{Sample, TimeNs};
use crate::schema::TOPICS;
pub use crate::stream::{
    CorruptPlace, Corruption, CutShort, Entry, McapStream, RawRecord, ReadStatus, StoredChannel,
    StoredSchema,
};
use crate::writer::{EpisodeMeta, EpisodeResult, META_EPISODE, META_RESULT};

/// Everything read from an MCAP file, in file order, and how far the file could be read.
#[derive(Clone, Debug)]
pub struct RawEpisode {
    pub channels: BTreeMap<u16, StoredChannel>,
    pub messages: Vec<RawRecord>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Complete, cut short or corrupt, and where. For a corrupt file, everything above came before
    /// the first corrupt record.
    pub status: ReadStatus,
}

impl RawEpisode {
    /// Reads `path` as far as it is intact, streaming it.
    pub fn read(path: &Path) -> Result<Self, RecordError> {
        Self::collect(McapStream::open(path)?)
    }

    /// Reads an MCAP file held in memory; `path` names it in errors.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self, RecordError> {
        Self::collect(McapStream::from_bytes(path, bytes)?)
    }

    fn collect<R: Read + Seek>(mut stream: McapStream<R>) -> Result<Self, RecordError> {
        let mut channels = BTreeMap::new();
        let mut messages = Vec::new();
        let mut metadata = Vec::new();
        while let Some(entry) = stream.next_entry()? {
            match entry {
                Entry::Channel(c) => {
                    channels.insert(c.id, c);
                }
                Entry::Message(m) => messages.push(m),
                Entry::Metadata { name, metadata: m } => metadata.push((name, m)),
            }
        }
        let status = stream.into_status();
        Ok(Self {
            channels,
            messages,
            metadata,
            status,
        })
    }

    /// The last metadata record named `name`.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

/// A decoded episode.
#[derive(Clone, Debug)]
pub struct Episode {
    pub path: PathBuf,
    pub meta: EpisodeMeta,
    /// `None` when the recording did not finish (crash, or dropped without a result).
    pub result: Option<EpisodeResult>,
    /// Samples in file order (time order for one recorder).
    pub samples: Vec<(TimeNs, Sample)>,
    /// Complete or cut short ([`Episode::open`] refuses corrupt files).
    pub status: ReadStatus,
    /// Messages on topics this reader does not know, or that did not decode.
    pub undecoded: usize,
}

/// The episodes of a folder: every `*.mcap` in `dir`, sorted by name; an unreadable folder, or one
/// without any, is an error naming it.
pub fn episode_paths(dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let entries = std::fs::read_dir(dir).map_err(|e| RecordError::io(dir, e))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(RecordError::invalid(
            dir,
            "no .mcap episodes in this folder",
        ));
    }
    Ok(paths)
}

impl Episode {
    /// Opens and decodes `path`, cut short or not; a corrupt file is an error naming the file and
    /// its first corrupt record.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        Self::from_raw(path, RawEpisode::read(path)?)
    }

    /// [`Episode::open`] decoding only the messages on `topics` (the others are skipped, not counted
    /// as undecoded): a reader that needs the ultrasound and the poses does not decode the wrist
    /// camera's images.
    pub fn open_topics(path: &Path, topics: &[&str]) -> Result<Self, RecordError> {
        Self::decode(path, RawEpisode::read(path)?, |topic| {
            topics.contains(&topic)
        })
    }

    /// Decodes what was read from `path`; refuses a corrupt file.
    pub fn from_raw(path: &Path, raw: RawEpisode) -> Result<Self, RecordError> {
        Self::decode(path, raw, |_| true)
    }

    fn decode(
        path: &Path,
        raw: RawEpisode,
        wanted: impl Fn(&str) -> bool,
    ) -> Result<Self, RecordError> {
        if let ReadStatus::Corrupt(corruption) = &raw.status {
            return Err(RecordError::Corrupt {
                path: path.to_path_buf(),
                corruption: corruption.clone(),
            });
        }
        let meta = raw.metadata(META_EPISODE).ok_or_else(|| {
            RecordError::invalid(path, "no `episode` metadata record: not a sonodojo episode")
        })?;
        let meta = EpisodeMeta::from_map(path, meta)?;
        let result = raw.metadata(META_RESULT).map(EpisodeResult::from_map);
        let status = raw.status;
        let mut samples = Vec::with_capacity(raw.messages.len());
        let mut undecoded = 0;
        // Each message's bytes are freed as it is decoded.
        for m in raw.messages {
            let channel = raw.channels.get(&m.channel_id);
            if channel.is_some_and(|c| !wanted(&c.topic)) {
                continue;
            }
            let decoded = channel
                .filter(|c| TOPICS.iter().any(|t| t.topic == c.topic))
                .and_then(|c| Sample::decode(&c.topic, &m.data));
            match decoded {
                Some(s) => samples.push((m.log_time_ns, s)),
                None => undecoded += 1,
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            meta,
            result,
            samples,
            status,
            undecoded,
        })
    }

    /// Samples on one topic, with their times.
    pub fn topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = (TimeNs, &'a Sample)> + 'a {
        self.samples
            .iter()
            .filter(move |(_, s)| s.topic().topic == topic)
            .map(|(t, s)| (*t, s))
    }

    /// Every sample in time order (to play an episode's observations back); equal times keep file
    /// order. An action is logged with the time its increment began, after later observations.
    pub fn in_time_order(&self) -> Vec<&(TimeNs, Sample)> {
        let mut v: Vec<&(TimeNs, Sample)> = self.samples.iter().collect();
        v.sort_by_key(|(t, _)| *t);
        v
    }

    /// Simulated time of the last sample (ns).
    pub fn end_ns(&self) -> TimeNs {
        self.samples.last().map_or(0, |(t, _)| *t)
    }
}
