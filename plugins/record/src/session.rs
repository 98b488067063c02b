//! A recording session as an operator drives it with device buttons: start, stop and keep, discard and
//! record again, mark. Pure state: the caller feeds the button actions and the samples; episodes are
//! numbered in the session's folder.

use std::path::{Path, PathBuf};

use crate::error::RecordError;
use crate::messages::{LogLevel, LogLine, Sample, TimeNs};
use crate::writer::{EpisodeMeta, EpisodeRecorder, EpisodeResult, RecorderConfig};

/// What the operator asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SessionAction {
    /// Start an episode, or stop and keep the one being recorded.
    Toggle,
    /// Stop and delete the episode being recorded.
    Discard,
    /// Mark an event in the episode being recorded.
    Mark,
}

/// What happened, for the operator's display.
#[derive(Clone, Debug, PartialEq)]
pub enum SessionEvent {
    Started(PathBuf),
    Saved(PathBuf),
    Discarded(PathBuf),
    Marked(TimeNs),
    /// An action that does nothing now (mark or discard while idle).
    Ignored(SessionAction),
}

/// The session: a folder, the metadata every episode gets, the episode being recorded.
#[derive(Debug)]
pub struct RecordingSession {
    dir: PathBuf,
    meta: EpisodeMeta,
    config: RecorderConfig,
    next_index: u32,
    current: Option<(EpisodeRecorder, TimeNs)>,
    pub saved: Vec<PathBuf>,
    pub discarded: usize,
}

impl RecordingSession {
    /// Episodes go to `dir/PREFIX-NNN.mcap`, numbered after any already there.
    pub fn new(dir: &Path, meta: EpisodeMeta, config: RecorderConfig) -> Result<Self, RecordError> {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        let mut s = Self {
            dir: dir.to_path_buf(),
            meta,
            config,
            next_index: 0,
            current: None,
            saved: Vec::new(),
            discarded: 0,
        };
        while s.path(s.next_index).exists() {
            s.next_index += 1;
        }
        Ok(s)
    }

    fn path(&self, index: u32) -> PathBuf {
        self.dir.join(format!(
            "{}-{}-{index:03}.mcap",
            self.meta.task, self.meta.operator
        ))
    }

    pub fn recording(&self) -> bool {
        self.current.is_some()
    }

    /// The file being recorded.
    pub fn current_path(&self) -> Option<&Path> {
        self.current.as_ref().map(|(r, _)| r.path())
    }

    /// Applies an operator action at simulated time `t_ns`.
    pub fn act(
        &mut self,
        action: SessionAction,
        t_ns: TimeNs,
    ) -> Result<SessionEvent, RecordError> {
        match (action, self.current.take()) {
            (SessionAction::Toggle, None) => {
                let path = self.path(self.next_index);
                self.next_index += 1;
                let recorder = EpisodeRecorder::create(&path, &self.meta, self.config)?;
                self.current = Some((recorder, t_ns));
                Ok(SessionEvent::Started(path))
            }
            (SessionAction::Toggle, Some((recorder, start))) => {
                let path = recorder.path().to_path_buf();
                recorder.finish(EpisodeResult {
                    success: true,
                    duration_s: (t_ns.saturating_sub(start)) as f64 * 1e-9,
                    notes: "stopped by the operator".into(),
                })?;
                self.saved.push(path.clone());
                Ok(SessionEvent::Saved(path))
            }
            (SessionAction::Discard, Some((recorder, _))) => {
                let path = recorder.path().to_path_buf();
                recorder.discard()?;
                self.discarded += 1;
                Ok(SessionEvent::Discarded(path))
            }
            (SessionAction::Mark, Some((recorder, start))) => {
                recorder.record(
                    t_ns,
                    Sample::Mark(LogLine {
                        level: LogLevel::Info,
                        name: "operator".into(),
                        message: "mark".into(),
                    }),
                );
                recorder.flush();
                self.current = Some((recorder, start));
                Ok(SessionEvent::Marked(t_ns))
            }
            (a, None) => Ok(SessionEvent::Ignored(a)),
        }
    }

    /// The recorder of the episode in progress, for the samples.
    pub fn recorder(&self) -> Option<&EpisodeRecorder> {
        self.current.as_ref().map(|(r, _)| r)
    }

    /// Stops and keeps the episode in progress (end of the session).
    pub fn close(&mut self, t_ns: TimeNs) -> Result<Option<PathBuf>, RecordError> {
        if self.current.is_some()
            && let SessionEvent::Saved(p) = self.act(SessionAction::Toggle, t_ns)?
        {
            return Ok(Some(p));
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::Episode;
    use sono_sim::ft_sensor::Wrench;

    #[test]
    fn start_stop_discard_and_mark_as_the_buttons_say() {
        let dir = tempfile::tempdir().unwrap();
        let meta = EpisodeMeta {
            task: "carotid".into(),
            operator: "ana".into(),
            device: "gamepad".into(),
            ..Default::default()
        };
        let mut s = RecordingSession::new(dir.path(), meta, RecorderConfig::default()).unwrap();
        assert_eq!(
            s.act(SessionAction::Mark, 0).unwrap(),
            SessionEvent::Ignored(SessionAction::Mark)
        );
        let SessionEvent::Started(first) = s.act(SessionAction::Toggle, 1_000).unwrap() else {
            panic!("not started")
        };
        for t in 0..10 {
            s.recorder()
                .unwrap()
                .record(1_000 + t * 1_000_000, Sample::Wrench(Wrench::default()));
        }
        assert!(matches!(
            s.act(SessionAction::Mark, 5_000_000).unwrap(),
            SessionEvent::Marked(_)
        ));
        assert_eq!(
            s.act(SessionAction::Toggle, 11_000_000).unwrap(),
            SessionEvent::Saved(first.clone())
        );
        let ep = Episode::open(&first).unwrap();
        assert!(ep.status.is_complete() && ep.result.as_ref().unwrap().success);
        assert_eq!(ep.topic("/marks").count(), 1);
        assert_eq!(ep.topic("/probe/wrench").count(), 10);
        // Record again and discard: the file goes, the next one takes the next number.
        let SessionEvent::Started(second) = s.act(SessionAction::Toggle, 12_000_000).unwrap()
        else {
            panic!("not started")
        };
        assert_eq!(
            s.act(SessionAction::Discard, 13_000_000).unwrap(),
            SessionEvent::Discarded(second.clone())
        );
        assert!(!second.exists() && first.exists());
        assert!(!s.recording());
        let SessionEvent::Started(third) = s.act(SessionAction::Toggle, 14_000_000).unwrap() else {
            panic!("not started")
        };
        assert_ne!(third, first);
        assert_eq!(s.close(15_000_000).unwrap(), Some(third.clone()));
        assert_eq!((s.saved.len(), s.discarded), (2, 1));
        // A new session in the same folder numbers after the files there.
        let s2 =
            RecordingSession::new(dir.path(), s.meta.clone(), RecorderConfig::default()).unwrap();
        assert!(s2.path(s2.next_index) != first && s2.path(s2.next_index) != third);
    }
}
