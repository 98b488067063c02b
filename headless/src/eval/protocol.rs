//! `eval --task liver`: the learned liver protocol (`sono_scan::liver_protocol`) on subjects nobody
//! trained on, under the full controller and its two ablations (the paper's Fig. 2f): without the
//! normal alignment, and without the inspiration force increase. Each plane counts as acquired when
//! the frame the protocol kept for it truly shows that plane (the frame truth, read here and never by
//! the protocol). Reported overall, per plane and per BMI bin with Wilson 95 % intervals: the
//! acquisition rate, the scan duration (simulated, from the hand-over in contact to the end), and the
//! intercostal recognition accuracy (the classifier's verdict on each candidate pose against the
//! truth), and the coverage of the true liver by the frames the protocol read (3-D reconstruction
//! with its own segmentation: the share imaged and the volume ratio); PNG plots against BMI.

use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sono_imaging::reconstruct::Coverage;
use sono_scan::liver_protocol::{ControlSwitches, ProtocolRun, run_protocol};
use sono_scan::metrics::wilson_95;
use sono_scan::reconstruct::liver_coverage;
use sono_scan::shard::{Shard, check_complete};
use sono_sim::subject::{Split, Subject};

use super::{BMI_EDGES, EvalArgs, bmi_label};
use crate::train::bar;

/// The conditions compared: the full controller, each ablation, and both off (the force increase
/// judged without the normal alignment too).
pub const CONDITIONS: [(&str, ControlSwitches); 4] = [
    (
        "full",
        ControlSwitches {
            normal_alignment: true,
            inspiration_force_increase: true,
        },
    ),
    (
        "no_normal_alignment",
        ControlSwitches {
            normal_alignment: false,
            inspiration_force_increase: true,
        },
    ),
    (
        "no_force_increase",
        ControlSwitches {
            normal_alignment: true,
            inspiration_force_increase: false,
        },
    ),
    (
        "neither",
        ControlSwitches {
            normal_alignment: false,
            inspiration_force_increase: false,
        },
    ),
];

/// How one plane went in one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct PlaneTrial {
    plane: u8,
    /// The classifier passed the confidence (the protocol's own verdict).
    found: bool,
    /// The kept frame truly shows the plane.
    acquired: bool,
    /// The kept frame's true class (0: no standard plane; `None`: no frame).
    kept_class: Option<u8>,
    moves: usize,
    search_s: f64,
}

/// One subject under one condition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Trial {
    condition: String,
    /// The subject's seed in the split.
    seed: u64,
    subject: String,
    bmi: f64,
    /// Why the run did not complete (a safety stop, a planning failure), if it did not.
    failure: Option<String>,
    /// When each part of the protocol began (simulated s).
    stage_starts: Vec<(String, f64)>,
    planes: Vec<PlaneTrial>,
    duration_s: f64,
    /// Intercostal candidates read, and those the classifier judged as the truth says.
    intercostal_frames: u64,
    intercostal_correct: u64,
    /// How much of the true liver the frames the protocol read cover, compounded with its own
    /// segmentation (3 mm voxels); `None` for a run that did not start.
    coverage: Option<Coverage>,
}

