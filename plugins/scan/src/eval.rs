//! Evaluations of decision makers on subjects they have never seen: every method runs the same trials
//! (trial `i` scans subject `first_subject_seed + i` of the split, episode seed `i`), scored by the
//! simulation's truth with [`TaskScore`], and summarised per method with Wilson intervals.
//!
//! Carotid success is UltraDP's: the artery centred ([`crate::metrics::CENTRED_TOLERANCE_M`]) in more
//! than [`CENTRED_SHARE_FOR_SUCCESS`] of the scan's frames, and a stop on the bifurcation: the policy
//! ended the scan itself, with the bifurcation in view (by the frames' truth) within
//! [`STOP_AT_BIFURCATION_S`] before the stop. A stop on a false detection, a scan that runs out of time,
//! and any safety stop are failures.
//!
//! Each trial's frames are also compared with the scripted expert's on the same subject and episode
//! seed, at matched positions along the neck ([`crate::album`]): the expert scans each subject once
//! per evaluation, whatever the number of methods.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};
use sono_decide::Task;
use sono_record::prelude::{EpisodeRecorder, EpisodeResult, RecorderConfig};
use sono_sim::subject::{Split, Subject};

use crate::album::{FrameAlbum, expert_similarity};
use crate::collect::episode_meta;
use crate::decide::{
    ActiveDecider, DECISION_PERIOD_S, PolicyOutcome, run_decider, run_decider_recorded,
};
use crate::demo::scripted_sonographer;
use crate::metrics::wilson_95;
use crate::policies::PolicyRegistry;
use crate::shard::{Shard, check_complete};
use crate::task::demo_scenario;

/// UltraDP's success threshold on the share of centred frames.
pub const CENTRED_SHARE_FOR_SUCCESS: f64 = 0.6;

/// The bifurcation must have shown this recently (s) when the policy stops.
pub const STOP_AT_BIFURCATION_S: f64 = 1.0;

/// What to evaluate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalPlan {
    pub task: Task,
    pub methods: Vec<String>,
    pub split: Split,
    pub trials: u64,
    pub first_subject_seed: u64,
    /// Longest a method drives before its episode ends unfinished (simulated s).
    pub max_driven_s: f64,
    /// Record every trial's episode to MCAP in this folder (`eval --record`), its verdict in the
    /// episode's result.
    pub record: Option<std::path::PathBuf>,
    /// The trials this run takes: those whose number the shard holds (every method of a trial runs
    /// in the same shard, so that the subject's expert scan is made once).
    #[serde(default)]
    pub shard: Shard,
}

impl EvalPlan {
    /// Where trial `trial` of `method` is recorded, if the plan records.
    pub fn episode_path(&self, method: &str, trial: u64) -> Option<std::path::PathBuf> {
        self.record.as_ref().map(|dir| {
            dir.join(format!(
                "{}-{method}-{}-{:04}-seed{trial}.mcap",
                self.task.as_str(),
                self.split.as_str(),
                self.first_subject_seed + trial
            ))
        })
    }

    /// A recorder for trial `trial` of `method` on `subject`, if the plan records.
    fn recorder(
        &self,
        method: &str,
        trial: u64,
        subject: &Subject,
    ) -> Result<Option<EpisodeRecorder>> {
        let Some(path) = self.episode_path(method, trial) else {
            return Ok(None);
        };
        let scenario = demo_scenario(self.task, subject, trial)?;
        let mut meta = episode_meta(
            self.task,
            subject,
            Some(self.first_subject_seed + trial),
            trial,
            (method, "policy"),
            &scenario,
        );
        meta.extra
            .insert("evaluation_trial".to_string(), trial.to_string());
        Ok(Some(EpisodeRecorder::create(
            &path,
            &meta,
            RecorderConfig::default(),
        )?))
    }
}

