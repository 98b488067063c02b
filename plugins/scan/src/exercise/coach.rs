//! An attempt judged as it goes, for the trainee at work: the exercise's verdicts on what came so far
//! (the same [`Assessor`] that judges the recorded attempt, fed sample by sample), each standing as
//! passing, failing, or not reached yet, and hints on what to do now (the force against the range,
//! contact, where the artery sits, the goal plane in view, the time left, a safety event).

use serde::{Deserialize, Serialize};

use super::assess::{Assessor, PlaneReader};
use super::spec::Exercise;
use super::trace::TraceFrame;
use crate::metrics::{CENTRED_TOLERANCE_M, MIN_COUPLED_FRACTION};
use crate::task::Task;

/// The thresholds an attempt meets at some moment (the bifurcation reached, the planes found): until
/// then they are not failed but not reached yet.
pub const TO_REACH: [&str; 3] = [
    "bifurcation_required",
    "planes_found_min",
    "plane_confidence_min",
];

/// The force is judged on its mean over this last stretch (s).
pub const FORCE_WINDOW_S: f64 = 0.5;

/// A safety event is hinted at for this long after it (s).
pub const SAFETY_HINT_S: f64 = 2.0;

/// Within this share of the time limit's end, the time left is hinted at.
pub const TIME_WARNING_SHARE: f64 = 0.25;

/// How a threshold stands so far.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Standing {
    Passing,
    Failing,
    /// A goal not reached yet (a [`TO_REACH`] threshold).
    NotYet,
}

/// One threshold's verdict so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiveVerdict {
    pub key: String,
    pub standing: Standing,
    pub line: String,
}

/// What the trainee sees while at work.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CoachView {
    pub exercise: String,
    /// The attempt's first sample (s of the episode's clock; none before one came).
    pub start_s: Option<f64>,
    /// From the attempt's first sample (s), against the exercise's time limit.
    pub elapsed_s: f64,
    pub time_limit_s: f64,
    /// The score the attempt would get if it ended now (0-100).
    pub score: f64,
    pub verdicts: Vec<LiveVerdict>,
    /// What to do now, most pressing first.
    pub hints: Vec<String>,
}

/// The newest frame, as the hints read it.
#[derive(Clone, Copy, Debug)]
struct FrameNow {
    coupled: bool,
    /// The artery's offset from the centre line (m, + image right); none out of the image.
    artery_lateral_m: Option<f64>,
    liver_plane: u8,
}

/// An attempt being judged as it goes.
#[derive(Debug)]
pub struct Coach<'a> {
    exercise: &'a Exercise,
    assessor: Assessor<'a>,
    frame: Option<FrameNow>,
}

impl<'a> Coach<'a> {
    /// `reader` reads liver frames (none: no confidence), as for the recorded attempt.
    pub fn new(exercise: &'a Exercise, reader: Option<&'a dyn PlaneReader>) -> Self {
        Self {
            exercise,
            assessor: Assessor::new(exercise, reader),
            frame: None,
        }
    }

    pub fn push_frame(&mut self, f: &TraceFrame) {
        self.assessor.push_frame(f);
        self.frame = Some(FrameNow {
            coupled: f.truth.coupled_fraction >= MIN_COUPLED_FRACTION,
            artery_lateral_m: f.truth.artery_offset(f.width).map(|a| a.lateral_m),
            liver_plane: f.truth.liver_plane,
        });
    }

    pub fn push_force(&mut self, t: f64, force_n: f64) {
        self.assessor.push_force(t, force_n);
    }

    pub fn push_position(&mut self, t: f64, position_m: nalgebra::Vector3<f64>) {
        self.assessor.push_position(t, position_m);
    }

    pub fn push_safety(&mut self, t: f64, what: &str) {
        self.assessor.push_safety(t, what);
    }

    /// The verdicts so far and the hints now.
    pub fn view(&self) -> CoachView {
        let a = self.assessor.assessment();
        let verdicts = a
            .verdicts
            .iter()
            .map(|v| LiveVerdict {
                key: v.key.clone(),
                standing: if v.passed {
                    Standing::Passing
                } else if TO_REACH.contains(&v.key.as_str()) {
                    Standing::NotYet
                } else {
                    Standing::Failing
                },
                line: v.line.clone(),
            })
            .collect();
        CoachView {
            exercise: self.exercise.name.clone(),
            start_s: self.assessor.start_s(),
            elapsed_s: self.assessor.duration_s(),
            time_limit_s: self.exercise.setup.time_limit_s,
            score: a.score,
            verdicts,
            hints: self.hints(),
        }
    }

