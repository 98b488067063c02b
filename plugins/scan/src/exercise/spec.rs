//! An exercise as a data file (`assets/exercises/NAME.toml`): the task and its goal, the subject (a
//! preset, a generated subject, or the first of a split within a BMI range), with or without breathing,
//! the probe, device and mode, the time limit, the pass thresholds and the hints. Read and checked like
//! every other input: an unknown key or a value out of range is an error naming the file and the key.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sono_control::target::DriveMode;
use sono_sim::subject::{Split, Subject};
use sono_sim::validate::{Checker, Validate};

use crate::task::Task;

/// One exercise of the graded series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Exercise {
    /// The file's stem: how commands and the history name it (not in the file).
    #[serde(skip)]
    pub name: String,
    /// What the picker and the reports show.
    pub title: String,
    /// Its place in the graded series (1 first).
    pub level: u32,
    pub task: Task,
    pub goal: Goal,
    pub subject: SubjectSpec,
    pub setup: Setup,
    pub pass: Thresholds,
    /// Shown while the trainee works, and in the debrief beside the verdicts they concern.
    #[serde(default)]
    pub hints: Vec<String>,
}

/// What the trainee must do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub kind: GoalKind,
    /// The liver standard plane (1-8) of `kind = "plane"`.
    pub plane: Option<u8>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalKind {
    /// Carotid: a transverse sweep from the lower neck up to the bifurcation.
    Bifurcation,
    /// Liver: one standard plane.
    Plane,
    /// Liver: the eight standard planes in the protocol's order.
    Protocol,
}

impl Goal {
    /// The liver planes the goal asks for, in order (none for the carotid).
    pub fn planes(&self) -> Vec<u8> {
        match (self.kind, self.plane) {
            (GoalKind::Plane, Some(p)) => vec![p],
            (GoalKind::Protocol, _) => (1..=8).collect(),
            _ => Vec::new(),
        }
    }

    /// One line for a person.
    pub fn describe(&self) -> String {
        match (self.kind, self.plane) {
            (GoalKind::Bifurcation, _) => {
                "sweep up the neck with the common carotid centred until the bifurcation shows"
                    .into()
            }
            (GoalKind::Plane, Some(p)) => format!("find liver standard plane {p}"),
            (GoalKind::Plane, None) => "find a liver standard plane".into(),
            (GoalKind::Protocol, _) => "find the eight liver standard planes in order".into(),
        }
    }
}

/// Who the patient is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubjectSpec {
    /// A preset of `assets/subjects/`, or
    pub preset: Option<String>,
    /// a generated subject of a split: `seed`, or the first seed from 0 whose BMI is in `bmi`.
    pub split: Option<Split>,
    pub seed: Option<u64>,
    /// `[lowest, highest]` BMI (kg/m^2).
    pub bmi: Option<[f64; 2]>,
    /// Breathing as the subject breathes (`true`), or held (`false`: no tidal motion).
    #[serde(default = "yes")]
    pub breathing: bool,
}

fn yes() -> bool {
    true
}

/// Subjects searched for one in a BMI range.
const BMI_SEARCH_SEEDS: u64 = 10_000;

impl SubjectSpec {
    /// The subject, with its breathing held if the exercise says so; the seed of a generated one.
    pub fn resolve(&self) -> Result<(Subject, Option<u64>)> {
        let (mut subject, seed) = match (&self.preset, self.split, self.seed, self.bmi) {
            (Some(preset), None, None, None) => {
                (Subject::load(&sono_sim::assets::subject(preset))?, None)
            }
            (None, Some(split), Some(seed), None) => (Subject::generate(split, seed), Some(seed)),
            (None, Some(split), None, Some([lo, hi])) => {
                let (subject, seed) = crate::scenario::first_subject_with_bmi(
                    split,
                    0..BMI_SEARCH_SEEDS,
                    [lo, hi],
                )
                .with_context(|| {
                    format!(
                        "no {} subject of the first {BMI_SEARCH_SEEDS} has a BMI in [{lo}, {hi}]",
                        split.as_str()
                    )
                })?;
                (subject, Some(seed))
            }
            _ => bail!("`subject`: give `preset`, or `split` with `seed`, or `split` with `bmi`"),
        };
        if !self.breathing {
            let b = &mut subject.breathing;
            b.abdomen_rise_mm = 0.0;
            b.chest_rise_mm = 0.0;
            b.neck_rise_mm = 0.0;
            b.liver_shift_mm = 0.0;
        }
        Ok((subject, seed))
    }
}

