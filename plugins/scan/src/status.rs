//! Honest run status: whether a run did what it was for, and if not, why, in one line. `scan`,
//! `collect`, `replay`, `teleop` and the app all report through [`RunMonitor`], so a run that the safety
//! supervisor stopped, that never touched the patient or that ran into a ceiling is never a success.

use serde::Serialize;
use sono_control::safety::{SafetyEvent, SafetyKind};

/// Why a run ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Ending {
    /// The routine or the demonstration finished.
    Completed,
    /// The demonstration ended by its own rule without reaching its goal.
    GaveUp { reason: String },
    /// The routine could not go on (no contact where it expected the skin, say).
    RoutineFailed { reason: String },
    /// The supervisor stopped the arm, and the run ended after the retraction.
    SafetyStop,
    /// The simulated-time ceiling was reached (s).
    SimTimeCeiling { limit_s: f64 },
    /// The wall-clock ceiling was reached (s).
    WallClockCeiling { limit_s: f64 },
    /// Still running.
    Running,
}

/// What a summary, an episode's result and the status bar say about a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunStatus {
    /// The run ended and did what it was for (false while it runs).
    pub success: bool,
    /// Why not, in one line, as soon as it is known (a safety stop shows while the run goes on);
    /// `None` on success and while a run goes well.
    pub failure: Option<String>,
    /// Largest true pressing force over the whole run (N).
    pub force_peak_n: f64,
    /// Simulated time of the first contact with the patient (s), if any.
    pub time_to_first_contact_s: Option<f64>,
    pub ending: Ending,
}

/// Watches a run step by step (truth, for the report; nothing here feeds back into the run).
#[derive(Clone, Debug)]
pub struct RunMonitor {
    force_peak_n: f64,
    first_contact_s: Option<f64>,
    first_stop: Option<SafetyEvent>,
    ending: Ending,
}

impl Default for RunMonitor {
    fn default() -> Self {
        Self {
            force_peak_n: 0.0,
            first_contact_s: None,
            first_stop: None,
            ending: Ending::Running,
        }
    }
}

/// Whether an event takes the arm out of normal operation (a warning does not).
pub fn stops_the_run(kind: SafetyKind) -> bool {
    kind != SafetyKind::ForceWarning
}

impl RunMonitor {
    /// One step: the true pressing force and whether any part of the face touches the skin.
    pub fn observe(&mut self, time_s: f64, true_force_n: f64, touching: bool) {
        if true_force_n > self.force_peak_n || !true_force_n.is_finite() {
            self.force_peak_n = true_force_n;
        }
        if touching && self.first_contact_s.is_none() {
            self.first_contact_s = Some(time_s);
        }
    }

    /// A safety event: the first one that left normal operation is the run's failure.
    pub fn safety(&mut self, event: &SafetyEvent) {
        if stops_the_run(event.kind) && self.first_stop.is_none() {
            self.first_stop = Some(event.clone());
        }
    }

    /// Sets how the run ended (the first ending set stays).
    pub fn end(&mut self, ending: Ending) {
        if self.ending == Ending::Running {
            self.ending = ending;
        }
    }

    pub fn ending(&self) -> &Ending {
        &self.ending
    }

    pub fn force_peak_n(&self) -> f64 {
        self.force_peak_n
    }

    /// The verdict: a success completed, touched the patient, and never left normal operation.
    pub fn status(&self) -> RunStatus {
        let failure = match (&self.ending, &self.first_stop, self.first_contact_s) {
            (_, Some(e), _) => Some(format!(
                "stopped by safety at {:.2} s: {:?}: {}",
                e.time_s, e.kind, e.message
            )),
            (Ending::Completed, None, None) => Some("never touched the patient".into()),
            (Ending::Completed, None, Some(_)) => None,
            (Ending::GaveUp { reason }, None, _) => Some(reason.clone()),
            (Ending::RoutineFailed { reason }, None, _) => Some(reason.clone()),
            (Ending::SafetyStop, None, _) => Some("stopped by safety".into()),
            (Ending::SimTimeCeiling { limit_s }, None, _) => Some(format!(
                "did not finish within the {limit_s:.0} s simulated-time ceiling"
            )),
            (Ending::WallClockCeiling { limit_s }, None, _) => Some(format!(
                "did not finish within the {limit_s:.0} s wall-clock ceiling"
            )),
            // Not over, and nothing has gone wrong yet.
            (Ending::Running, None, _) => None,
        };
        RunStatus {
            success: failure.is_none() && self.ending != Ending::Running,
            failure,
            force_peak_n: self.force_peak_n,
            time_to_first_contact_s: self.first_contact_s,
            ending: self.ending.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(kind: SafetyKind) -> SafetyEvent {
        SafetyEvent {
            time_s: 3.0,
            kind,
            value: 31.0,
            limit: 30.0,
            message: "pressing force 31.0 N above 30.0 N: retracting".into(),
        }
    }

    #[test]
    fn only_a_completed_run_that_touched_and_stayed_safe_succeeds() {
        let mut m = RunMonitor::default();
        m.observe(1.0, 0.0, false);
        m.observe(2.0, 4.0, true);
        m.observe(3.0, 9.0, true);
        m.safety(&event(SafetyKind::ForceWarning));
        m.end(Ending::Completed);
        let s = m.status();
        assert!(s.success, "{s:?}");
        assert_eq!(s.time_to_first_contact_s, Some(2.0));
        assert!((s.force_peak_n - 9.0).abs() < 1e-12);

        let mut stopped = m.clone();
        stopped.safety(&event(SafetyKind::ForceLimit));
        let s = stopped.status();
        assert!(!s.success);
        assert!(s.failure.unwrap().contains("ForceLimit"));

        let mut untouched = RunMonitor::default();
        untouched.end(Ending::Completed);
        let s = untouched.status();
        assert_eq!(s.failure.as_deref(), Some("never touched the patient"));

        let mut slow = RunMonitor::default();
        slow.observe(1.0, 5.0, true);
        slow.end(Ending::SimTimeCeiling { limit_s: 100.0 });
        slow.end(Ending::Completed);
        assert!(!slow.status().success, "the first ending stays");
    }

    #[test]
    fn a_non_finite_force_is_the_peak() {
        let mut m = RunMonitor::default();
        m.observe(1.0, 5.0, true);
        m.observe(1.1, f64::NAN, true);
        m.observe(1.2, 6.0, true);
        assert!(m.status().force_peak_n.is_nan());
    }
}