    /// What to do now: contact first, then the force, the image, the goal, the time, a safety event.
    fn hints(&self) -> Vec<String> {
        let e = self.exercise;
        let mut out = Vec::new();
        let now_s = self
            .assessor
            .start_s()
            .map(|s| s + self.assessor.duration_s());
        if let Some(f) = self.frame {
            if !f.coupled {
                out.push("no contact: press the probe onto the skin".to_string());
            } else if e.task == Task::Carotid {
                match f.artery_lateral_m {
                    Some(x) if x.abs() > CENTRED_TOLERANCE_M => out.push(format!(
                        "the artery is {:.1} mm {} of the centre line: slide the probe towards it",
                        x.abs() * 1e3,
                        if x > 0.0 { "right" } else { "left" }
                    )),
                    Some(_) => {}
                    None => out.push(
                        "the artery is out of the image: go back to where you last saw it".into(),
                    ),
                }
            } else {
                let goal = e.goal.planes();
                let found = self.assessor.planes_seen();
                if goal.contains(&f.liver_plane) {
                    out.push(format!(
                        "plane {} in view: hold the probe still",
                        f.liver_plane
                    ));
                } else if let Some(next) = goal.iter().find(|p| !found.contains(p)) {
                    out.push(format!("look for plane {next}"));
                }
            }
        }
        if let (Some([lo, hi]), Some(now)) = (e.pass.force_range_n, now_s) {
            let recent: Vec<f64> = self
                .assessor
                .force_n()
                .iter()
                .rev()
                .take_while(|(t, _)| *t >= now - FORCE_WINDOW_S)
                .map(|(_, f)| *f)
                .collect();
            if !recent.is_empty() {
                let mean = recent.iter().sum::<f64>() / recent.len() as f64;
                if mean < lo {
                    out.push(format!(
                        "press harder: {mean:.1} N, the exercise asks {lo:.0}-{hi:.0} N"
                    ));
                } else if mean > hi {
                    out.push(format!(
                        "ease off: {mean:.1} N, the exercise asks {lo:.0}-{hi:.0} N"
                    ));
                }
            }
        }
        let limit = e.setup.time_limit_s;
        let elapsed = self.assessor.duration_s();
        if elapsed > limit {
            out.push(format!("over the time limit of {limit:.0} s"));
        } else if elapsed > limit * (1.0 - TIME_WARNING_SHARE) {
            out.push(format!("{:.0} s left", limit - elapsed));
        }
        if let (Some((t, what)), Some(now)) = (self.assessor.safety().last(), now_s)
            && now - t <= SAFETY_HINT_S
        {
            out.push(format!("safety: {what}"));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exercise::assess::assess;
    use crate::exercise::trace::Trace;
    use sono_imaging::tissue::Label;
    use sono_imaging::truth::{FrameTruth, LumenTruth};
    use std::sync::Arc;

    /// A carotid frame 200 px wide at 10 px/mm, the artery `lateral_mm` right of the centre line.
    fn frame(time_s: f64, lateral_mm: Option<f64>, coupled: f64) -> TraceFrame {
        TraceFrame {
            time_s,
            width: 200,
            height: 100,
            pixels: Arc::new(Vec::new()),
            truth: FrameTruth {
                px_per_mm: [10.0, 10.0],
                lumens: lateral_mm
                    .map(|x| LumenTruth {
                        label: Label::CommonCarotid,
                        centre_px: [100.0 + 10.0 * x, 50.0],
                        radius_px: [30.0, 30.0],
                    })
                    .into_iter()
                    .collect(),
                artery_present: lateral_mm.is_some(),
                bifurcation_visible: false,
                coupled_fraction: coupled,
                label_share: Vec::new(),
                visible: Vec::new(),
                liver_plane: 0,
                intercostal: false,
            },
        }
    }

    fn carotid() -> Exercise {
        Exercise::find("carotid-1-normal").unwrap()
    }

    /// Four seconds: centred and pressing 5 N, then the artery 4 mm right and 14 N, then contact lost.
    fn trace() -> Trace {
        let mut t = Trace {
            start_s: 1.0,
            end_s: 5.0,
            ..Trace::default()
        };
        for k in 0..=120 {
            let s = 1.0 + k as f64 / 30.0;
            let (x, c) = match s {
                s if s < 3.0 => (Some(0.2), 1.0),
                s if s < 4.5 => (Some(4.0), 1.0),
                _ => (Some(4.0), 0.0),
            };
            t.frames.push(frame(s, x, c));
        }
        for k in 0..=400 {
            let s = 1.0 + k as f64 / 100.0;
            t.force_n.push((s, if s < 3.0 { 5.0 } else { 14.0 }));
            t.world_from_probe
                .push((s, nalgebra::Isometry3::translation(0.0, 0.002 * s, 0.0)));
        }
        t
    }

    /// The trace's samples up to `until_s`, fed kind by kind in time order, interleaved.
    fn coach_until<'a>(e: &'a Exercise, t: &Trace, until_s: f64) -> Coach<'a> {
        let mut c = Coach::new(e, None);
        let mut frames = t.frames.iter().filter(|f| f.time_s <= until_s).peekable();
        for (s, f) in t.force_n.iter().filter(|(s, _)| *s <= until_s) {
            while let Some(fr) = frames.next_if(|fr| fr.time_s <= *s) {
                c.push_frame(fr);
            }
            c.push_force(*s, *f);
        }
        for fr in frames {
            c.push_frame(fr);
        }
        for (s, p) in t.world_from_probe.iter().filter(|(s, _)| *s <= until_s) {
            c.push_position(*s, p.translation.vector);
        }
        c
    }