/// How the trainee works.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setup {
    /// The probe (its file stem in `assets/probes/`); it must be the one the task scans with.
    pub probe: String,
    /// `assist` (the hand on the probe, the robot holding the force) or `teleop` (a device).
    pub mode: Mode,
    /// The device a person uses: `any`, `gamepad`, `keyboard`, `spacemouse`, `haptic`.
    #[serde(default = "any")]
    pub device: String,
    /// The attempt ends here (simulated s from the hand-over).
    pub time_limit_s: f64,
    /// Episode seed (sensor noise, speckle).
    #[serde(default)]
    pub seed: u64,
}

fn any() -> String {
    "any".into()
}

/// The devices an exercise may name.
pub const DEVICES: [&str; 5] = ["any", "gamepad", "keyboard", "spacemouse", "haptic"];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Assist,
    Teleop,
}

impl Mode {
    pub fn drive_mode(self) -> DriveMode {
        match self {
            Mode::Assist => DriveMode::Assist,
            Mode::Teleop => DriveMode::Teleop,
        }
    }
}

/// The pass thresholds; each one given is a verdict.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// Carotid: the share of frames with the artery centred (UltraDP's 2.5 mm), at least.
    pub centred_share_min: Option<f64>,
    /// Carotid: the mean lateral offset of the artery (mm), at most.
    pub mean_offset_mm_max: Option<f64>,
    /// Carotid: the bifurcation must show.
    #[serde(default)]
    pub bifurcation_required: bool,
    /// The pressing force's range (N) and the share of the scan inside it, at least.
    pub force_range_n: Option<[f64; 2]>,
    pub force_in_range_min: Option<f64>,
    /// Force steadiness: mean |dF/dt| over 100 ms means (N/s, UltraDP's), at most.
    pub force_steadiness_max_n_per_s: Option<f64>,
    /// Contact losses (a frame in contact followed by one off the skin), at most.
    pub contact_losses_max: Option<u32>,
    /// Liver: goal planes found (shown in contact), at least.
    pub planes_found_min: Option<u32>,
    /// Liver: the shipped plane classifier's confidence in each found plane, at its best frame, at
    /// least.
    pub plane_confidence_min: Option<f64>,
    /// The attempt's time (s), at most.
    pub time_max_s: Option<f64>,
    /// The probe's path (m), at most.
    pub path_length_max_m: Option<f64>,
    /// Path smoothness: RMS jerk of the probe on 100 ms means (m/s^3), at most.
    pub path_jerk_max_m_per_s3: Option<f64>,
    /// Safety events (warnings and stops), at most.
    pub safety_events_max: Option<u32>,
}

