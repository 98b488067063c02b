//! The reconstruction growing beside the view: a worker thread compounds the frames of the episode
//! shown ([`sono_scan::reconstruct::StructureReconstruction`]) and publishes, at most twice a second,
//! what the 3-D view draws and the score panel reports. Live frames come labelled by their own label
//! maps; a replay's recorded frames are labelled by the subject's anatomy. Neither the simulation's
//! loop nor the window waits for it.

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use sono_scan::reconstruct::{LIVE_VOXEL_M, ReconstructionCloud, StructureReconstruction};
use sono_scan::task::Task;
use sono_sim::subject::Subject;

use crate::view::UltrasoundImage;

/// How often the worker publishes a grown reconstruction (wall s).
pub const PUBLISH_PERIOD_S: f64 = 0.5;

/// What the worker has published.
#[derive(Clone, Debug, Default)]
pub struct Published {
    /// Which start (or clear) it belongs to: a frame sent before is not in it.
    pub epoch: u64,
    pub cloud: ReconstructionCloud,
    /// Frames sent for this epoch and taken in so far (others were of another size).
    pub frames_received: usize,
    /// How the frames were labelled: `label maps` (live) or `anatomy` (replay).
    pub labels: &'static str,
    /// Why there is no reconstruction (the probe could not be loaded).
    pub error: Option<String>,
}

/// How a frame's pixels are labelled.
enum Labels {
    /// The frame's label map, row-major like its pixels.
    Map(Arc<[u8]>),
    /// The anatomy at each pixel's world point at the frame's instant.
    Anatomy,
}

enum Job {
    Start {
        epoch: u64,
        task: Task,
        subject: Box<Subject>,
        probe: String,
    },
    Clear {
        epoch: u64,
    },
    Frame {
        epoch: u64,
        image: Arc<UltrasoundImage>,
        labels: Labels,
        world_from_probe: Isometry3<f64>,
    },
}

/// The worker and its newest publication.
#[derive(Debug)]
pub struct ReconstructionWorker {
    tx: Option<Sender<Job>>,
    latest: Arc<Mutex<Option<Arc<Published>>>>,
    epoch: u64,
    thread: Option<JoinHandle<()>>,
}

impl Default for ReconstructionWorker {
    fn default() -> Self {
        Self::new()
    }
}

impl ReconstructionWorker {
    pub fn new() -> Self {
        let (tx, rx) = channel();
        let latest = Arc::new(Mutex::new(None));
        let shared = latest.clone();
        let thread = std::thread::Builder::new()
            .name("sonodojo-reconstruction".into())
            .spawn(move || work(rx, &shared))
            .ok();
        Self {
            tx: thread.is_some().then_some(tx),
            latest,
            epoch: 0,
            thread,
        }
    }

    fn send(&self, job: Job) {
        if let Some(tx) = &self.tx {
            // The worker ends only when this side hangs up.
            let _ = tx.send(job);
        }
    }

    /// A new reconstruction of `task`'s structure on `subject`, from frames of `probe`.
    pub fn start(&mut self, task: Task, subject: &Subject, probe: &str) {
        self.epoch += 1;
        self.send(Job::Start {
            epoch: self.epoch,
            task,
            subject: Box::new(subject.clone()),
            probe: probe.to_string(),
        });
    }

    /// Forgets the frames (a replay's playhead moved back).
    pub fn clear(&mut self) {
        self.epoch += 1;
        self.send(Job::Clear { epoch: self.epoch });
    }

    /// A frame the simulation formed, labelled by its label map.
    pub fn live_frame(
        &self,
        image: Arc<UltrasoundImage>,
        labels: Arc<[u8]>,
        world_from_probe: Isometry3<f64>,
    ) {
        self.send(Job::Frame {
            epoch: self.epoch,
            image,
            labels: Labels::Map(labels),
            world_from_probe,
        });
    }

    /// A recorded frame, labelled by the anatomy at its instant.
    pub fn recorded_frame(&self, image: Arc<UltrasoundImage>, world_from_probe: Isometry3<f64>) {
        self.send(Job::Frame {
            epoch: self.epoch,
            image,
            labels: Labels::Anatomy,
            world_from_probe,
        });
    }

    /// The newest publication of the current epoch (an older one while the worker catches up after
    /// a clear is not returned).
    pub fn latest(&self) -> Option<Arc<Published>> {
        let p = self
            .latest
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()?;
        (p.epoch == self.epoch).then_some(p)
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }
}

