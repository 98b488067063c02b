//! The UI's state machines, free of any window: the episode pickers (task, subject, decision maker),
//! the recording controls and the run controls. The panels draw them and send what they return.

use std::path::PathBuf;

use anyhow::{Result, bail};
use sono_scan::live::{Decider, LiveOptions};
use sono_scan::task::Task;
use sono_sim::subject::{Split, Subject};
use sono_teleop::mapping::DeviceAction;
use sono_teleop::plugin::TeleopPlugin;

use crate::link::SimCommand;
use crate::view::SessionView;

/// Which subject an episode scans.
#[derive(Clone, Debug, PartialEq)]
pub enum SubjectPick {
    /// A subject file in `assets/subjects`.
    Preset(String),
    /// A generated subject: the first seed from `seed` on whose BMI lies in `bmi` (inclusive).
    Generated {
        split: Split,
        seed: u64,
        bmi: Option<(f64, f64)>,
    },
    /// The subject of a trainer exercise (`assets/exercises/NAME.toml`), breathing as it says.
    Exercise(String),
}

/// How many seeds a BMI search tries before it says no subject fits.
pub const BMI_SEARCH_SEEDS: u64 = 5000;

impl SubjectPick {
    /// The subject, and its seed when generated.
    pub fn resolve(&self) -> Result<(Subject, Option<u64>)> {
        match self {
            SubjectPick::Preset(name) => {
                Ok((Subject::load(&sono_sim::assets::subject(name))?, None))
            }
            SubjectPick::Exercise(name) => {
                sono_scan::exercise::Exercise::find(name)?.subject.resolve()
            }
            SubjectPick::Generated { split, seed, bmi } => {
                let Some((lo, hi)) = *bmi else {
                    return Ok((Subject::generate(*split, *seed), Some(*seed)));
                };
                if !(lo <= hi) {
                    bail!("BMI range {lo}-{hi} is empty");
                }
                let seeds = *seed..seed.saturating_add(BMI_SEARCH_SEEDS);
                if let Some((s, k)) =
                    sono_scan::scenario::first_subject_with_bmi(*split, seeds, [lo, hi])
                {
                    return Ok((s, Some(k)));
                }
                bail!(
                    "no {} subject with BMI {lo}-{hi} among seeds {seed}..{}",
                    split.as_str(),
                    seed + BMI_SEARCH_SEEDS
                )
            }
        }
    }
}

/// A decision maker in the picker: one the app can run, or one that is not built yet, with why.
#[derive(Clone, Debug, PartialEq)]
pub struct DeciderEntry {
    pub label: String,
    pub decider: Option<Decider>,
    pub unavailable: Option<String>,
}

/// Every decision maker the picker lists.
pub fn decider_entries() -> Vec<DeciderEntry> {
    Decider::all()
        .into_iter()
        .map(|d| {
            let unavailable = d.missing_weights();
            DeciderEntry {
                label: d.label(),
                decider: unavailable.is_none().then_some(d),
                unavailable,
            }
        })
        .collect()
}

/// Everything that defines an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeChoice {
    pub task: Task,
    pub subject: SubjectPick,
    pub decider: Decider,
    pub seed: u64,
}

impl Default for EpisodeChoice {
    fn default() -> Self {
        Self {
            task: Task::Carotid,
            subject: SubjectPick::Preset("default".into()),
            decider: Decider::Routine,
            seed: 0,
        }
    }
}

/// The episode of an attempt at `exercise`: its task, subject and seed, driven by the operator.
pub fn exercise_choice(exercise: &sono_scan::exercise::Exercise) -> EpisodeChoice {
    EpisodeChoice {
        task: exercise.task,
        subject: SubjectPick::Exercise(exercise.name.clone()),
        decider: Decider::Operator,
        seed: exercise.setup.seed,
    }
}

/// Session-wide settings that every episode shares.
#[derive(Clone, Debug)]
pub struct SessionSettings {
    pub out: PathBuf,
    pub operator: String,
    pub devices: TeleopPlugin,
}

/// The pickers: what runs now and what the user is editing. Edits take effect on reset.
#[derive(Clone, Debug)]
pub struct Pickers {
    pub active: EpisodeChoice,
    pub pending: EpisodeChoice,
    /// The last choice that could not be resolved, and why.
    pub error: Option<String>,
}

impl Pickers {
    pub fn new(choice: EpisodeChoice) -> Self {
        Self {
            active: choice.clone(),
            pending: choice,
            error: None,
        }
    }

