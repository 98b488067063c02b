//! A recorded episode in 3-D: its ultrasound frames compounded through the tracked probe pose
//! ([`sono_imaging::reconstruct`]), the followed structure (the liver, or the common carotid) taken
//! from the subject's true anatomy or from the liver segmentation model, its cavities filled, its
//! surface extracted and smoothed, and its coverage of the true structure measured.
//!
//! The tracked pose is the arm's own kinematics (`/probe/pose_kinematic`, what a real robot knows),
//! interpolated to each frame's instant. The truth labels a pixel by the anatomy at the frame's
//! instant (the liver moves with breathing), without the probe's compression of the tissue under it;
//! coverage compares with the structure at end-exhale.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;
use sono_decide::Task;
use sono_imaging::anatomy::{AnatomyState, PatientAnatomy};
use sono_imaging::bmode::ImagingConfig;
use sono_imaging::reconstruct::export::{
    Rgb, SliceAxis, slice_picture, surface_picture, write_nrrd_u8,
};
use sono_imaging::reconstruct::surface::SurfaceMesh;
use sono_imaging::reconstruct::{Compounding, Coverage, Reconstruction, VoxelGrid, coverage};
use sono_imaging::tissue::Label;
use sono_policies::liver::{LIVER_CLASS, LiverPerception, LiverReading};
use sono_record::messages::{Pixels, Sample, s_from_ns};
use sono_record::reader::Episode;
use sono_record::schema;
use sono_sim::subject::Subject;

use crate::scenario::resolve_subject;

pub mod structure;
pub use structure::{
    ReconstructionCloud, StructureReconstruction, probe_image, structure_of, truth_mask,
};

/// Where a pixel's structure label comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelSource {
    /// The subject's true anatomy at the pixel's world point (the frame's label map, regenerated).
    #[default]
    Truth,
    /// The shipped liver perception's organ segmentation of the recorded image (liver episodes).
    Model,
}

impl std::str::FromStr for LabelSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "truth" => Ok(Self::Truth),
            "model" => Ok(Self::Model),
            _ => Err(format!("unknown label source `{s}` (truth or model)")),
        }
    }
}

/// How an episode is reconstructed.
#[derive(Clone, Debug, PartialEq)]
pub struct ReconstructOptions {
    pub voxel_m: f64,
    pub compounding: Compounding,
    pub labels: LabelSource,
    /// Taubin smoothing pairs on the surface.
    pub smoothing_iterations: usize,
}

impl Default for ReconstructOptions {
    fn default() -> Self {
        Self {
            voxel_m: 0.003,
            compounding: Compounding::Nearest,
            labels: LabelSource::Truth,
            smoothing_iterations: 10,
        }
    }
}

/// The common carotid as reconstructed, against the true vessel.
#[derive(Clone, Debug, Serialize)]
pub struct CarotidReport {
    /// Along the neck (world x) over which the reconstruction holds common carotid: the number of
    /// voxel slabs across the neck that hold any, times the voxel (mm).
    pub reconstructed_length_mm: f64,
    /// From the clavicle to the start of the bulb (mm).
    pub true_length_mm: f64,
    /// Distance from each such slab's centroid (in the y-z plane) to the true centreline there (mm).
    pub centreline_error_mean_mm: f64,
    pub centreline_error_max_mm: f64,
}

/// What the reconstruction measured, and of what (the `metrics.json` of `reconstruct`).
#[derive(Clone, Debug, Serialize)]
pub struct ReconstructionReport {
    pub episode: PathBuf,
    pub task: String,
    pub subject: String,
    /// The structure followed: `liver` or `common_carotid`.
    pub structure: String,
    pub label_source: LabelSource,
    pub compounding: Compounding,
    pub voxel_mm: f64,
    pub slice_thickness_mm: f64,
    /// Every how many pixels a frame is sampled along each image axis.
    pub pixel_stride: usize,
    pub grid_dims: [usize; 3],
    /// The corner of voxel (0, 0, 0) with the smallest coordinates (world, m).
    pub grid_origin_m: [f64; 3],
    /// Voxels imaged, and in the structure with its cavities filled (`structure.nrrd`'s 1 and 2 are
    /// the imaged voxels outside the structure and the structure).
    pub imaged_voxels: usize,
    pub structure_voxels: usize,
    pub frames_used: usize,
    /// Frames outside the tracked poses' time span (left out).
    pub frames_without_pose: usize,
    /// From the first frame to the last (simulated s).
    pub frames_span_s: f64,
    pub coverage: Coverage,
    pub surface_triangles: usize,
    /// The smoothed surface's enclosed volume (ml), and over the true volume (the paper's ratio from
    /// its mesh).
    pub surface_volume_ml: f64,
    pub surface_volume_ratio: f64,
    pub carotid: Option<CarotidReport>,
    /// Wall time: reading the episode, compounding (labels included), the surface and metrics (s).
    pub read_s: f64,
    pub compound_s: f64,
    pub surface_s: f64,
}