impl Trial {
    fn of(condition: &str, seed: u64, subject: &Subject, run: Result<ProtocolRun>) -> Self {
        let mut t = Trial {
            condition: condition.to_string(),
            seed,
            subject: subject.id.clone(),
            bmi: subject.bmi,
            failure: None,
            stage_starts: Vec::new(),
            planes: Vec::new(),
            duration_s: 0.0,
            intercostal_frames: 0,
            intercostal_correct: 0,
            coverage: None,
        };
        let run = match run {
            Ok(run) => run,
            Err(e) => {
                t.failure = Some(format!("{e:#}"));
                t.planes = (1..=8).map(missed).collect();
                return t;
            }
        };
        let truth = &run.outcome.score.liver_frames;
        if !run.outcome.status.success {
            t.failure = run.outcome.status.failure.clone();
        }
        t.duration_s = run.outcome.driven_s;
        t.coverage = Some(liver_coverage(subject, &run.reconstruction));
        t.stage_starts = run
            .log
            .stage_starts
            .iter()
            .map(|(s, at)| (s.to_string(), *at))
            .collect();
        for plane in 1..=8u8 {
            let Some(r) = run.log.planes.iter().find(|r| r.plane == plane) else {
                t.planes.push(missed(plane));
                continue;
            };
            let kept_class = r
                .frame
                .and_then(|f| truth.get(&f))
                .map(|f| if f.coupled { f.plane } else { 0 });
            t.planes.push(PlaneTrial {
                plane,
                found: r.found,
                acquired: kept_class == Some(plane),
                kept_class,
                moves: r.moves,
                search_s: r.ended_s - r.started_s,
            });
        }
        for c in &run.log.intercostal_candidates {
            if let Some(f) = truth.get(&c.frame).filter(|f| f.coupled) {
                t.intercostal_frames += 1;
                t.intercostal_correct += u64::from((c.probability > 0.5) == f.intercostal);
            }
        }
        t
    }
}

/// The mean of `f` over the trials with a coverage (0 if none has).
fn mean_coverage(trials: &[&Trial], f: fn(&Coverage) -> f64) -> f64 {
    let values: Vec<f64> = trials
        .iter()
        .filter_map(|t| t.coverage.as_ref())
        .map(f)
        .collect();
    values.iter().sum::<f64>() / values.len().max(1) as f64
}

/// A plane the run never reached.
fn missed(plane: u8) -> PlaneTrial {
    PlaneTrial {
        plane,
        found: false,
        acquired: false,
        kept_class: None,
        moves: 0,
        search_s: 0.0,
    }
}

/// A rate with its Wilson interval.
#[derive(Clone, Copy, Debug, Serialize)]
struct Rate {
    k: u64,
    n: u64,
    rate: f64,
    low: f64,
    high: f64,
}

impl Rate {
    fn of(k: u64, n: u64) -> Self {
        let (low, high) = wilson_95(k, n);
        Self {
            k,
            n,
            rate: k as f64 / n.max(1) as f64,
            low,
            high,
        }
    }

    fn cell(&self) -> String {
        super::liver::cell(&sono_policies::scores::Interval {
            value: self.rate,
            low: self.low,
            high: self.high,
        })
    }
}

/// One group of trials (a condition, or a condition's BMI bin).
#[derive(Clone, Debug, Serialize)]
struct Group {
    trials: usize,
    failed: usize,
    acquisition_rate: Rate,
    /// Per plane 1-8.
    per_plane: Vec<Rate>,
    /// The classifier's own verdict: planes found (probability above 0.8).
    found_rate: Rate,
    duration_mean_s: f64,
    intercostal_accuracy: Rate,
    /// Means over the trials that ran: the share of the true liver imaged, and the volume ratio
    /// (reconstructed over true, the paper's) with the protocol's own segmentation.
    liver_imaged_mean: f64,
    volume_ratio_mean: f64,
}

impl Group {
    fn of(trials: &[&Trial]) -> Self {
        let planes = trials.iter().flat_map(|t| &t.planes);
        let count =
            |f: &dyn Fn(&PlaneTrial) -> bool| planes.clone().filter(|p| f(p)).count() as u64;
        let n = planes.clone().count() as u64;
        Self {
            trials: trials.len(),
            failed: trials.iter().filter(|t| t.failure.is_some()).count(),
            acquisition_rate: Rate::of(count(&|p| p.acquired), n),
            per_plane: (1..=8u8)
                .map(|plane| {
                    let of_plane = || planes.clone().filter(move |p| p.plane == plane);
                    Rate::of(
                        of_plane().filter(|p| p.acquired).count() as u64,
                        of_plane().count() as u64,
                    )
                })
                .collect(),
            found_rate: Rate::of(count(&|p| p.found), n),
            duration_mean_s: trials.iter().map(|t| t.duration_s).sum::<f64>()
                / trials.len().max(1) as f64,
            intercostal_accuracy: Rate::of(
                trials.iter().map(|t| t.intercostal_correct).sum(),
                trials.iter().map(|t| t.intercostal_frames).sum(),
            ),
            liver_imaged_mean: mean_coverage(trials, |c| c.imaged_share),
            volume_ratio_mean: mean_coverage(trials, |c| c.volume_ratio),
        }
    }
}

