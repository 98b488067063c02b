//! Virtual patients. A [`Subject`] is drawn from a seed and a named split, or read from a preset in
//! `assets/subjects/`. Splits draw from disjoint random streams, so `unseen` subjects are people no
//! training run has met.
//!
//! Patient frame conventions (world = bed): the bed top is z = 0, the patient lies supine along +x (head
//! toward +x), their right side toward +y, where the robot stands. Landmarks are x positions along the body.
//! Distributions are documented defaults built on `shared/design/reference-data.md`; rows marked there as
//! unverified are defaults, not facts.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::error::{SimError, read_toml};
use crate::validate::{Checker, Validate};

/// Which population stream a subject is drawn from.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, Hash)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Val,
    Unseen,
}

impl Split {
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Unseen => "unseen",
        }
    }

    fn stream(self) -> u64 {
        match self {
            Split::Train => 0x7472_6169_6e00_0001,
            Split::Val => 0x7661_6c00_0000_0002,
            Split::Unseen => 0x756e_7365_656e_0003,
        }
    }
}

impl std::str::FromStr for Split {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "unseen" => Ok(Split::Unseen),
            other => Err(SimError::invalid(format!(
                "unknown split `{other}` (expected train, val or unseen)"
            ))),
        }
    }
}

#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Sex {
    Female,
    Male,
}

/// Tissue mechanics of one body region (Hunt-Crossley contact, see [`crate::contact`]).
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TissueMechanics {
    /// Effective Young's modulus of the soft tissue under the probe (kPa).
    pub youngs_modulus_kpa: f64,
    /// Hunt-Crossley damping factor alpha (s/m): `p = k d^n (1 + 1.5 alpha d')`.
    pub damping_s_per_m: f64,
    /// Coulomb friction coefficient of gel-covered skin.
    pub friction_coefficient: f64,
}

/// Breathing: a Lujan-style waveform `1 - cos^(2n)(pi t / T)`, scaled per region.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Breathing {
    pub rate_per_min: f64,
    /// Tidal rise of the anterior abdominal wall (mm).
    pub abdomen_rise_mm: f64,
    /// Tidal rise of the anterior chest wall (mm).
    pub chest_rise_mm: f64,
    /// Tidal motion of the neck surface (mm); small.
    pub neck_rise_mm: f64,
    /// Craniocaudal liver excursion (mm), for the imaging model.
    pub liver_shift_mm: f64,
}

/// The neck, for the carotid task.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Neck {
    /// From the clavicle (sternal end) to the mandible angle along the body axis (m).
    pub length_m: f64,
    pub circumference_m: f64,
    /// Height of the neck's axis above the bed (m).
    pub axis_height_m: f64,
    pub tissue: TissueMechanics,
}

/// Common carotid artery and its bifurcation, on the right side.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Carotid {
    /// Lateral offset (toward +y) of the artery from the neck midline at the clavicle (m).
    pub lateral_offset_m: f64,
    /// Depth below the skin at the clavicle (m).
    pub depth_m: f64,
    /// Angle of the artery's course from the body axis, in the coronal plane (deg; + lateral going up).
    pub course_angle_deg: f64,
    pub cca_diameter_mm: f64,
    pub ica_diameter_mm: f64,
    pub bulb_diameter_mm: f64,
    /// Bifurcation height above the clavicle along the body axis (m).
    pub bifurcation_height_m: f64,
    /// Internal jugular vein width (mm).
    pub ijv_width_mm: f64,
}

/// The torso: chest and abdomen as superellipse cross-sections.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Torso {
    /// Half-width of the chest at the nipple line (m).
    pub chest_half_width_m: f64,
    /// Chest height above the bed at the midline (m).
    pub chest_height_m: f64,
    pub abdomen_half_width_m: f64,
    pub abdomen_height_m: f64,
    /// Landmarks along the body axis (x, m): navel, xiphoid, clavicle (sternal notch).
    pub navel_x_m: f64,
    pub xiphoid_x_m: f64,
    pub clavicle_x_m: f64,
    pub chest_tissue: TissueMechanics,
    pub abdomen_tissue: TissueMechanics,
}

/// Organ placement in the patient frame, for the abdominal imaging model.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Organs {
    /// Liver craniocaudal extent at the midclavicular line (m).
    pub liver_cc_length_m: f64,
    /// Liver dome below the xiphoid along -x (m).
    pub liver_dome_offset_m: f64,
    /// Right kidney centre: (x, y lateral, depth from the anterior surface) (m).
    pub right_kidney_m: [f64; 3],
    /// Gallbladder fundus: (x, y, depth) (m).
    pub gallbladder_m: [f64; 3],
    /// Intercostal spacing on the right lower ribs (m).
    pub rib_spacing_m: f64,
}

