//! The trainer in the app, free of any window: the exercise picked, the trainee, the last recorded
//! attempt judged on a worker thread (`sono_scan::exercise::run::judge`, as `assess` does it), and the
//! trainee's scores on the exercise from their history.

use std::path::PathBuf;
use std::thread::JoinHandle;

use sono_scan::exercise::run::{AttemptOutcome, RunOptions, judge};
use sono_scan::exercise::{Exercise, history};

/// The trainer's state.
#[derive(Debug)]
pub struct Trainer {
    /// The shipped series, or why it did not load.
    pub exercises: Result<Vec<Exercise>, String>,
    /// The exercise picked (index into `exercises`); none: free practice.
    pub selected: Option<usize>,
    pub trainee: String,
    pub history_dir: PathBuf,
    judging: Option<JoinHandle<Result<AttemptOutcome, String>>>,
    /// The episode judged last, and what came of it.
    pub judged: Option<PathBuf>,
    pub last: Option<Result<AttemptOutcome, String>>,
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
            history_dir,
            judging: None,
            judged: None,
            last: None,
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
    /// EPISODE.debrief/), the attempt in the trainee's history.
    pub fn judge(&mut self, episode: PathBuf) {
        let Some(exercise) = self.exercise().cloned() else {
            return;
        };
        let options = RunOptions {
            out: episode.with_extension("debrief"),
            ghost: false,
            trainee: Some(self.trainee.clone()),
            history_dir: self.history_dir.clone(),
        };
        let path = episode.clone();
        self.judging = Some(std::thread::spawn(move || {
            judge(&exercise, &path, "app", &options).map_err(|e| format!("{e:#}"))
        }));
        self.judged = Some(episode);
    }

    /// Takes the worker's verdict once it has one (then the scores are read again).
    pub fn poll(&mut self) {
        if !self.judging.as_ref().is_some_and(JoinHandle::is_finished) {
            return;
        }
        let Some(worker) = self.judging.take() else {
            return;
        };
        self.last = Some(
            worker
                .join()
                .unwrap_or_else(|_| Err("the judging thread panicked".into())),
        );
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