/// One trial of one method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub method: String,
    pub trial: u64,
    pub subject: String,
    pub success: bool,
    /// Why it failed, in one line (`None` on success).
    pub failure: Option<String>,
    pub centred_share: f64,
    pub mean_offset_px: f64,
    pub mean_offset_mm: f64,
    pub mean_abs_dfdt_n_per_s: f64,
    pub contact_losses: u64,
    pub scan_s: f64,
    pub finished: Option<String>,
    /// Mean SSIM of the scan's frames against the scripted expert's on the same subject at matched
    /// positions along the neck ([`crate::album`]), and the share of its frames matched.
    pub expert_ssim: Option<f64>,
    pub expert_matched_share: Option<f64>,
}

impl Trial {
    /// The carotid verdict of one outcome.
    pub fn carotid(method: &str, trial: u64, o: &PolicyOutcome) -> Self {
        let s = &o.score;
        let centred_share = s.centring.centred_share();
        let stop_at_bifurcation = o.finished_at_s.is_some_and(|stop_s| {
            s.bifurcation_last_s
                .is_some_and(|seen_s| stop_s - seen_s <= STOP_AT_BIFURCATION_S)
        });
        let failure = if let Some(why) = &o.status.failure {
            Some(why.clone())
        } else if o.finished.is_none() {
            Some("did not stop".into())
        } else if !stop_at_bifurcation {
            Some(format!(
                "stopped away from the bifurcation ({})",
                o.finished.as_deref().unwrap_or("")
            ))
        } else if centred_share <= CENTRED_SHARE_FOR_SUCCESS {
            Some(format!(
                "centred in {:.0} % of the frames",
                100.0 * centred_share
            ))
        } else {
            None
        };
        Self {
            method: method.to_string(),
            trial,
            subject: o.subject.clone(),
            success: failure.is_none(),
            failure,
            centred_share,
            mean_offset_px: s.centring.mean_offset_px(),
            mean_offset_mm: s.centring.mean_offset_mm(),
            mean_abs_dfdt_n_per_s: s.force.mean_abs_dfdt_n_per_s(),
            contact_losses: s.contact_losses,
            scan_s: o.driven_s,
            finished: o.finished.clone(),
            expert_ssim: None,
            expert_matched_share: None,
        }
    }

    /// With the scan's frames compared with the expert's ([`expert_similarity`]).
    pub fn with_expert(mut self, scan: &FrameAlbum, expert: &FrameAlbum) -> Self {
        let s = expert_similarity(scan, expert);
        self.expert_ssim = s.mean_ssim;
        self.expert_matched_share = Some(s.matched_share());
        self
    }
}

/// A method's figures over its trials (means over trials).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    pub trials: u64,
    pub successes: u64,
    pub success_rate: f64,
    /// Wilson 95 % interval of the success rate.
    pub success_interval: (f64, f64),
    pub centred_share: f64,
    pub mean_offset_px: f64,
    pub mean_offset_mm: f64,
    pub mean_abs_dfdt_n_per_s: f64,
    pub contact_losses: f64,
    pub scan_s: f64,
    /// Mean over the trials with matched frames (`None`: no trial had any).
    pub expert_ssim: Option<f64>,
    /// Failure reasons with how often each came ([`failure_kind`]: the reason with its figures as `#`).
    pub failures: Vec<(String, u64)>,
}

impl MethodSummary {
    pub fn of(method: &str, trials: &[Trial]) -> Self {
        let n = trials.len() as u64;
        let successes = trials.iter().filter(|t| t.success).count() as u64;
        let mean = |f: &dyn Fn(&Trial) -> f64| {
            trials.iter().map(f).sum::<f64>() / trials.len().max(1) as f64
        };
        let mut failures: Vec<(String, u64)> = Vec::new();
        for why in trials.iter().filter_map(|t| t.failure.as_deref()) {
            let kind = failure_kind(why);
            match failures.iter_mut().find(|(k, _)| *k == kind) {
                Some((_, count)) => *count += 1,
                None => failures.push((kind, 1)),
            }
        }
        failures.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        Self {
            method: method.to_string(),
            trials: n,
            successes,
            success_rate: successes as f64 / n.max(1) as f64,
            success_interval: wilson_95(successes, n),
            centred_share: mean(&|t| t.centred_share),
            mean_offset_px: mean(&|t| t.mean_offset_px),
            mean_offset_mm: mean(&|t| t.mean_offset_mm),
            mean_abs_dfdt_n_per_s: mean(&|t| t.mean_abs_dfdt_n_per_s),
            contact_losses: mean(&|t| t.contact_losses as f64),
            scan_s: mean(&|t| t.scan_s),
            expert_ssim: {
                let v: Vec<f64> = trials.iter().filter_map(|t| t.expert_ssim).collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            },
            failures,
        }
    }
}

