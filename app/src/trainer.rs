//! The trainer in the app, free of any window: the exercise picked, the trainee, the expert's ghost
//! (its attempt on the exercise's subject, recorded on a worker thread), the last recorded attempt
//! judged on a worker thread (`sono_scan::exercise::run::judge`, as `assess` does it) with its
//! debrief's pictures, and the trainee's scores on the exercise from their history.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;

use sono_scan::exercise::ghost::GhostTrack;
use sono_scan::exercise::run::{AttemptOutcome, RunOptions, judge};
use sono_scan::exercise::trainee::Trainee;
use sono_scan::exercise::{Exercise, history};

/// Which of the ghost's frames the panel shows beside the trainee's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GhostImage {
    /// The frame the ghost probe drawn in the 3-D view has now (the same time since the hand-over).
    AtItsTime,
    /// The frame the expert took nearest to where the trainee's probe is: what the image looks like
    /// there.
    NearYourProbe,
}

/// The expert's ghost for the picked exercise.
#[derive(Debug)]
pub struct GhostState {
    /// Draw it (the 3-D probe and path, its image).
    pub show: bool,
    pub expert: Trainee,
    pub image: GhostImage,
    /// Where its recorded attempts go.
    pub dir: PathBuf,
    worker: Option<JoinHandle<Result<GhostTrack, String>>>,
    /// The exercise and expert the track (or the error, or the run under way) is for.
    key: Option<(String, Trainee)>,
    pub track: Option<Arc<GhostTrack>>,
    pub error: Option<String>,
}

impl GhostState {
    pub fn is_running(&self) -> bool {
        self.worker.is_some()
    }
}

/// A picture of the debrief, decoded for the window.
#[derive(Clone, Debug)]
pub struct DebriefImage {
    pub label: &'static str,
    pub width: usize,
    pub height: usize,
    pub rgba: Arc<Vec<u8>>,
}

/// What judging an attempt gave.
type Judged = Result<(AttemptOutcome, Vec<DebriefImage>), String>;

/// The trainer's state.
#[derive(Debug)]
pub struct Trainer {
    /// The shipped series, or why it did not load.
    pub exercises: Result<Vec<Exercise>, String>,
    /// The exercise picked (index into `exercises`); none: free practice.
    pub selected: Option<usize>,
    pub trainee: String,
    pub history_dir: PathBuf,
    judging: Option<JoinHandle<Judged>>,
    /// The episode judged last, and what came of it.
    pub judged: Option<PathBuf>,
    pub last: Option<Result<AttemptOutcome, String>>,
    /// The last debrief's plots and its best and worst frames, and a count of debriefs decoded (the
    /// window's textures follow it).
    pub debrief_images: Vec<DebriefImage>,
    pub debrief_generation: u64,
    /// Show the last debrief in its window.
    pub show_debrief: bool,
    pub ghost: GhostState,
    /// The trainee's scores on the picked exercise, in the order attempted.
    pub scores: Vec<f64>,
    pub scores_error: Option<String>,
}

impl Trainer {
    pub fn new(trainee: &str, history_dir: PathBuf) -> Self {
        Self {
            exercises: sono_scan::exercise::shipped().map_err(|e| format!("{e:#}")),
            selected: None,
            trainee: trainee.to_string(),
            judging: None,
            judged: None,
            last: None,
            debrief_images: Vec::new(),
            debrief_generation: 0,
            show_debrief: false,
            ghost: GhostState {
                show: false,
                expert: Trainee::Scripted,
                image: GhostImage::NearYourProbe,
                dir: history_dir.join("ghosts"),
                worker: None,
                key: None,
                track: None,
                error: None,
            },
            history_dir,
            scores: Vec::new(),
            scores_error: None,
        }
    }

    pub fn exercise(&self) -> Option<&Exercise> {
        self.exercises.as_ref().ok()?.get(self.selected?)
    }

    /// Picks exercise `i` (none: free practice), and reads the trainee's scores on it.
    pub fn select(&mut self, i: Option<usize>) {
        self.selected = i;
        self.last = None;
        self.refresh_scores();
    }

    pub fn is_judging(&self) -> bool {
        self.judging.is_some()
    }

    /// Judges `episode` against the picked exercise on a worker thread: its debrief beside it (in
    /// EPISODE.debrief/; against the ghost if shown), the attempt in the trainee's history.
    pub fn judge(&mut self, episode: PathBuf) {
        let Some(exercise) = self.exercise().cloned() else {
            return;
        };
        let options = RunOptions {
            out: episode.with_extension("debrief"),
            // Compared with the ghost shown (its expert runs again beside the debrief).
            ghost: self.ghost.show.then(|| self.ghost.expert.clone()),
            trainee: Some(self.trainee.clone()),
            history_dir: self.history_dir.clone(),
        };
        let path = episode.clone();
        self.judging = Some(std::thread::spawn(move || {
            let outcome = judge(&exercise, &path, "app", &options).map_err(|e| format!("{e:#}"))?;
            let images = debrief_images(&outcome);
            Ok((outcome, images))
        }));
        self.judged = Some(episode);
    }

    /// The ghost of the picked exercise, once recorded (none while shown for another, or hidden).
    pub fn ghost_track(&self) -> Option<&Arc<GhostTrack>> {
        let g = &self.ghost;
        let e = self.exercise()?;
        let (name, expert) = g.key.as_ref()?;
        (g.show && *name == e.name && *expert == g.expert)
            .then_some(g.track.as_ref())
            .flatten()
    }

