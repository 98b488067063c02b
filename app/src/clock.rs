//! Pacing the simulation against the wall clock, and the rates the status bar shows. Pure: every
//! function takes the wall time it should use, so the tests need no clock.

use std::collections::VecDeque;

/// Keeps simulated time at `speed` x wall time. The simulation advances in steps it cannot split
/// (10 ms of simulated time per update); when it falls more than `max_lag_s` behind (the CPU cannot keep
/// up), the pacer gives up the lost time instead of racing to catch up, and the real-time factor says so.
#[derive(Clone, Debug)]
pub struct Pacer {
    pub speed: f64,
    pub max_lag_s: f64,
    /// (wall s, sim s) at which pacing last (re)started.
    anchor: Option<(f64, f64)>,
}

/// What the simulation thread should do now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Advance one update.
    Step,
    /// Ahead of the wall clock: wait this long (s).
    Wait(f64),
}

impl Pacer {
    pub fn new(speed: f64) -> Self {
        Self {
            speed,
            max_lag_s: 0.25,
            anchor: None,
        }
    }

    /// Forget the anchor (after a pause, a reset or a speed change).
    pub fn restart(&mut self) {
        self.anchor = None;
    }

    pub fn set_speed(&mut self, speed: f64) {
        self.speed = speed.clamp(0.05, 100.0);
        self.restart();
    }

    pub fn pace(&mut self, wall_s: f64, sim_s: f64) -> Pace {
        let (w0, s0) = *self.anchor.get_or_insert((wall_s, sim_s));
        let target_s = s0 + (wall_s - w0) * self.speed;
        if sim_s >= target_s {
            return Pace::Wait((sim_s - target_s) / self.speed);
        }
        if target_s - sim_s > self.max_lag_s * self.speed {
            // Behind by more than the lag allowed: drop the backlog.
            self.anchor = Some((wall_s, sim_s));
        }
        Pace::Step
    }
}

/// Events per second (frames, simulated seconds) over a sliding wall-clock window.
#[derive(Clone, Debug)]
pub struct RateMeter {
    window_s: f64,
    /// (wall s, cumulative amount)
    samples: VecDeque<(f64, f64)>,
}

impl RateMeter {
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s,
            samples: VecDeque::new(),
        }
    }

    /// Record the cumulative amount (frames drawn, simulated seconds) at `wall_s`.
    pub fn push(&mut self, wall_s: f64, total: f64) {
        self.samples.push_back((wall_s, total));
        while let Some(&(w, _)) = self.samples.front() {
            if wall_s - w > self.window_s && self.samples.len() > 2 {
                self.samples.pop_front();
            } else {
                break;
            }
        }
    }

    /// Amount per wall second over the window, once it spans some time.
    pub fn rate(&self) -> Option<f64> {
        let (&(w0, a0), &(w1, a1)) = (self.samples.front()?, self.samples.back()?);
        (w1 - w0 > 1e-3).then(|| (a1 - a0) / (w1 - w0))
    }

    pub fn clear(&mut self) {
        self.samples.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Simulates a sim thread with a given cost per 10 ms update; returns the sim time after `wall_s`.
    fn run(speed: f64, cost_s: f64, wall_s: f64) -> f64 {
        let mut pacer = Pacer::new(speed);
        let (mut wall, mut sim) = (0.0, 0.0);
        while wall < wall_s {
            match pacer.pace(wall, sim) {
                Pace::Step => {
                    sim += 0.01;
                    wall += cost_s;
                }
                Pace::Wait(w) => wall += w.max(1e-4),
            }
        }
        sim
    }

    #[test]
    fn keeps_real_time_when_the_cpu_can() {
        let sim = run(1.0, 0.002, 10.0);
        assert!((sim - 10.0).abs() < 0.02, "{sim}");
        let fast = run(4.0, 0.002, 2.0);
        assert!((fast - 8.0).abs() < 0.05, "{fast}");
    }

    #[test]
    fn falls_behind_without_racing_when_it_cannot() {
        // Each 10 ms update costs 20 ms: half real time, no backlog burst.
        let sim = run(1.0, 0.02, 10.0);
        assert!((sim - 5.0).abs() < 0.1, "{sim}");
    }

    #[test]
    fn a_restart_forgets_a_pause() {
        let mut pacer = Pacer::new(1.0);
        assert_eq!(pacer.pace(0.0, 0.0), Pace::Wait(0.0));
        assert_eq!(pacer.pace(0.02, 0.0), Pace::Step);
        // Paused 5 s: without a restart the pacer would step; after one it waits for the clock.
        pacer.restart();
        assert_eq!(pacer.pace(5.0, 0.01), Pace::Wait(0.0));
        assert!(matches!(pacer.pace(5.02, 0.01), Pace::Step));
    }

    #[test]
    fn rate_over_the_window() {
        let mut m = RateMeter::new(1.0);
        assert_eq!(m.rate(), None);
        for k in 0..=30 {
            m.push(k as f64 * 0.1, k as f64 * 2.0);
        }
        let r = m.rate().unwrap();
        assert!((r - 20.0).abs() < 1e-9, "{r}");
    }
}
