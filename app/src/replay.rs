//! Replay: a recorded MCAP episode opened into time-indexed streams, and the [`View`] at any instant,
//! so the trainee scrubs through it with the live panels.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use nalgebra::Isometry3;
use sono_imaging::bmode::FrameTruth;
use sono_imaging::raster::robot_solids_at;
use sono_record::messages::{Pixels, Sample};
use sono_record::prelude::Episode;
use sono_scan::metrics::TaskScore;
use sono_scan::reconstruct::Track;
use sono_scan::replay::episode_scenario;
use sono_scan::task::Task;
use sono_sim::ft_sensor::Wrench;
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::robot::config::RobotConfig;
use sono_sim::robot::model::JointVector;
use sono_sim::world::SimWorld;

use crate::link::HISTORY_S;
use crate::reconstruction::{Published, ReconstructionWorker};
use crate::view::{RgbImage, SessionView, Source, UltrasoundImage, View, WrenchSample};

/// An episode ready to scrub.
pub struct Replay {
    pub path: String,
    pub meta: sono_record::prelude::EpisodeMeta,
    pub result: Option<String>,
    /// The recorded result's reason, when it was no success.
    failure: Option<String>,
    pub start_s: f64,
    pub end_s: f64,
    ultrasound: Vec<(f64, Arc<UltrasoundImage>)>,
    wrist: Vec<(f64, Arc<RgbImage>)>,
    joints: Vec<(f64, JointVector)>,
    poses: Vec<(f64, Isometry3<f64>)>,
    wrench: Vec<WrenchSample>,
    modes: Vec<(f64, sono_control::target::DriveMode, f64)>,
    log: Vec<(f64, String)>,
    /// Times of the recorded safety events.
    safety: Vec<f64>,
    /// The arm and the patient as recorded (geometry only).
    world: SimWorld,
    body: Arc<PatientBody>,
    /// The task's structure grown from the frames up to the playhead (none for an unknown task).
    reconstruction: Option<ReplayReconstruction>,
}

/// The frames sent to the reconstruction worker, in order, and the poses they were recorded at.
#[derive(Debug)]
struct ReplayReconstruction {
    worker: ReconstructionWorker,
    /// The arm's kinematic poses (as the `reconstruct` command takes them), where recorded.
    track: Option<Track>,
    /// Frames gone through so far: the first `sent` of [`Replay::ultrasound`]; and how many of them
    /// had a pose and went to the worker.
    sent: usize,
    given: usize,
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Replay")
            .field("path", &self.path)
            .field("frames", &self.ultrasound.len())
            .finish_non_exhaustive()
    }
}

/// The entry at or before `t` in a time-sorted stream.
fn at<T>(stream: &[(f64, T)], t: f64) -> Option<&T> {
    let i = stream.partition_point(|(ti, _)| *ti <= t);
    stream.get(i.checked_sub(1)?).map(|(_, v)| v)
}

