//! Reading an episode, whole or cut short: records are read in file order up to the first one that is
//! incomplete, so a file whose recorder was killed yields everything up to its last closed chunk.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record;

use crate::error::RecordError;
use crate::messages::{Sample, TimeNs};
use crate::schema::TOPICS;
use crate::writer::{EpisodeMeta, EpisodeResult, META_EPISODE, META_RESULT};

/// A schema as stored in the file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredSchema {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel as stored in the file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoredChannel {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema: Option<StoredSchema>,
}

/// One message as stored: its channel, time and bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawRecord {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time_ns: TimeNs,
    pub publish_time_ns: TimeNs,
    pub data: Vec<u8>,
}

/// Everything readable in an MCAP file, in file order.
#[derive(Clone, Debug, Default)]
pub struct RawEpisode {
    pub channels: BTreeMap<u16, StoredChannel>,
    pub messages: Vec<RawRecord>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The file ends with its summary and footer (it was closed properly).
    pub complete: bool,
    /// Why reading stopped early, for a file that was cut short.
    pub truncated: Option<String>,
}

impl RawEpisode {
    /// Reads `path` as far as it is intact.
    pub fn read(path: &Path) -> Result<Self, RecordError> {
        let bytes = std::fs::read(path).map_err(|e| RecordError::io(path, e))?;
        Self::parse(path, &bytes)
    }

    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self, RecordError> {
        let mut out = RawEpisode::default();
        let mut schemas: BTreeMap<u16, StoredSchema> = BTreeMap::new();
        let records = ChunkFlattener::new_with_options(bytes, Options::IgnoreEndMagic.into())
            .map_err(|e| RecordError::mcap(path, e))?;
        let mut saw_header = false;
        for record in records {
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    out.truncated = Some(e.to_string());
                    break;
                }
            };
            match record {
                Record::Header(_) => saw_header = true,
                Record::Schema { header, data } => {
                    schemas.insert(
                        header.id,
                        StoredSchema {
                            name: header.name,
                            encoding: header.encoding,
                            data: data.into_owned(),
                        },
                    );
                }
                Record::Channel(c) => {
                    let schema = schemas.get(&c.schema_id).cloned();
                    out.channels.insert(
                        c.id,
                        StoredChannel {
                            id: c.id,
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            schema,
                        },
                    );
                }
                Record::Message { header, data } => out.messages.push(RawRecord {
                    channel_id: header.channel_id,
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                }),
                Record::Metadata(m) => out.metadata.push((m.name, m.metadata)),
                Record::Footer(_) => out.complete = true,
                _ => {}
            }
        }
        if !saw_header {
            return Err(RecordError::mcap(path, "no MCAP header"));
        }
        if out.truncated.is_none() && !out.complete {
            out.truncated = Some("the file ends before its footer".into());
        }
        Ok(out)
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
    /// Closed with index and footer.
    pub complete: bool,
    pub truncated: Option<String>,
    /// Messages on topics this reader does not know, or that did not decode.
    pub undecoded: usize,
}

impl Episode {
    /// Opens and decodes `path`, cut short or not.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let raw = RawEpisode::read(path)?;
        let meta = raw.metadata(META_EPISODE).ok_or_else(|| {
            RecordError::invalid(path, "no `episode` metadata record: not a sonodojo episode")
        })?;
        let meta = EpisodeMeta::from_map(path, meta)?;
        let result = raw.metadata(META_RESULT).map(EpisodeResult::from_map);
        let mut samples = Vec::with_capacity(raw.messages.len());
        let mut undecoded = 0;
        for m in &raw.messages {
            let decoded = raw
                .channels
                .get(&m.channel_id)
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
            complete: raw.complete,
            truncated: raw.truncated,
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