/// The reconstruction and what it measured.
#[derive(Debug)]
pub struct EpisodeReconstruction {
    pub reconstruction: Reconstruction,
    /// The structure with its cavities filled: what the surface and the label volume show.
    pub structure_filled: Vec<bool>,
    /// The true structure at end-exhale on the same grid (voxel centres in it).
    pub truth: Vec<bool>,
    pub surface: SurfaceMesh,
    pub report: ReconstructionReport,
}

/// The recorded probe poses, in time order: the arm's kinematics, or the simulation's pose where an
/// episode has no kinematic one.
#[derive(Clone, Debug)]
pub struct Track(Vec<(f64, Isometry3<f64>)>);

impl Track {
    pub fn of(episode: &Episode) -> Result<Self> {
        let pick = |kinematic: bool| -> Vec<(f64, Isometry3<f64>)> {
            episode
                .samples
                .iter()
                .filter_map(|(t, s)| match s {
                    Sample::ProbePoseKinematic(p) if kinematic => Some((s_from_ns(*t), *p)),
                    Sample::ProbePose(p) if !kinematic => Some((s_from_ns(*t), *p)),
                    _ => None,
                })
                .collect()
        };
        let mut poses = pick(true);
        if poses.is_empty() {
            poses = pick(false);
        }
        if poses.is_empty() {
            bail!(
                "{}: no probe pose recorded (/probe/pose_kinematic or /probe/pose)",
                episode.path.display()
            );
        }
        poses.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(Self(poses))
    }

    /// The pose at `t_s`, interpolated between the recorded ones; `None` outside their span.
    pub fn at(&self, t_s: f64) -> Option<Isometry3<f64>> {
        let v = &self.0;
        let i = v.partition_point(|(t, _)| *t < t_s);
        if i < v.len() && (v[i].0 - t_s).abs() < 1e-9 {
            return Some(v[i].1);
        }
        if i == 0 || i >= v.len() {
            return None;
        }
        let ((t0, a), (t1, b)) = (v[i - 1], v[i]);
        let f = (t_s - t0) / (t1 - t0);
        let translation = a.translation.vector.lerp(&b.translation.vector, f);
        let rotation = a.rotation.slerp(&b.rotation, f);
        Some(Isometry3::from_parts(translation.into(), rotation))
    }
}

/// The grid over the true structure and everything the frames image.
pub(crate) fn grid_for(
    task: Task,
    subject: &Subject,
    anatomy: &PatientAnatomy,
    corners: &[Point3<f64>],
    voxel_m: f64,
) -> VoxelGrid {
    if task == Task::Liver {
        return VoxelGrid::over_abdomen(subject, voxel_m);
    }
    // The carotid: the imaged region and the common carotid from the clavicle to the bifurcation.
    let neck = &anatomy.neck;
    let frame = anatomy.frame(&AnatomyState::default()).neck;
    let (x0, x1) = (subject.torso.clavicle_x_m, neck.bifurcation_x_m());
    let mut lo = Point3::from(Vector3::repeat(f64::INFINITY));
    let mut hi = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
    let mut grow = |p: &Point3<f64>, margin: f64| {
        lo = lo.inf(&(p - Vector3::repeat(margin)));
        hi = hi.sup(&(p + Vector3::repeat(margin)));
    };
    let n = ((x1 - x0) / voxel_m).ceil().max(1.0) as usize;
    for s in 0..=n {
        let x = x0 + (x1 - x0) * s as f64 / n as f64;
        if let Some(section) = neck.carotid(x, &frame) {
            grow(&section.axis_m, 0.015);
        }
    }
    for c in corners {
        grow(c, voxel_m);
    }
    VoxelGrid::covering(lo, hi, voxel_m)
}

