//! Checking records before their content is used: [`parse`] parses a record only once its length
//! fields fit inside it (the MCAP parser reserves a string's claimed length before reading it, so a
//! corrupt one could ask for gigabytes), and [`verify_chunk`] checks a whole chunk (see
//! [`crate::stream`]) and reads the records inside it.

use std::collections::BTreeMap;
use std::io::Read;

use mcap::McapError;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::limits::MAX_RECORD_BYTES;
use crate::messages::TimeNs;
use crate::status::opcode_name;
use crate::stream::{Entry, RawRecord, StoredChannel, StoredSchema, fill};

/// Every record starts with its opcode (1 byte) and its length (8 bytes).
pub(crate) const RECORD_PREFIX_BYTES: u64 = 9;
/// A chunk header without its compression name: start and end time, uncompressed size, CRC, the
/// name's length, compressed size.
const CHUNK_HEADER_FIXED_BYTES: u64 = 8 + 8 + 8 + 4 + 4 + 8;

/// Words for an MCAP error.
pub(crate) fn describe(e: &McapError) -> String {
    match e {
        McapError::BadChunkCrc { saved, calculated }
        | McapError::BadDataCrc { saved, calculated }
        | McapError::BadSummaryCrc { saved, calculated } => {
            format!("CRC mismatch (stored {saved:08x}, computed {calculated:08x})")
        }
        McapError::RecordTooLarge { len, .. } => format!(
            "its length field says {len} bytes, over the {} MiB record limit",
            MAX_RECORD_BYTES >> 20
        ),
        McapError::ChunkTooLarge(len) => format!(
            "it claims {len} bytes, over the {} MiB record limit",
            MAX_RECORD_BYTES >> 20
        ),
        other => other.to_string(),
    }
}

/// Parses a record whose length fields all fit inside it.
pub(crate) fn parse(opcode: u8, body: &[u8]) -> Result<Record<'_>, String> {
    if !lengths_fit(opcode, body) {
        return Err(format!(
            "a length inside its {} record runs past the record",
            opcode_name(opcode)
        ));
    }
    mcap::parse_record(opcode, body).map_err(|e| {
        format!(
            "its {} record is unreadable: {}",
            opcode_name(opcode),
            describe(&e)
        )
    })
}

/// A cursor over a record's fields, for [`lengths_fit`].
struct Fields<'a> {
    rest: &'a [u8],
}

impl Fields<'_> {
    fn skip(&mut self, n: u64) -> Option<()> {
        let n = usize::try_from(n).ok()?;
        self.rest = self.rest.get(n..)?;
        Some(())
    }

    fn u32(&mut self) -> Option<u32> {
        let (head, rest) = self.rest.split_first_chunk::<4>()?;
        self.rest = rest;
        Some(u32::from_le_bytes(*head))
    }

    fn u64(&mut self) -> Option<u64> {
        let (head, rest) = self.rest.split_first_chunk::<8>()?;
        self.rest = rest;
        Some(u64::from_le_bytes(*head))
    }

    /// A string: its length (u32), then its bytes.
    fn string(&mut self) -> Option<()> {
        let len = self.u32()?;
        self.skip(u64::from(len))
    }

    /// A map of strings to strings: its length in bytes (u32), then strings read as the MCAP parser
    /// reads them (while fewer than that many bytes have been read).
    fn string_map(&mut self) -> Option<()> {
        let len = u64::from(self.u32()?);
        let start = self.rest.len() as u64;
        while start - (self.rest.len() as u64) < len {
            self.string()?;
            self.string()?;
        }
        Some(())
    }

    /// A map of fixed-size entries: its length in bytes, then the entries.
    fn sized(&mut self) -> Option<()> {
        let len = self.u32()?;
        self.skip(u64::from(len))
    }
}

/// Whether every string, map and attachment length in a record fits inside the record.
fn lengths_fit(opcode: u8, body: &[u8]) -> bool {
    let mut f = Fields { rest: body };
    let check = |f: &mut Fields<'_>| -> Option<()> {
        match opcode {
            op::HEADER => {
                f.string()?;
                f.string()
            }
            op::SCHEMA => {
                f.skip(2)?;
                f.string()?;
                f.string()
            }
            op::CHANNEL => {
                f.skip(4)?;
                f.string()?;
                f.string()?;
                f.string_map()
            }
            op::CHUNK => {
                f.skip(28)?;
                f.string()
            }
            op::CHUNK_INDEX => {
                f.skip(32)?;
                f.sized()?;
                f.skip(8)?;
                f.string()
            }
            op::ATTACHMENT => {
                f.skip(16)?;
                f.string()?;
                f.string()?;
                let data_bytes = f.u64()?;
                f.skip(data_bytes.checked_add(4)?)
            }
            op::ATTACHMENT_INDEX => {
                f.skip(40)?;
                f.string()?;
                f.string()
            }
            op::METADATA => {
                f.string()?;
                f.string_map()
            }
            op::METADATA_INDEX => {
                f.skip(16)?;
                f.string()
            }
            _ => Some(()),
        }
    };
    check(&mut f).is_some()
}

