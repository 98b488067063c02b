//! Turning a file cut short (recorder killed, disk full) or corrupt into a valid, indexed MCAP with
//! everything that was verified: [`recover`] streams the input through the one reader
//! ([`McapStream`]), which hands out a chunk only once it checks out, so the output holds exactly the
//! chunks before the first problem. It never writes onto its input, and writes to a temporary file
//! beside the output that it renames into place at the end, so a failed recovery leaves no half file.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use crate::error::RecordError;
use crate::stream::{Entry, McapStream, ReadStatus};
use crate::writer::{EpisodeResult, META_RESULT, PROFILE, write_error};

/// What recovery kept.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecoverReport {
    pub messages: usize,
    pub channels: usize,
    /// Chunks of the input that were verified and kept.
    pub chunks: usize,
    /// How far the input could be read: complete (it is copied, re-indexed), cut short, or corrupt
    /// (and where).
    pub input: ReadStatus,
    /// Log time of the last kept message (ns).
    pub last_time_ns: Option<u64>,
}

impl fmt::Display for RecoverReport {
    /// One line: what was kept, and how the input ended.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} messages on {} channels kept from {} verified chunks; the input was {}",
            self.messages, self.channels, self.chunks, self.input
        )
    }
}

/// Reads `input` as far as it is intact and writes it to `output` with index, summary and footer. An
/// episode without a result record, or a corrupt one, gets a result saying it was recovered (not a
/// success) and from what. `output` must not be `input` (by path or as a file: a symbolic or hard link
/// to it is refused too); it is replaced only once the new file is complete.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecordError> {
    refuse_writing_onto_input(input, output)?;
    let mut stream = McapStream::open(input)?;
    let (temp, file) = TempFile::create_beside(output)?;
    let err = |e: mcap::McapError| write_error(output, e);
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile(PROFILE)
        .library(concat!("sonodojo ", env!("CARGO_PKG_VERSION"), " recover"))
        .create(BufWriter::new(file))
        .map_err(err)?;
    let mut ids = BTreeMap::new();
    let mut kept = 0;
    let mut last_time_ns = None;
    let mut has_result = false;
    while let Some(entry) = stream.next_entry()? {
        match entry {
            Entry::Metadata { name, metadata } => {
                has_result |= name == META_RESULT;
                w.write_metadata(&Metadata { name, metadata })
                    .map_err(err)?;
            }
            Entry::Channel(c) => {
                let schema_id = match &c.schema {
                    Some(s) => w.add_schema(&s.name, &s.encoding, &s.data).map_err(err)?,
                    None => 0,
                };
                let id = w
                    .add_channel(schema_id, &c.topic, &c.message_encoding, &BTreeMap::new())
                    .map_err(err)?;
                ids.insert(c.id, id);
            }
            Entry::Message(m) => {
                let Some(&channel_id) = ids.get(&m.channel_id) else {
                    continue;
                };
                let header = MessageHeader {
                    channel_id,
                    sequence: m.sequence,
                    log_time: m.log_time_ns,
                    publish_time: m.publish_time_ns,
                };
                w.write_to_known_channel(&header, &m.data).map_err(err)?;
                kept += 1;
                last_time_ns = Some(m.log_time_ns);
            }
        }
    }
    let chunks = stream.verified_chunks();
    let input_status = stream.into_status();
    if !has_result || input_status.corruption().is_some() {
        let result = EpisodeResult {
            success: false,
            duration_s: last_time_ns.map_or(0.0, |t| t as f64 * 1e-9),
            notes: format!(
                "recovered from {} ({})",
                input.display(),
                match &input_status {
                    ReadStatus::Complete => "no result record".to_string(),
                    other => other.to_string(),
                }
            ),
        };
        w.write_metadata(&Metadata {
            name: META_RESULT.into(),
            metadata: result.to_map(),
        })
        .map_err(err)?;
    }
    w.finish().map_err(err)?;
    let file = w
        .into_inner()
        .into_inner()
        .map_err(|e| RecordError::io(output, e.into_error()))?;
    file.sync_all().map_err(|e| RecordError::io(output, e))?;
    drop(file);
    temp.rename_to(output)?;
    Ok(RecoverReport {
        messages: kept,
        channels: ids.len(),
        chunks,
        input: input_status,
        last_time_ns,
    })
}