#[derive(Serialize)]
struct ConditionReport {
    condition: &'static str,
    switches: ControlSwitches,
    #[serde(flatten)]
    all: Group,
    by_bmi: Vec<BmiGroup>,
}

#[derive(Serialize)]
struct BmiGroup {
    bmi: String,
    #[serde(skip)]
    bin: usize,
    #[serde(flatten)]
    group: Group,
}

#[derive(Serialize)]
struct ProtocolReport {
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    /// The trials this run took: subject seed `S + t` is trial `t`, shard `t % N`'s.
    shard: Shard,
    conditions: Vec<ConditionReport>,
    /// Why runs failed, with counts.
    failures: Vec<(String, usize)>,
    trials: Vec<Trial>,
}

/// BMI bin index of `bmi`.
fn bin_of(bmi: f64) -> usize {
    BMI_EDGES.iter().rposition(|e| bmi >= *e).unwrap_or(0)
}

pub fn evaluate(
    a: &EvalArgs,
    split: Split,
    max_driven_s: f64,
) -> Result<(serde_json::Value, String)> {
    sono_policies::set_threads(1);
    let conditions: Vec<(&'static str, ControlSwitches)> = CONDITIONS
        .iter()
        .filter(|(name, _)| a.conditions.is_empty() || a.conditions.iter().any(|c| c == name))
        .copied()
        .collect();
    let known: Vec<&str> = CONDITIONS.iter().map(|(name, _)| *name).collect();
    if let Some(unknown) = a.conditions.iter().find(|c| !known.contains(&c.as_str())) {
        anyhow::bail!(
            "--conditions: {unknown:?} is not a condition (known: {})",
            known.join(", ")
        );
    }
    // Fail early, naming the file, if a policy's weights do not load.
    sono_scan::liver_protocol::PlanePolicies::shipped()?;
    let seeds: Vec<u64> = (a.first_subject_seed..a.first_subject_seed + a.trials)
        .filter(|s| a.shard.holds(s - a.first_subject_seed))
        .collect();
    let jobs: Vec<(usize, u64)> = (0..conditions.len())
        .flat_map(|c| seeds.iter().map(move |&s| (c, s)))
        .collect();
    let bar = bar(a.quiet, jobs.len() as u64, "runs");
    let next = Mutex::new(0usize);
    let results = Mutex::new(Vec::<(usize, Trial)>::new());
    std::thread::scope(|scope| -> Result<()> {
        let handles: Vec<_> = (0..a.jobs.max(1))
            .map(|_| {
                scope.spawn(|| -> Result<()> {
                    let detector = sono_policies::body::BodyDetector::shipped()?;
                    let perception = Arc::new(sono_policies::liver::LiverPerception::shipped()?);
                    loop {
                        let i = {
                            let mut n = next.lock().expect("queue");
                            let i = *n;
                            *n += 1;
                            i
                        };
                        let Some(&(c, seed)) = jobs.get(i) else {
                            return Ok(());
                        };
                        let (name, switches) = conditions[c];
                        let subject = Subject::generate(split, seed);
                        let run = run_protocol(
                            subject.clone(),
                            seed,
                            &detector,
                            Arc::clone(&perception),
                            switches,
                            max_driven_s,
                        );
                        let trial = Trial::of(name, seed, &subject, run);
                        results.lock().expect("results").push((i, trial));
                        bar.inc(1);
                    }
                })
            })
            .collect();
        for h in handles {
            h.join()
                .unwrap_or_else(|_| anyhow::bail!("an evaluation thread panicked"))?;
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    let mut results = results.into_inner().expect("results");
    results.sort_by_key(|(i, _)| *i);
    let trials: Vec<Trial> = results.into_iter().map(|(_, t)| t).collect();
    let plan = Plan {
        split,
        subjects: a.trials,
        first_subject_seed: a.first_subject_seed,
        shard: a.shard,
        conditions: conditions.iter().map(|(c, _)| c.to_string()).collect(),
    };
    summarize(&a.out, plan, trials)
}

/// What a run (or a shard of it) evaluated: `merge` checks that its shards agree on it.
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct Plan {
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    shard: Shard,
    /// By name, in the run's order.
    conditions: Vec<String>,
}

/// A run's JSON as `merge` reads it back: its plan and its trials.
#[derive(Deserialize)]
struct Stored {
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    shard: Shard,
    conditions: Vec<StoredCondition>,
    trials: Vec<Trial>,
}

#[derive(Deserialize)]
struct StoredCondition {
    condition: String,
}

/// The shards' results (each shard's `liver.json` result) as the unsharded run's: its JSON, table and
/// plot (in `out`).
pub fn merge(out: &Path, results: Vec<serde_json::Value>) -> Result<(serde_json::Value, String)> {
    let mut plans = Vec::new();
    let mut trials = Vec::new();
    for r in results {
        let s: Stored = serde_json::from_value(r).context("not a liver protocol evaluation")?;
        plans.push(Plan {
            split: s.split,
            subjects: s.subjects,
            first_subject_seed: s.first_subject_seed,
            shard: s.shard,
            conditions: s.conditions.into_iter().map(|c| c.condition).collect(),
        });
        trials.extend(s.trials);
    }
    let shards: Vec<Shard> = plans.iter().map(|p| p.shard).collect();
    check_complete(&shards).map_err(|e| anyhow::anyhow!("cannot merge: {e}"))?;
    let whole = Plan {
        shard: Shard::WHOLE,
        ..plans[0].clone()
    };
    if let Some(other) = plans.iter().find(|p| {
        Plan {
            shard: Shard::WHOLE,
            ..(*p).clone()
        } != whole
    }) {
        anyhow::bail!(
            "cannot merge: shard {} ran another evaluation ({other:?} against {whole:?})",
            other.shard
        );
    }
    // The unsharded run's order: by condition, then subject.
    let position = |c: &str| whole.conditions.iter().position(|x| x == c);
    if let Some(t) = trials.iter().find(|t| position(&t.condition).is_none()) {
        anyhow::bail!(
            "cannot merge: a trial of condition {:?}, which the run does not name",
            t.condition
        );
    }
    trials.sort_by_key(|t| (position(&t.condition), t.seed));
    summarize(out, whole, trials)
}

/// The report, table and plot of `trials` (in the run's order) under `plan`.
fn summarize(out: &Path, plan: Plan, trials: Vec<Trial>) -> Result<(serde_json::Value, String)> {
    let mut failures = std::collections::BTreeMap::<String, usize>::new();
    for t in &trials {
        if let Some(f) = &t.failure {
            *failures.entry(f.clone()).or_default() += 1;
        }
    }
    let reports: Vec<ConditionReport> = plan
        .conditions
        .iter()
        .map(|name| {
            let (condition, switches) = CONDITIONS
                .iter()
                .find(|(c, _)| c == name)
                .copied()
                .ok_or_else(|| anyhow::anyhow!("{name:?} is not a condition"))?;
            let of: Vec<&Trial> = trials.iter().filter(|t| t.condition == condition).collect();
            let by_bmi = (0..BMI_EDGES.len())
                .filter_map(|b| {
                    let in_bin: Vec<&Trial> =
                        of.iter().copied().filter(|t| bin_of(t.bmi) == b).collect();
                    (!in_bin.is_empty()).then(|| BmiGroup {
                        bmi: bmi_label(BMI_EDGES[b], BMI_EDGES.get(b + 1).copied()),
                        bin: b,
                        group: Group::of(&in_bin),
                    })
                })
                .collect();
            Ok(ConditionReport {
                condition,
                switches,
                all: Group::of(&of),
                by_bmi,
            })
        })
        .collect::<Result<_>>()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    plot(out, &reports)?;
    let table = table(&reports);
    let report = ProtocolReport {
        split: plan.split,
        subjects: plan.subjects,
        first_subject_seed: plan.first_subject_seed,
        shard: plan.shard,
        conditions: reports,
        failures: failures.into_iter().collect(),
        trials,
    };
    Ok((serde_json::to_value(&report)?, table))
}

fn table(reports: &[ConditionReport]) -> String {
    let mut t = String::from(
        "| condition | BMI | subjects | acquisition rate | planes found (classifier) | duration mean (s) | intercostal accuracy | liver imaged (mean) | volume ratio (mean) | failed runs |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in reports {
        let rows = std::iter::once(("all".to_string(), &r.all))
            .chain(r.by_bmi.iter().map(|b| (b.bmi.clone(), &b.group)));
        for (bmi, g) in rows {
            t += &format!(
                "| {} | {} | {} | {} | {} | {:.1} | {} | {:.3} | {:.3} | {} |\n",
                r.condition,
                bmi,
                g.trials,
                g.acquisition_rate.cell(),
                g.found_rate.cell(),
                g.duration_mean_s,
                g.intercostal_accuracy.cell(),
                g.liver_imaged_mean,
                g.volume_ratio_mean,
                g.failed
            );
        }
    }
    t += "\n| condition | plane 1 | plane 2 | plane 3 | plane 4 | plane 5 | plane 6 | plane 7 | plane 8 |\n|---|---|---|---|---|---|---|---|---|\n";
    for r in reports {
        let cells: Vec<String> = r
            .all
            .per_plane
            .iter()
            .map(|p| format!("{:.2}", p.rate))
            .collect();
        t += &format!("| {} | {} |\n", r.condition, cells.join(" | "));
    }
    t
}

/// Acquisition and duration against BMI (each bin at its trials' mean BMI), one line per condition.
fn plot(out: &Path, reports: &[ConditionReport]) -> Result<()> {
    use sono_scan::plot::{Panel, Series, write_png};
    let centre = |b: &BmiGroup| -> f64 {
        let lo = BMI_EDGES[b.bin];
        match BMI_EDGES.get(b.bin + 1) {
            Some(hi) if b.bin == 0 => hi - 2.0,
            Some(hi) => 0.5 * (lo + hi),
            None => lo + 2.0,
        }
    };
    let series = |f: fn(&Group) -> f64| -> Vec<Series> {
        reports
            .iter()
            .map(|r| Series {
                label: r.condition.to_string(),
                points: r.by_bmi.iter().map(|b| (centre(b), f(&b.group))).collect(),
            })
            .collect()
    };
    let panel = |title: &str, y: &str, f: fn(&Group) -> f64| Panel {
        title: title.into(),
        x_label: "BMI (bin centre)".into(),
        y_label: y.into(),
        series: series(f),
        ..Panel::default()
    };
    let path = out.join("liver.png");
    write_png(
        &path,
        &[
            panel("plane acquisition rate", "rate", |g| {
                g.acquisition_rate.rate
            }),
            panel("scan duration", "s (simulated)", |g| g.duration_mean_s),
            panel("intercostal recognition", "accuracy", |g| {
                g.intercostal_accuracy.rate
            }),
            panel(
                "liver imaged (3-D reconstruction)",
                "share of the true liver",
                |g| g.liver_imaged_mean,
            ),
        ],
    )
    .with_context(|| format!("cannot plot {}", path.display()))
}