fn s_of(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl Replay {
    pub fn open(path: &Path) -> Result<Self> {
        let episode = Episode::open(path)?;
        let (scenario, subject) = episode_scenario(&episode)?;
        let robot = RobotConfig::load(&sono_sim::assets::robot())?;
        let probe = ProbeSpec::load(&sono_sim::assets::probe(&scenario.probe))?;
        let world = SimWorld::new(&robot, probe, subject, scenario.sim.clone(), scenario.seed)
            .with_context(|| format!("{}: rebuilding its scene", path.display()))?;
        let mut r = Replay {
            path: path.display().to_string(),
            meta: episode.meta.clone(),
            result: episode.result.as_ref().map(|r| {
                format!(
                    "{} ({})",
                    if r.success { "success" } else { "failure" },
                    r.notes
                )
            }),
            failure: episode
                .result
                .as_ref()
                .filter(|r| !r.success)
                .map(|r| r.notes.clone()),
            start_s: f64::INFINITY,
            end_s: f64::NEG_INFINITY,
            ultrasound: Vec::new(),
            wrist: Vec::new(),
            joints: Vec::new(),
            poses: Vec::new(),
            wrench: Vec::new(),
            modes: Vec::new(),
            log: Vec::new(),
            safety: Vec::new(),
            body: Arc::clone(&world.body),
            reconstruction: episode.meta.task.parse::<Task>().ok().map(|task| {
                let mut worker = ReconstructionWorker::new();
                worker.start(task, &world.subject, &scenario.probe);
                ReplayReconstruction {
                    worker,
                    track: Track::of(&episode).ok(),
                    sent: 0,
                    given: 0,
                }
            }),
            world,
        };
        let mut truths: Vec<(f64, FrameTruth)> = Vec::new();
        for (t_ns, sample) in episode.in_time_order() {
            let t = s_of(*t_ns);
            r.start_s = r.start_s.min(t);
            r.end_s = r.end_s.max(t);
            match sample {
                Sample::Ultrasound(img) => {
                    if let Pixels::Mono8(p) = &img.pixels {
                        r.ultrasound.push((
                            t,
                            Arc::new(UltrasoundImage {
                                width: img.width as usize,
                                height: img.height as usize,
                                pixels: p.clone(),
                                truth: None,
                                detection: None,
                                time_s: t,
                            }),
                        ));
                    }
                }
                Sample::UltrasoundTruth(v) => {
                    if let Ok(truth) = serde_json::from_value::<FrameTruth>(v.clone()) {
                        truths.push((t, truth));
                    }
                }
                Sample::WristColour(img) => {
                    if let Pixels::Rgb8(p) = &img.pixels {
                        r.wrist.push((
                            t,
                            Arc::new(RgbImage {
                                width: img.width as usize,
                                height: img.height as usize,
                                rgb: p.clone(),
                            }),
                        ));
                    }
                }
                Sample::Joints(j) if j.position_rad.len() == 7 => {
                    r.joints
                        .push((t, JointVector::from_column_slice(&j.position_rad)));
                }
                Sample::ProbePose(p) => r.poses.push((t, *p)),
                // The recording keeps the wrench, not the controller's target or breathing at each.
                Sample::Wrench(w) => r.wrench.push(WrenchSample {
                    time_s: t,
                    wrench: *w,
                    force_target_n: None,
                    inspiration: None,
                }),
                Sample::Mode(m) => r.modes.push((t, m.mode, m.force_target_n)),
                Sample::Safety(l) | Sample::Mark(l) => r
                    .log
                    .push((t, format!("{:.2} s {}: {}", t, l.name, l.message))),
                _ => {}
            }
        }
        // Each frame with its truth (recorded at the same instant).
        for (t, img) in &mut r.ultrasound {
            if let Some((_, truth)) = truths.iter().find(|(tt, _)| (tt - *t).abs() < 1e-6) {
                Arc::make_mut(img).truth = Some(truth.clone());
            }
        }
        if r.ultrasound.is_empty() && r.joints.is_empty() {
            bail!("{}: no images or joint states to replay", path.display());
        }
        Ok(r)
    }

    pub fn duration_s(&self) -> f64 {
        (self.end_s - self.start_s).max(0.0)
    }

    pub fn frames(&self) -> usize {
        self.ultrasound.len()
    }

    /// The score over the frames up to `t`.
    pub fn score_until(&self, task: Task, t: f64) -> TaskScore {
        let mut s = TaskScore::new(task);
        for (ti, img) in self.ultrasound.iter().take_while(|(ti, _)| *ti <= t) {
            if let Some(truth) = &img.truth {
                s.push(truth, img.width, *ti);
            }
        }
        s
    }

    /// The reconstruction from the frames up to `t`: the frames since the last call are sent to the
    /// worker; a `t` before the last starts it again. What the worker has published so far (it
    /// catches up within [`crate::reconstruction::PUBLISH_PERIOD_S`] of its work).
    pub fn reconstruction_at(&mut self, t: f64) -> Option<Arc<Published>> {
        let rec = self.reconstruction.as_mut()?;
        let n = self.ultrasound.partition_point(|(ti, _)| *ti <= t);
        if n < rec.sent {
            rec.worker.clear();
            rec.sent = 0;
            rec.given = 0;
        }
        for (ti, image) in &self.ultrasound[rec.sent..n] {
            let pose = rec
                .track
                .as_ref()
                .and_then(|track| track.at(*ti))
                .or_else(|| at(&self.poses, *ti).copied());
            if let Some(pose) = pose {
                rec.worker.recorded_frame(image.clone(), pose);
                rec.given += 1;
            }
        }
        rec.sent = n;
        rec.worker.latest()
    }

    /// Frames given to the reconstruction since it last started (those with a recorded pose).
    pub fn reconstruction_frames_given(&self) -> usize {
        self.reconstruction.as_ref().map_or(0, |r| r.given)
    }

    /// What the panels show at `t` (s, episode time).
    pub fn view_at(&self, t: f64) -> View {
        let t = t.clamp(self.start_s, self.end_s.max(self.start_s));
        let q = at(&self.joints, t)
            .copied()
            .unwrap_or_else(|| self.world.state().q_rad);
        let pose = at(&self.poses, t)
            .copied()
            .unwrap_or(self.world.state().world_from_probe);
        let us_i = self.ultrasound.partition_point(|(ti, _)| *ti <= t);
        let wrist_i = self.wrist.partition_point(|(ti, _)| *ti <= t);
        let wrench_i = self.wrench.partition_point(|w| w.time_s <= t);
        let history: Vec<WrenchSample> = self.wrench[..wrench_i]
            .iter()
            .rev()
            .take_while(|w| t - w.time_s <= HISTORY_S)
            .step_by(10)
            .copied()
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let wrench: Option<Wrench> = wrench_i.checked_sub(1).map(|i| self.wrench[i].wrench);
        let (mode, force_target_n) = self
            .modes
            .iter()
            .rev()
            .find(|(ti, _, _)| *ti <= t)
            .map_or((Default::default(), 0.0), |(_, m, f)| (*m, *f));
        let log: Vec<String> = self
            .log
            .iter()
            .take_while(|(ti, _)| *ti <= t)
            .map(|(_, l)| l.clone())
            .collect();
        let m = &self.meta;
        View {
            source: Source::Replay {
                path: self.path.clone(),
            },
            time_s: t,
            step: 0,
            phase: "replay".into(),
            task: m.task.clone(),
            subject: m.subject.clone(),
            split: m.split.clone(),
            bmi: Some(self.world.subject.bmi),
            decider: format!("{} ({})", m.operator, m.device),
            probe: m.probe.clone(),
            controller: m.controller.clone(),
            drive_mode: mode,
            gains: Vec::new(),
            force_target_n,
            world_from_probe: pose,
            solids: robot_solids_at(&self.world, &q, &pose),
            body: Some(self.body.clone()),
            wrench,
            history: Arc::new(history),
            in_contact: wrench.is_some_and(|w| -w.force_n.z > 0.3),
            started: true,
            safety: "recorded".into(),
            safety_events: self.safety.partition_point(|ts| *ts <= t),
            run_failure: self.failure.clone(),
            ultrasound: us_i.checked_sub(1).map(|i| self.ultrasound[i].1.clone()),
            ultrasound_index: us_i as u64,
            wrist: wrist_i.checked_sub(1).map(|i| self.wrist[i].1.clone()),
            wrist_index: wrist_i as u64,
            session: SessionView {
                recording: None,
                saved: 0,
                discarded: 0,
                log,
                last_saved: None,
            },
            devices: Vec::new(),
            real_time_factor: 0.0,
            running: false,
            published: 0,
            error: None,
            // The recording's first sample: the hand-over, or where the operator began recording.
            started_at_s: Some(self.start_s),
            // A recording holds the decisions taken, not the policy's reasoning.
            ..View::default()
        }
    }
}

/// Playback of a [`Replay`]: time, play/pause, speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Playback {
    pub time_s: f64,
    pub playing: bool,
    pub speed: f64,
}

