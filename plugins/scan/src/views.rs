//! Still ultrasound views of a subject: a named view, or a probe pose on the skin, rendered as the
//! `image` command and the tests see them.

use anyhow::{Result, bail};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig, ProbeView, UltrasoundFrame};
use sono_imaging::speckle::ScatterField;
use sono_imaging::views::{VIEW_NAMES, ViewSpec, named_view};
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

/// The named view of `subject`, or an error listing the known ones.
pub fn view_spec(subject: &Subject, view: &str) -> Result<ViewSpec> {
    let body = PatientBody::from_subject(subject);
    let Some(spec) = named_view(subject, &body, view) else {
        bail!("unknown view `{view}` (known: {})", VIEW_NAMES.join(", "));
    };
    Ok(spec)
}

/// A probe pose given by the user: the probe at world `(x, y)` on the skin, its array turned
/// `heading_deg` from the world y axis toward +x, tilted and pressed (see [`ViewSpec::on_skin`]).
pub fn pose_spec(subject: &Subject, pose: &sono_imaging::views::SkinPose) -> Result<ViewSpec> {
    let body = PatientBody::from_subject(subject);
    match ViewSpec::on_skin(&body, pose) {
        Some(spec) => Ok(spec),
        None => bail!(
            "--at {},{}: no patient skin there (world metres: x along the body, head toward +x; y \
             toward the patient's right)",
            pose.x_m,
            pose.y_m,
        ),
    }
}

/// A probe's B-mode imaging of still views: its face and renderer, made once for many frames.
#[derive(Debug)]
pub struct ViewImager {
    face: Vec<sono_sim::probe::FaceElement>,
    renderer: BmodeRenderer,
}

impl ViewImager {
    /// The imaging of probe `name` (`assets/probes/NAME.toml`).
    pub fn new(name: &str) -> Result<Self> {
        let probe = ProbeSpec::load(&sono_sim::assets::probe(name))?;
        Ok(Self {
            face: probe.face_elements(),
            renderer: BmodeRenderer::new(ImagingConfig::for_probe(&probe)),
        })
    }

    /// The frame of `spec` pressed onto `body`, at `time_s` of the breath, speckle from
    /// `scatter_seed`, with the pose the probe took on the skin.
    pub fn render(
        &self,
        anatomy: &PatientAnatomy,
        body: &PatientBody,
        spec: &ViewSpec,
        time_s: f64,
        scatter_seed: u64,
    ) -> (UltrasoundFrame, nalgebra::Isometry3<f64>) {
        let placed = spec.place(&self.face, body);
        let frame = self.renderer.render(
            anatomy,
            &ScatterField { seed: scatter_seed },
            &ProbeView {
                world_from_probe: &placed.world_from_probe,
                face: &self.face,
                contact: &placed.contact,
                time_s,
                pressing_force_n: placed.pressing_force_n,
            },
        );
        (frame, placed.world_from_probe)
    }
}

/// Renders `spec` of `subject` with the view's probe.
pub fn render_view(subject: &Subject, spec: &ViewSpec, seed: u64) -> Result<UltrasoundFrame> {
    let body = PatientBody::from_subject(subject);
    Ok(ViewImager::new(spec.probe)?
        .render(&PatientAnatomy::new(subject), &body, spec, 0.0, seed)
        .0)
}

/// A transverse sweep down `subject`'s right liver lobe with the convex probe `probe`: `frames` still
/// views `step_m` apart from 1 cm below the xiphoid toward the feet, 6 cm right of the midline, pressed
/// onto the skin at [`LIVER_VIEW_FORCE_N`](sono_imaging::views::LIVER_VIEW_FORCE_N); frame `i` at
/// `i * period_s` of the breath (one frame a breath gates them to end-exhale). Each frame with its
/// instant and the pose the probe took.
pub fn right_lobe_sweep(
    subject: &Subject,
    probe: &'static str,
    frames: usize,
    step_m: f64,
    period_s: f64,
) -> Result<Vec<(f64, UltrasoundFrame, nalgebra::Isometry3<f64>)>> {
    let body = PatientBody::from_subject(subject);
    let anatomy = PatientAnatomy::new(subject);
    let imager = ViewImager::new(probe)?;
    (0..frames)
        .map(|i| {
            let pose = sono_imaging::views::SkinPose {
                x_m: subject.torso.xiphoid_x_m - 0.01 - step_m * i as f64,
                y_m: 0.06,
                heading_deg: 0.0,
                tilt_deg: 0.0,
                fan_deg: 0.0,
                force_n: sono_imaging::views::LIVER_VIEW_FORCE_N,
                probe,
            };
            let spec = pose_spec(subject, &pose)?;
            let t_s = period_s * i as f64;
            let (frame, world_from_probe) = imager.render(&anatomy, &body, &spec, t_s, 7);
            Ok((t_s, frame, world_from_probe))
        })
        .collect()
}
