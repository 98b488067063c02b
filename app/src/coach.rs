//! The trainer's live verdicts beside the simulation: a worker thread feeds the attempt's samples to
//! [`sono_scan::exercise::coach::Coach`] (the exercise's verdicts so far, the hints now: the same
//! assessment that judges the recorded attempt) and publishes its view a few times a second. The
//! liver's plane classifier runs there, off the 1 kHz loop.

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use sono_scan::exercise::Exercise;
use sono_scan::exercise::assess::PlaneReader;
use sono_scan::exercise::coach::{Coach, CoachView};
use sono_scan::exercise::trace::TraceFrame;
use sono_scan::task::Task;

/// How often the worker publishes (wall s).
pub const PUBLISH_PERIOD_S: f64 = 0.25;

/// One sample of the attempt, on the episode's clock (s).
#[derive(Clone, Debug)]
pub enum CoachSample {
    Frame(Box<TraceFrame>),
    /// The pressing force along the probe (N).
    Force(f64, f64),
    /// The probe's position (world, m).
    Position(f64, Vector3<f64>),
    Safety(f64, String),
}

/// What the worker has published.
#[derive(Clone, Debug, Default)]
pub struct Published {
    /// Which start it belongs to.
    pub epoch: u64,
    pub view: Option<Arc<CoachView>>,
    /// Why there is no coaching (the liver classifier could not be loaded).
    pub error: Option<String>,
}

enum Job {
    Start { epoch: u64, exercise: Box<Exercise> },
    Stop { epoch: u64 },
    Sample { epoch: u64, sample: CoachSample },
}

/// The coaching worker: started on an exercise, restarted with each attempt.
#[derive(Debug)]
pub struct CoachWorker {
    jobs: Option<Sender<Job>>,
    published: Arc<Mutex<Published>>,
    thread: Option<JoinHandle<()>>,
    epoch: u64,
    exercise: Option<Box<Exercise>>,
}

impl Default for CoachWorker {
    fn default() -> Self {
        Self::new()
    }
}

impl CoachWorker {
    pub fn new() -> Self {
        let (tx, rx) = channel();
        let published = Arc::new(Mutex::new(Published::default()));
        let out = published.clone();
        let thread = std::thread::Builder::new()
            .name("sonodojo-coach".into())
            .spawn(move || work(rx, out))
            .ok();
        Self {
            jobs: thread.is_some().then_some(tx),
            published,
            thread,
            epoch: 0,
            exercise: None,
        }
    }

    /// Coaches `exercise` from now (none: no coaching).
    pub fn set_exercise(&mut self, exercise: Option<Exercise>) {
        self.exercise = exercise.map(Box::new);
        self.restart();
    }

    pub fn exercise(&self) -> Option<&Exercise> {
        self.exercise.as_deref()
    }

    /// A new attempt: what came before is forgotten.
    pub fn restart(&mut self) {
        self.epoch += 1;
        let epoch = self.epoch;
        let job = match &self.exercise {
            Some(e) => Job::Start {
                epoch,
                exercise: e.clone(),
            },
            None => Job::Stop { epoch },
        };
        self.send(job);
    }

    pub fn coaching(&self) -> bool {
        self.exercise.is_some()
    }

    /// The exercise's task, while coaching.
    pub fn task(&self) -> Option<Task> {
        self.exercise.as_ref().map(|e| e.task)
    }

    pub fn push(&self, sample: CoachSample) {
        if self.coaching() {
            self.send(Job::Sample {
                epoch: self.epoch,
                sample,
            });
        }
    }

    fn send(&self, job: Job) {
        if let Some(tx) = &self.jobs {
            // The worker only ends when this worker is dropped.
            let _ = tx.send(job);
        }
    }

    /// The newest view of the current attempt (none before its first publication), or why there is
    /// none.
    pub fn latest(&self) -> (Option<Arc<CoachView>>, Option<String>) {
        let p = self
            .published
            .lock()
            .map(|p| p.clone())
            .unwrap_or_else(|p| p.into_inner().clone());
        if p.epoch == self.epoch {
            (p.view, p.error)
        } else {
            (None, None)
        }
    }
}

