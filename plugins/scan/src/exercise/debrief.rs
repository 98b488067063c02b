//! The debrief of an attempt, beside its recorded episode: `debrief.png` (force, the artery's offset or
//! the goal plane's confidence, and the image's quality over time, with the moments that cost points
//! shaded, and the ghost's where there is one), the best and worst frames (`best.png`, `worst.png`), and
//! `debrief.html` with the score, a one-line verdict per threshold, the moments, the hints and the
//! comparison with the ghost (SSIM at matched positions, the path's distance from the expert's).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::assess::{Assessment, Timelines};
use super::ghost::GhostTrack;
use super::spec::Exercise;
use super::trace::{Trace, TraceFrame};
use crate::plot::{Panel, Series, write_png};
use crate::task::Task;

/// A value read off a frame's line (none where there is none).
type FrameValue = dyn Fn(&super::assess::FrameLine) -> Option<f64>;

/// The ghost compared every this often (s of the trainee's attempt).
pub const GHOST_PERIOD_S: f64 = 0.5;

/// The trainee's attempt against the expert's on the same subject.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GhostComparison {
    /// Who the expert was (`scripted`, `policy:NAME`; histories written before it was kept: empty).
    #[serde(default)]
    pub expert: String,
    /// Trainee frames matched with the expert frame taken nearest to where the trainee's probe was.
    pub matched_frames: usize,
    /// Mean SSIM of the matched frames.
    pub ssim_mean: f64,
    /// Mean distance from the trainee's probe to the nearest place the expert's was (mm).
    pub path_distance_mean_mm: f64,
    /// Over the trainee's time: the SSIM, and the distance (mm).
    pub ssim_over_time: Vec<(f64, f64)>,
    pub distance_over_time: Vec<(f64, f64)>,
}

/// Compares `trainee` with the `expert`'s ghost: every [`GHOST_PERIOD_S`], the trainee's frame with
/// the expert's frame taken nearest to the same probe position.
pub fn compare(trainee: &Trace, expert: &GhostTrack) -> GhostComparison {
    let mut c = GhostComparison {
        expert: expert.expert.clone(),
        ..GhostComparison::default()
    };
    let mut next_s = f64::NEG_INFINITY;
    for f in &trainee.frames {
        if f.time_s < next_s {
            continue;
        }
        next_s = f.time_s + GHOST_PERIOD_S;
        let Some(p) = trainee.position_at(f.time_s) else {
            continue;
        };
        let Some((g, distance_m)) = expert.nearest_frame(&p) else {
            continue;
        };
        let t = f.time_s - trainee.start_s;
        c.distance_over_time.push((t, distance_m * 1e3));
        if (g.width, g.height) == (f.width, f.height)
            && let Some(s) = sono_imaging::ssim::ssim(&f.pixels, &g.pixels, f.width, f.height)
        {
            c.ssim_over_time.push((t, s));
        }
    }
    c.matched_frames = c.ssim_over_time.len();
    let mean = |v: &[(f64, f64)]| v.iter().map(|x| x.1).sum::<f64>() / v.len().max(1) as f64;
    c.ssim_mean = mean(&c.ssim_over_time);
    c.path_distance_mean_mm = mean(&c.distance_over_time);
    c
}

/// The ghost's side of a debrief: its trace and timelines, and the comparison.
#[derive(Debug)]
pub struct Ghost<'a> {
    /// Who the expert was (`scripted`, `policy:NAME`).
    pub expert: &'a str,
    pub trace: &'a Trace,
    pub timelines: &'a Timelines,
    pub comparison: &'a GhostComparison,
}

/// What a debrief wrote.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DebriefFiles {
    pub html: PathBuf,
    pub plots: PathBuf,
    pub best_frame: Option<PathBuf>,
    pub worst_frame: Option<PathBuf>,
}

