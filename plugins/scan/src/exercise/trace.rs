//! An attempt as its recorded episode holds it: the frames with their truth, the pressing force, the
//! probe's path and the safety events, on the episode's clock. The same reading serves a headless
//! attempt and one recorded in the app.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Vector3};
use sono_imaging::truth::FrameTruth;
use sono_record::messages::{Pixels, Sample, s_from_ns};
use sono_record::reader::Episode;
use sono_record::schema;

/// One ultrasound frame of the attempt.
#[derive(Clone, Debug)]
pub struct TraceFrame {
    pub time_s: f64,
    pub width: usize,
    pub height: usize,
    pub pixels: Arc<Vec<u8>>,
    pub truth: FrameTruth,
}

/// What the assessment and the debrief read of an attempt.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// The episode's task and subject (its metadata), and how it ended (its result's notes).
    pub task: String,
    pub subject: String,
    pub ended: Option<String>,
    /// From the hand-over (the episode's first sample) to its end (s).
    pub start_s: f64,
    pub end_s: f64,
    pub frames: Vec<TraceFrame>,
    /// The pressing force along the probe (N), at the recorded rate.
    pub force_n: Vec<(f64, f64)>,
    /// The probe's pose (`world_from_probe`, m), at 100 Hz.
    pub world_from_probe: Vec<(f64, Isometry3<f64>)>,
    /// Safety events: time, what.
    pub safety: Vec<(f64, String)>,
}

/// The topics the trace reads.
const TOPICS: [&str; 5] = [
    schema::ULTRASOUND.topic,
    schema::ULTRASOUND_TRUTH.topic,
    schema::WRENCH.topic,
    schema::PROBE_POSE.topic,
    schema::SAFETY.topic,
];

impl Trace {
    /// The trace of the episode at `path`.
    pub fn read(path: &Path) -> Result<Self> {
        let episode = Episode::open_topics(path, &TOPICS)?;
        let mut t = Trace {
            task: episode.meta.task.clone(),
            subject: episode.meta.subject.clone(),
            ended: episode.result.as_ref().map(|r| r.notes.clone()),
            start_s: f64::INFINITY,
            end_s: f64::NEG_INFINITY,
            ..Trace::default()
        };
        let mut images = Vec::new();
        let mut truths = Vec::new();
        for (ns, s) in episode.in_time_order() {
            let time_s = s_from_ns(*ns);
            t.start_s = t.start_s.min(time_s);
            t.end_s = t.end_s.max(time_s);
            match s {
                Sample::Ultrasound(im) => {
                    if let Pixels::Mono8(p) = &im.pixels {
                        images.push((time_s, im.width as usize, im.height as usize, p.clone()));
                    }
                }
                Sample::UltrasoundTruth(v) => {
                    let truth: FrameTruth =
                        serde_json::from_value(v.clone()).with_context(|| {
                            format!("{}: a frame's truth at {time_s:.3} s", path.display())
                        })?;
                    truths.push((time_s, truth));
                }
                Sample::Wrench(w) => t
                    .force_n
                    .push((time_s, sono_control::wrench::pressing_force_n(w))),
                Sample::ProbePose(p) => t.world_from_probe.push((time_s, *p)),
                Sample::Safety(l) => t
                    .safety
                    .push((time_s, format!("{}: {}", l.name, l.message))),
                _ => {}
            }
        }
        // Each frame with the truth recorded at its instant.
        let mut k = 0;
        for (time_s, width, height, pixels) in images {
            while k < truths.len() && truths[k].0 < time_s - 1e-9 {
                k += 1;
            }
            if let Some((_, truth)) = truths.get(k).filter(|(tt, _)| (tt - time_s).abs() < 1e-9) {
                t.frames.push(TraceFrame {
                    time_s,
                    width,
                    height,
                    pixels: Arc::new(pixels),
                    truth: truth.clone(),
                });
            }
        }
        if !t.start_s.is_finite() {
            anyhow::bail!("{}: the episode holds no samples", path.display());
        }
        Ok(t)
    }

    pub fn duration_s(&self) -> f64 {
        (self.end_s - self.start_s).max(0.0)
    }

    /// Where the probe was at `t` (the pose sample nearest in time).
    pub fn position_at(&self, t: f64) -> Option<Vector3<f64>> {
        let poses = &self.world_from_probe;
        let i = poses.partition_point(|(ti, _)| *ti < t);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| poses.get(k))
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
            .map(|(_, p)| p.translation.vector)
    }
}