impl Validate for Exercise {
    fn check(&self, c: &mut Checker) {
        c.require(!self.title.trim().is_empty(), "title", "must not be empty");
        c.count(
            "level",
            u64::from(self.level),
            1,
            100,
            "place in the series",
        );
        match (self.task, self.goal.kind) {
            (Task::Carotid, GoalKind::Bifurcation)
            | (Task::Liver, GoalKind::Plane | GoalKind::Protocol) => {}
            (task, kind) => c.problem(
                "goal.kind",
                format_args!(
                    "{kind:?} is not a goal of the {} task (carotid: bifurcation; liver: plane, protocol)",
                    task.as_str()
                ),
            ),
        }
        match (self.goal.kind, self.goal.plane) {
            (GoalKind::Plane, Some(p)) => {
                c.count("goal.plane", u64::from(p), 1, 8, "a liver standard plane")
            }
            (GoalKind::Plane, None) => {
                c.problem("goal.plane", "a plane goal names its plane (1-8)")
            }
            (_, Some(_)) => c.problem("goal.plane", "only a plane goal names a plane"),
            _ => {}
        }
        let s = &self.subject;
        let ways = [
            s.preset.is_some() && s.split.is_none() && s.seed.is_none() && s.bmi.is_none(),
            s.preset.is_none() && s.split.is_some() && s.seed.is_some() && s.bmi.is_none(),
            s.preset.is_none() && s.split.is_some() && s.seed.is_none() && s.bmi.is_some(),
        ];
        c.require(
            ways.iter().filter(|w| **w).count() == 1,
            "subject",
            "give `preset`, or `split` with `seed`, or `split` with `bmi`",
        );
        if let Some([lo, hi]) = s.bmi {
            c.range("subject.bmi", lo, 15.0, 45.0, "lowest BMI");
            c.range(
                "subject.bmi",
                hi,
                lo.max(15.0),
                45.0,
                "highest BMI, at least the lowest",
            );
        }
        let probe = task_probe(self.task);
        c.require(
            self.setup.probe == probe,
            "setup.probe",
            format_args!(
                "`{}`: the {} task scans with `{probe}`",
                self.setup.probe,
                self.task.as_str()
            ),
        );
        c.require(
            DEVICES.contains(&self.setup.device.as_str()),
            "setup.device",
            format_args!("`{}`: one of {}", self.setup.device, DEVICES.join(", ")),
        );
        c.range(
            "setup.time_limit_s",
            self.setup.time_limit_s,
            5.0,
            1800.0,
            "simulated s",
        );
        let p = &self.pass;
        let share = |c: &mut Checker, key: &str, v: Option<f64>| {
            if let Some(v) = v {
                c.range(key, v, 0.0, 1.0, "a share");
            }
        };
        share(c, "pass.centred_share_min", p.centred_share_min);
        share(c, "pass.force_in_range_min", p.force_in_range_min);
        share(c, "pass.plane_confidence_min", p.plane_confidence_min);
        let positive = |c: &mut Checker, key: &str, v: Option<f64>, hi: f64, what: &str| {
            if let Some(v) = v {
                c.above(key, v, 0.0, hi, what);
            }
        };
        positive(
            c,
            "pass.mean_offset_mm_max",
            p.mean_offset_mm_max,
            50.0,
            "mm",
        );
        positive(
            c,
            "pass.force_steadiness_max_n_per_s",
            p.force_steadiness_max_n_per_s,
            100.0,
            "N/s",
        );
        positive(
            c,
            "pass.time_max_s",
            p.time_max_s,
            self.setup.time_limit_s,
            "s, within the time limit",
        );
        positive(c, "pass.path_length_max_m", p.path_length_max_m, 10.0, "m");
        positive(
            c,
            "pass.path_jerk_max_m_per_s3",
            p.path_jerk_max_m_per_s3,
            100.0,
            "m/s^3",
        );
        if let Some([lo, hi]) = p.force_range_n {
            c.range("pass.force_range_n", lo, 0.0, 30.0, "lowest force, N");
            c.range(
                "pass.force_range_n",
                hi,
                lo,
                30.0,
                "highest force, N, above the lowest",
            );
        }
        c.require(
            p.force_in_range_min.is_none() || p.force_range_n.is_some(),
            "pass.force_in_range_min",
            "needs `pass.force_range_n`",
        );
        let carotid_only = [
            ("pass.centred_share_min", p.centred_share_min.is_some()),
            ("pass.mean_offset_mm_max", p.mean_offset_mm_max.is_some()),
            ("pass.bifurcation_required", p.bifurcation_required),
        ];
        let liver_only = [
            ("pass.planes_found_min", p.planes_found_min.is_some()),
            (
                "pass.plane_confidence_min",
                p.plane_confidence_min.is_some(),
            ),
        ];
        let (foreign, task) = match self.task {
            Task::Carotid => (&liver_only[..], "carotid"),
            Task::Liver => (&carotid_only[..], "liver"),
        };
        for (key, given) in foreign {
            c.require(
                !given,
                key,
                format_args!("not a criterion of the {task} task"),
            );
        }
        if let Some(n) = p.planes_found_min {
            let planes = self.goal.planes().len() as u64;
            c.count(
                "pass.planes_found_min",
                u64::from(n),
                1,
                planes.max(1),
                "planes of the goal",
            );
        }
        for (i, h) in self.hints.iter().enumerate() {
            c.require(
                !h.trim().is_empty(),
                &format!("hints[{i}]"),
                "must not be empty",
            );
        }
    }
}

/// The probe a task scans with (`assets/probes/`), as its scenario has it.
pub fn task_probe(task: Task) -> &'static str {
    match task {
        Task::Carotid => "linear",
        Task::Liver => "curvilinear",
    }
}

/// The folder of the shipped exercises.
pub fn exercises_dir() -> PathBuf {
    sono_sim::assets::dir().join("exercises")
}