/// The best and worst frames of an attempt by its task: the carotid's most and least centred (a lost
/// frame is the worst), the liver's most confident in the goal plane and the least coupled.
fn best_and_worst(task: Task, timelines: &Timelines) -> (Option<usize>, Option<usize>) {
    let lines = &timelines.frames;
    let by = |key: &dyn Fn(usize) -> Option<f64>, best_low: bool| -> Option<usize> {
        (0..lines.len())
            .filter_map(|i| key(i).map(|k| (i, k)))
            .min_by(|a, b| {
                if best_low {
                    a.1.total_cmp(&b.1)
                } else {
                    b.1.total_cmp(&a.1)
                }
            })
            .map(|(i, _)| i)
    };
    match task {
        Task::Carotid => {
            let best = by(&|i| lines[i].offset_mm.map(f64::abs), true);
            let lost = (0..lines.len()).find(|&i| lines[i].offset_mm.is_none());
            let worst = lost.or_else(|| by(&|i| lines[i].offset_mm.map(f64::abs), false));
            (best, worst)
        }
        Task::Liver => (
            by(&|i| lines[i].plane_confidence, false),
            by(&|i| Some(lines[i].coupled), true),
        ),
    }
}

fn write_frame(path: &Path, f: &TraceFrame) -> Result<()> {
    image::GrayImage::from_raw(f.width as u32, f.height as u32, f.pixels.to_vec())
        .context("a frame's pixels do not fill its size")?
        .save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Writes the debrief of an attempt into `dir` (the episode's folder).
pub fn write(
    dir: &Path,
    exercise: &Exercise,
    who: &str,
    trace: &Trace,
    assessment: &Assessment,
    timelines: &Timelines,
    ghost: Option<&Ghost<'_>>,
) -> Result<DebriefFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let t0 = trace.start_s;
    let spans: Vec<(f64, f64)> = assessment
        .moments
        .iter()
        .map(|m| (m.from_s - t0, m.to_s - t0))
        .collect();
    let panel = |title: &str, y: &str, series: Vec<Series>| Panel {
        title: title.into(),
        x_label: "time from the hand-over (s)".into(),
        y_label: y.into(),
        spans: spans.clone(),
        series,
        ..Panel::default()
    };
    let ghost_label = ghost.map_or(String::new(), |g| format!("expert (ghost: {})", g.expert));
    let with_ghost = |mine: Vec<(f64, f64)>, theirs: Option<Vec<(f64, f64)>>| {
        let mut v = vec![Series {
            label: who.to_string(),
            points: mine,
        }];
        if let Some(points) = theirs {
            v.push(Series {
                label: ghost_label.clone(),
                points,
            });
        }
        v
    };
    let force = |t: &Trace| -> Vec<(f64, f64)> {
        t.force_n.iter().map(|(s, f)| (s - t.start_s, *f)).collect()
    };
    let mut panels = vec![panel(
        "pressing force",
        "N",
        with_ghost(force(trace), ghost.map(|g| force(g.trace))),
    )];
    let line = |tl: &Timelines, start_s: f64, f: &FrameValue| {
        tl.frames
            .iter()
            .filter_map(|l| f(l).map(|v| (l.time_s - start_s, v)))
            .collect::<Vec<_>>()
    };
    let (title, unit, of): (&str, &str, &FrameValue) = match exercise.task {
        Task::Carotid => ("artery offset (lost: not drawn)", "mm", &|l| l.offset_mm),
        Task::Liver => ("goal plane: classifier confidence", "probability", &|l| {
            l.plane_confidence
        }),
    };
    panels.push(panel(
        title,
        unit,
        with_ghost(
            line(timelines, t0, of),
            ghost.map(|g| line(g.timelines, g.trace.start_s, of)),
        ),
    ));
    let mut quality = with_ghost(
        line(timelines, t0, &|l| Some(l.coupled)),
        ghost.map(|g| line(g.timelines, g.trace.start_s, &|l| Some(l.coupled))),
    );
    if let Some(g) = ghost {
        quality.push(Series {
            label: "SSIM to the ghost's image there".into(),
            points: g.comparison.ssim_over_time.clone(),
        });
    }
    panels.push(panel("image quality: probe face coupled", "share", quality));
    let plots = dir.join("debrief.png");
    write_png(&plots, &panels)?;

    let (best, worst) = best_and_worst(exercise.task, timelines);
    let mut files = DebriefFiles {
        html: dir.join("debrief.html"),
        plots,
        best_frame: None,
        worst_frame: None,
    };
    for (i, name, slot) in [
        (best, "best.png", &mut files.best_frame),
        (worst, "worst.png", &mut files.worst_frame),
    ] {
        if let Some(f) = i.and_then(|i| trace.frames.get(i)) {
            let path = dir.join(name);
            write_frame(&path, f)?;
            *slot = Some(path);
        }
    }

    let mut h = String::new();
    let verdict = if assessment.passed {
        "PASSED"
    } else {
        "NOT PASSED"
    };
    let _ = write!(
        h,
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>{title}: debrief</title>\n\
         <style>body{{font-family:sans-serif;max-width:1250px;margin:auto}} .pass{{color:#2a7}} \
         .fail{{color:#c22}} td,th{{padding:2px 10px;text-align:left}} img{{max-width:100%}}</style>\
         </head><body>\n<h1>{title}</h1>\n<p>{goal}. Trainee: {who}. Time: {time:.1} s.</p>\n\
         <h2 class=\"{class}\">{verdict}: score {score:.0} / 100</h2>\n<ul>\n",
        title = escape(&exercise.title),
        goal = escape(&exercise.goal.describe()),
        who = escape(who),
        time = assessment.metrics.time_s,
        class = if assessment.passed { "pass" } else { "fail" },
        score = assessment.score,
    );
    for v in &assessment.verdicts {
        let _ = writeln!(
            h,
            "<li class=\"{}\">{}</li>",
            if v.passed { "pass" } else { "fail" },
            escape(&v.line)
        );
    }
    h += "</ul>\n<img src=\"debrief.png\" alt=\"force, offset and quality over time\">\n";
    let _ = writeln!(
        h,
        "<p>Shaded: the moments that cost points.</p>\n<table><tr><th>best frame</th><th>worst frame</th></tr><tr>{}{}</tr></table>",
        files
            .best_frame
            .as_ref()
            .map_or("<td>none</td>".into(), |_| {
                "<td><img src=\"best.png\"></td>".to_string()
            }),
        files
            .worst_frame
            .as_ref()
            .map_or("<td>none</td>".into(), |_| {
                "<td><img src=\"worst.png\"></td>".to_string()
            }),
    );
    if let Some(g) = ghost {
        let _ = writeln!(
            h,
            "<h2>Against the expert (ghost)</h2>\n<p>The expert: {}. {} frames matched by position: mean SSIM {:.3}; the probe {:.1} mm from the expert's path on average.</p>",
            escape(g.expert),
            g.comparison.matched_frames,
            g.comparison.ssim_mean,
            g.comparison.path_distance_mean_mm
        );
    }
    if !assessment.moments.is_empty() {
        h += "<h2>Moments that cost points</h2>\n<table><tr><th>from (s)</th><th>to (s)</th><th>what</th></tr>\n";
        for m in &assessment.moments {
            let _ = writeln!(
                h,
                "<tr><td>{:.1}</td><td>{:.1}</td><td>{}</td></tr>",
                m.from_s - t0,
                m.to_s - t0,
                escape(&m.what)
            );
        }
        h += "</table>\n";
    }
    if !exercise.hints.is_empty() {
        h += "<h2>Hints</h2>\n<ul>\n";
        for hint in &exercise.hints {
            let _ = writeln!(h, "<li>{}</li>", escape(hint));
        }
        h += "</ul>\n";
    }
    h += "</body></html>\n";
    std::fs::write(&files.html, h)
        .with_context(|| format!("cannot write {}", files.html.display()))?;
    Ok(files)
}
