//! The one reader of episode files, [`McapStream`]: it streams a file record by record (never whole,
//! whatever its size or kind: `/dev/zero` ends at its first 8 bytes) and verifies each chunk before it
//! hands out anything from it. Replay, the loader (through [`crate::reader`]) and recovery all read
//! through it. At the end it says whether the file was complete, cut short or corrupt, and where
//! ([`ReadStatus`]).
//!
//! What is checked:
//! - every record length against [`MAX_RECORD_BYTES`], before anything is allocated for it;
//! - every chunk: its record length against its header and compressed size, its compression, its
//!   uncompressed size and CRC (a chunk without a CRC cannot be verified and is not accepted), the
//!   records inside it (schemas, channels and messages only), and the log-time range its header claims
//!   against the messages it holds (the CRC does not cover the header);
//! - the message indexes after a chunk, entry by entry, against the chunk: a chunk is handed out only
//!   once the record after its indexes has been reached;
//! - which records may stand where (an episode holds no private or summary records in its data
//!   section), the data-section CRC, the summary CRC, the footer and the end magic.
//!
//! How a file is classed: a file that ends inside a record, or at a chunk whose header still holds the
//! writer's placeholder (the recorder was killed or its disk filled while the chunk was open), is cut
//! short; everything before that record is intact. But a file that ends with its footer and the MCAP
//! magic was not cut short, so there a record running past its end has a corrupt length. Any other
//! failure is corruption. Reading stops at the first problem: what came before it is kept, nothing from
//! that record on is returned.
//!
//! Not covered: records outside chunks (the metadata records) carry no CRC of their own; in a complete
//! file the data-section CRC covers them (and every other byte before the summary), so a change there
//! is reported, though only at the end of the data section and without saying which byte. In a file
//! cut short there is no such CRC.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt;
use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::error::RecordError;
use crate::limits::MAX_RECORD_BYTES;
use crate::messages::TimeNs;
use crate::status::opcode_name;
pub use crate::status::{CorruptPlace, Corruption, CutShort, ReadStatus};
use crate::verify::{
    ChunkIndex, RECORD_PREFIX_BYTES, claimed_log_time, describe, parse, take_record, verify_chunk,
};

/// Bytes asked of the file at a time, so that the reader's buffer grows with what the file holds, not
/// with what a (perhaps corrupt) length field claims.
const READ_STEP_BYTES: usize = 1 << 20;
/// The footer record (prefix and 20 bytes) and the end magic that close a complete file.
const TRAILER_BYTES: u64 = RECORD_PREFIX_BYTES + 20 + 8;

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

/// What the stream hands out, in file order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Entry {
    /// A channel, with its schema, before its first message.
    Channel(StoredChannel),
    Message(RawRecord),
    /// A metadata record (outside the chunks: not covered by a chunk CRC, see the module doc).
    Metadata {
        name: String,
        metadata: BTreeMap<String, String>,
    },
}

/// Which part of the file the next record belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Section {
    Data,
    Summary,
    /// After the footer: only the end magic is left.
    Trailer,
}

/// A verified chunk, held back until its message indexes have been checked.
#[derive(Debug)]
struct HeldChunk {
    index: usize,
    offset_bytes: u64,
    claimed_log_time_ns: (TimeNs, TimeNs),
    entries: Vec<Entry>,
    /// What each channel's message index must hold.
    expected_index: ChunkIndex,
    /// Channels whose message index has been read.
    indexed: BTreeSet<u16>,
}

/// Everything the stream keeps between records, apart from the source and the MCAP reader.
#[derive(Debug)]
struct State {
    /// Start of the next top-level record (bytes from the start of the file).
    offset_bytes: u64,
    section: Section,
    /// The file ends with a footer and the end magic: it claims to be complete.
    ends_with_footer: bool,
    saw_header: bool,
    verified_chunks: usize,
    held: Option<HeldChunk>,
    ready: VecDeque<Entry>,
    schemas: BTreeMap<u16, StoredSchema>,
    status: Option<ReadStatus>,
}

/// A verifying, streaming reader of one MCAP file (see the module doc).
pub struct McapStream<R> {
    path: PathBuf,
    source: R,
    reader: LinearReader,
    state: State,
}