impl Drop for ReconstructionWorker {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The worker's loop: take every job waiting, publish when something changed and the period has
/// passed (or the queue ran dry after a start or clear), until the sender hangs up.
fn work(rx: Receiver<Job>, latest: &Mutex<Option<Arc<Published>>>) {
    let mut state: Option<StructureReconstruction> = None;
    let mut current = Published::default();
    let mut dirty = false;
    let mut last_publish: Option<Instant> = None;
    loop {
        let wait = match (dirty, last_publish) {
            (false, _) => Duration::from_secs(3600),
            (true, None) => Duration::ZERO,
            (true, Some(t)) => {
                Duration::from_secs_f64(PUBLISH_PERIOD_S).saturating_sub(t.elapsed())
            }
        };
        let job = match rx.recv_timeout(wait) {
            Ok(job) => Some(job),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        match job {
            Some(Job::Start {
                epoch,
                task,
                subject,
                probe,
            }) => {
                match StructureReconstruction::new(task, &subject, &probe, LIVE_VOXEL_M) {
                    Ok(s) => {
                        state = Some(s);
                        current = Published {
                            epoch,
                            ..Published::default()
                        };
                    }
                    Err(e) => {
                        state = None;
                        current = Published {
                            epoch,
                            error: Some(format!("no reconstruction: {e:#}")),
                            ..Published::default()
                        };
                    }
                }
                dirty = true;
                last_publish = None;
            }
            Some(Job::Clear { epoch }) => {
                if let Some(s) = state.as_mut() {
                    s.clear();
                }
                current.epoch = epoch;
                current.frames_received = 0;
                dirty = true;
                last_publish = None;
            }
            Some(Job::Frame {
                epoch,
                image,
                labels,
                world_from_probe,
            }) => {
                if epoch != current.epoch {
                    continue;
                }
                let Some(s) = state.as_mut() else {
                    continue;
                };
                let (w, h, pixels) = (image.width, image.height, &image.pixels);
                let taken = match &labels {
                    Labels::Map(map) => {
                        current.labels = "label maps";
                        s.insert_labelled(w, h, pixels, map, &world_from_probe)
                    }
                    Labels::Anatomy => {
                        current.labels = "anatomy";
                        s.insert_recorded(w, h, pixels, image.time_s, &world_from_probe)
                    }
                };
                current.frames_received += usize::from(taken);
                dirty = true;
            }
            None => {}
        }
        let due = last_publish.is_none_or(|t| t.elapsed().as_secs_f64() >= PUBLISH_PERIOD_S);
        if dirty && due {
            if let Some(s) = &state {
                current.cloud = s.cloud();
            } else {
                current.cloud = ReconstructionCloud::default();
            }
            *latest
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner) =
                Some(Arc::new(current.clone()));
            dirty = false;
            last_publish = Some(Instant::now());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Waits for a publication that satisfies `ok`.
    fn wait_for(w: &ReconstructionWorker, ok: impl Fn(&Published) -> bool) -> Arc<Published> {
        let t0 = Instant::now();
        loop {
            if let Some(p) = w.latest().filter(|p| ok(p)) {
                return p;
            }
            assert!(t0.elapsed().as_secs() < 60, "no publication in 60 s");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn the_worker_publishes_per_epoch_and_reports_a_bad_probe() {
        let subject = Subject::load(&sono_sim::assets::subject("default")).unwrap();
        let mut w = ReconstructionWorker::new();
        assert!(w.latest().is_none());
        w.start(Task::Liver, &subject, "no_such_probe");
        let p = wait_for(&w, |_| true);
        assert!(
            p.error
                .as_deref()
                .is_some_and(|e| e.contains("no_such_probe")),
            "{p:?}"
        );
        w.start(Task::Liver, &subject, "curvilinear_c5_2");
        let p = wait_for(&w, |p| p.error.is_none());
        assert_eq!((p.epoch, p.cloud.frames), (2, 0));
        assert!(
            !p.cloud.unimaged.is_empty(),
            "the whole liver is left to scan"
        );
        // A frame of another size is refused; it is counted as not taken.
        let image = Arc::new(UltrasoundImage {
            width: 4,
            height: 4,
            pixels: vec![0; 16],
            truth: None,
            detection: None,
            time_s: 0.0,
        });
        w.live_frame(image, vec![0u8; 16].into(), Isometry3::identity());
        w.clear();
        let p = wait_for(&w, |_| true);
        assert_eq!((p.epoch, p.frames_received, p.cloud.frames), (3, 0, 0));
    }
}