/// A failure's kind: its reason with every figure written `#` and any parenthesis dropped, so that
/// "stopped by safety at 24.45 s: SpeedLimit: probe speed 0.101 m/s ..." and the same stop at another
/// instant count together, apart from other safety stops.
pub fn failure_kind(why: &str) -> String {
    let why = why.split('(').next().unwrap_or(why);
    let mut kind = String::with_capacity(why.len());
    let mut chars = why.chars().peekable();
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() {
            while chars
                .peek()
                .is_some_and(|d| d.is_ascii_digit() || *d == '.')
            {
                chars.next();
            }
            kind.push('#');
        } else {
            kind.push(c);
        }
    }
    kind.trim().trim_end_matches([':', '.']).trim().to_string()
}

/// The evaluation's result: the plan, each method's summary and every trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub plan: EvalPlan,
    pub methods: Vec<MethodSummary>,
    pub trials: Vec<Trial>,
}

impl Evaluation {
    /// `plan`'s evaluation from its trials: in the work's order (trial by trial, each method in
    /// the plan's order), summarised per method.
    fn of(plan: EvalPlan, mut trials: Vec<Trial>) -> Self {
        let order = |t: &Trial| {
            let m = plan.methods.iter().position(|m| *m == t.method);
            (t.trial, m)
        };
        trials.sort_by_key(order);
        let methods = plan
            .methods
            .iter()
            .map(|m| {
                let mine: Vec<Trial> = trials.iter().filter(|t| &t.method == m).cloned().collect();
                MethodSummary::of(m, &mine)
            })
            .collect();
        Self {
            plan,
            methods,
            trials,
        }
    }

    /// The shards of one sweep as the unsharded run gives it: every shard of one count once, of the
    /// same plan otherwise (each may record its episodes elsewhere: the merged plan names the folder
    /// only when they all used one); their trials together, summarised again.
    pub fn merge(parts: Vec<Evaluation>) -> Result<Evaluation> {
        let shards: Vec<Shard> = parts.iter().map(|p| p.plan.shard).collect();
        check_complete(&shards).map_err(|e| anyhow::anyhow!("cannot merge: {e}"))?;
        // The same evaluation but for the shard and where each recorded its episodes.
        let bare = |p: &EvalPlan| EvalPlan {
            shard: Shard::WHOLE,
            record: None,
            ..p.clone()
        };
        let mut plan = bare(&parts[0].plan);
        let records: Vec<_> = parts.iter().map(|p| p.plan.record.clone()).collect();
        if records.iter().all(|r| *r == records[0]) {
            plan.record = records[0].clone();
        }
        for p in &parts {
            let other = bare(&p.plan);
            if other != bare(&plan) {
                bail!(
                    "cannot merge: shard {} ran another evaluation ({:?} against {:?})",
                    p.plan.shard,
                    other,
                    plan
                );
            }
        }
        let trials: Vec<Trial> = parts.into_iter().flat_map(|p| p.trials).collect();
        Ok(Self::of(plan, trials))
    }

    /// The summary as a markdown table.
    pub fn table(&self) -> String {
        let mut t = String::from(
            "| method | success (Wilson 95 %) | centred | offset px / mm | SSIM to the expert | mean abs dF/dt (N/s) | contact losses | scan (s) |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        for m in &self.methods {
            t += &format!(
                "| {} | {:.0} % ({}/{}; {:.0}-{:.0} %) | {:.0} % | {:.1} / {:.2} | {} | {:.2} | {:.2} | {:.1} |\n",
                m.method,
                100.0 * m.success_rate,
                m.successes,
                m.trials,
                100.0 * m.success_interval.0,
                100.0 * m.success_interval.1,
                100.0 * m.centred_share,
                m.mean_offset_px,
                m.mean_offset_mm,
                m.expert_ssim.map_or("-".to_string(), |s| format!("{s:.3}")),
                m.mean_abs_dfdt_n_per_s,
                m.contact_losses,
                m.scan_s
            );
        }
        t
    }
}

