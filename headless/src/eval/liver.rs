//! `eval --task liver-perception`: the liver perception on curvilinear frames of subjects at, near
//! and away from the standard planes, scored as the abdominal paper scores its models (accuracy,
//! precision, recall and F1 per class and macro for the plane and intercostal classifiers; aAcc, mIoU
//! and mAcc for the segmentation), each with a 95 % bootstrap interval over subjects, and by BMI bin.

use anyhow::Result;
use serde::Serialize;
use sono_policies::liver::{
    LIVER_MODEL, PLANE_CLASSES, SEG_NAMES, confusions, load_liver_net, predict,
};
use sono_policies::scores::{Confusion, Interval, bootstrap};
use sono_scan::liver_frames::liver_frames;
use sono_sim::subject::{Split, Subject};

use super::{BMI_EDGES, EvalArgs, bmi_label};
use crate::train::bar;

/// Frames per subject of the evaluation.
const FRAMES_PER_SUBJECT: usize = 40;
/// Bootstrap resamples of the subjects.
const RESAMPLES: usize = 1000;
const BOOTSTRAP_SEED: u64 = 0xb007;

#[derive(Serialize)]
struct ClassScores {
    class: String,
    support: u64,
    precision: Interval,
    recall: Interval,
    f1: Interval,
    /// Segmentation only.
    #[serde(skip_serializing_if = "Option::is_none")]
    iou: Option<Interval>,
}

#[derive(Serialize)]
struct Scores {
    accuracy: Interval,
    macro_precision: Interval,
    macro_recall: Interval,
    macro_f1: Interval,
    /// Segmentation: mean IoU and mean class accuracy (the macro recall) over the classes present.
    #[serde(skip_serializing_if = "Option::is_none")]
    miou: Option<Interval>,
    classes: Vec<ClassScores>,
}

fn scores(groups: &[Confusion], names: &[String], segmentation: bool) -> Scores {
    let b = |f: &dyn Fn(&Confusion) -> f64| bootstrap(groups, RESAMPLES, BOOTSTRAP_SEED, f);
    let mut total = Confusion::new(names.len());
    for g in groups {
        total.merge(g);
    }
    Scores {
        accuracy: b(&Confusion::accuracy),
        macro_precision: b(&Confusion::macro_precision),
        macro_recall: b(&Confusion::macro_recall),
        macro_f1: b(&Confusion::macro_f1),
        miou: segmentation.then(|| b(&Confusion::miou)),
        classes: names
            .iter()
            .enumerate()
            .map(|(c, name)| ClassScores {
                class: name.clone(),
                support: total.support(c),
                precision: b(&|m| m.precision(c)),
                recall: b(&|m| m.recall(c)),
                f1: b(&|m| m.f1(c)),
                iou: segmentation.then(|| b(&|m| m.iou(c))),
            })
            .collect(),
    }
}

#[derive(Serialize)]
struct BmiRow {
    bmi_from: f64,
    bmi_to: Option<f64>,
    subjects: usize,
    plane_accuracy: f64,
    plane_macro_f1: f64,
    intercostal_accuracy: f64,
    seg_miou: f64,
}

#[derive(Serialize)]
struct Report {
    weights: std::path::PathBuf,
    split: Split,
    subjects: u64,
    first_subject_seed: u64,
    frames_per_subject: usize,
    bootstrap_resamples: usize,
    planes: Scores,
    intercostal: Scores,
    segmentation: Scores,
    by_bmi: Vec<BmiRow>,
}

/// `0.912 [0.881, 0.940]`
pub(super) fn cell(i: &Interval) -> String {
    format!("{:.3} [{:.3}, {:.3}]", i.value, i.low, i.high)
}

/// A further column's ` 0.912 [0.881, 0.940] |`, or nothing.
fn extra_cell(i: Option<&Interval>) -> String {
    i.map_or(String::new(), |i| format!(" {} |", cell(i)))
}

fn table(title: &str, s: &Scores, unit: &str) -> String {
    let seg = s.miou.is_some();
    let mut t = format!(
        "**{title}**\n\n| class | {unit} | precision | recall | F1 |{}\n|---|---|---|---|---|{}\n",
        if seg { " IoU |" } else { "" },
        if seg { "---|" } else { "" }
    );
    for c in &s.classes {
        t += &format!(
            "| {} | {} | {} | {} | {} |{}\n",
            c.class,
            c.support,
            cell(&c.precision),
            cell(&c.recall),
            cell(&c.f1),
            extra_cell(c.iou.as_ref())
        );
    }
    t += &format!(
        "| macro | | {} | {} | {} |{}\n\n",
        cell(&s.macro_precision),
        cell(&s.macro_recall),
        cell(&s.macro_f1),
        extra_cell(s.miou.as_ref())
    );
    t += &if seg {
        format!(
            "aAcc {}, mIoU {}, mAcc {}\n\n",
            cell(&s.accuracy),
            cell(s.miou.as_ref().expect("segmentation")),
            cell(&s.macro_recall)
        )
    } else {
        format!("accuracy {}\n\n", cell(&s.accuracy))
    };
    t
}

