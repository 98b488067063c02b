//! [`EpisodeRecorder`]: an [`EpisodeWriter`] on its own thread, so that the 1 kHz loop only sends. Its
//! [`EpisodeRecorder::status`] shows a failed write (a full disk) or an early stop (the size ceiling)
//! while the episode is still being recorded; `finish` returns them.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

use crate::error::RecordError;
use crate::messages::{Sample, TimeNs};
use crate::sink::EpisodeSink;
use crate::writer::{
    EpisodeMeta, EpisodeResult, EpisodeWriter, RecorderConfig, RecorderStatus, RecordingStats,
};

enum Command {
    Sample(TimeNs, Box<Sample>),
    Flush,
    Finish(EpisodeResult),
}

/// An [`EpisodeWriter`] on its own thread. Sending never blocks (the queue is unbounded; at the
/// rates recorded here the writer keeps up with room to spare, see README's performance section).
#[derive(Debug)]
pub struct EpisodeRecorder {
    path: PathBuf,
    tx: Option<Sender<Command>>,
    thread: Option<JoinHandle<Result<RecordingStats, RecordError>>>,
    /// Set by the writer thread when it stops recording early or fails.
    status: Arc<Mutex<RecorderStatus>>,
}

impl EpisodeRecorder {
    /// Opens the file here (so a bad path fails now, not later) and starts the writer thread.
    pub fn create(
        path: &Path,
        meta: &EpisodeMeta,
        config: RecorderConfig,
    ) -> Result<Self, RecordError> {
        Self::start(EpisodeWriter::create(path, meta, config)?)
    }

    /// Records to `sink` (a test's stand-in for a file); `path` names it.
    pub fn with_sink(
        path: &Path,
        sink: Box<dyn EpisodeSink>,
        meta: &EpisodeMeta,
        config: RecorderConfig,
    ) -> Result<Self, RecordError> {
        Self::start(EpisodeWriter::with_sink(path, sink, meta, config)?)
    }

    fn start(writer: EpisodeWriter) -> Result<Self, RecordError> {
        let path = writer.path().to_path_buf();
        let status = Arc::new(Mutex::new(RecorderStatus::Recording));
        let (tx, rx) = channel();
        let shared = Arc::clone(&status);
        let thread = std::thread::Builder::new()
            .name("episode-recorder".into())
            .spawn(move || run_writer(writer, rx, &shared))
            .map_err(|e| RecordError::io(&path, e))?;
        Ok(Self {
            path,
            tx: Some(tx),
            thread: Some(thread),
            status,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Recording, or why not: [`RecorderStatus::Failed`] once a write has failed (the file is then
    /// readable up to its last closed chunk), [`RecorderStatus::Stopped`] once the episode was closed
    /// early. Samples sent before the thread reached the problem may not show it yet.
    pub fn status(&self) -> RecorderStatus {
        self.status
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Queues a sample. A writer that has failed or stopped drops it (counted) and says so in
    /// [`EpisodeRecorder::status`] and [`EpisodeRecorder::finish`].
    pub fn record(&self, t_ns: TimeNs, sample: Sample) {
        if let Some(tx) = &self.tx {
            // A send fails only when the writer thread has ended; finish() returns why.
            let _ = tx.send(Command::Sample(t_ns, Box::new(sample)));
        }
    }

    /// Asks the writer to close its chunk now (for example when the operator marks an event).
    pub fn flush(&self) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Command::Flush);
        }
    }

    /// Waits for the queue to drain, then writes the result and the index. A failed write is an error
    /// (the file is readable up to its last closed chunk); an early stop is in the stats.
    pub fn finish(mut self, result: EpisodeResult) -> Result<RecordingStats, RecordError> {
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Command::Finish(result));
        }
        self.join()
    }

    /// Stops recording and deletes the file (discard and re-record).
    pub fn discard(mut self) -> Result<(), RecordError> {
        drop(self.tx.take());
        let _ = self.join();
        std::fs::remove_file(&self.path).map_err(|e| RecordError::io(&self.path, e))
    }

    fn join(&mut self) -> Result<RecordingStats, RecordError> {
        let Some(thread) = self.thread.take() else {
            return Ok(RecordingStats::default());
        };
        thread.join().unwrap_or_else(|_| {
            Err(RecordError::Recorder {
                path: self.path.clone(),
                message: "the writer thread panicked".into(),
            })
        })
    }
}

impl Drop for EpisodeRecorder {
    /// Dropped without `finish`: what was queued is written and the file closed with its index but
    /// without a result record (read as an episode that did not finish).
    fn drop(&mut self) {
        drop(self.tx.take());
        let _ = self.join();
    }
}

fn run_writer(
    mut writer: EpisodeWriter,
    rx: Receiver<Command>,
    status: &Mutex<RecorderStatus>,
) -> Result<RecordingStats, RecordError> {
    let mut published = false;
    while let Ok(cmd) = rx.recv() {
        let outcome = match cmd {
            Command::Sample(t, s) => writer.write(t, &s),
            Command::Flush => writer.flush(),
            Command::Finish(result) => return writer.finish(&result),
        };
        // Errors only come once the writer has stopped or failed; later samples are dropped (and
        // counted) without touching the file.
        if outcome.is_err() && !published {
            *status.lock().unwrap_or_else(PoisonError::into_inner) = writer.status().clone();
            published = true;
        }
    }
    // The sender went away without a result: keep what was written, with no result record.
    writer.close_without_result()
}