/// The scripted expert's frames of each trial's subject, made by the first method to need them and
/// dropped when the last has used them.
struct ExpertFrames<'a> {
    plan: &'a EvalPlan,
    methods: usize,
    slots: Mutex<std::collections::BTreeMap<u64, ExpertSlot>>,
}

struct ExpertSlot {
    album: std::sync::Arc<std::sync::OnceLock<Result<std::sync::Arc<FrameAlbum>, String>>>,
    uses: usize,
}

impl<'a> ExpertFrames<'a> {
    fn new(plan: &'a EvalPlan, methods: usize) -> Self {
        Self {
            plan,
            methods,
            slots: Mutex::new(std::collections::BTreeMap::new()),
        }
    }

    /// The expert's frames on trial `trial`'s subject, with the trial's episode seed (so the same
    /// scatterer field): the scripted sonographer's scan from the same hand-over.
    fn of(&self, trial: u64) -> Result<std::sync::Arc<FrameAlbum>> {
        let cell = {
            let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
            let slot = slots.entry(trial).or_insert_with(|| ExpertSlot {
                album: Default::default(),
                uses: 0,
            });
            slot.uses += 1;
            let cell = slot.album.clone();
            if slot.uses == self.methods {
                slots.remove(&trial);
            }
            cell
        };
        cell.get_or_init(|| {
            let plan = self.plan;
            let subject = Subject::generate(plan.split, plan.first_subject_seed + trial);
            (|| {
                let expert = scripted_sonographer(plan.task, &subject, trial)?;
                let active =
                    ActiveDecider::demonstrator(expert, subject.id.clone(), trial).keeping_frames();
                let outcome = run_decider(plan.task, subject, trial, active, plan.max_driven_s)?;
                Ok(std::sync::Arc::new(outcome.album.unwrap_or_default()))
            })()
            .map_err(|e: anyhow::Error| format!("the expert's scan of trial {trial}: {e:#}"))
        })
        .clone()
        .map_err(|e| anyhow::anyhow!(e))
    }
}