/// The image's scanned-region corners in the probe frame (for the grid's extent).
fn image_corners(c: &ImagingConfig) -> Vec<Point3<f64>> {
    let (w, h) = (c.width_px, c.height_px);
    [
        (0, 0),
        (w - 1, 0),
        (0, h - 1),
        (w - 1, h - 1),
        (w / 2, h - 1),
    ]
    .iter()
    .map(|&(u, v)| c.pixel_point(u, v))
    .collect()
}

/// Reconstructs the episode at `path`.
pub fn reconstruct_episode(
    path: &Path,
    options: &ReconstructOptions,
) -> Result<EpisodeReconstruction> {
    let started = Instant::now();
    if !(options.voxel_m > 0.0 && options.voxel_m.is_finite()) {
        bail!("the voxel size must be positive, not {}", options.voxel_m);
    }
    let episode = Episode::open_topics(
        path,
        &[
            schema::ULTRASOUND.topic,
            schema::PROBE_POSE_KINEMATIC.topic,
            schema::PROBE_POSE.topic,
        ],
    )?;
    let meta = &episode.meta;
    let task: Task = meta.task.parse().map_err(|e| {
        anyhow::anyhow!(
            "{}: {e}: the episode has no structure to reconstruct",
            path.display()
        )
    })?;
    let (_, structure_name) = structure_of(task);
    let subject = resolve_subject(&meta.subject, Some(&meta.split), meta.subject_seed)
        .with_context(|| format!("{}: subject `{}`", path.display(), meta.subject))?;
    let config = probe_image(&meta.probe).with_context(|| path.display().to_string())?;
    let perception = match options.labels {
        LabelSource::Truth => None,
        LabelSource::Model if task != Task::Liver => bail!(
            "{}: the segmentation model reads liver frames; this is a `{}` episode (use --labels truth)",
            path.display(),
            meta.task
        ),
        LabelSource::Model => Some(LiverPerception::shipped()?),
    };
    let track = Track::of(&episode)?;
    let frames: Vec<(f64, &sono_record::messages::Image)> = episode
        .samples
        .iter()
        .filter_map(|(t, s)| match s {
            Sample::Ultrasound(image) => Some((s_from_ns(*t), image)),
            _ => None,
        })
        .collect();
    if frames.is_empty() {
        bail!("{}: no ultrasound frame recorded", path.display());
    }
    let read_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let anatomy = PatientAnatomy::new(&subject);
    let image_corners = image_corners(&config);
    let corners: Vec<Point3<f64>> = frames
        .iter()
        .filter_map(|(t, _)| track.at(*t))
        .flat_map(|pose| image_corners.iter().map(move |p| pose * p))
        .collect();
    let grid = grid_for(task, &subject, &anatomy, &corners, options.voxel_m);
    let truth_started = Instant::now();
    let mut s =
        StructureReconstruction::on_grid(task, anatomy, config.clone(), grid, options.compounding);
    let truth_s = truth_started.elapsed().as_secs_f64();
    let (mut used, mut without_pose) = (0usize, 0usize);
    for (t_s, image) in &frames {
        let Pixels::Mono8(pixels) = &image.pixels else {
            bail!(
                "{}: the ultrasound frame at {t_s:.3} s is not 8-bit grey",
                path.display()
            );
        };
        let (w, h) = (image.width as usize, image.height as usize);
        if !s.fits(w, h, pixels) {
            bail!(
                "{}: the ultrasound frame at {t_s:.3} s is {w} x {h}; probe `{}` forms {} x {}",
                path.display(),
                meta.probe,
                config.width_px,
                config.height_px
            );
        }
        let Some(pose) = track.at(*t_s) else {
            without_pose += 1;
            continue;
        };
        match &perception {
            None => s.insert_recorded(w, h, pixels, *t_s, &pose),
            Some(model) => {
                let reading = model.read(pixels, w, h);
                s.insert_segmented(
                    w,
                    h,
                    pixels,
                    |k| reading.class_at(k, w, h) == LIVER_CLASS,
                    &pose,
                )
            }
        };
        used += 1;
    }
    let compound_s = started.elapsed().as_secs_f64() - truth_s;

    let started = Instant::now();
    let structure_filled = s.reconstruction.structure_filled();
    let cov = s.coverage_with(&structure_filled);
    let r = &s.reconstruction;
    let surface = SurfaceMesh::of_mask(&r.grid, &structure_filled, options.smoothing_iterations);
    let surface_volume_m3 = surface.volume_m3();
    let carotid = (task == Task::Carotid)
        .then(|| carotid_report(&r.grid, &structure_filled, &subject, s.anatomy()));
    let surface_s = truth_s + started.elapsed().as_secs_f64();
    let span = frames.last().map_or(0.0, |f| f.0) - frames[0].0;
    let report = ReconstructionReport {
        episode: path.to_path_buf(),
        task: meta.task.clone(),
        subject: meta.subject.clone(),
        structure: structure_name.into(),
        label_source: options.labels,
        compounding: options.compounding,
        voxel_mm: options.voxel_m * 1e3,
        slice_thickness_mm: r.slice_thickness_m * 1e3,
        pixel_stride: r.pixel_stride(&config),
        grid_dims: r.grid.dims,
        grid_origin_m: [r.grid.origin_m.x, r.grid.origin_m.y, r.grid.origin_m.z],
        imaged_voxels: r.imaged().iter().filter(|&&i| i).count(),
        structure_voxels: structure_filled.iter().filter(|&&s| s).count(),
        frames_used: used,
        frames_without_pose: without_pose,
        frames_span_s: span,
        coverage: cov,
        surface_triangles: surface.triangles.len(),
        surface_volume_ml: surface_volume_m3 * 1e6,
        surface_volume_ratio: if cov.true_volume_m3 > 0.0 {
            surface_volume_m3 / cov.true_volume_m3
        } else {
            0.0
        },
        carotid,
        read_s,
        compound_s,
        surface_s,
    };
    let (reconstruction, truth) = s.into_parts();
    Ok(EpisodeReconstruction {
        reconstruction,
        structure_filled,
        truth,
        surface,
        report,
    })
}