    /// The pending choice differs from what runs: the reset button says "apply".
    pub fn dirty(&self) -> bool {
        self.active != self.pending
    }

    /// Resolves the pending choice into the options of a new episode; on success it becomes active.
    /// On failure the running episode stays and the error is kept for the panel.
    pub fn apply(&mut self, settings: &SessionSettings) -> Option<LiveOptions> {
        match options_for(&self.pending, settings) {
            Ok(o) => {
                self.active = self.pending.clone();
                self.error = None;
                Some(o)
            }
            Err(e) => {
                self.error = Some(format!("{e:#}"));
                None
            }
        }
    }
}

/// The live-session options of `choice`.
pub fn options_for(choice: &EpisodeChoice, settings: &SessionSettings) -> Result<LiveOptions> {
    let (subject, subject_seed) = choice.subject.resolve()?;
    Ok(LiveOptions {
        task: choice.task,
        subject,
        subject_seed,
        seed: choice.seed,
        decider: choice.decider.clone(),
        out: settings.out.clone(),
        operator: settings.operator.clone(),
        devices: settings.devices.clone(),
    })
}

/// Which recording buttons work now, and why the others do not.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordButtons {
    pub start: bool,
    pub stop: bool,
    pub discard: bool,
    pub mark: bool,
    /// Shown beside disabled buttons.
    pub hint: Option<&'static str>,
}

/// The recording controls for a session in this state.
pub fn record_buttons(session: &SessionView, decider: &Decider, started: bool) -> RecordButtons {
    let recording = session.recording.is_some();
    let hint = if !decider.records() {
        Some(
            "the autonomous routine is not recorded; pick the scripted sonographer, an operator or a policy",
        )
    } else if !started {
        Some("recording opens once the probe is in contact")
    } else {
        None
    };
    let can = hint.is_none();
    RecordButtons {
        start: can && !recording,
        stop: can && recording,
        discard: can && recording,
        mark: can && recording,
        hint,
    }
}

/// A recording button pressed in the window: the device action it sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordButton {
    Start,
    Stop,
    Discard,
    Mark,
}

pub fn record_command(button: RecordButton) -> SimCommand {
    SimCommand::Button(match button {
        RecordButton::Start | RecordButton::Stop => DeviceAction::RecordToggle,
        RecordButton::Discard => DeviceAction::Discard,
        RecordButton::Mark => DeviceAction::Mark,
    })
}

/// The episode counter: "3 saved, 1 discarded, recording NAME".
pub fn episode_counter(session: &SessionView) -> String {
    let mut s = format!("{} saved, {} discarded", session.saved, session.discarded);
    if let Some(p) = &session.recording {
        let name = std::path::Path::new(p)
            .file_name()
            .map_or(p.clone(), |n| n.to_string_lossy().into_owned());
        s.push_str(&format!(", recording {name}"));
    }
    s
}

/// Run controls: pause, single step, speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunControls {
    pub paused: bool,
    pub speed: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RunAction {
    TogglePause,
    Step,
    Speed(f64),
}