/// One virtual patient.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Subject {
    pub id: String,
    pub split: Split,
    pub seed: u64,
    pub sex: Sex,
    pub height_m: f64,
    pub bmi: f64,
    pub subcutaneous_fat_mm: f64,
    pub heart_rate_bpm: f64,
    pub breathing: Breathing,
    pub neck: Neck,
    pub carotid: Carotid,
    pub torso: Torso,
    pub organs: Organs,
}

impl Subject {
    /// The preset `assets/subjects/NAME.toml`, checked.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let subject: Subject = read_toml(path)?;
        subject.validate().map_err(|e| e.in_file(path))?;
        Ok(subject)
    }

    /// A subject drawn from `split`'s population with `seed`: same inputs, same person.
    pub fn generate(split: Split, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ split.stream());
        let mut normal = |mean: f64, std: f64, lo: f64, hi: f64| {
            Normal::new(mean, std)
                .map(|d| d.sample(&mut rng).clamp(lo, hi))
                .unwrap_or(mean)
        };
        let male = normal(0.0, 1.0, -9.0, 9.0) > 0.0;
        let sex = if male { Sex::Male } else { Sex::Female };
        let height_m = if male {
            normal(1.76, 0.07, 1.55, 2.0)
        } else {
            normal(1.63, 0.065, 1.45, 1.85)
        };
        let bmi = normal(26.0, 4.5, 17.5, 42.0);
        // Chandak 2018: 18.65 mm subcutaneous fat marks BMI 30; roughly proportional above BMI 15.
        let subcutaneous_fat_mm =
            (18.65 * (bmi - 15.0) / 15.0 * normal(1.0, 0.15, 0.6, 1.5)).max(3.0);
        let scale = height_m / 1.70;
        let fatness = (bmi - 24.0) / 10.0;
        // Softer tissue with more fat; neck soft tissue 20-45 kPa (SCM shear-wave, reference-data.md).
        let tissue = |e_mean: f64, rng_e: f64| TissueMechanics {
            youngs_modulus_kpa: (e_mean * (1.0 - 0.25 * fatness) * rng_e).clamp(8.0, 60.0),
            damping_s_per_m: 0.3,
            friction_coefficient: 0.2,
        };
        let neck_e = normal(1.0, 0.15, 0.6, 1.5);
        let chest_e = normal(1.0, 0.15, 0.6, 1.5);
        let abd_e = normal(1.0, 0.15, 0.6, 1.5);
        let neck_circumference_m =
            (if male { 0.38 } else { 0.33 } + 0.012 * (bmi - 24.0)) * normal(1.0, 0.04, 0.85, 1.15);
        let neck_radius = neck_circumference_m / (2.0 * std::f64::consts::PI);
        let neck_length_m = normal(0.105, 0.012, 0.075, 0.14) * scale;
        let cca = if male {
            normal(6.52, 0.98, 4.5, 9.0)
        } else {
            normal(6.10, 0.80, 4.5, 8.5)
        };
        let clavicle_x_m = 0.52 * scale;
        let xiphoid_x_m = clavicle_x_m - normal(0.20, 0.015, 0.16, 0.25) * scale;
        let navel_x_m = xiphoid_x_m - normal(0.17, 0.02, 0.12, 0.22) * scale;
        let breathing_rate = normal(15.0, 2.5, 10.0, 22.0);
        Subject {
            id: format!("{}-{seed}", split.as_str()),
            split,
            seed,
            sex,
            height_m,
            bmi,
            subcutaneous_fat_mm,
            heart_rate_bpm: normal(70.0, 9.0, 50.0, 100.0),
            breathing: Breathing {
                rate_per_min: breathing_rate,
                abdomen_rise_mm: normal(7.0, 2.0, 3.0, 14.0),
                chest_rise_mm: normal(4.0, 0.8, 2.0, 6.0),
                neck_rise_mm: normal(0.8, 0.3, 0.2, 2.0),
                liver_shift_mm: normal(13.0, 3.0, 6.0, 22.0),
            },
            neck: Neck {
                length_m: neck_length_m,
                circumference_m: neck_circumference_m,
                axis_height_m: neck_radius + normal(0.035, 0.01, 0.015, 0.06),
                tissue: tissue(30.0, neck_e),
            },
            carotid: Carotid {
                lateral_offset_m: neck_radius * normal(0.42, 0.05, 0.3, 0.55),
                depth_m: (subcutaneous_fat_mm * 0.4e-3 + normal(0.016, 0.003, 0.010, 0.024))
                    .min(0.035),
                course_angle_deg: normal(4.0, 3.0, -4.0, 12.0),
                cca_diameter_mm: cca,
                ica_diameter_mm: normal(4.9, 0.4, 4.0, 6.0),
                bulb_diameter_mm: normal(7.6, 0.8, 6.0, 9.5),
                bifurcation_height_m: (normal(0.09, 0.012, 0.06, 0.12) * scale)
                    .min(neck_length_m * 0.9),
                ijv_width_mm: normal(15.5, 1.5, 11.0, 20.0),
            },
            torso: Torso {
                chest_half_width_m: (0.155 + 0.005 * (bmi - 24.0)) * scale,
                chest_height_m: (0.21 + 0.004 * (bmi - 24.0)) * scale,
                abdomen_half_width_m: (0.15 + 0.006 * (bmi - 24.0)) * scale,
                abdomen_height_m: (0.19 + 0.008 * (bmi - 24.0)) * scale,
                navel_x_m,
                xiphoid_x_m,
                clavicle_x_m,
                chest_tissue: tissue(40.0, chest_e),
                abdomen_tissue: tissue(20.0, abd_e),
            },
            organs: Organs {
                liver_cc_length_m: normal(0.140, 0.017, 0.10, 0.19),
                liver_dome_offset_m: normal(0.0, 0.01, -0.03, 0.03),
                right_kidney_m: [navel_x_m + normal(0.05, 0.015, 0.0, 0.1), 0.07, 0.11],
                gallbladder_m: [xiphoid_x_m - normal(0.09, 0.015, 0.05, 0.13), 0.06, 0.06],
                rib_spacing_m: normal(0.022, 0.003, 0.015, 0.03),
            },
        }
    }

    /// Range checks on everything the simulation divides by or places in space (see the
    /// [`Validate`] impls beside each section for the ranges and why).
    pub fn validate(&self) -> Result<(), SimError> {
        crate::validate::validate(self)
            .map_err(|e| SimError::invalid(format!("subject `{}`: {e}", self.id)))
    }
}

