//! Shared helpers of the end-to-end tests: the shipped default scenario with adjustments.

use sonodojo_headless::scenario::Scenario;

/// The shipped default scenario with a shorter hold.
pub fn default_scenario(hold_s: f64) -> Scenario {
    let mut s = Scenario::find("default").expect("the shipped default scenario loads");
    s.routine.hold_s = hold_s;
    s
}
