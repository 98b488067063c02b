//! Scenario files (`assets/scenarios/*.toml`): which subject, probe, start landmark and routine.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Deserialize;
use sono_control::breathing::BreathingConfig;
use sono_control::force_impedance::ForceImpedanceGains;
use sono_control::force_position::ForcePositionConfig;
use sono_control::plugin::ControllerKind;
use sono_control::routine::ContactRoutineConfig;
use sono_control::safety::SafetyConfig;
use sono_sim::error::SimError;
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::{SkinPoint, carotid_scan_start, skin_point};
use sono_sim::subject::{Split, Subject};
use sono_sim::validate::{Checker, Validate};
use sono_sim::world::SimConfig;

/// Which patient: a preset by name, or a generated subject.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum SubjectChoice {
    Preset(String),
    Generated { split: Split, seed: u64 },
}

impl SubjectChoice {
    pub fn resolve(&self) -> Result<Subject> {
        Ok(match self {
            SubjectChoice::Preset(name) => Subject::load(&sono_sim::assets::subject(name))?,
            SubjectChoice::Generated { split, seed } => Subject::generate(*split, *seed),
        })
    }
}

/// A generated subject when a split and seed are given, else the preset named `preset`.
pub fn resolve_subject(preset: &str, split: Option<&str>, seed: Option<u64>) -> Result<Subject> {
    Ok(match (split, seed) {
        (Some(split), Some(seed)) => Subject::generate(split.parse()?, seed),
        _ => Subject::load(&sono_sim::assets::subject(preset))?,
    })
}

/// The first generated subject of `split` among seeds `seeds` whose BMI lies in `[lo, hi]`, with its
/// seed (the app's BMI picker and the trainer's exercises both search so).
pub fn first_subject_with_bmi(
    split: Split,
    seeds: std::ops::Range<u64>,
    [lo, hi]: [f64; 2],
) -> Option<(Subject, u64)> {
    seeds
        .map(|k| (Subject::generate(split, k), k))
        .find(|(s, _)| (lo..=hi).contains(&s.bmi))
}

/// Where the probe first touches the skin.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Landmark {
    /// Lower neck over the right common carotid artery.
    CarotidLow,
    /// The skin straight below a world (x, y) point (m).
    SkinAbove { x_m: f64, y_m: f64 },
}

impl Landmark {
    pub fn skin_point(self, subject: &Subject, body: &PatientBody) -> Result<SkinPoint> {
        match self {
            Landmark::CarotidLow => carotid_scan_start(subject, body).with_context(|| {
                format!(
                    "subject `{}` has no neck surface at the carotid start",
                    subject.id
                )
            }),
            Landmark::SkinAbove { x_m, y_m } => skin_point(body, x_m, y_m).with_context(|| {
                format!(
                    "subject `{}` has no body surface under ({x_m}, {y_m})",
                    subject.id
                )
            }),
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub subject: SubjectChoice,
    pub probe: String,
    pub landmark: Landmark,
    /// Episode seed: sensor noise and bias.
    pub seed: u64,
    #[serde(default)]
    pub routine: ContactRoutineConfig,
    /// Controller of the Cartesian phases.
    #[serde(default)]
    pub controller: ControllerKind,
    /// Force-impedance gains; without them, `assets/controllers/force_impedance.toml`.
    #[serde(default)]
    pub gains: Option<ForceImpedanceGains>,
    /// Force-position configuration; without it, `assets/controllers/force_position.toml`.
    #[serde(default)]
    pub force_position: Option<ForcePositionConfig>,
    /// Align the probe with the contact normal estimated from the F/T wrench.
    #[serde(default)]
    pub normal_alignment: bool,
    #[serde(default)]
    pub breathing: BreathingConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub sim: SimConfig,
}

impl Validate for Landmark {
    fn check(&self, c: &mut Checker) {
        if let Landmark::SkinAbove { x_m, y_m } = *self {
            c.range("skin_above.x_m", x_m, -0.5, 1.5, "along the bed");
            c.range("skin_above.y_m", y_m, -0.5, 0.5, "across the bed");
        }
    }
}

impl Validate for Scenario {
    fn check(&self, c: &mut Checker) {
        c.section("landmark", &self.landmark);
        c.section("routine", &self.routine);
        c.optional("gains", self.gains.as_ref());
        c.optional("force_position", self.force_position.as_ref());
        c.section("breathing", &self.breathing);
        c.section("safety", &self.safety);
        c.section("sim", &self.sim);
        // The routine must be able to reach its force without tripping the supervisor.
        let boost = if self.breathing.enabled {
            self.breathing.force_boost_n
        } else {
            0.0
        };
        let peak = self.routine.target_force_n + boost;
        c.require(
            !(peak >= self.safety.force_warn_n),
            "routine.target_force_n",
            format_args!(
                "{peak} N (with the breathing boost) must stay below safety.force_warn_n = {} N",
                self.safety.force_warn_n
            ),
        );
    }
}

impl Scenario {
    /// Reads and checks a scenario file; every problem is named with its file and key.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario {}", path.display()))?;
        let scenario: Scenario = toml::from_str(&text)
            .with_context(|| format!("{}: invalid scenario", path.display()))?;
        scenario.validate().map_err(|e| e.in_file(path))?;
        Ok(scenario)
    }

    /// Range checks on every section (the ranges are beside each section's fields).
    pub fn validate(&self) -> Result<(), SimError> {
        sono_sim::validate::validate(self)
            .map_err(|e| SimError::invalid(format!("scenario `{}`: {e}", self.name)))
    }

    pub fn force_impedance_gains(&self) -> Result<ForceImpedanceGains> {
        match &self.gains {
            Some(g) => Ok(g.clone()),
            None => Ok(ForceImpedanceGains::load(
                &sono_sim::assets::dir().join("controllers/force_impedance.toml"),
            )?),
        }
    }

    pub fn force_position_config(&self) -> Result<ForcePositionConfig> {
        match &self.force_position {
            Some(c) => Ok(c.clone()),
            None => Ok(ForcePositionConfig::load(
                &sono_sim::assets::dir().join("controllers/force_position.toml"),
            )?),
        }
    }

    /// A scenario by name in `assets/scenarios/`, or a path to a file.
    pub fn find(name_or_path: &str) -> Result<Self> {
        let path = PathBuf::from(name_or_path);
        if path.extension().is_some() || path.exists() {
            return Self::load(&path);
        }
        Self::load(
            &sono_sim::assets::dir()
                .join("scenarios")
                .join(format!("{name_or_path}.toml")),
        )
    }
}
