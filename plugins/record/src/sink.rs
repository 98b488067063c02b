//! Where the recorder's bytes go: `FuseSink` wraps the file (or, in tests, any [`EpisodeSink`]),
//! counts the bytes that reach it and, after the first failed write, flush or seek, refuses everything
//! else. So a disk that fills mid-chunk leaves a clean prefix of what was written (every chunk closed
//! before the failure, then at most part of one record, never bytes out of order), which the reader
//! reads as cut short and `recover` indexes.

use std::io::{self, Seek, SeekFrom, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// What an episode can be written to: a file, or a test's stand-in for one.
pub trait EpisodeSink: Write + Seek + Send {}

impl<T: Write + Seek + Send> EpisodeSink for T {}

/// What the writer reads back from its sink (shared, since the MCAP writer owns the sink).
#[derive(Debug, Default)]
pub(crate) struct SinkMeter {
    /// Bytes in the file: the furthest position written.
    len_bytes: AtomicU64,
    /// Set by the first failure (or by the writer giving up): nothing reaches the file after it.
    blown: AtomicBool,
}

impl SinkMeter {
    pub fn len_bytes(&self) -> u64 {
        self.len_bytes.load(Ordering::Relaxed)
    }

    /// Stops every later write, flush and seek (the writer calls it when it fails for any reason).
    pub fn blow(&self) {
        self.blown.store(true, Ordering::Relaxed);
    }
}

/// The sink behind the MCAP writer's buffer; see the module doc.
pub(crate) struct FuseSink {
    inner: Box<dyn EpisodeSink>,
    position_bytes: u64,
    meter: Arc<SinkMeter>,
}

impl FuseSink {
    pub fn new(inner: Box<dyn EpisodeSink>) -> (Self, Arc<SinkMeter>) {
        let meter = Arc::new(SinkMeter::default());
        let sink = Self {
            inner,
            position_bytes: 0,
            meter: Arc::clone(&meter),
        };
        (sink, meter)
    }

    fn check(&self) -> io::Result<()> {
        if self.meter.blown.load(Ordering::Relaxed) {
            return Err(io::Error::other(
                "an earlier write to this file failed: nothing more is written to it",
            ));
        }
        Ok(())
    }

    /// Passes an operation's error on, blowing the fuse unless it was an interruption (retried).
    fn guard<T>(&self, result: io::Result<T>) -> io::Result<T> {
        if let Err(e) = &result
            && e.kind() != io::ErrorKind::Interrupted
        {
            self.meter.blow();
        }
        result
    }
}

impl Write for FuseSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.check()?;
        let result = self.inner.write(buf);
        let written = self.guard(result)?;
        self.position_bytes += written as u64;
        self.meter
            .len_bytes
            .fetch_max(self.position_bytes, Ordering::Relaxed);
        Ok(written)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.check()?;
        let result = self.inner.flush();
        self.guard(result)
    }
}

impl Seek for FuseSink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.check()?;
        let result = self.inner.seek(pos);
        self.position_bytes = self.guard(result)?;
        Ok(self.position_bytes)
    }
}