impl Drop for CoachWorker {
    fn drop(&mut self) {
        // Closing the channel ends the worker's loop.
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn publish(out: &Mutex<Published>, p: Published) {
    match out.lock() {
        Ok(mut o) => *o = p,
        Err(poisoned) => *poisoned.into_inner() = p,
    }
}

/// The worker's loop: waits for a start, then coaches that attempt until the next start or stop.
fn work(jobs: Receiver<Job>, out: Arc<Mutex<Published>>) {
    let period = Duration::from_secs_f64(PUBLISH_PERIOD_S);
    // The liver's classifier, loaded at the first liver attempt and kept for the next.
    let mut perception: Option<Result<sono_policies::liver::LiverPerception, String>> = None;
    let mut next = jobs.recv().ok();
    while let Some(job) = next.take() {
        let (epoch, exercise) = match job {
            Job::Start { epoch, exercise } => (epoch, exercise),
            Job::Stop { epoch } => {
                publish(
                    &out,
                    Published {
                        epoch,
                        ..Published::default()
                    },
                );
                next = jobs.recv().ok();
                continue;
            }
            Job::Sample { .. } => {
                next = jobs.recv().ok();
                continue;
            }
        };
        let (reader, error) = match exercise.task {
            Task::Liver => {
                let loaded = perception.get_or_insert_with(|| {
                    sono_policies::liver::LiverPerception::shipped()
                        .map_err(|e| format!("the plane classifier: {e:#}"))
                });
                match loaded {
                    Ok(r) => (Some(&*r as &dyn PlaneReader), None),
                    Err(e) => (None, Some(e.clone())),
                }
            }
            Task::Carotid => (None, None),
        };
        let mut coach = Coach::new(&exercise, reader);
        let mut last = Instant::now();
        let mut fresh = true;
        loop {
            match jobs.recv_timeout(Duration::from_millis(50)) {
                Ok(Job::Sample { epoch: e, sample }) => {
                    if e == epoch {
                        match sample {
                            CoachSample::Frame(f) => coach.push_frame(&f),
                            CoachSample::Force(t, f) => coach.push_force(t, f),
                            CoachSample::Position(t, p) => coach.push_position(t, p),
                            CoachSample::Safety(t, what) => coach.push_safety(t, &what),
                        }
                        fresh = true;
                    }
                }
                Ok(other) => {
                    next = Some(other);
                    break;
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
            if fresh && last.elapsed() >= period {
                fresh = false;
                last = Instant::now();
                publish(
                    &out,
                    Published {
                        epoch,
                        view: Some(Arc::new(coach.view())),
                        error: error.clone(),
                    },
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Waits for a view that is `ok`, looking at most 6 000 times 10 ms apart (a guard against a
    /// hang, not a timing expectation).
    fn wait_for_view(w: &CoachWorker, ok: impl Fn(&CoachView) -> bool) -> Arc<CoachView> {
        for _ in 0..6_000 {
            if let (Some(v), _) = w.latest()
                && ok(&v)
            {
                return v;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("no coaching view");
    }

    #[test]
    fn the_worker_coaches_the_current_attempt_only() {
        let mut w = CoachWorker::new();
        w.push(CoachSample::Force(0.0, 30.0));
        assert!(w.latest().0.is_none(), "no exercise, no coaching");
        w.set_exercise(Some(Exercise::find("carotid-1-normal").unwrap()));
        for k in 0..100 {
            w.push(CoachSample::Force(f64::from(k) * 0.01, 14.0));
        }
        let v = wait_for_view(&w, |v| v.elapsed_s > 0.98);
        assert_eq!(v.exercise, "carotid-1-normal");
        assert!(
            v.hints.iter().any(|h| h.starts_with("ease off: 14.0 N")),
            "{:?}",
            v.hints
        );
        // A new attempt forgets the old one's samples, even those still on their way.
        w.restart();
        w.push(CoachSample::Force(5.0, 5.0));
        w.push(CoachSample::Force(5.5, 5.0));
        let v = wait_for_view(&w, |v| v.elapsed_s > 0.4);
        assert!((v.elapsed_s - 0.5).abs() < 1e-9, "{}", v.elapsed_s);
        assert!(v.hints.is_empty(), "{:?}", v.hints);
        // A liver exercise: the shipped plane classifier loads on the worker.
        w.set_exercise(Some(Exercise::find("liver-1-breath-hold").unwrap()));
        w.push(CoachSample::Force(1.0, 5.0));
        w.push(CoachSample::Force(1.5, 5.0));
        let v = wait_for_view(&w, |v| v.elapsed_s > 0.4);
        assert_eq!(v.exercise, "liver-1-breath-hold");
        assert_eq!(w.latest().1, None);
        assert!(
            v.verdicts.iter().any(|l| l.key == "planes_found_min"
                && l.standing == sono_scan::exercise::coach::Standing::NotYet),
            "{:?}",
            v.verdicts
        );
        w.set_exercise(None);
        assert!(w.latest().0.is_none());
    }
}
