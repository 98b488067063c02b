//! `image`: still frames of named views as PNG files (B-mode, label map) with their ground truth.

use std::path::Path;

use anyhow::{Context, Result, bail};
use sono_imaging::bmode::{LinearImagingConfig, ProbeView, UltrasoundFrame, render_linear};
use sono_imaging::neck::NeckAnatomy;
use sono_imaging::speckle::ScatterField;
use sono_imaging::tissue::Label;
use sono_imaging::views::{VIEW_NAMES, named_view, press_onto_skin};
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

/// Renders a named view of `subject` with the linear probe.
pub fn render_view(subject: &Subject, view: &str, seed: u64) -> Result<UltrasoundFrame> {
    let probe = ProbeSpec::load(&sono_sim::assets::probe("linear_l11_5"))?;
    let face = probe.face_elements();
    let body = PatientBody::from_subject(subject);
    let Some((skin, tilt_deg, force_n)) = named_view(subject, &body, view) else {
        bail!("unknown view `{view}` (known: {})", VIEW_NAMES.join(", "));
    };
    let placed = press_onto_skin(&face, &body, &skin, tilt_deg, force_n);
    let anatomy = NeckAnatomy::new(subject);
    Ok(render_linear(
        &LinearImagingConfig::default(),
        &anatomy,
        &ScatterField { seed },
        &ProbeView {
            world_from_probe: &placed.world_from_probe,
            face: &face,
            contact: &placed.contact,
            time_s: 0.0,
            pressing_force_n: placed.pressing_force_n,
        },
    ))
}

/// Writes `VIEW.png`, `VIEW-labels.png` and `VIEW-truth.json` into `dir`; returns the paths written.
pub fn write_view(subject: &Subject, view: &str, seed: u64, dir: &Path) -> Result<Vec<String>> {
    let frame = render_view(subject, view, seed)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let (w, h) = (frame.width as u32, frame.height as u32);
    let grey = dir.join(format!("{view}.png"));
    image::GrayImage::from_raw(w, h, frame.pixels.clone())
        .context("image size")?
        .save(&grey)
        .with_context(|| format!("cannot write {}", grey.display()))?;
    let colours: Vec<u8> = frame
        .labels
        .iter()
        .flat_map(|l| label_from_u8(*l).colour())
        .collect();
    let labels = dir.join(format!("{view}-labels.png"));
    image::RgbImage::from_raw(w, h, colours)
        .context("image size")?
        .save(&labels)
        .with_context(|| format!("cannot write {}", labels.display()))?;
    let truth = dir.join(format!("{view}-truth.json"));
    std::fs::write(&truth, serde_json::to_string_pretty(&frame.truth)? + "\n")
        .with_context(|| format!("cannot write {}", truth.display()))?;
    Ok([grey, labels, truth]
        .iter()
        .map(|p| p.display().to_string())
        .collect())
}

fn label_from_u8(v: u8) -> Label {
    const ALL: [Label; Label::COUNT] = [
        Label::Background,
        Label::Skin,
        Label::Fat,
        Label::Muscle,
        Label::CommonCarotid,
        Label::InternalCarotid,
        Label::ExternalCarotid,
        Label::JugularVein,
        Label::Thyroid,
        Label::Trachea,
        Label::Bone,
        Label::VesselWall,
    ];
    ALL.get(v as usize).copied().unwrap_or(Label::Background)
}
