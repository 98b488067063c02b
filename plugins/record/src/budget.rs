//! The size ceiling's book-keeping: [`SizeBudget`] bounds, from above, how large the file would be if
//! the episode were closed right after the next record (the open chunk compressed at its worst, its
//! message indexes, a result record, the summary and footer), so that the recorder can close the
//! episode before the file outgrows `RecorderConfig::max_file_bytes`.

use std::collections::BTreeSet;

/// The chunk record's prefix and header: opcode and length, start and end time, uncompressed size,
/// CRC, the compression name (`zstd`) and compressed size.
const CHUNK_FRAME_BYTES: u64 = 9 + 8 + 8 + 8 + 4 + (4 + 4) + 8;
/// A message record's prefix and header: channel, sequence, log and publish time.
pub(crate) const MESSAGE_FRAME_BYTES: u64 = 9 + 2 + 4 + 8 + 8;
/// A message index record's prefix, channel and entry-array length, and one entry.
const INDEX_FRAME_BYTES: u64 = 9 + 2 + 4;
const INDEX_ENTRY_BYTES: u64 = 8 + 8;
/// A chunk index in the summary, without its per-channel entries (10 bytes each).
const CHUNK_INDEX_BYTES: u64 = 9 + 8 * 4 + 4 + 8 + (4 + 4) + 8 + 8;
/// Statistics, without their per-channel counts (10 bytes each).
const STATISTICS_BYTES: u64 = 9 + 8 + 2 + 4 + 4 + 4 + 4 + 8 + 8 + 4;
/// Per channel, in chunk indexes and statistics.
const PER_CHANNEL_BYTES: u64 = 2 + 8;
/// The rest of the summary and the file's end: data end, metadata indexes (two, with short names),
/// summary offsets (at most six groups), footer and end magic.
const CLOSING_BYTES: u64 = (9 + 4) + 2 * (9 + 8 + 8 + 4 + 32) + 6 * (9 + 1 + 8 + 8) + (9 + 20) + 8;
/// Room kept for the result record written at the end (its notes included).
pub const RESULT_RESERVE_BYTES: u64 = 4096;

/// zstd's output for `n` bytes at its worst (incompressible data): the input, block and frame headers,
/// with a wide margin (zstd's own bound is n + n/256 + 64 for inputs over 128 KiB).
fn compressed_bound_bytes(n: u64) -> u64 {
    n + n / 128 + 512
}

/// What the file holds and would still need to be closed (see the module doc).
#[derive(Clone, Debug)]
pub(crate) struct SizeBudget {
    max_file_bytes: u64,
    /// The file's length when the last chunk closed (everything before the open chunk).
    closed_file_bytes: u64,
    /// Uncompressed records of the open chunk.
    open_chunk_bytes: u64,
    /// Its message index records.
    open_index_bytes: u64,
    open_channels: BTreeSet<u16>,
    /// Summary records so far: schemas and channels (repeated there) and chunk indexes.
    summary_bytes: u64,
    channels: u64,
}

impl SizeBudget {
    pub fn new(max_file_bytes: u64, file_bytes: u64) -> Self {
        Self {
            max_file_bytes,
            closed_file_bytes: file_bytes,
            open_chunk_bytes: 0,
            open_index_bytes: 0,
            open_channels: BTreeSet::new(),
            summary_bytes: 0,
            channels: 0,
        }
    }

    /// An upper bound on the closed file's size after a message record of `message_bytes` on
    /// `channel`, preceded by `new_channel_bytes` of schema and channel records when the channel is
    /// new.
    pub fn closed_size_after(
        &self,
        channel: u16,
        message_bytes: u64,
        new_channel_bytes: u64,
    ) -> u64 {
        let chunk_bytes = self.open_chunk_bytes + new_channel_bytes + message_bytes;
        let new_in_chunk = !self.open_channels.contains(&channel);
        let index_bytes = self.open_index_bytes
            + INDEX_ENTRY_BYTES
            + if new_in_chunk { INDEX_FRAME_BYTES } else { 0 };
        let channels = self.channels + u64::from(new_channel_bytes > 0);
        let chunk_channels = self.open_channels.len() as u64 + u64::from(new_in_chunk);
        self.closed_file_bytes
            + CHUNK_FRAME_BYTES
            + compressed_bound_bytes(chunk_bytes)
            + index_bytes
            + RESULT_RESERVE_BYTES
            + self.summary_bytes
            + new_channel_bytes
            + CHUNK_INDEX_BYTES
            + PER_CHANNEL_BYTES * chunk_channels
            + STATISTICS_BYTES
            + PER_CHANNEL_BYTES * channels
            + CLOSING_BYTES
    }

    /// Whether the file, closed after that message, would stay within `max_file_bytes`.
    pub fn fits(&self, channel: u16, message_bytes: u64, new_channel_bytes: u64) -> bool {
        self.closed_size_after(channel, message_bytes, new_channel_bytes) <= self.max_file_bytes
    }

    /// The record was written into the open chunk.
    pub fn add(&mut self, channel: u16, message_bytes: u64, new_channel_bytes: u64) {
        if new_channel_bytes > 0 {
            self.channels += 1;
            self.summary_bytes += new_channel_bytes;
        }
        if self.open_channels.insert(channel) {
            self.open_index_bytes += INDEX_FRAME_BYTES;
        }
        self.open_index_bytes += INDEX_ENTRY_BYTES;
        self.open_chunk_bytes += new_channel_bytes + message_bytes;
    }

    /// Uncompressed bytes in the open chunk.
    pub fn open_chunk_bytes(&self) -> u64 {
        self.open_chunk_bytes
    }

    /// The open chunk closed; the file is now `file_bytes` long.
    pub fn chunk_closed(&mut self, file_bytes: u64) {
        if self.open_chunk_bytes > 0 {
            self.summary_bytes +=
                CHUNK_INDEX_BYTES + PER_CHANNEL_BYTES * self.open_channels.len() as u64;
        }
        self.closed_file_bytes = file_bytes;
        self.open_chunk_bytes = 0;
        self.open_index_bytes = 0;
        self.open_channels.clear();
    }
}