impl Validate for TissueMechanics {
    fn check(&self, c: &mut Checker) {
        // Soft tissue under a probe: fat ~1-5 kPa, muscle 10-100, scar/tendon to a few hundred.
        let e = self.youngs_modulus_kpa;
        c.range("youngs_modulus_kpa", e, 1.0, 500.0, "soft tissue stiffness");
        c.range(
            "damping_s_per_m",
            self.damping_s_per_m,
            0.0,
            10.0,
            "Hunt-Crossley alpha",
        );
        let mu = self.friction_coefficient;
        c.range(
            "friction_coefficient",
            mu,
            0.0,
            2.0,
            "gel on skin is about 0.1-0.3",
        );
    }
}

impl Validate for Breathing {
    fn check(&self, c: &mut Checker) {
        c.range(
            "rate_per_min",
            self.rate_per_min,
            4.0,
            40.0,
            "adult breaths a minute",
        );
        c.range(
            "abdomen_rise_mm",
            self.abdomen_rise_mm,
            0.0,
            30.0,
            "tidal abdominal rise",
        );
        c.range(
            "chest_rise_mm",
            self.chest_rise_mm,
            0.0,
            20.0,
            "tidal chest rise",
        );
        c.range(
            "neck_rise_mm",
            self.neck_rise_mm,
            0.0,
            5.0,
            "tidal neck motion",
        );
        c.range(
            "liver_shift_mm",
            self.liver_shift_mm,
            0.0,
            40.0,
            "craniocaudal liver excursion",
        );
    }
}

impl Validate for Neck {
    fn check(&self, c: &mut Checker) {
        c.range(
            "length_m",
            self.length_m,
            0.04,
            0.25,
            "clavicle to mandible angle",
        );
        c.range(
            "circumference_m",
            self.circumference_m,
            0.2,
            0.8,
            "adult necks are 0.28-0.6 m",
        );
        c.range(
            "axis_height_m",
            self.axis_height_m,
            0.03,
            0.4,
            "height of the neck axis",
        );
        let radius_m = self.circumference_m / (2.0 * std::f64::consts::PI);
        c.require(
            !(self.axis_height_m <= radius_m),
            "axis_height_m",
            "must exceed the neck radius (the neck would sink into the bed)",
        );
        c.section("tissue", &self.tissue);
    }
}

impl Validate for Carotid {
    fn check(&self, c: &mut Checker) {
        c.range(
            "lateral_offset_m",
            self.lateral_offset_m,
            0.0,
            0.1,
            "artery off the midline",
        );
        c.range(
            "depth_m",
            self.depth_m,
            0.003,
            0.05,
            "artery below the skin",
        );
        c.range(
            "course_angle_deg",
            self.course_angle_deg,
            -30.0,
            30.0,
            "course off the body axis",
        );
        c.range(
            "cca_diameter_mm",
            self.cca_diameter_mm,
            3.0,
            12.0,
            "common carotid lumen",
        );
        c.range(
            "ica_diameter_mm",
            self.ica_diameter_mm,
            2.0,
            10.0,
            "internal carotid lumen",
        );
        c.range(
            "bulb_diameter_mm",
            self.bulb_diameter_mm,
            3.0,
            15.0,
            "carotid bulb",
        );
        let h = self.bifurcation_height_m;
        c.range("bifurcation_height_m", h, 0.01, 0.25, "above the clavicle");
        c.range(
            "ijv_width_mm",
            self.ijv_width_mm,
            0.0,
            30.0,
            "internal jugular vein",
        );
    }
}

