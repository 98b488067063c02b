//! An exercise without a window ([`run`]): a headless trainee does it on the exercise's subject,
//! recorded with every sample. Any recorded attempt, a headless trainee's or a person's, is then
//! judged ([`judge`]): assessed, debriefed beside itself (against the expert's ghost, if asked), and
//! appended to the trainee's history.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sono_record::plugin::Detail;
use sono_record::prelude::{EpisodeRecorder, EpisodeResult, RecorderConfig};
use sono_sim::subject::Subject;

use super::assess::{PlaneReader, assess};
use super::debrief::{self, DebriefFiles, Ghost};
use super::ghost::GhostTrack;
use super::history::{self, Attempt};
use super::spec::{Exercise, Mode};
use super::trace::Trace;
use super::trainee::Trainee;
use crate::collect::{Demonstration, episode_meta, record_demonstration};
use crate::decide::{ActiveDecider, DECISION_PERIOD_S, run_decider_in};
use crate::demo::{Demonstrator, scripted_sonographer};
use crate::liver::{LiverConfig, LiverSonographer};
use crate::policies::PolicyRegistry;
use crate::scenario::Scenario;
use crate::task::{Task, demo_scenario, liver_goals};

/// How to run an attempt.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The attempt's folder: `attempt.mcap`, the debrief, `assessment.json` (and `ghost.mcap`).
    pub out: PathBuf,
    /// Also run this expert on the same subject (the scripted sonographer, or a policy), and compare.
    pub ghost: Option<Trainee>,
    /// Append the attempt to this trainee's history in `history_dir`.
    pub trainee: Option<String>,
    pub history_dir: PathBuf,
}

/// What an attempt gave.
#[derive(Clone, Debug)]
pub struct AttemptOutcome {
    pub attempt: Attempt,
    pub debrief: DebriefFiles,
    /// How the attempt itself ended.
    pub ended: String,
}

/// The expert of `exercise` on `subject`, and the scenario it starts from (the task's
/// demonstrations': the liver's over plane 1's skin site, the protocol's start): the scripted
/// sonographer, given only the goal's planes on the liver.
pub fn expert(
    exercise: &Exercise,
    subject: &Subject,
    seed: u64,
) -> Result<(Scenario, Box<dyn Demonstrator>)> {
    let scenario = demo_scenario(exercise.task, subject, seed)?;
    let expert: Box<dyn Demonstrator> = match exercise.task {
        Task::Carotid => scripted_sonographer(Task::Carotid, subject, seed)?,
        Task::Liver => {
            let wanted = exercise.goal.planes();
            let goals: Vec<_> = liver_goals(subject)?
                .into_iter()
                .filter(|g| wanted.contains(&g.plane))
                .collect();
            if goals.is_empty() {
                bail!("exercise `{}`: no liver plane to find", exercise.name);
            }
            Box::new(LiverSonographer::new(goals, LiverConfig::default(), seed))
        }
    };
    Ok((scenario, expert))
}

/// Records `trainee` doing `exercise` on `subject` to `path` (how it ended is in the episode's result).
fn record(
    exercise: &Exercise,
    trainee: &Trainee,
    subject: Subject,
    subject_seed: Option<u64>,
    path: &Path,
) -> Result<()> {
    let seed = exercise.setup.seed;
    let (scenario, expert) = expert(exercise, &subject, seed)?;
    let limit_s = exercise.setup.time_limit_s;
    let operator = trainee.operator();
    if let Trainee::Policy(name) = trainee {
        // Through the door, as the evaluations run a policy.
        let policy = PolicyRegistry::builtin().make(name, exercise.task)?;
        let active = ActiveDecider::policy(
            policy,
            exercise.task,
            subject.id.clone(),
            seed,
            DECISION_PERIOD_S,
        );
        let meta = episode_meta(
            exercise.task,
            &subject,
            subject_seed,
            seed,
            (&operator, "policy"),
            &scenario,
        );
        let recorder = EpisodeRecorder::create(path, &meta, RecorderConfig::default())?;
        let (outcome, recorder) = run_decider_in(
            exercise.task,
            scenario,
            subject,
            active,
            limit_s,
            Some(recorder),
        )?;
        let reason = outcome
            .status
            .failure
            .clone()
            .or(outcome.finished.clone())
            .unwrap_or_else(|| format!("the time limit of {limit_s:.0} s ran out"));
        if let Some(recorder) = recorder {
            recorder.finish(EpisodeResult {
                success: outcome.status.success,
                duration_s: outcome.driven_s,
                notes: reason,
            })?;
        }
        return Ok(());
    }
    let demo = Demonstration {
        task: exercise.task,
        scenario,
        subject_seed,
        seed,
        demonstrator: trainee.at_work(expert, limit_s),
        who: (&operator, "scripted"),
        max_demo_s: limit_s + 1.0,
    };
    record_demonstration(demo, subject, path, Detail::Full)?;
    Ok(())
}