impl<R> fmt::Debug for McapStream<R> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("McapStream")
            .field("path", &self.path)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl McapStream<File> {
    /// Opens `path` and reads its magic and header: a file that is not MCAP is an error naming it.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let file = File::open(path).map_err(|e| RecordError::io(path, e))?;
        Self::new(path, file)
    }
}

impl<'a> McapStream<io::Cursor<&'a [u8]>> {
    /// Reads an MCAP file held in memory; `path` names it in errors.
    pub fn from_bytes(path: &Path, bytes: &'a [u8]) -> Result<Self, RecordError> {
        Self::new(path, io::Cursor::new(bytes))
    }
}

impl<R: Read + Seek> McapStream<R> {
    /// Reads `source` from its start; `path` names it in errors. The source is seeked only to look at
    /// its last bytes (whether it ends with a footer) and, once reading has stopped, at the header of
    /// the record that failed; a source that cannot seek is read all the same.
    pub fn new(path: &Path, mut source: R) -> Result<Self, RecordError> {
        let ends_with_footer =
            ends_with_footer(&mut source).map_err(|e| RecordError::io(path, e))?;
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(MAX_RECORD_BYTES as usize);
        let mut stream = Self {
            path: path.to_path_buf(),
            source,
            reader: LinearReader::new_with_options(options),
            state: State {
                offset_bytes: mcap::MAGIC.len() as u64,
                section: Section::Data,
                ends_with_footer,
                saw_header: false,
                verified_chunks: 0,
                held: None,
                ready: VecDeque::new(),
                schemas: BTreeMap::new(),
                status: None,
            },
        };
        while !stream.state.saw_header && stream.state.status.is_none() {
            stream.step()?;
        }
        Ok(stream)
    }

    /// The next entry, or `None` once reading has stopped (then [`McapStream::status`] says why).
    /// Errors are the source's read errors; problems with the file's content end in its status.
    pub fn next_entry(&mut self) -> Result<Option<Entry>, RecordError> {
        loop {
            if let Some(entry) = self.state.ready.pop_front() {
                return Ok(Some(entry));
            }
            if self.state.status.is_some() {
                return Ok(None);
            }
            self.step()?;
        }
    }

    /// Why reading stopped; `None` while there is more to read.
    pub fn status(&self) -> Option<&ReadStatus> {
        self.state.status.as_ref()
    }

    /// Why reading stopped, once [`McapStream::next_entry`] has returned `None`.
    pub fn into_status(self) -> ReadStatus {
        let verified_chunks = self.state.verified_chunks;
        self.state.status.unwrap_or_else(|| {
            ReadStatus::CutShort(CutShort {
                offset_bytes: self.state.offset_bytes,
                verified_chunks,
                reason: "the caller stopped reading before the end".into(),
            })
        })
    }

    /// Chunks read and verified so far.
    pub fn verified_chunks(&self) -> usize {
        self.state.verified_chunks
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads one top-level record, or sets the status.
    fn step(&mut self) -> Result<(), RecordError> {
        let Self {
            path,
            source,
            reader,
            state,
        } = self;
        loop {
            match reader.next_event() {
                None => {
                    state.end_of_file();
                    return Ok(());
                }
                Some(Ok(LinearReadEvent::ReadRequest(want))) => {
                    fill(reader, source, want).map_err(|e| RecordError::io(path, e))?;
                }
                Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                    return state.on_record(path, opcode, data);
                }
                Some(Err(e)) => {
                    let peeked = peek(source, state.offset_bytes);
                    return state.on_error(path, e, peeked);
                }
            }
        }
    }
}