pub(super) fn perception(a: &EvalArgs, split: Split) -> Result<(serde_json::Value, String)> {
    sono_policies::set_threads(a.jobs);
    let weights = a.weights_or_shipped(LIVER_MODEL);
    let device = sono_policies::cpu(0);
    let (net, config, _) = load_liver_net(&weights, &device)?;
    let seeds = a.first_subject_seed..a.first_subject_seed + a.trials;
    let bar = bar(a.quiet, a.trials, "subjects");
    // A seed of its own, so the frames differ from training's even on a split it saw.
    let set = liver_frames(
        split,
        seeds.clone(),
        FRAMES_PER_SUBJECT,
        &config,
        0x5eed_11e4,
        |_| bar.inc(1),
    )?;
    bar.finish_and_clear();
    let (readings, _) = predict(&net, &set, 256, &device);
    let groups: Vec<[Confusion; 3]> = (0..a.trials as usize)
        .map(|s| {
            confusions(
                &readings,
                &set,
                s * FRAMES_PER_SUBJECT..(s + 1) * FRAMES_PER_SUBJECT,
            )
        })
        .collect();
    let column = |k: usize| groups.iter().map(|g| g[k].clone()).collect::<Vec<_>>();
    let plane_names: Vec<String> = (0..PLANE_CLASSES)
        .map(|c| {
            if c == 0 {
                "not standard".into()
            } else {
                format!("plane {c}")
            }
        })
        .collect();
    let bmi: Vec<f64> = seeds.map(|s| Subject::generate(split, s).bmi).collect();
    let by_bmi = BMI_EDGES
        .iter()
        .enumerate()
        .filter_map(|(b, &from)| {
            let to = BMI_EDGES.get(b + 1).copied();
            let mut sum = [
                Confusion::new(PLANE_CLASSES),
                Confusion::new(2),
                Confusion::new(SEG_NAMES.len()),
            ];
            let mut subjects = 0;
            for (g, &m) in groups.iter().zip(&bmi) {
                if m >= from && to.is_none_or(|t| m < t) {
                    subjects += 1;
                    for (s, c) in sum.iter_mut().zip(g) {
                        s.merge(c);
                    }
                }
            }
            (subjects > 0).then(|| BmiRow {
                bmi_from: from,
                bmi_to: to,
                subjects,
                plane_accuracy: sum[0].accuracy(),
                plane_macro_f1: sum[0].macro_f1(),
                intercostal_accuracy: sum[1].accuracy(),
                seg_miou: sum[2].miou(),
            })
        })
        .collect::<Vec<_>>();
    let report = Report {
        weights,
        split,
        subjects: a.trials,
        first_subject_seed: a.first_subject_seed,
        frames_per_subject: FRAMES_PER_SUBJECT,
        bootstrap_resamples: RESAMPLES,
        planes: scores(&column(0), &plane_names, false),
        intercostal: scores(
            &column(1),
            &["not intercostal".into(), "intercostal".into()],
            false,
        ),
        segmentation: scores(&column(2), &SEG_NAMES.map(String::from), true),
        by_bmi,
    };
    let mut md = format!(
        "{} subjects of `{}` from seed {}, {} frames each; 95 % intervals from {} bootstrap resamples of the subjects.\n\n",
        a.trials,
        split.as_str(),
        a.first_subject_seed,
        FRAMES_PER_SUBJECT,
        RESAMPLES
    );
    md += &table("Standard plane", &report.planes, "frames");
    md += &table("Intercostal", &report.intercostal, "frames");
    md += &table("Segmentation", &report.segmentation, "cells");
    md += "| BMI | subjects | plane accuracy | plane macro F1 | intercostal accuracy | mIoU |\n|---|---|---|---|---|---|\n";
    for r in &report.by_bmi {
        md += &format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            bmi_label(r.bmi_from, r.bmi_to),
            r.subjects,
            r.plane_accuracy,
            r.plane_macro_f1,
            r.intercostal_accuracy,
            r.seg_miou
        );
    }
    Ok((serde_json::to_value(&report)?, md))
}
