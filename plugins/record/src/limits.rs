//! Sizes the recorder stays within and the reader accepts, in one place so that they agree: a file the
//! recorder wrote is always readable, and a corrupt length field never makes the reader allocate more
//! than [`MAX_RECORD_BYTES`].

/// The largest record the reader accepts (bytes): a chunk, compressed or uncompressed, or any other
/// record. A length field above it is read as corruption before anything is allocated for it, so a
/// corrupt file costs at most a few times this much memory (the chunk, its copy for the decompressor,
/// its records).
pub const MAX_RECORD_BYTES: u64 = 64 << 20;

/// The largest message the recorder writes (bytes). A sample that encodes larger stops the recording
/// (the file is closed properly and its result says why) instead of writing a file the reader refuses.
pub const MAX_MESSAGE_BYTES: u64 = 16 << 20;

/// The largest chunk size a [`crate::writer::RecorderConfig`] may ask for (bytes); larger requests
/// are clamped to it. A chunk closes once it holds this much, so it holds at most this plus one
/// message and its schema and channel records.
pub const MAX_CHUNK_BYTES: u64 = 32 << 20;

/// The default ceiling on an episode file's size (bytes): 2 GiB, far above any episode recorded here
/// (a minute of demonstration is a few MB), so it only ever stops a recorder that has run away.
pub const DEFAULT_MAX_FILE_BYTES: u64 = 2 << 30;

// A closed chunk, compressed or not, stays under the reader's limit (zstd's worst case adds well under
// 1 % plus a few hundred bytes to incompressible data).
const _: () =
    assert!(MAX_CHUNK_BYTES + MAX_MESSAGE_BYTES + (MAX_CHUNK_BYTES / 64) < MAX_RECORD_BYTES);