impl Exercise {
    /// Reads and checks an exercise file; every problem names the file and the key.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read exercise {}", path.display()))?;
        let mut exercise: Exercise = toml::from_str(&text)
            .with_context(|| format!("{}: invalid exercise", path.display()))?;
        exercise.name = path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        sono_sim::validate::validate(&exercise)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(exercise)
    }

    /// A shipped exercise by name, or a path to a file.
    pub fn find(name_or_path: &str) -> Result<Self> {
        let path = PathBuf::from(name_or_path);
        if path.extension().is_some() || path.exists() {
            return Self::load(&path);
        }
        let file = exercises_dir().join(format!("{name_or_path}.toml"));
        if !file.exists() {
            let known: Vec<String> = shipped()
                .map(|all| all.into_iter().map(|e| e.name).collect())
                .unwrap_or_default();
            bail!(
                "no exercise `{name_or_path}` in {} (there are: {})",
                exercises_dir().display(),
                known.join(", ")
            );
        }
        Self::load(&file)
    }
}

/// Every shipped exercise, in the series' order (level, then name).
pub fn shipped() -> Result<Vec<Exercise>> {
    let dir = exercises_dir();
    let mut out = Vec::new();
    let entries =
        std::fs::read_dir(&dir).with_context(|| format!("cannot read {}", dir.display()))?;
    for e in entries {
        let path = e?.path();
        if path.extension().is_some_and(|x| x == "toml") {
            out.push(Exercise::load(&path)?);
        }
    }
    out.sort_by(|a, b| (a.level, &a.name).cmp(&(b.level, &b.name)));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_series_loads_in_order_and_bad_files_name_the_file_and_key() {
        let all = shipped().unwrap();
        assert!(all.len() >= 5, "{} exercises", all.len());
        assert!(all.windows(2).all(|w| w[0].level <= w[1].level));
        for task in Task::ALL {
            assert!(
                all.iter().any(|e| e.task == task),
                "no {} exercise",
                task.as_str()
            );
        }
        for e in &all {
            assert!(!e.hints.is_empty(), "{} has no hints", e.name);
            e.subject.resolve().unwrap();
        }
        assert!(all.iter().any(|e| !e.subject.breathing));
        let bmis: Vec<f64> = all
            .iter()
            .map(|e| e.subject.resolve().unwrap().0.bmi)
            .collect();
        assert!(
            bmis.iter().any(|b| *b < 25.0) && bmis.iter().any(|b| *b >= 30.0),
            "{bmis:?}"
        );

        let dir = tempfile::tempdir().unwrap();
        let good = std::fs::read_to_string(exercises_dir().join("carotid-1-normal.toml")).unwrap();
        let check = |name: &str, text: String, key: &str| {
            let path = dir.path().join(format!("{name}.toml"));
            std::fs::write(&path, text).unwrap();
            let err = format!("{:#}", Exercise::load(&path).unwrap_err());
            assert!(err.contains(&format!("{name}.toml")), "{name}: {err}");
            assert!(err.contains(key), "{name}: no `{key}` in: {err}");
        };
        check(
            "unknown-key",
            good.replace("[pass]", "[pass]\ncentered_share_min = 0.8"),
            "centered_share_min",
        );
        check(
            "share-out-of-range",
            good.replace("centred_share_min = 0.8", "centred_share_min = 1.8"),
            "pass.centred_share_min",
        );
        check(
            "wrong-probe",
            good.replace("probe = \"linear\"", "probe = \"curvilinear\""),
            "setup.probe",
        );
        check(
            "liver-goal",
            good.replace("kind = \"bifurcation\"", "kind = \"plane\"\nplane = 3"),
            "goal.kind",
        );
        check(
            "no-subject",
            good.replace("bmi = [20.0, 25.0]", ""),
            "subject",
        );
        check(
            "bad-mode",
            good.replace("mode = \"assist\"", "mode = \"autopilot\""),
            "mode",
        );
        check(
            "liver-criterion",
            good.replace("[pass]", "[pass]\nplanes_found_min = 1"),
            "pass.planes_found_min",
        );
        check(
            "nan-limit",
            good.replace("time_limit_s = 40.0", "time_limit_s = nan"),
            "setup.time_limit_s",
        );
        let err = Exercise::find("no-such-exercise").unwrap_err().to_string();
        assert!(err.contains("carotid-1-normal"), "{err}");
    }
}
