//! Shared helpers of the end-to-end tests: the shipped scenarios with adjustments, and stepping a scan
//! to a phase.

use sono_control::routine::Phase;
use sono_scan::scan::ScanApp;
use sono_scan::scenario::Scenario;

/// The shipped default scenario with a shorter hold.
pub fn default_scenario(hold_s: f64) -> Scenario {
    scenario("default", hold_s)
}

/// A shipped scenario by name with its hold set.
pub fn scenario(name: &str, hold_s: f64) -> Scenario {
    let mut s = Scenario::find(name).expect("the shipped scenario loads");
    s.routine.hold_s = hold_s;
    s
}

/// Steps until the routine reaches `phase` (panics after `limit_s` simulated seconds).
pub fn run_until(scan: &mut ScanApp, phase: Phase, limit_s: f64) {
    while scan.routine().phase() != phase {
        scan.update().expect("scan runs");
        assert!(
            scan.sim().state().time_s < limit_s,
            "did not reach {phase:?} within {limit_s} s (in {:?})",
            scan.routine().phase()
        );
    }
}

/// Probe speed (m/s) from the simulation's ground truth.
pub fn probe_speed(scan: &ScanApp) -> f64 {
    scan.sim().state().probe_twist_world.linvel_m_per_s.norm()
}