/// The log-time range a chunk's header claims: its first 16 bytes.
pub(crate) fn claimed_log_time(chunk_body: &[u8]) -> Option<(TimeNs, TimeNs)> {
    let (start, rest) = chunk_body.split_first_chunk::<8>()?;
    let (end, _) = rest.split_first_chunk::<8>()?;
    Some((u64::from_le_bytes(*start), u64::from_le_bytes(*end)))
}

/// What each channel's message index must hold: (log time, offset in the uncompressed chunk).
pub(crate) type ChunkIndex = BTreeMap<u16, Vec<(TimeNs, u64)>>;

/// A chunk that checked out.
#[derive(Debug)]
pub(crate) struct VerifiedChunk {
    pub claimed_log_time_ns: (TimeNs, TimeNs),
    pub entries: Vec<Entry>,
    pub index: ChunkIndex,
}

/// Checks a chunk record's body and reads the records inside it; nothing from it is used unless all
/// of it checks out. `schemas` gains the chunk's schemas, for its channels.
pub(crate) fn verify_chunk(
    body: &[u8],
    schemas: &mut BTreeMap<u16, StoredSchema>,
) -> Result<VerifiedChunk, String> {
    let (header, compressed_bytes) = match parse(op::CHUNK, body)? {
        Record::Chunk { header, data } => (header, data.len() as u64),
        _ => return Err("its record reads as another kind".into()),
    };
    let framed_bytes =
        CHUNK_HEADER_FIXED_BYTES + header.compression.len() as u64 + compressed_bytes;
    if framed_bytes != body.len() as u64 {
        return Err(format!(
            "its record is {} bytes, but its header and compressed data make {framed_bytes}",
            body.len()
        ));
    }
    if header.uncompressed_crc == 0 {
        return Err("it carries no CRC, so its content cannot be verified".into());
    }
    if header.uncompressed_size > MAX_RECORD_BYTES {
        return Err(describe(&McapError::ChunkTooLarge(
            header.uncompressed_size,
        )));
    }
    // A reader of this one chunk, which decompresses it whole and checks its CRC before it yields
    // any record from it.
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES as usize),
    );
    let mut prefix = [0u8; RECORD_PREFIX_BYTES as usize];
    prefix[0] = op::CHUNK;
    prefix[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
    let mut source = prefix.as_slice().chain(body);
    let mut entries = Vec::new();
    let mut index = ChunkIndex::new();
    // Offset of the next record in the uncompressed chunk, as message indexes count it.
    let mut offset = 0;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(want)) => {
                fill(&mut reader, &mut source, want).map_err(|e| e.to_string())?;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                    return Err(format!("it holds a {} record", opcode_name(opcode)));
                }
                let record = parse(opcode, data)?;
                take_record(record, schemas, &mut entries, &mut index, offset);
                offset += RECORD_PREFIX_BYTES + data.len() as u64;
            }
            Err(e) => return Err(describe(&e)),
        }
    }
    let claimed = (header.message_start_time, header.message_end_time);
    let held = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Message(m) => Some(m.log_time_ns),
            _ => None,
        })
        .fold(None, |range: Option<(TimeNs, TimeNs)>, t| {
            Some(range.map_or((t, t), |(a, b)| (a.min(t), b.max(t))))
        })
        .unwrap_or((0, 0));
    if claimed != held {
        return Err(format!(
            "its header claims log times {}-{} ns, but it holds messages from {}-{} ns",
            claimed.0, claimed.1, held.0, held.1
        ));
    }
    Ok(VerifiedChunk {
        claimed_log_time_ns: claimed,
        entries,
        index,
    })
}

/// Adds a schema, channel or message record to what a chunk (or the data outside chunks) holds; a
/// message is indexed at `offset`, its place in the uncompressed chunk.
pub(crate) fn take_record(
    record: Record<'_>,
    schemas: &mut BTreeMap<u16, StoredSchema>,
    entries: &mut Vec<Entry>,
    index: &mut ChunkIndex,
    offset: u64,
) {
    match record {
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
        Record::Channel(c) => entries.push(Entry::Channel(StoredChannel {
            id: c.id,
            schema: schemas.get(&c.schema_id).cloned(),
            topic: c.topic,
            message_encoding: c.message_encoding,
        })),
        Record::Message { header, data } => {
            index
                .entry(header.channel_id)
                .or_default()
                .push((header.log_time, offset));
            entries.push(Entry::Message(RawRecord {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time_ns: header.log_time,
                publish_time_ns: header.publish_time,
                data: data.into_owned(),
            }));
        }
        Record::Metadata(m) => entries.push(Entry::Metadata {
            name: m.name,
            metadata: m.metadata,
        }),
        _ => {}
    }
}