/// Runs `plan` with the policies of `registry` on `jobs` threads; `progress` hears each trial done
/// (with the number done so far). The result does not depend on `jobs`.
pub fn evaluate(
    plan: &EvalPlan,
    registry: &PolicyRegistry,
    jobs: usize,
    progress: impl Fn(usize) + Sync,
) -> Result<Evaluation> {
    anyhow::ensure!(
        plan.task == Task::Carotid,
        "the {} evaluation comes with its own issue; this one scores the carotid task",
        plan.task.as_str()
    );
    // Every method is made once up front, so a missing weights file stops the run before it starts.
    for m in &plan.methods {
        registry.make(m, plan.task)?;
    }
    // Trial-major, so that each subject's expert frames are made once and dropped once every method
    // has been compared with them.
    let methods = plan.methods.len();
    let work: Vec<(usize, u64)> = (0..plan.trials)
        .filter(|t| plan.shard.holds(*t))
        .flat_map(|t| (0..methods).map(move |m| (m, t)))
        .collect();
    let experts = ExpertFrames::new(plan, methods);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Trial>>>> =
        Mutex::new((0..work.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, work.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(m, trial)) = work.get(k) else {
                        break;
                    };
                    let method = &plan.methods[m];
                    let result = (|| {
                        let subject =
                            Subject::generate(plan.split, plan.first_subject_seed + trial);
                        let policy = registry.make(method, plan.task)?;
                        let active = ActiveDecider::policy(
                            policy,
                            plan.task,
                            subject.id.clone(),
                            trial,
                            DECISION_PERIOD_S,
                        )
                        .keeping_frames();
                        let recorder = plan.recorder(method, trial, &subject)?;
                        let (outcome, recorder) = run_decider_recorded(
                            plan.task,
                            subject,
                            trial,
                            active,
                            plan.max_driven_s,
                            recorder,
                        )?;
                        let verdict = Trial::carotid(method, trial, &outcome);
                        if let Some(recorder) = recorder {
                            recorder.finish(EpisodeResult {
                                success: verdict.success,
                                duration_s: outcome.driven_s,
                                notes: verdict.failure.clone().unwrap_or_else(|| {
                                    outcome.finished.clone().unwrap_or_default()
                                }),
                            })?;
                        }
                        let expert = experts.of(trial);
                        Ok(match (&outcome.album, expert?.as_ref()) {
                            (Some(scan), expert) => verdict.with_expert(scan, expert),
                            (None, _) => verdict,
                        })
                    })();
                    results.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(result);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                }
            });
        }
    });
    let trials = results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.expect("every trial ran"))
        .collect::<Result<Vec<_>>>()?;
    Ok(Evaluation::of(plan.clone(), trials))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three trials of `hold` (1 s driven each) on validation subjects, split `shard`.
    fn hold_plan(shard: Shard) -> EvalPlan {
        EvalPlan {
            task: Task::Carotid,
            methods: vec!["hold".into()],
            split: Split::Val,
            trials: 3,
            first_subject_seed: 11,
            max_driven_s: 1.0,
            record: None,
            shard,
        }
    }

    #[test]
    fn shards_of_an_evaluation_merge_into_the_unsharded_run() {
        let registry = PolicyRegistry::builtin();
        let whole = evaluate(&hold_plan(Shard::WHOLE), &registry, 1, |_| {}).unwrap();
        assert_eq!(whole.trials.len(), 3);
        let parts: Vec<Evaluation> = Shard::all(2)
            .map(|s| evaluate(&hold_plan(s), &registry, 1, |_| {}).unwrap())
            .collect();
        // Shard 0 of 2 takes trials 0 and 2, shard 1 trial 1.
        let trials = |e: &Evaluation| e.trials.iter().map(|t| t.trial).collect::<Vec<_>>();
        assert_eq!(
            (trials(&parts[0]), trials(&parts[1])),
            (vec![0, 2], vec![1])
        );
        // In either order, through JSON (as `merge` reads the shards' files).
        let through_json = |e: &Evaluation| -> Evaluation {
            serde_json::from_str(&serde_json::to_string(e).unwrap()).unwrap()
        };
        let merged =
            Evaluation::merge(vec![through_json(&parts[1]), through_json(&parts[0])]).unwrap();
        assert_eq!(
            serde_json::to_value(&merged).unwrap(),
            serde_json::to_value(&whole).unwrap()
        );
        assert_eq!(merged.table(), whole.table());
        // A missing shard, or a shard of another evaluation, is refused.
        let e = Evaluation::merge(vec![parts[0].clone()]).unwrap_err();
        assert!(e.to_string().contains("1/2 is missing"), "{e}");
        let mut other = parts[1].clone();
        other.plan.max_driven_s = 2.0;
        let e = Evaluation::merge(vec![parts[0].clone(), other]).unwrap_err();
        assert!(e.to_string().contains("another evaluation"), "{e}");
    }

    #[test]
    fn failures_of_one_kind_count_together_apart_from_other_kinds() {
        let a = "stopped by safety at 24.45 s: SpeedLimit: probe speed 0.101 m/s in contact, above 0.100 m/s: holding";
        let b = "stopped by safety at 24.90 s: SpeedLimit: probe speed 0.109 m/s in contact, above 0.100 m/s: holding";
        assert_eq!(
            failure_kind(a),
            "stopped by safety at # s: SpeedLimit: probe speed # m/s in contact, above # m/s: holding"
        );
        assert_eq!(failure_kind(a), failure_kind(b));
        assert_ne!(
            failure_kind(a),
            failure_kind("stopped by safety at 3.10 s: ForceLimit: pressing force 21.0 N")
        );
        assert_eq!(
            failure_kind("stopped away from the bifurcation (artery not detected for 3.0 s)"),
            "stopped away from the bifurcation"
        );
        assert_eq!(
            failure_kind("centred in 45 % of the frames"),
            "centred in # % of the frames"
        );
    }
}
