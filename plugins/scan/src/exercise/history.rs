//! A trainee's attempts, one JSON line each, appended to `TRAINEE/history.jsonl` in the history
//! folder. JSON lines rather than SQLite: an attempt is written once and never changed, a line is
//! readable in any editor and by `jq`, and a crash can leave at most a torn last line, which the
//! reader tells apart from a complete one by its missing newline. Each attempt is one `write` of a
//! whole line, then `fsync`; the next append first moves a torn tail to `history.jsonl.torn` (kept, not
//! deleted) so that the file again holds only complete lines.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::assess::Assessment;

/// One attempt at an exercise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    pub trainee: String,
    pub exercise: String,
    /// Wall-clock time of the attempt's end (UTC, RFC 3339).
    pub finished_at: String,
    /// Who drove: a person's device, or a headless trainee (`scripted`, `drifting`, `pressing`).
    pub decider: String,
    pub seed: u64,
    pub assessment: Assessment,
    /// The recorded episode, and its debrief beside it.
    pub episode: PathBuf,
    pub debrief: Option<PathBuf>,
    /// Against the expert's ghost, where it ran.
    #[serde(default)]
    pub ghost: Option<super::debrief::GhostComparison>,
}

/// A trainee's history file in `dir`.
pub fn history_path(dir: &Path, trainee: &str) -> Result<PathBuf> {
    let ok = !trainee.is_empty()
        && trainee
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !trainee.starts_with('.');
    if !ok {
        bail!(
            "trainee `{trainee}`: a name of letters, digits, `-`, `_` and `.` (it names a folder)"
        );
    }
    Ok(dir.join(trainee).join("history.jsonl"))
}

/// Appends `attempt` to `path`, durably.
pub fn append(path: &Path, attempt: &Attempt) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    set_aside_torn_tail(path)?;
    let mut line = serde_json::to_string(attempt)?;
    line.push('\n');
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    file.write_all(line.as_bytes())
        .and_then(|()| file.sync_data())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// What a history file holds: its complete attempts, and what a crash left of a last one.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct History {
    pub attempts: Vec<Attempt>,
    /// Bytes of a last line without its newline (a write cut short), not read.
    pub torn_bytes: usize,
}

/// Reads a history (none yet: empty). A complete line that does not parse is an error naming the
/// file and the line: it was written whole, so it is damage, not a crash.
pub fn read(path: &Path) -> Result<History> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(History::default()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    let mut history = History {
        attempts: Vec::new(),
        torn_bytes: bytes.len() - complete,
    };
    for (i, line) in bytes[..complete].split(|b| *b == b'\n').enumerate() {
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let attempt: Attempt = serde_json::from_slice(line)
            .with_context(|| format!("{}: line {} is not an attempt", path.display(), i + 1))?;
        history.attempts.push(attempt);
    }
    Ok(history)
}

/// Moves a torn last line (no newline) to `PATH.torn`, so the file ends with a complete line.
fn set_aside_torn_tail(path: &Path) -> Result<()> {
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(());
    };
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    if complete == bytes.len() {
        return Ok(());
    }
    let torn = path.with_extension("jsonl.torn");
    let mut aside = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&torn)
        .with_context(|| format!("cannot open {}", torn.display()))?;
    aside
        .write_all(&bytes[complete..])
        .and_then(|()| aside.write_all(b"\n"))
        .and_then(|()| aside.sync_data())
        .with_context(|| format!("cannot write {}", torn.display()))?;
    let file = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    file.set_len(complete as u64)
        .and_then(|()| file.sync_data())
        .with_context(|| format!("cannot truncate the torn line of {}", path.display()))
}

/// One exercise's attempts in a history.
#[derive(Clone, Debug, PartialEq)]
pub struct ExerciseProgress {
    pub exercise: String,
    /// Scores in the order attempted.
    pub scores: Vec<f64>,
    pub passed: usize,
}

/// The attempts by exercise, in the order first attempted.
pub fn progress(attempts: &[Attempt]) -> Vec<ExerciseProgress> {
    let mut out: Vec<ExerciseProgress> = Vec::new();
    for a in attempts {
        let i = match out.iter().position(|p| p.exercise == a.exercise) {
            Some(i) => i,
            None => {
                out.push(ExerciseProgress {
                    exercise: a.exercise.clone(),
                    scores: Vec::new(),
                    passed: 0,
                });
                out.len() - 1
            }
        };
        out[i].scores.push(a.assessment.score);
        out[i].passed += usize::from(a.assessment.passed);
    }
    out
}