    /// Starts recording the expert's ghost on the picked exercise if it is shown and not there yet
    /// (the expert's attempt runs on a worker thread: seconds).
    pub fn want_ghost(&mut self) {
        let g = &self.ghost;
        let Some(exercise) = self.exercise().cloned() else {
            return;
        };
        let key = (exercise.name.clone(), g.expert.clone());
        if !g.show || g.worker.is_some() || g.key.as_ref() == Some(&key) {
            return;
        }
        let path = g.dir.join(format!(
            "{}-{}.mcap",
            exercise.name,
            g.expert.as_str().replace(':', "-")
        ));
        let (dir, expert) = (g.dir.clone(), g.expert.clone());
        self.ghost.worker = Some(std::thread::spawn(move || {
            record_ghost(&exercise, &expert, &dir, &path).map_err(|e| format!("{e:#}"))
        }));
        self.ghost.key = Some(key);
        self.ghost.track = None;
        self.ghost.error = None;
    }

    /// Takes the workers' results once they have them: the verdict (then the scores are read again)
    /// and the ghost.
    pub fn poll(&mut self) {
        if self
            .ghost
            .worker
            .as_ref()
            .is_some_and(JoinHandle::is_finished)
            && let Some(worker) = self.ghost.worker.take()
        {
            match worker
                .join()
                .unwrap_or_else(|_| Err("the ghost's thread panicked".into()))
            {
                Ok(track) => self.ghost.track = Some(Arc::new(track)),
                Err(e) => self.ghost.error = Some(e),
            }
        }
        if !self.judging.as_ref().is_some_and(JoinHandle::is_finished) {
            return;
        }
        let Some(worker) = self.judging.take() else {
            return;
        };
        let judged = worker
            .join()
            .unwrap_or_else(|_| Err("the judging thread panicked".into()));
        self.last = Some(judged.map(|(outcome, images)| {
            self.debrief_images = images;
            self.debrief_generation += 1;
            self.show_debrief = true;
            outcome
        }));
        self.refresh_scores();
    }

    /// The trainee's scores on the picked exercise, from their history.
    pub fn refresh_scores(&mut self) {
        self.scores.clear();
        self.scores_error = None;
        let Some(name) = self.exercise().map(|e| e.name.clone()) else {
            return;
        };
        let read = history::history_path(&self.history_dir, &self.trainee)
            .and_then(|path| history::read(&path));
        match read {
            Ok(h) => {
                self.scores = h
                    .attempts
                    .iter()
                    .filter(|a| a.exercise == name)
                    .map(|a| a.assessment.score)
                    .collect();
            }
            Err(e) => self.scores_error = Some(format!("{e:#}")),
        }
    }
}

/// The expert's attempt at `exercise` on its subject, recorded to `path` (in `dir`) and read back.
fn record_ghost(
    exercise: &Exercise,
    expert: &Trainee,
    dir: &Path,
    path: &Path,
) -> anyhow::Result<GhostTrack> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    let subject = exercise.subject.resolve()?;
    sono_scan::exercise::run::ghost(exercise, subject, expert, path)
}

/// The debrief's plots and frames as RGBA, those that decode (a missing one is left out).
fn debrief_images(outcome: &AttemptOutcome) -> Vec<DebriefImage> {
    let d = &outcome.debrief;
    [
        ("plots", Some(&d.plots)),
        ("best frame", d.best_frame.as_ref()),
        ("worst frame", d.worst_frame.as_ref()),
    ]
    .into_iter()
    .filter_map(|(label, path)| {
        let img = image::open(path?).ok()?.to_rgba8();
        Some(DebriefImage {
            label,
            width: img.width() as usize,
            height: img.height() as usize,
            rgba: Arc::new(img.into_raw()),
        })
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ui_state::{SubjectPick, exercise_choice};

    #[test]
    fn an_exercise_sets_up_its_episode_and_its_history_gives_the_scores() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = Trainer::new("ana", dir.path().to_path_buf());
        let all = t.exercises.as_ref().unwrap();
        let i = all
            .iter()
            .position(|e| e.name == "liver-1-breath-hold")
            .unwrap();
        t.select(Some(i));
        let e = t.exercise().unwrap().clone();
        let choice = exercise_choice(&e);
        assert_eq!(choice.task, e.task);
        assert_eq!(choice.decider, sono_scan::live::Decider::Operator);
        // The exercise's subject, breath held as it says.
        let (subject, seed) = choice.subject.resolve().unwrap();
        assert_eq!((subject.clone(), seed), e.subject.resolve().unwrap());
        assert!(subject.breathing.abdomen_rise_mm.abs() < 1e-12);
        assert!(matches!(choice.subject, SubjectPick::Exercise(_)));
        assert!(t.scores.is_empty() && t.scores_error.is_none());
        // A bad trainee name is said, not a panic.
        t.trainee = "../x".into();
        t.refresh_scores();
        assert!(t.scores_error.is_some());
        // Judging an episode that is not there comes back as an error, on the worker.
        t.trainee = "ana".into();
        t.judge(dir.path().join("missing.mcap"));
        while t.is_judging() {
            std::thread::sleep(std::time::Duration::from_millis(10));
            t.poll();
        }
        let err = t.last.as_ref().unwrap().as_ref().unwrap_err();
        assert!(err.contains("missing.mcap"), "{err}");
    }
}