/// Refuses an output that is the input: the same path once resolved (`x.mcap`, `./x.mcap`, a symbolic
/// link to it), or the same file on disk (same device and inode: a hard link).
fn refuse_writing_onto_input(input: &Path, output: &Path) -> Result<(), RecordError> {
    let refuse = |why: &str| {
        Err(RecordError::invalid(
            output,
            format!(
                "recover writes a new file and never onto its input {}: {why}; give another output \
                 path",
                input.display()
            ),
        ))
    };
    let input_real = std::fs::canonicalize(input).map_err(|e| RecordError::io(input, e))?;
    if resolve(output)? == input_real {
        return refuse("this is the same path");
    }
    if same_file(input, output)? {
        return refuse("this is the same file (a link to it)");
    }
    Ok(())
}

/// `path` with its links and dots resolved; for a file that does not exist yet, its folder resolved.
fn resolve(path: &Path) -> Result<PathBuf, RecordError> {
    match std::fs::canonicalize(path) {
        Ok(p) => Ok(p),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let dir = parent_dir(path);
            let name = path
                .file_name()
                .ok_or_else(|| RecordError::invalid(path, "the output path names no file"))?;
            let dir = std::fs::canonicalize(dir).map_err(|e| RecordError::io(dir, e))?;
            Ok(dir.join(name))
        }
        Err(e) => Err(RecordError::io(path, e)),
    }
}

/// Whether `output` exists and is the same file as `input` (device and inode).
#[cfg(unix)]
fn same_file(input: &Path, output: &Path) -> Result<bool, RecordError> {
    use std::os::unix::fs::MetadataExt;
    let input_meta = std::fs::metadata(input).map_err(|e| RecordError::io(input, e))?;
    match std::fs::metadata(output) {
        Ok(m) => Ok(m.dev() == input_meta.dev() && m.ino() == input_meta.ino()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(RecordError::io(output, e)),
    }
}

/// Without inodes, the resolved paths (compared above) are all there is to compare.
#[cfg(not(unix))]
fn same_file(_input: &Path, _output: &Path) -> Result<bool, RecordError> {
    Ok(false)
}

/// The folder a path's file is in (`.` for a bare name).
fn parent_dir(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// A file beside the output, removed unless renamed onto it.
#[derive(Debug)]
struct TempFile {
    path: PathBuf,
    renamed: bool,
}

impl TempFile {
    /// Creates `.NAME.recover-PID-N.tmp` in the output's folder (N the first free number).
    fn create_beside(output: &Path) -> Result<(Self, File), RecordError> {
        let name = output
            .file_name()
            .ok_or_else(|| RecordError::invalid(output, "the output path names no file"))?
            .to_string_lossy();
        let dir = parent_dir(output);
        let mut last_error = None;
        for n in 0..1000 {
            let path = dir.join(format!(".{name}.recover-{}-{n}.tmp", std::process::id()));
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => {
                    let temp = Self {
                        path,
                        renamed: false,
                    };
                    return Ok((temp, file));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last_error = Some(e),
                Err(e) => return Err(RecordError::io(&path, e)),
            }
        }
        Err(RecordError::io(
            dir,
            last_error.unwrap_or_else(|| std::io::Error::other("no free temporary file name")),
        ))
    }

    /// Renames the finished file onto `output` (atomically, in one folder).
    fn rename_to(mut self, output: &Path) -> Result<(), RecordError> {
        std::fs::rename(&self.path, output).map_err(|e| RecordError::io(output, e))?;
        self.renamed = true;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.renamed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
