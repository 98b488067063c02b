//! One validation layer for every input: scenario files, subjects, probes, controller gains, safety
//! limits, device mappings and command-line numbers all go through a [`Checker`] before anything reaches
//! the simulation.
//!
//! A type implements [`Validate`] by naming each of its fields with the range it accepts and why; the
//! checker collects every problem (not only the first) with its full key (`routine.sweep.speed_m_per_s`),
//! and [`validate`] turns them into one error. Loading code attaches the file with
//! [`SimError::in_file`], so a message reads
//! `assets/scenarios/x.toml: `routine.descend_speed_m_per_s` = NaN: must be a finite number`.
//!
//! Every bound is closed unless said otherwise, and every check rejects NaN and infinities: a
//! comparison with NaN is false, so `!(lo <= v && v <= hi)` catches it.

use std::fmt::Display;

use crate::error::SimError;

/// A value whose fields have documented ranges.
pub trait Validate {
    /// Reports every field outside its range to `c`, with keys relative to this value.
    fn check(&self, c: &mut Checker);
}

/// Checks a value; `Err` lists every problem found, one per line.
pub fn validate<T: Validate + ?Sized>(value: &T) -> Result<(), SimError> {
    let mut c = Checker::default();
    value.check(&mut c);
    c.finish()
}

/// Checks a value as the section `key` of a larger input, so that keys read `key.field`.
pub fn validate_section<T: Validate + ?Sized>(key: &str, value: &T) -> Result<(), SimError> {
    let mut c = Checker::default();
    c.section(key, value);
    c.finish()
}

/// Collects the problems of one value and its nested sections.
#[derive(Debug, Default)]
pub struct Checker {
    prefix: Vec<String>,
    problems: Vec<String>,
}

impl Checker {
    fn key(&self, key: &str) -> String {
        let mut parts = self.prefix.clone();
        parts.push(key.to_string());
        parts.join(".")
    }

    /// Records a problem with `key` unconditionally.
    pub fn problem(&mut self, key: &str, message: impl Display) {
        let key = self.key(key);
        self.problems.push(format!("`{key}`: {message}"));
    }

    /// Records `message` for `key` unless `ok`.
    pub fn require(&mut self, ok: bool, key: &str, message: impl Display) {
        if !ok {
            self.problem(key, message);
        }
    }

    /// `value` is a finite number.
    pub fn finite(&mut self, key: &str, value: f64) -> bool {
        if value.is_finite() {
            return true;
        }
        self.problem(key, format_args!("= {value}: must be a finite number"));
        false
    }

    /// `lo <= value <= hi`; `why` says what the field is, for the message.
    pub fn range(&mut self, key: &str, value: f64, lo: f64, hi: f64, why: &str) {
        if self.finite(key, value) && !(lo <= value && value <= hi) {
            self.problem(
                key,
                format_args!("= {value}: must be in [{lo}, {hi}] ({why})"),
            );
        }
    }

    /// `lo < value <= hi`: a strictly positive quantity when `lo` is 0.
    pub fn above(&mut self, key: &str, value: f64, lo: f64, hi: f64, why: &str) {
        if self.finite(key, value) && !(lo < value && value <= hi) {
            self.problem(
                key,
                format_args!("= {value}: must be in ({lo}, {hi}] ({why})"),
            );
        }
    }

    /// Each component of `values` in `[lo, hi]`.
    pub fn each(&mut self, key: &str, values: &[f64], lo: f64, hi: f64, why: &str) {
        for (i, v) in values.iter().enumerate() {
            self.range(&format!("{key}[{i}]"), *v, lo, hi, why);
        }
    }

    /// An integer count in `[lo, hi]`.
    pub fn count(&mut self, key: &str, value: u64, lo: u64, hi: u64, why: &str) {
        if !(lo..=hi).contains(&value) {
            self.problem(
                key,
                format_args!("= {value}: must be in [{lo}, {hi}] ({why})"),
            );
        }
    }

    /// Checks `value` as the section `key`.
    pub fn section<T: Validate + ?Sized>(&mut self, key: &str, value: &T) {
        self.prefix.push(key.to_string());
        value.check(self);
        self.prefix.pop();
    }

    /// Checks an optional section when present.
    pub fn optional<T: Validate>(&mut self, key: &str, value: Option<&T>) {
        if let Some(v) = value {
            self.section(key, v);
        }
    }

    /// No problem so far.
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }

    /// `Ok` when nothing was out of range, else every problem, one per line.
    pub fn finish(self) -> Result<(), SimError> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(SimError::invalid(self.problems.join("\n  ")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Inner {
        speed_m_per_s: f64,
    }
    impl Validate for Inner {
        fn check(&self, c: &mut Checker) {
            c.above("speed_m_per_s", self.speed_m_per_s, 0.0, 0.5, "sweep speed");
        }
    }
    struct Outer {
        force_n: f64,
        inner: Inner,
    }
    impl Validate for Outer {
        fn check(&self, c: &mut Checker) {
            c.range("force_n", self.force_n, 0.0, 30.0, "pressing force");
            c.section("sweep", &self.inner);
        }
    }

    #[test]
    fn every_problem_is_reported_with_its_full_key() {
        let bad = Outer {
            force_n: f64::NAN,
            inner: Inner { speed_m_per_s: 0.0 },
        };
        let e = validate(&bad).unwrap_err().to_string();
        assert!(
            e.contains("`force_n`: = NaN: must be a finite number"),
            "{e}"
        );
        assert!(
            e.contains("`sweep.speed_m_per_s`: = 0: must be in (0, 0.5] (sweep speed)"),
            "{e}"
        );
        let good = Outer {
            force_n: 5.0,
            inner: Inner {
                speed_m_per_s: 0.005,
            },
        };
        assert!(validate(&good).is_ok());
        let inf = Outer {
            force_n: f64::INFINITY,
            ..good
        };
        assert!(validate(&inf).is_err());
    }
}