/// The coverage of `subject`'s true liver by `r`.
pub fn liver_coverage(subject: &Subject, r: &Reconstruction) -> Coverage {
    let truth = truth_mask(&PatientAnatomy::new(subject), &r.grid, Label::Liver);
    coverage(r, &truth, &r.structure_filled())
}

/// Voxel size of a live reconstruction (m).
pub const LIVE_VOXEL_M: f64 = 0.003;

/// A reconstruction that grows as a liver decision maker reads frames: each frame it reads,
/// labelled by its own segmentation, through the pose it sensed (shared, so that the evaluation or
/// the app reads it while the decision maker writes).
#[derive(Clone, Debug)]
pub struct LiveReconstruction {
    image: ImagingConfig,
    inner: std::sync::Arc<std::sync::Mutex<Reconstruction>>,
}

impl LiveReconstruction {
    /// Over `subject`'s abdomen at [`LIVE_VOXEL_M`], for frames of `probe` (an asset name).
    pub fn over_abdomen(subject: &Subject, probe: &str) -> Result<Self> {
        let image = probe_image(probe)?;
        let r = Reconstruction::new(
            VoxelGrid::over_abdomen(subject, LIVE_VOXEL_M),
            image.slice_thickness_m(),
        );
        Ok(Self {
            image,
            inner: std::sync::Arc::new(std::sync::Mutex::new(r)),
        })
    }

    /// Adds a `width x height` frame read as `reading`, seen from `world_from_probe` (a frame of
    /// another size than the probe's is left out).
    pub fn insert(
        &self,
        pixels: &[u8],
        width: usize,
        height: usize,
        reading: &LiverReading,
        world_from_probe: &Isometry3<f64>,
    ) {
        if (width, height) != (self.image.width_px, self.image.height_px) {
            return;
        }
        self.lock().insert(
            &self.image,
            pixels,
            |k, _| reading.class_at(k, width, height) == LIVER_CLASS,
            world_from_probe,
        );
    }

