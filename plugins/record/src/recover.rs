//! Turning a file cut short (recorder killed, disk full) into a valid, indexed MCAP with everything that
//! was readable.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::{MessageHeader, Metadata};

use crate::error::RecordError;
use crate::reader::RawEpisode;
use crate::writer::{EpisodeResult, META_RESULT, PROFILE};

/// What recovery kept.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecoverReport {
    pub messages: usize,
    pub channels: usize,
    /// The input was already complete (it is copied, re-indexed).
    pub was_complete: bool,
    /// Why the input stopped being readable.
    pub truncated: Option<String>,
    /// Log time of the last kept message (ns).
    pub last_time_ns: Option<u64>,
}

/// Reads `input` as far as it is intact and writes it to `output` with index, summary and footer. An
/// episode without a result record gets one saying it was recovered (not a success).
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecordError> {
    if input == output {
        return Err(RecordError::invalid(
            output,
            "recover writes a new file: give an output path other than the input",
        ));
    }
    let raw = RawEpisode::read(input)?;
    let file = File::create(output).map_err(|e| RecordError::io(output, e))?;
    let err = |e| RecordError::mcap(output, e);
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile(PROFILE)
        .library(concat!("sonodojo ", env!("CARGO_PKG_VERSION"), " recover"))
        .create(BufWriter::new(file))
        .map_err(err)?;
    for (name, metadata) in &raw.metadata {
        w.write_metadata(&Metadata {
            name: name.clone(),
            metadata: metadata.clone(),
        })
        .map_err(|e| RecordError::mcap(output, e))?;
    }
    let mut ids = BTreeMap::new();
    for (id, c) in &raw.channels {
        let schema_id = match &c.schema {
            Some(s) => w
                .add_schema(&s.name, &s.encoding, &s.data)
                .map_err(|e| RecordError::mcap(output, e))?,
            None => 0,
        };
        let new = w
            .add_channel(schema_id, &c.topic, &c.message_encoding, &BTreeMap::new())
            .map_err(|e| RecordError::mcap(output, e))?;
        ids.insert(*id, new);
    }
    let mut kept = 0;
    for m in &raw.messages {
        let Some(&channel_id) = ids.get(&m.channel_id) else {
            continue;
        };
        w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: m.sequence,
                log_time: m.log_time_ns,
                publish_time: m.publish_time_ns,
            },
            &m.data,
        )
        .map_err(|e| RecordError::mcap(output, e))?;
        kept += 1;
    }
    if raw.metadata(META_RESULT).is_none() {
        let result = EpisodeResult {
            success: false,
            duration_s: raw
                .messages
                .last()
                .map_or(0.0, |m| m.log_time_ns as f64 * 1e-9),
            notes: format!(
                "recovered from {} ({})",
                input.display(),
                raw.truncated.as_deref().unwrap_or("no result record")
            ),
        };
        w.write_metadata(&Metadata {
            name: META_RESULT.into(),
            metadata: result.to_map(),
        })
        .map_err(|e| RecordError::mcap(output, e))?;
    }
    w.finish().map_err(|e| RecordError::mcap(output, e))?;
    Ok(RecoverReport {
        messages: kept,
        channels: ids.len(),
        was_complete: raw.complete,
        truncated: raw.truncated,
        last_time_ns: raw.messages.last().map(|m| m.log_time_ns),
    })
}