    #[test]
    fn the_live_verdicts_are_the_recorded_attempts_up_to_now() {
        let e = carotid();
        let full = trace();
        for until_s in [2.0, 3.5, 5.0] {
            let mut cut = full.clone();
            cut.frames.retain(|f| f.time_s <= until_s);
            cut.force_n.retain(|(s, _)| *s <= until_s);
            cut.world_from_probe.retain(|(s, _)| *s <= until_s);
            cut.end_s = until_s;
            let (judged, _) = assess(&e, &cut, None);
            let live = coach_until(&e, &full, until_s).view();
            assert!((live.score - judged.score).abs() < 1e-9, "at {until_s} s");
            let lines: Vec<_> = judged.verdicts.iter().map(|v| v.line.clone()).collect();
            let live_lines: Vec<_> = live.verdicts.iter().map(|v| v.line.clone()).collect();
            assert_eq!(live_lines, lines, "at {until_s} s");
            assert!((live.elapsed_s - (until_s - 1.0)).abs() < 1e-9);
        }
        // Early on, the bifurcation is not reached yet rather than failed; the force is in range.
        let early = coach_until(&e, &full, 2.0).view();
        let standing = |v: &CoachView, key: &str| {
            v.verdicts
                .iter()
                .find(|x| x.key == key)
                .map(|x| x.standing)
                .unwrap()
        };
        assert_eq!(standing(&early, "bifurcation_required"), Standing::NotYet);
        assert_eq!(standing(&early, "force_in_range_min"), Standing::Passing);
        assert!(early.hints.is_empty(), "{:?}", early.hints);
        // At the end the force has been out of range for two seconds: failing.
        let late = coach_until(&e, &full, 5.0).view();
        assert_eq!(standing(&late, "force_in_range_min"), Standing::Failing);
    }

    #[test]
    fn hints_say_what_to_do_now() {
        let e = carotid();
        let full = trace();
        let mid = coach_until(&e, &full, 4.0).view();
        assert_eq!(
            mid.hints,
            vec![
                "the artery is 4.0 mm right of the centre line: slide the probe towards it"
                    .to_string(),
                "ease off: 14.0 N, the exercise asks 2-10 N".to_string(),
            ]
        );
        let end = coach_until(&e, &full, 5.0).view();
        assert_eq!(
            end.hints[0], "no contact: press the probe onto the skin",
            "{:?}",
            end.hints
        );
        // Near the time limit, the time left.
        let mut c = coach_until(&e, &full, 5.0);
        let limit = e.setup.time_limit_s;
        c.push_force(1.0 + limit - 2.0, 5.0);
        c.push_safety(1.0 + limit - 1.5, "ForceWarning: 16 N");
        let hints = c.view().hints;
        assert!(hints.contains(&"2 s left".to_string()), "{hints:?}");
        assert!(
            hints.contains(&"safety: ForceWarning: 16 N".to_string()),
            "{hints:?}"
        );
    }
}