    /// The reconstruction as it stands.
    pub fn lock(&self) -> std::sync::MutexGuard<'_, Reconstruction> {
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// The common carotid's reconstructed length and centreline against the truth: slab by slab across
/// the neck (world x), up to the start of the bulb.
fn carotid_report(
    grid: &VoxelGrid,
    structure: &[bool],
    subject: &Subject,
    anatomy: &PatientAnatomy,
) -> CarotidReport {
    let neck = &anatomy.neck;
    let frame = anatomy.frame(&AnatomyState::default()).neck;
    let bulb_x_m = neck.bifurcation_x_m() - sono_imaging::neck::BULB_LENGTH_M;
    let [nx, ny, nz] = grid.dims;
    let mut errors = Vec::new();
    for i in 0..nx {
        let x = grid.origin_m.x + (i as f64 + 0.5) * grid.voxel_m;
        if x > bulb_x_m {
            continue;
        }
        let (mut sum, mut n) = (Vector3::zeros(), 0usize);
        for k in 0..nz {
            for j in 0..ny {
                let v = (k * ny + j) * nx + i;
                if structure[v] {
                    sum += grid.centre(v).coords;
                    n += 1;
                }
            }
        }
        if n == 0 {
            continue;
        }
        let centroid = sum / n as f64;
        if let Some(section) = neck.carotid(x, &frame) {
            let d = Vector3::new(
                0.0,
                centroid.y - section.axis_m.y,
                centroid.z - section.axis_m.z,
            );
            errors.push(d.norm() * 1e3);
        }
    }
    let mean = if errors.is_empty() {
        f64::NAN
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    CarotidReport {
        reconstructed_length_mm: errors.len() as f64 * grid.voxel_m * 1e3,
        true_length_mm: (bulb_x_m - subject.torso.clavicle_x_m).max(0.0) * 1e3,
        centreline_error_mean_mm: mean,
        centreline_error_max_mm: errors.iter().copied().fold(f64::NAN, f64::max),
    }
}

fn create(path: &Path) -> Result<BufWriter<File>> {
    Ok(BufWriter::new(File::create(path).with_context(|| {
        format!("cannot create {}", path.display())
    })?))
}

/// Voxel values of `structure.nrrd`.
pub const NOT_IMAGED: u8 = 0;
pub const IMAGED: u8 = 1;
pub const STRUCTURE: u8 = 2;

/// Writes `intensity.nrrd`, `structure.nrrd` ([`NOT_IMAGED`], [`IMAGED`], [`STRUCTURE`]),
/// `surface.ply`, `metrics.json` and `slices.png` into `out` (created if need be).
pub fn write_outputs(e: &EpisodeReconstruction, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let r = &e.reconstruction;
    let report = &e.report;
    let fields = [
        ("episode", report.episode.display().to_string()),
        ("structure", report.structure.clone()),
        (
            "label_source",
            format!("{:?}", report.label_source).to_lowercase(),
        ),
        (
            "frame",
            "world: x head, y patient's right, z up (RAS = y, z, x)".to_string(),
        ),
    ];
    let intensity = r.intensity();
    let grey: Vec<u8> = intensity
        .iter()
        .map(|g| g.map_or(0, |g| g.round().clamp(0.0, 255.0) as u8))
        .collect();
    let path = out.join("intensity.nrrd");
    write_nrrd_u8(
        create(&path)?,
        &r.grid,
        &grey,
        "compounded B-mode grey level (0 where not imaged)",
        &fields,
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    let imaged = r.imaged();
    let labels: Vec<u8> = imaged
        .iter()
        .zip(&e.structure_filled)
        .map(|(&i, &s)| match (i, s) {
            (_, true) => STRUCTURE,
            (true, false) => IMAGED,
            (false, false) => NOT_IMAGED,
        })
        .collect();
    let path = out.join("structure.nrrd");
    write_nrrd_u8(
        create(&path)?,
        &r.grid,
        &labels,
        "0 not imaged, 1 imaged, 2 the structure (cavities filled)",
        &fields,
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    let path = out.join("surface.ply");
    e.surface
        .write_ply(create(&path)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    let path = out.join("metrics.json");
    std::fs::write(&path, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    let path = out.join("slices.png");
    slices_png(e, &intensity)
        .save(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The three slices through the structure's centroid (the grid's centre if there is none) side by
/// side, and the surface from above below them.
fn slices_png(e: &EpisodeReconstruction, intensity: &[Option<f32>]) -> image::RgbImage {
    let r = &e.reconstruction;
    let grid = &r.grid;
    let [nx, ny, nz] = grid.dims;
    let (mut sum, mut n) = ([0usize; 3], 0usize);
    for (v, _) in e.structure_filled.iter().enumerate().filter(|(_, s)| **s) {
        let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
        sum = [sum[0] + i, sum[1] + j, sum[2] + k];
        n += 1;
    }
    let at = if n == 0 {
        [nx / 2, ny / 2, nz / 2]
    } else {
        sum.map(|s| s / n)
    };
    let tint = [220, 90, 40];
    let scale = 2;
    let pictures = [
        (SliceAxis::X, at[0]),
        (SliceAxis::Y, at[1]),
        (SliceAxis::Z, at[2]),
    ]
    .map(|(axis, index)| {
        slice_picture(
            grid,
            intensity,
            &e.structure_filled,
            &e.truth,
            axis,
            index,
            scale,
            tint,
        )
    });
    let top = surface_picture(&e.surface, grid, scale);
    let gap = 8;
    let width = pictures.iter().map(|p| p.width).sum::<usize>() + gap * 2;
    let row_h = pictures.iter().map(|p| p.height).max().unwrap_or(0);
    let mut img = image::RgbImage::new(
        width.max(top.width) as u32,
        (row_h + gap + top.height) as u32,
    );
    let mut blit = |p: &Rgb, x0: usize, y0: usize| {
        for y in 0..p.height {
            for x in 0..p.width {
                let i = (y * p.width + x) * 3;
                img.put_pixel(
                    (x0 + x) as u32,
                    (y0 + y) as u32,
                    image::Rgb([p.pixels[i], p.pixels[i + 1], p.pixels[i + 2]]),
                );
            }
        }
    };
    let mut x = 0;
    for p in &pictures {
        blit(p, x, 0);
        x += p.width + gap;
    }
    blit(&top, 0, row_h + gap);
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use sono_record::messages::Image;
    use sono_record::writer::{EpisodeMeta, EpisodeResult, EpisodeWriter, RecorderConfig};

    const PROBE: &str = "curvilinear_c5_2";

    fn default_subject() -> Subject {
        Subject::load(&sono_sim::assets::subject("default")).unwrap()
    }

    /// One breath of `subject` (s).
    fn breath_s(subject: &Subject) -> f64 {
        60.0 / subject.breathing.rate_per_min
    }

    /// [`crate::views::right_lobe_sweep`] of the default subject, 5 mm a frame, one frame a breath.
    fn sweep_frames(
        frames: usize,
    ) -> Vec<(f64, sono_imaging::bmode::UltrasoundFrame, Isometry3<f64>)> {
        let subject = default_subject();
        crate::views::right_lobe_sweep(&subject, PROBE, frames, 0.005, breath_s(&subject)).unwrap()
    }

    /// [`sweep_frames`] recorded with the kinematic pose of each frame.
    fn record_sweep(path: &Path, frames: usize) {
        let meta = EpisodeMeta {
            task: "liver".into(),
            subject: "default".into(),
            split: "preset".into(),
            probe: PROBE.into(),
            ..EpisodeMeta::default()
        };
        let mut w = EpisodeWriter::create(path, &meta, RecorderConfig::default()).unwrap();
        let mut end_s = 0.0;
        for (t_s, frame, world_from_probe) in sweep_frames(frames) {
            let t_ns = sono_record::messages::ns_from_s(t_s);
            w.write(t_ns, &Sample::ProbePoseKinematic(world_from_probe))
                .unwrap();
            w.write(
                t_ns,
                &Sample::Ultrasound(Image {
                    width: frame.width as u32,
                    height: frame.height as u32,
                    pixels: Pixels::Mono8(frame.pixels),
                }),
            )
            .unwrap();
            end_s = t_s;
        }
        w.finish(&EpisodeResult {
            success: true,
            duration_s: end_s,
            notes: String::new(),
        })
        .unwrap();
    }

    #[test]
    fn a_recorded_sweep_is_reconstructed_and_its_volume_reads_back_in_pynrrd() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sweep.mcap");
        record_sweep(&path, 24);
        let period_s = breath_s(&default_subject());
        let options = ReconstructOptions {
            voxel_m: 0.004,
            ..ReconstructOptions::default()
        };
        let e = reconstruct_episode(&path, &options).unwrap();
        let r = &e.report;
        assert_eq!((r.frames_used, r.frames_without_pose), (24, 0));
        assert!((r.frames_span_s - 23.0 * period_s).abs() < 1e-6);
        let c = &r.coverage;
        // A litre and a half of liver, of which the 12 cm strip of slices images a part; what was
        // imaged is reconstructed, and little else.
        assert!((0.8e-3..2.5e-3).contains(&c.true_volume_m3), "{c:?}");
        assert!((0.03..0.5).contains(&c.imaged_share), "{c:?}");
        assert!(c.precision > 0.9, "{c:?}");
        assert!(
            c.volume_ratio > 0.6 * c.imaged_share && c.volume_ratio < 1.1 * c.imaged_share,
            "{c:?}"
        );
        assert!(c.filled_volume_ratio >= c.volume_ratio);
        assert!(r.surface_triangles > 100);
        assert!(
            (r.surface_volume_ratio / c.filled_volume_ratio - 1.0).abs() < 0.25,
            "the surface encloses about the filled structure: {} vs {}",
            r.surface_volume_ratio,
            c.filled_volume_ratio
        );

        let out = dir.path().join("out");
        write_outputs(&e, &out).unwrap();
        for f in [
            "intensity.nrrd",
            "structure.nrrd",
            "surface.ply",
            "metrics.json",
            "slices.png",
        ] {
            assert!(out.join(f).is_file(), "{f} written");
        }
        let metrics: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(metrics["structure"], "liver");
        assert_eq!(metrics["label_source"], "truth");

        // The independent reader.
        let read = crate::read_with_python(
            "read_nrrd.py",
            "nrrd, numpy",
            "pynrrd",
            &out.join("structure.nrrd"),
        );
        let grid = &e.reconstruction.grid;
        assert_eq!(read["sizes"], serde_json::json!(grid.dims));
        assert_eq!(read["shape"], serde_json::json!(grid.dims));
        assert_eq!(read["dtype"], "uint8");
        assert_eq!(read["space"], "right-anterior-superior");
        let v_mm = grid.voxel_m * 1e3;
        for (axis, direction) in [[0.0, 0.0, v_mm], [v_mm, 0.0, 0.0], [0.0, v_mm, 0.0]]
            .iter()
            .enumerate()
        {
            for (k, want) in direction.iter().enumerate() {
                let got = read["directions_mm"][axis][k].as_f64().unwrap();
                assert!((got - want).abs() < 1e-9, "axis {axis}: {got} vs {want}");
            }
        }
        // The origin is voxel (0, 0, 0)'s centre in the world frame, as RAS millimetres.
        let centre = grid.centre(0);
        let want = [centre.y, centre.z, centre.x].map(|c| c * 1e3);
        for (k, want) in want.iter().enumerate() {
            let got = read["origin_mm"][k].as_f64().unwrap();
            assert!((got - want).abs() < 1e-9, "origin {k}: {got} vs {want}");
        }
        let count = |value: u8| read["counts"][value.to_string()].as_u64().unwrap_or(0) as usize;
        assert_eq!(count(STRUCTURE), r.structure_voxels);
        assert_eq!(count(IMAGED) + count(STRUCTURE), {
            let imaged = e.reconstruction.imaged();
            imaged
                .iter()
                .zip(&e.structure_filled)
                .filter(|(i, s)| **i || **s)
                .count()
        });
        let v = (3 * grid.dims[1] + 2) * grid.dims[0] + 1;
        let want = if e.structure_filled[v] {
            STRUCTURE
        } else {
            u8::from(e.reconstruction.imaged()[v])
        };
        assert_eq!(read["value_at_1_2_3"].as_u64(), Some(u64::from(want)));
    }

    #[test]
    fn the_structure_grows_frame_by_frame_and_its_cloud_shows_what_is_left() {
        use sono_imaging::reconstruct::surface_voxels;
        let subject = default_subject();
        let mut live = StructureReconstruction::new(Task::Liver, &subject, PROBE, 0.004).unwrap();
        let dims = live.reconstruction.grid.dims;
        let empty = live.cloud();
        assert!(empty.surface.is_empty() && empty.frames == 0, "{empty:?}");
        assert!(empty.coverage.imaged_share.abs() < f64::EPSILON);
        assert_eq!(
            empty.unimaged.len(),
            surface_voxels(live.truth(), dims).len()
        );
        // The same frames labelled by their label maps (live) and by the anatomy (recorded).
        let mut recorded = live.clone();
        let mut last = empty.clone();
        for (i, (t_s, f, pose)) in sweep_frames(12).iter().enumerate() {
            assert!(live.insert_labelled(f.width, f.height, &f.pixels, &f.labels, pose));
            assert!(recorded.insert_recorded(f.width, f.height, &f.pixels, *t_s, pose));
            if i % 4 == 3 {
                // Each stretch of the sweep images more, reconstructs more and leaves less.
                let c = live.cloud();
                assert!(
                    c.coverage.imaged_share > last.coverage.imaged_share,
                    "{:?}",
                    c.coverage
                );
                assert!(c.surface.len() > last.surface.len());
                assert!(c.unimaged.len() < last.unimaged.len());
                assert_eq!(c.frames, i + 1);
                last = c;
            }
        }
        let (l, r) = (live.coverage(), recorded.coverage());
        assert!(l.precision > 0.9, "{l:?}");
        // The same voxels are imaged. The label maps know the ribs' acoustic shadows (the liver
        // behind a rib is not seen: `RibShadow`), the anatomy at a point does not: the label maps
        // reconstruct less of the liver (measured: ratio 0.310 against 0.368).
        assert!((l.imaged_share - r.imaged_share).abs() < 1e-12);
        assert!(
            l.volume_ratio < r.volume_ratio && l.volume_ratio > 0.7 * r.volume_ratio,
            "{l:?} vs {r:?}"
        );
        // A frame of another probe's size adds nothing.
        let pose = Isometry3::identity();
        assert!(!live.insert_labelled(10, 10, &[0; 100], &[0; 100], &pose));
        assert!(!live.insert_recorded(10, 10, &[0; 100], 0.0, &pose));
        assert_eq!(live.reconstruction.frames, 12);
        live.clear();
        let cleared = live.cloud();
        assert!(cleared.surface.is_empty() && cleared.frames == 0);
        assert_eq!(cleared.unimaged.len(), empty.unimaged.len());
    }

    #[test]
    fn the_segmentation_model_labels_the_same_sweep_and_bad_episodes_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sweep.mcap");
        record_sweep(&path, 12);
        let model = reconstruct_episode(
            &path,
            &ReconstructOptions {
                voxel_m: 0.004,
                labels: LabelSource::Model,
                ..ReconstructOptions::default()
            },
        )
        .unwrap();
        let truth = reconstruct_episode(
            &path,
            &ReconstructOptions {
                voxel_m: 0.004,
                ..ReconstructOptions::default()
            },
        )
        .unwrap();
        let (m, t) = (&model.report.coverage, &truth.report.coverage);
        assert_eq!(model.report.label_source, LabelSource::Model);
        // The same frames image the same voxels; the model's liver is mostly the true one (its
        // segmentation is weaker than the truth: README, liver perception).
        assert!((m.imaged_share - t.imaged_share).abs() < 1e-12);
        assert!(m.precision > 0.6, "{m:?}");
        assert!(m.volume_ratio > 0.3 * t.volume_ratio, "{m:?} vs {t:?}");
        // Not an episode: the error names the file.
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"not an mcap").unwrap();
        let err = format!(
            "{:#}",
            reconstruct_episode(&junk, &ReconstructOptions::default()).unwrap_err()
        );
        assert!(err.contains("junk.mcap"), "{err}");
        // A zero voxel is refused.
        let err = reconstruct_episode(
            &path,
            &ReconstructOptions {
                voxel_m: 0.0,
                ..ReconstructOptions::default()
            },
        )
        .unwrap_err();
        assert!(err.to_string().contains("voxel"), "{err}");
    }
}