/// Gives the MCAP reader up to `want` bytes (at most [`READ_STEP_BYTES`]); 0 bytes tells it the
/// file has ended.
pub(crate) fn fill(
    reader: &mut LinearReader,
    source: &mut impl Read,
    want: usize,
) -> io::Result<()> {
    let buf = reader.insert(want.clamp(1, READ_STEP_BYTES));
    let n = loop {
        match source.read(buf) {
            Ok(n) => break n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    };
    reader.notify_read(n);
    Ok(())
}

/// Whether the source ends with a footer record and the MCAP magic (it then claims to be complete).
/// Leaves the source at its start; a source that cannot seek (a pipe) is taken not to.
fn ends_with_footer<R: Read + Seek>(source: &mut R) -> io::Result<bool> {
    let Ok(len) = source.seek(SeekFrom::End(0)) else {
        return Ok(false);
    };
    let mut tail = [0u8; TRAILER_BYTES as usize];
    let read = if len >= mcap::MAGIC.len() as u64 + TRAILER_BYTES {
        source
            .seek(SeekFrom::Start(len - TRAILER_BYTES))
            .and_then(|_| source.read_exact(&mut tail))
    } else {
        Err(io::ErrorKind::UnexpectedEof.into())
    };
    source.seek(SeekFrom::Start(0))?;
    Ok(read.is_ok()
        && tail[0] == op::FOOTER
        && tail[1..9] == 20u64.to_le_bytes()
        && tail[29..] == *mcap::MAGIC)
}

/// The start of the record at `offset_bytes`, read after reading has stopped there (to say what the
/// failing record was and which log times a chunk claimed).
#[derive(Clone, Copy, Debug, Default)]
struct Peeked {
    opcode: Option<u8>,
    claimed_log_time_ns: Option<(TimeNs, TimeNs)>,
}

fn peek<R: Read + Seek>(source: &mut R, offset_bytes: u64) -> Peeked {
    let mut buf = [0u8; RECORD_PREFIX_BYTES as usize + 16];
    let mut got = 0;
    if source.seek(SeekFrom::Start(offset_bytes)).is_ok() {
        while got < buf.len() {
            match source.read(&mut buf[got..]) {
                Ok(0) | Err(_) => break,
                Ok(n) => got += n,
            }
        }
    }
    Peeked {
        opcode: (got > 0).then_some(buf[0]),
        claimed_log_time_ns: (got == buf.len() && buf[0] == op::CHUNK)
            .then(|| claimed_log_time(&buf[RECORD_PREFIX_BYTES as usize..]))
            .flatten(),
    }
}

impl State {
    fn on_record(&mut self, path: &Path, opcode: u8, data: &[u8]) -> Result<(), RecordError> {
        let offset = self.offset_bytes;
        self.offset_bytes += RECORD_PREFIX_BYTES + data.len() as u64;
        if !self.saw_header {
            if opcode != op::HEADER {
                return Err(RecordError::mcap(
                    path,
                    format!(
                        "its first record is a {} record, not a header",
                        opcode_name(opcode)
                    ),
                ));
            }
            parse(opcode, data).map_err(|why| RecordError::mcap(path, why))?;
            self.saw_header = true;
            return Ok(());
        }
        match self.section {
            Section::Data => self.data_record(opcode, data, offset),
            Section::Summary | Section::Trailer => self.summary_record(opcode, data, offset),
        }
        Ok(())
    }

    /// A record of the data section.
    fn data_record(&mut self, opcode: u8, data: &[u8], offset: u64) {
        if opcode == op::MESSAGE_INDEX {
            self.message_index(data, offset);
            return;
        }
        if !self.release_held() {
            return;
        }
        let problem = match opcode {
            op::CHUNK => {
                self.chunk(data, offset);
                None
            }
            // Metadata; attachments (checked against their CRC when parsed, then skipped); and, in
            // files other writers made, schemas, channels and messages outside chunks.
            op::METADATA | op::ATTACHMENT | op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                match parse(opcode, data) {
                    Ok(record) => {
                        let mut entries = Vec::new();
                        take_record(
                            record,
                            &mut self.schemas,
                            &mut entries,
                            &mut ChunkIndex::new(),
                            0,
                        );
                        self.ready.extend(entries);
                        None
                    }
                    Err(why) => Some(why),
                }
            }
            op::DATA_END => {
                self.section = Section::Summary;
                None
            }
            op::HEADER => Some("a second header".into()),
            op::FOOTER => Some("a footer before the end of the data section".into()),
            _ => Some("it does not belong in an episode's data section".into()),
        };
        if let Some(reason) = problem {
            self.corrupt(CorruptPlace::Record { opcode }, offset, reason);
        }
    }

    /// A record after the data end: checked, not used.
    fn summary_record(&mut self, opcode: u8, data: &[u8], offset: u64) {
        let allowed = matches!(
            opcode,
            op::SCHEMA
                | op::CHANNEL
                | op::CHUNK_INDEX
                | op::ATTACHMENT_INDEX
                | op::METADATA_INDEX
                | op::STATISTICS
                | op::SUMMARY_OFFSET
                | op::FOOTER
        );
        if self.section == Section::Trailer || !allowed {
            let reason = format!("a {} record does not belong there", opcode_name(opcode));
            self.corrupt(CorruptPlace::Summary, offset, reason);
        } else if let Err(reason) = parse(opcode, data) {
            self.corrupt(CorruptPlace::Summary, offset, reason);
        } else if opcode == op::FOOTER {
            self.section = Section::Trailer;
        }
    }

    /// A chunk record: verified whole, then held until its message indexes have been checked.
    fn chunk(&mut self, body: &[u8], offset: u64) {
        let index = self.verified_chunks;
        match verify_chunk(body, &mut self.schemas) {
            Ok(chunk) => {
                self.verified_chunks += 1;
                self.held = Some(HeldChunk {
                    index,
                    offset_bytes: offset,
                    claimed_log_time_ns: chunk.claimed_log_time_ns,
                    entries: chunk.entries,
                    expected_index: chunk.index,
                    indexed: BTreeSet::new(),
                });
            }
            Err(reason) => {
                let place = CorruptPlace::Chunk {
                    index,
                    claimed_log_time_ns: claimed_log_time(body),
                };
                self.corrupt(place, offset, reason);
            }
        }
    }

    /// A message index: it must follow a chunk and match it entry by entry.
    fn message_index(&mut self, data: &[u8], offset: u64) {
        let Some(held) = self.held.as_mut() else {
            let place = CorruptPlace::Record {
                opcode: op::MESSAGE_INDEX,
            };
            self.corrupt(
                place,
                offset,
                "a message index that follows no chunk".into(),
            );
            return;
        };
        let problem = match parse(op::MESSAGE_INDEX, data) {
            Ok(Record::MessageIndex(index)) => {
                let expected = held.expected_index.get(&index.channel_id);
                let found: Vec<(TimeNs, u64)> = index
                    .records
                    .iter()
                    .map(|e| (e.log_time, e.offset))
                    .collect();
                if !held.indexed.insert(index.channel_id) {
                    Some(format!("a second index for channel {}", index.channel_id))
                } else if expected != Some(&found) {
                    Some(format!(
                        "its index for channel {} ({} entries) disagrees with the chunk ({} messages \
                         on that channel)",
                        index.channel_id,
                        found.len(),
                        expected.map_or(0, Vec::len)
                    ))
                } else {
                    None
                }
            }
            Ok(_) => Some("a message index record that reads as another kind".into()),
            Err(why) => Some(why),
        };
        if let Some(reason) = problem {
            self.corrupt_held(format!("{reason} (index record at byte {offset})"));
        }
    }

    /// Hands out the held chunk once the record after its indexes has arrived; false (and the status
    /// corrupt) when its indexes were only partly there. A chunk with no indexes at all (other writers
    /// may leave them out) is handed out.
    fn release_held(&mut self) -> bool {
        let Some(held) = self.held.as_ref() else {
            return true;
        };
        let channels = held.expected_index.len();
        if !held.indexed.is_empty() && held.indexed.len() != channels {
            let reason = format!(
                "its message indexes cover {} of its {channels} channels",
                held.indexed.len()
            );
            self.corrupt_held(reason);
            return false;
        }
        if let Some(held) = self.held.take() {
            self.ready.extend(held.entries);
        }
        true
    }

    /// The held chunk's indexes failed: it is dropped, and reading stops at it.
    fn corrupt_held(&mut self, reason: String) {
        if let Some(held) = self.held.take() {
            self.stop(ReadStatus::Corrupt(Corruption {
                place: CorruptPlace::Chunk {
                    index: held.index,
                    claimed_log_time_ns: Some(held.claimed_log_time_ns),
                },
                offset_bytes: held.offset_bytes,
                verified_chunks: held.index,
                reason,
            }));
        }
    }

    /// Reading stops at a corrupt record; the chunk before it, if its indexes are whole, is kept.
    fn corrupt(&mut self, place: CorruptPlace, offset_bytes: u64, reason: String) {
        self.release_held();
        self.stop(ReadStatus::Corrupt(Corruption {
            place,
            offset_bytes,
            verified_chunks: self.verified_chunks,
            reason,
        }));
    }

    /// Reading stops where the file does: the chunk before, verified, is kept even if the file ends
    /// inside its indexes.
    fn cut_short(&mut self, offset_bytes: u64, reason: String) {
        if let Some(held) = self.held.take() {
            self.ready.extend(held.entries);
        }
        self.stop(ReadStatus::CutShort(CutShort {
            offset_bytes,
            verified_chunks: self.verified_chunks,
            reason,
        }));
    }

    /// Sets the status, unless an earlier problem already has.
    fn stop(&mut self, status: ReadStatus) {
        if self.status.is_none() {
            self.status = Some(status);
        }
    }

    /// The MCAP reader found the end magic and nothing after it.
    fn end_of_file(&mut self) {
        if self.section == Section::Trailer {
            self.release_held();
            self.stop(ReadStatus::Complete);
        } else {
            let offset = self.offset_bytes;
            self.corrupt(
                CorruptPlace::Summary,
                offset,
                "the file ends without a footer".into(),
            );
        }
    }

    /// The MCAP reader failed on the record at `offset_bytes`, which starts as `peeked` says.
    fn on_error(&mut self, path: &Path, e: McapError, peeked: Peeked) -> Result<(), RecordError> {
        let offset = self.offset_bytes;
        if !self.saw_header {
            let why = match e {
                McapError::BadMagic => {
                    "bad magic (it does not start with the MCAP magic bytes)".to_string()
                }
                McapError::UnexpectedEof => "it ends before its header".to_string(),
                other => describe(&other),
            };
            return Err(RecordError::mcap(path, why));
        }
        let in_summary = self.section != Section::Data;
        let place = match peeked.opcode {
            _ if in_summary => CorruptPlace::Summary,
            Some(op::CHUNK) => CorruptPlace::Chunk {
                index: self.verified_chunks,
                claimed_log_time_ns: peeked.claimed_log_time_ns,
            },
            Some(opcode) => CorruptPlace::Record { opcode },
            None => CorruptPlace::DataSection,
        };
        let in_held_index = peeked.opcode == Some(op::MESSAGE_INDEX) && self.held.is_some();
        match e {
            McapError::UnexpectedEof if !self.ends_with_footer => {
                let reason = match peeked.opcode {
                    None => "the file ends there, before its summary and footer".into(),
                    Some(op::CHUNK) => format!(
                        "the file ends inside chunk {} (the recorder stopped while writing it)",
                        self.verified_chunks
                    ),
                    Some(opcode) => {
                        format!("the file ends inside a {} record", opcode_name(opcode))
                    }
                };
                self.cut_short(offset, reason);
            }
            McapError::RecordTooLarge {
                opcode: op::CHUNK,
                len: u64::MAX,
            } if !self.ends_with_footer && !in_summary => {
                let reason = format!(
                    "chunk {} was never closed (its header still holds the writer's placeholder)",
                    self.verified_chunks
                );
                self.cut_short(offset, reason);
            }
            McapError::BadDataCrc { .. } => {
                self.corrupt(CorruptPlace::DataSection, offset, describe(&e));
            }
            // These belong to the end of the file; in the data section, a record's opcode was
            // flipped into a footer's.
            McapError::BadSummaryCrc { .. } => self.corrupt(place, offset, describe(&e)),
            McapError::BadMagic => self.corrupt(place, offset, "the end magic is wrong".into()),
            McapError::BytesAfterEndMagic => {
                self.corrupt(place, offset, "bytes follow the end magic".into());
            }
            other => {
                let reason = match other {
                    McapError::UnexpectedEof => {
                        "its length runs past the end of the file, though the file ends with its \
                         footer"
                            .to_string()
                    }
                    other => describe(&other),
                };
                if in_held_index {
                    self.corrupt_held(format!("its message index at byte {offset}: {reason}"));
                } else {
                    self.corrupt(place, offset, reason);
                }
            }
        }
        Ok(())
    }
}