impl RunControls {
    /// Applies a button; returns the command for the simulation, if any.
    pub fn act(&mut self, action: RunAction) -> Option<SimCommand> {
        match action {
            RunAction::TogglePause => {
                self.paused = !self.paused;
                Some(if self.paused {
                    SimCommand::Pause
                } else {
                    SimCommand::Run
                })
            }
            // A single step only makes sense while paused.
            RunAction::Step => self.paused.then_some(SimCommand::Step),
            RunAction::Speed(s) if s > 0.0 && s.is_finite() => {
                self.speed = s;
                Some(SimCommand::SetSpeed(s))
            }
            RunAction::Speed(_) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> SessionSettings {
        SessionSettings {
            out: std::env::temp_dir(),
            operator: "test".into(),
            devices: TeleopPlugin::keyboard_only(),
        }
    }

    #[test]
    fn bmi_search_finds_a_subject_in_range_or_says_none() {
        let pick = SubjectPick::Generated {
            split: Split::Unseen,
            seed: 0,
            bmi: Some((33.0, 36.0)),
        };
        let (s, seed) = pick.resolve().unwrap();
        assert!((33.0..=36.0).contains(&s.bmi), "{}", s.bmi);
        let seed = seed.unwrap();
        // The first fitting seed: none before it fits.
        for k in 0..seed {
            assert!(!(33.0..=36.0).contains(&Subject::generate(Split::Unseen, k).bmi));
        }
        let none = SubjectPick::Generated {
            split: Split::Train,
            seed: 0,
            bmi: Some((60.0, 70.0)),
        };
        let e = none.resolve().unwrap_err().to_string();
        assert!(e.contains("no train subject with BMI 60-70"), "{e}");
        let empty = SubjectPick::Generated {
            split: Split::Train,
            seed: 0,
            bmi: Some((30.0, 20.0)),
        };
        assert!(empty.resolve().is_err());
    }

    #[test]
    fn pickers_apply_on_reset_and_keep_the_episode_on_error() {
        let mut p = Pickers::new(EpisodeChoice::default());
        assert!(!p.dirty());
        p.pending.task = Task::Liver;
        p.pending.decider = Decider::ScriptedSonographer;
        assert!(p.dirty());
        let o = p.apply(&settings()).unwrap();
        assert_eq!(
            (o.task, o.decider),
            (Task::Liver, Decider::ScriptedSonographer)
        );
        assert!(!p.dirty());
        p.pending.subject = SubjectPick::Preset("no_such_subject".into());
        assert!(p.apply(&settings()).is_none());
        let e = p.error.clone().unwrap();
        assert!(e.contains("no_such_subject"), "{e}");
        // The running episode is unchanged, the edit stays pending.
        assert_eq!(p.active.task, Task::Liver);
        assert!(p.dirty());
    }

    #[test]
    fn record_buttons_follow_the_session() {
        let idle = SessionView::default();
        let b = record_buttons(&idle, &Decider::Routine, true);
        assert!(!b.start && b.hint.unwrap().contains("not recorded"));
        let b = record_buttons(&idle, &Decider::Operator, false);
        assert!(!b.start && b.hint.unwrap().contains("contact"));
        let b = record_buttons(&idle, &Decider::Operator, true);
        assert_eq!(
            (b.start, b.stop, b.discard, b.mark, b.hint),
            (true, false, false, false, None)
        );
        let rec = SessionView {
            recording: Some("/tmp/demos/carotid-0001.mcap".into()),
            saved: 2,
            discarded: 1,
            log: vec![],
            last_saved: None,
        };
        let b = record_buttons(&rec, &Decider::ScriptedSonographer, true);
        assert_eq!(
            (b.start, b.stop, b.discard, b.mark),
            (false, true, true, true)
        );
        assert_eq!(
            episode_counter(&rec),
            "2 saved, 1 discarded, recording carotid-0001.mcap"
        );
        assert!(matches!(
            record_command(RecordButton::Stop),
            SimCommand::Button(DeviceAction::RecordToggle)
        ));
    }

    #[test]
    fn run_controls_step_only_while_paused() {
        let mut c = RunControls {
            paused: false,
            speed: 1.0,
        };
        assert!(c.act(RunAction::Step).is_none());
        assert!(matches!(
            c.act(RunAction::TogglePause),
            Some(SimCommand::Pause)
        ));
        assert!(matches!(c.act(RunAction::Step), Some(SimCommand::Step)));
        assert!(matches!(
            c.act(RunAction::TogglePause),
            Some(SimCommand::Run)
        ));
        assert!(c.act(RunAction::Speed(0.0)).is_none());
        assert!(
            matches!(c.act(RunAction::Speed(2.0)), Some(SimCommand::SetSpeed(s)) if (s - 2.0).abs() < 1e-12)
        );
        assert!((c.speed - 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_picker_lists_every_policy_and_says_which_lack_weights() {
        let e = decider_entries();
        let registry = sono_scan::policies::PolicyRegistry::builtin();
        // The routine, the scripted sonographer, the operator, the liver protocol, then every
        // registered policy.
        assert_eq!(e.len(), 4 + registry.names().len());
        let protocol = e
            .iter()
            .find(|d| d.label == "learned liver protocol")
            .unwrap();
        assert_eq!(protocol.decider, Some(Decider::LiverProtocol), "shipped");
        for name in registry.names() {
            let entry = e
                .iter()
                .find(|d| d.label == format!("policy `{name}`"))
                .unwrap();
            match sono_scan::policies::missing_weights(name) {
                None => assert_eq!(entry.decider, Some(Decider::Policy(name.into()))),
                Some(why) => {
                    assert!(
                        entry.decider.is_none() && (why.contains(".bpk") || why.contains(".json"))
                    );
                    assert_eq!(entry.unavailable.as_deref(), Some(why.as_str()));
                }
            }
        }
        for name in ["hold", "vs", "ultradp", "bc"] {
            assert!(
                e.iter()
                    .any(|d| d.decider == Some(Decider::Policy(name.into()))),
                "{name} is shipped and can be picked"
            );
        }
    }
}
