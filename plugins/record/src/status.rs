//! What reading a file found: complete, cut short or corrupt, and where ([`ReadStatus`]).

use std::fmt;

use mcap::records::op;

use crate::messages::TimeNs;

/// How far a file could be read, and why it stopped.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ReadStatus {
    /// It ends with its summary, footer and end magic, and every check passed.
    Complete,
    /// It stops early (the recorder was killed, or its disk filled): everything before is intact.
    CutShort(CutShort),
    /// A check failed: everything before the failing record is intact, nothing from it on was read.
    Corrupt(Corruption),
}

impl ReadStatus {
    pub fn is_complete(&self) -> bool {
        matches!(self, ReadStatus::Complete)
    }

    pub fn corruption(&self) -> Option<&Corruption> {
        match self {
            ReadStatus::Corrupt(c) => Some(c),
            _ => None,
        }
    }

    pub fn cut_short(&self) -> Option<&CutShort> {
        match self {
            ReadStatus::CutShort(c) => Some(c),
            _ => None,
        }
    }
}

/// Where a file that was cut short stops.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CutShort {
    /// Start of the record that is not all there (bytes from the start of the file).
    pub offset_bytes: u64,
    /// Chunks read and verified before it.
    pub verified_chunks: usize,
    pub reason: String,
}

/// The first record of a file that failed a check.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Corruption {
    pub place: CorruptPlace,
    /// Start of the failing record, or of the chunk whose index failed (bytes from the file's start).
    pub offset_bytes: u64,
    /// Chunks read and verified before it: their messages are intact.
    pub verified_chunks: usize,
    pub reason: String,
}

/// What failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorruptPlace {
    /// A chunk, or its message indexes: its index counts chunks from 0 in file order; the log-time
    /// range is what its header claims (absent when the header could not be read).
    Chunk {
        index: usize,
        claimed_log_time_ns: Option<(TimeNs, TimeNs)>,
    },
    /// A record of the data section outside the chunks, by opcode.
    Record { opcode: u8 },
    /// The data-section CRC: each chunk's content checked out, but some other byte before the summary
    /// differs (a metadata or header record, a chunk's compressed framing).
    DataSection,
    /// The summary, the footer or the end magic (the data before them checked out).
    Summary,
}

impl fmt::Display for ReadStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReadStatus::Complete => write!(f, "complete"),
            ReadStatus::CutShort(c) => write!(f, "{c}"),
            ReadStatus::Corrupt(c) => write!(f, "corrupt: {c}"),
        }
    }
}

impl fmt::Display for CutShort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cut short at byte {} after {} verified chunks: {}",
            self.offset_bytes, self.verified_chunks, self.reason
        )
    }
}

impl fmt::Display for Corruption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} at byte {}: {}; the {} chunks before it are intact",
            self.place, self.offset_bytes, self.reason, self.verified_chunks
        )
    }
}

impl fmt::Display for CorruptPlace {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CorruptPlace::Chunk {
                index,
                claimed_log_time_ns: Some((start, end)),
            } => write!(
                f,
                "chunk {index} (log time {:.3}-{:.3} s by its header)",
                *start as f64 * 1e-9,
                *end as f64 * 1e-9
            ),
            CorruptPlace::Chunk { index, .. } => write!(f, "chunk {index} (header unreadable)"),
            CorruptPlace::Record { opcode } => write!(f, "a {} record", opcode_name(*opcode)),
            CorruptPlace::DataSection => write!(f, "the data section's CRC"),
            CorruptPlace::Summary => write!(f, "the summary"),
        }
    }
}

/// The MCAP name of a record kind, for messages.
pub(crate) fn opcode_name(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "header",
        op::FOOTER => "footer",
        op::SCHEMA => "schema",
        op::CHANNEL => "channel",
        op::MESSAGE => "message",
        op::CHUNK => "chunk",
        op::MESSAGE_INDEX => "message index",
        op::CHUNK_INDEX => "chunk index",
        op::ATTACHMENT => "attachment",
        op::ATTACHMENT_INDEX => "attachment index",
        op::STATISTICS => "statistics",
        op::METADATA => "metadata",
        op::METADATA_INDEX => "metadata index",
        op::SUMMARY_OFFSET => "summary offset",
        op::DATA_END => "data end",
        _ => return format!("unknown (opcode {opcode:#04x})"),
    };
    name.into()
}