/// The progress as a table for a person.
pub fn progress_table(trainee: &str, progress: &[ExerciseProgress]) -> String {
    let mut t = format!(
        "{trainee}: {} attempts at {} exercises\n\n| exercise | attempts | passed | first | best | last |\n|---|---|---|---|---|---|\n",
        progress.iter().map(|p| p.scores.len()).sum::<usize>(),
        progress.len()
    );
    for p in progress {
        let best = p.scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let _ = std::fmt::Write::write_fmt(
            &mut t,
            format_args!(
                "| {} | {} | {} | {:.0} | {:.0} | {:.0} |\n",
                p.exercise,
                p.scores.len(),
                p.passed,
                p.scores.first().copied().unwrap_or(0.0),
                best,
                p.scores.last().copied().unwrap_or(0.0)
            ),
        );
    }
    t
}

/// The scores over attempts, a line per exercise, as a PNG.
pub fn plot_progress(path: &Path, trainee: &str, progress: &[ExerciseProgress]) -> Result<()> {
    use crate::plot::{Panel, Series, write_png};
    let series = progress
        .iter()
        .map(|p| Series {
            label: p.exercise.clone(),
            points: p
                .scores
                .iter()
                .enumerate()
                .map(|(i, s)| ((i + 1) as f64, *s))
                .collect(),
        })
        .collect();
    write_png(
        path,
        &[Panel {
            title: format!("{trainee}: score per attempt"),
            x_label: "attempt".into(),
            y_label: "score (0-100)".into(),
            series,
            ..Panel::default()
        }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exercise::assess::{Assessment, Metrics};

    fn attempt(exercise: &str, score: f64) -> Attempt {
        Attempt {
            trainee: "ana".into(),
            exercise: exercise.into(),
            finished_at: "2026-12-22T03:00:00Z".into(),
            decider: "scripted".into(),
            seed: 0,
            assessment: Assessment {
                metrics: Metrics::default(),
                verdicts: Vec::new(),
                score,
                passed: score > 50.0,
                moments: Vec::new(),
            },
            episode: "attempt.mcap".into(),
            debrief: None,
            ghost: None,
        }
    }

    #[test]
    fn a_crash_mid_write_loses_no_complete_attempt_and_the_next_append_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let path = history_path(dir.path(), "ana").unwrap();
        append(&path, &attempt("carotid-1", 80.0)).unwrap();
        append(&path, &attempt("carotid-1", 90.0)).unwrap();
        // A crash in the middle of the third write: a prefix of its line, no newline.
        let third = serde_json::to_string(&attempt("liver-1", 70.0)).unwrap();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(&third.as_bytes()[..third.len() / 2]).unwrap();
        drop(f);
        let h = read(&path).unwrap();
        assert_eq!(h.attempts.len(), 2);
        assert!((h.attempts[1].assessment.score - 90.0).abs() < 1e-12);
        assert_eq!(h.torn_bytes, third.len() / 2);
        // The next attempt is whole, and the torn bytes are kept aside.
        append(&path, &attempt("liver-1", 75.0)).unwrap();
        let h = read(&path).unwrap();
        let scores: Vec<f64> = h.attempts.iter().map(|a| a.assessment.score).collect();
        assert_eq!(scores, [80.0, 90.0, 75.0]);
        assert_eq!(h.torn_bytes, 0);
        let aside = std::fs::read_to_string(path.with_extension("jsonl.torn")).unwrap();
        assert_eq!(aside.trim_end(), &third[..third.len() / 2]);
        // Damage to a complete line is named; a bad trainee name is refused.
        let mut text = std::fs::read_to_string(&path).unwrap();
        text = text.replacen("\"trainee\"", "\"trainee", 1);
        std::fs::write(&path, text).unwrap();
        let err = format!("{:#}", read(&path).unwrap_err());
        assert!(err.contains("line 1 is not an attempt"), "{err}");
        assert!(history_path(dir.path(), "../x").is_err());
        assert!(
            read(&dir.path().join("nobody.jsonl"))
                .unwrap()
                .attempts
                .is_empty()
        );
    }

    #[test]
    fn progress_groups_attempts_by_exercise_in_order() {
        let attempts = [
            attempt("carotid-1", 40.0),
            attempt("liver-1", 60.0),
            attempt("carotid-1", 80.0),
        ];
        let p = progress(&attempts);
        assert_eq!(p.len(), 2);
        assert_eq!(
            (p[0].exercise.as_str(), p[0].scores.clone(), p[0].passed),
            ("carotid-1", vec![40.0, 80.0], 1)
        );
        let table = progress_table("ana", &p);
        assert!(
            table.contains("| carotid-1 | 2 | 1 | 40 | 80 | 80 |"),
            "{table}"
        );
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("p.png");
        plot_progress(&png, "ana", &p).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    }
}