impl Playback {
    pub fn new(start_s: f64) -> Self {
        Self {
            time_s: start_s,
            playing: true,
            speed: 1.0,
        }
    }

    /// Advances by `dt_wall_s` while playing, stopping at the end.
    pub fn advance(&mut self, dt_wall_s: f64, start_s: f64, end_s: f64) {
        if self.playing {
            self.time_s += dt_wall_s * self.speed;
        }
        if self.time_s >= end_s {
            self.time_s = end_s;
            self.playing = false;
        }
        self.time_s = self.time_s.max(start_s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_lookup_takes_the_sample_at_or_before() {
        let s = [(0.0, 'a'), (1.0, 'b'), (2.0, 'c')];
        assert_eq!(at(&s, -0.5), None);
        assert_eq!(at(&s, 0.0), Some(&'a'));
        assert_eq!(at(&s, 1.5), Some(&'b'));
        assert_eq!(at(&s, 9.0), Some(&'c'));
    }

    #[test]
    fn playback_stops_at_the_end() {
        let mut p = Playback::new(1.0);
        p.advance(0.5, 1.0, 2.0);
        assert!((p.time_s - 1.5).abs() < 1e-12 && p.playing);
        p.advance(1.0, 1.0, 2.0);
        assert!((p.time_s - 2.0).abs() < 1e-12 && !p.playing);
        p.time_s = 0.0;
        p.advance(0.1, 1.0, 2.0);
        assert!((p.time_s - 1.0).abs() < 1e-12);
    }
}