impl Validate for Torso {
    fn check(&self, c: &mut Checker) {
        let half = "half the body width";
        c.range(
            "chest_half_width_m",
            self.chest_half_width_m,
            0.08,
            0.4,
            half,
        );
        c.range(
            "chest_height_m",
            self.chest_height_m,
            0.06,
            0.5,
            "above the bed",
        );
        c.range(
            "abdomen_half_width_m",
            self.abdomen_half_width_m,
            0.08,
            0.4,
            half,
        );
        c.range(
            "abdomen_height_m",
            self.abdomen_height_m,
            0.06,
            0.5,
            "above the bed",
        );
        let on_bed = "a position along the bed";
        c.range("navel_x_m", self.navel_x_m, -0.5, 1.2, on_bed);
        c.range("xiphoid_x_m", self.xiphoid_x_m, -0.5, 1.2, on_bed);
        c.range("clavicle_x_m", self.clavicle_x_m, -0.5, 1.2, on_bed);
        c.require(
            self.navel_x_m + 0.05 <= self.xiphoid_x_m
                && self.xiphoid_x_m + 0.05 <= self.clavicle_x_m,
            "xiphoid_x_m",
            "landmarks must be ordered navel < xiphoid < clavicle along x, at least 5 cm apart",
        );
        c.section("chest_tissue", &self.chest_tissue);
        c.section("abdomen_tissue", &self.abdomen_tissue);
    }
}

impl Validate for Organs {
    fn check(&self, c: &mut Checker) {
        c.range(
            "liver_cc_length_m",
            self.liver_cc_length_m,
            0.05,
            0.3,
            "liver span",
        );
        let dome = self.liver_dome_offset_m;
        c.range(
            "liver_dome_offset_m",
            dome,
            -0.08,
            0.08,
            "dome below the xiphoid",
        );
        for (key, p) in [
            ("right_kidney_m", self.right_kidney_m),
            ("gallbladder_m", self.gallbladder_m),
        ] {
            c.range(
                &format!("{key}[0]"),
                p[0],
                -0.5,
                1.2,
                "a position along the bed",
            );
            c.range(&format!("{key}[1]"), p[1], -0.3, 0.3, "lateral offset");
            c.range(
                &format!("{key}[2]"),
                p[2],
                0.01,
                0.3,
                "depth below the skin",
            );
        }
        c.range(
            "rib_spacing_m",
            self.rib_spacing_m,
            0.01,
            0.05,
            "intercostal spacing",
        );
    }
}

impl Validate for Subject {
    fn check(&self, c: &mut Checker) {
        c.range("height_m", self.height_m, 1.2, 2.2, "adult height");
        c.range("bmi", self.bmi, 10.0, 70.0, "body-mass index");
        let fat = self.subcutaneous_fat_mm;
        c.range("subcutaneous_fat_mm", fat, 1.0, 80.0, "fat over the muscle");
        c.range(
            "heart_rate_bpm",
            self.heart_rate_bpm,
            30.0,
            200.0,
            "pulse of the carotid",
        );
        c.section("breathing", &self.breathing);
        c.section("neck", &self.neck);
        c.section("carotid", &self.carotid);
        c.require(
            !(self.carotid.bifurcation_height_m >= self.neck.length_m),
            "carotid.bifurcation_height_m",
            "must be below the top of the neck (neck.length_m)",
        );
        c.section("torso", &self.torso);
        c.section("organs", &self.organs);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_subject_and_splits_differ() {
        let a = Subject::generate(Split::Train, 3);
        assert_eq!(a, Subject::generate(Split::Train, 3));
        let b = Subject::generate(Split::Unseen, 3);
        assert!((a.bmi - b.bmi).abs() > 1e-9, "splits draw different people");
        assert_ne!(a, Subject::generate(Split::Train, 4));
    }

    #[test]
    fn generated_subjects_are_valid() {
        for split in [Split::Train, Split::Val, Split::Unseen] {
            for seed in 0..200 {
                let s = Subject::generate(split, seed);
                s.validate().unwrap_or_else(|e| panic!("{e}: {s:?}"));
                assert!(s.carotid.bifurcation_height_m < s.neck.length_m);
            }
        }
    }
}