/// The `expert`'s ghost for `exercise` on `subject` (the scripted sonographer, or a policy: anyone a
/// trainee can be): its attempt recorded to `path` and read back as a track.
pub fn ghost(
    exercise: &Exercise,
    (subject, subject_seed): (Subject, Option<u64>),
    expert: &Trainee,
    path: &Path,
) -> Result<GhostTrack> {
    record(exercise, expert, subject, subject_seed, path)?;
    Ok(GhostTrack::new(Trace::read(path)?, &expert.as_str()))
}

/// Runs `exercise` with `trainee` as `options` say: records the attempt into `OUT/attempt.mcap` and
/// judges it ([`judge`]).
pub fn run(exercise: &Exercise, trainee: &Trainee, options: &RunOptions) -> Result<AttemptOutcome> {
    if exercise.setup.mode == Mode::Teleop {
        bail!(
            "exercise `{}` is done in teleop mode, with a device: run it in the app (a headless \
             trainee drives in assist mode, a hand on the probe)",
            exercise.name
        );
    }
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (subject, subject_seed) = exercise
        .subject
        .resolve()
        .with_context(|| format!("exercise `{}`", exercise.name))?;
    let path = out.join("attempt.mcap");
    record(exercise, trainee, subject.clone(), subject_seed, &path)?;
    judge_on(
        exercise,
        (subject, subject_seed),
        &path,
        &trainee.as_str(),
        options,
    )
}

/// Judges the recorded attempt at `episode` (a headless trainee's, or a person's from `teleop` or the
/// app) against `exercise`: assessed, debriefed into `options.out` (against the expert's ghost if
/// asked, recorded there as `ghost.mcap`), written as `assessment.json`, and appended to the
/// trainee's history. `decider` says who drove.
pub fn judge(
    exercise: &Exercise,
    episode: &Path,
    decider: &str,
    options: &RunOptions,
) -> Result<AttemptOutcome> {
    let subject = exercise
        .subject
        .resolve()
        .with_context(|| format!("exercise `{}`", exercise.name))?;
    judge_on(exercise, subject, episode, decider, options)
}

/// [`judge`] on the exercise's subject (and its seed), resolved by the caller.
fn judge_on(
    exercise: &Exercise,
    (subject, subject_seed): (Subject, Option<u64>),
    episode: &Path,
    decider: &str,
    options: &RunOptions,
) -> Result<AttemptOutcome> {
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let trace = Trace::read(episode)?;
    if (trace.task.as_str(), trace.subject.as_str())
        != (exercise.task.as_str(), subject.id.as_str())
    {
        bail!(
            "{}: a {} episode on subject `{}`, and exercise `{}` is the {} task on `{}`",
            episode.display(),
            trace.task,
            trace.subject,
            exercise.name,
            exercise.task.as_str(),
            subject.id
        );
    }
    let reader = match exercise.task {
        Task::Liver => Some(sono_policies::liver::LiverPerception::shipped()?),
        Task::Carotid => None,
    };
    let reader = reader.as_ref().map(|r| r as &dyn PlaneReader);
    let (assessment, timelines) = assess(exercise, &trace, reader);
    let ghosted = match &options.ghost {
        Some(expert) => {
            let track = ghost(
                exercise,
                (subject, subject_seed),
                expert,
                &out.join("ghost.mcap"),
            )?;
            let (_, ghost_lines) = assess(exercise, &track.trace, reader);
            let comparison = debrief::compare(&trace, &track);
            Some((track, ghost_lines, comparison))
        }
        None => None,
    };
    let ghost_view = ghosted
        .as_ref()
        .map(|(track, timelines, comparison)| Ghost {
            expert: &track.expert,
            trace: &track.trace,
            timelines,
            comparison,
        });
    let files = debrief::write(
        out,
        exercise,
        decider,
        &trace,
        &assessment,
        &timelines,
        ghost_view.as_ref(),
    )?;
    let attempt = Attempt {
        trainee: options
            .trainee
            .clone()
            .unwrap_or_else(|| decider.to_string()),
        exercise: exercise.name.clone(),
        finished_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        decider: decider.to_string(),
        seed: exercise.setup.seed,
        assessment,
        episode: episode.to_path_buf(),
        debrief: Some(files.html.clone()),
        ghost: ghosted.map(|(_, _, comparison)| comparison),
    };
    let json = out.join("assessment.json");
    std::fs::write(&json, serde_json::to_string_pretty(&attempt)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    if let Some(name) = &options.trainee {
        history::append(
            &history::history_path(&options.history_dir, name)?,
            &attempt,
        )?;
    }
    Ok(AttemptOutcome {
        attempt,
        debrief: files,
        ended: trace
            .ended
            .clone()
            .unwrap_or_else(|| "the recording ended (no result record)".into()),
    })
}
