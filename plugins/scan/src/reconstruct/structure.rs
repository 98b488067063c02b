//! A task's structure (the liver, or the common carotid) reconstructed frame by frame, with its truth
//! at hand: the core that the `reconstruct` command fills from a recorded episode and that the app's
//! live and replay views grow as the probe scans ([`StructureReconstruction::cloud`] is what they
//! draw, its coverage what the score panel reports).
//!
//! A frame's pixels are labelled one of three ways: by the frame's own label map (a frame the
//! simulation just formed), by the subject's anatomy at each pixel's world point at the frame's
//! instant (a recorded frame, whose label map was not kept), or by a segmentation model.

use anyhow::{Context, Result};
use nalgebra::Isometry3;
use sono_decide::Task;
use sono_imaging::anatomy::{AnatomyCache, AnatomyState, PatientAnatomy};
use sono_imaging::bmode::ImagingConfig;
use sono_imaging::reconstruct::{
    Compounding, Coverage, Reconstruction, VoxelGrid, coverage, surface_voxels,
};
use sono_imaging::tissue::Label;
use sono_sim::probe::ProbeSpec;
use sono_sim::subject::Subject;

/// The structure a task follows, and its name in reports.
pub fn structure_of(task: Task) -> (Label, &'static str) {
    match task {
        Task::Liver => (Label::Liver, "liver"),
        Task::Carotid => (Label::CommonCarotid, "common_carotid"),
    }
}

/// The image a probe (an asset name) forms.
pub fn probe_image(probe: &str) -> Result<ImagingConfig> {
    let spec = ProbeSpec::load(&sono_sim::assets::probe(probe))
        .with_context(|| format!("probe `{probe}`"))?;
    Ok(ImagingConfig::for_probe(&spec))
}

/// What the 3-D view draws of a reconstruction, and its coverage.
#[derive(Clone, Debug, Default)]
pub struct ReconstructionCloud {
    pub task: Option<Task>,
    pub voxel_m: f64,
    /// The reconstructed structure's surface voxels: centre (world, m) and compounded grey level.
    pub surface: Vec<([f32; 3], u8)>,
    /// The true structure's surface voxels not imaged yet (what is left to scan).
    pub unimaged: Vec<[f32; 3]>,
    pub coverage: Coverage,
    pub frames: usize,
}

/// A task's structure reconstructed on a grid, with the structure's truth (at end-exhale) on it.
#[derive(Clone, Debug)]
pub struct StructureReconstruction {
    pub task: Task,
    pub label: Label,
    pub image: ImagingConfig,
    pub reconstruction: Reconstruction,
    anatomy: PatientAnatomy,
    truth: Vec<bool>,
}

impl StructureReconstruction {
    /// On the task's own grid at `voxel_m`: the liver's over the abdomen
    /// ([`VoxelGrid::over_abdomen`]), the carotid's around the common carotid from the clavicle to
    /// the bifurcation; frames of `probe` (an asset name).
    pub fn new(task: Task, subject: &Subject, probe: &str, voxel_m: f64) -> Result<Self> {
        let image = probe_image(probe)?;
        let anatomy = PatientAnatomy::new(subject);
        let grid = super::grid_for(task, subject, &anatomy, &[], voxel_m);
        Ok(Self::on_grid(
            task,
            anatomy,
            image,
            grid,
            Compounding::Nearest,
        ))
    }

    /// On `grid`, frames imaged with `image`.
    pub fn on_grid(
        task: Task,
        anatomy: PatientAnatomy,
        image: ImagingConfig,
        grid: VoxelGrid,
        compounding: Compounding,
    ) -> Self {
        let (label, _) = structure_of(task);
        let truth = truth_mask(&anatomy, &grid, label);
        let reconstruction =
            Reconstruction::with_compounding(grid, image.slice_thickness_m(), compounding);
        Self {
            task,
            label,
            image,
            reconstruction,
            anatomy,
            truth,
        }
    }

    /// Whether a frame of `width x height` pixels is one of this probe's (others are refused).
    pub fn fits(&self, width: usize, height: usize, pixels: &[u8]) -> bool {
        (width, height) == (self.image.width_px, self.image.height_px)
            && pixels.len() == width * height
    }

    /// Adds a frame labelled by its own label map (`labels`, row-major like `pixels`): a frame the
    /// simulation formed. False, and nothing added, for a frame of another size.
    pub fn insert_labelled(
        &mut self,
        width: usize,
        height: usize,
        pixels: &[u8],
        labels: &[u8],
        world_from_probe: &Isometry3<f64>,
    ) -> bool {
        if !self.fits(width, height, pixels) || labels.len() != pixels.len() {
            return false;
        }
        let label = self.label as u8;
        self.reconstruction.insert(
            &self.image,
            pixels,
            |k, _| labels[k] == label,
            world_from_probe,
        );
        true
    }

    /// Adds a frame recorded at `time_s`, labelled by the anatomy at each pixel's world point then
    /// (the breathing moves the liver; the probe's compression of the tissue under it is left out).
    /// False, and nothing added, for a frame of another size.
    pub fn insert_recorded(
        &mut self,
        width: usize,
        height: usize,
        pixels: &[u8],
        time_s: f64,
        world_from_probe: &Isometry3<f64>,
    ) -> bool {
        if !self.fits(width, height, pixels) {
            return false;
        }
        let frame = self.anatomy.frame(&AnatomyState {
            time_s,
            pressing_force_n: 0.0,
        });
        let cache = std::cell::RefCell::new(AnatomyCache::default());
        let (anatomy, label) = (&self.anatomy, self.label);
        self.reconstruction.insert(
            &self.image,
            pixels,
            |_, p| anatomy.tissue_at(p, &frame, &mut cache.borrow_mut()).1 == label,
            world_from_probe,
        );
        true
    }

    /// Adds a frame whose pixel `k` shows the structure where `shows(k)` (a segmentation model's
    /// reading). False, and nothing added, for a frame of another size.
    pub fn insert_segmented(
        &mut self,
        width: usize,
        height: usize,
        pixels: &[u8],
        shows: impl Fn(usize) -> bool,
        world_from_probe: &Isometry3<f64>,
    ) -> bool {
        if !self.fits(width, height, pixels) {
            return false;
        }
        self.reconstruction
            .insert(&self.image, pixels, |k, _| shows(k), world_from_probe);
        true
    }

    /// Forgets every frame (the truth is kept).
    pub fn clear(&mut self) {
        self.reconstruction.clear();
    }

    /// The true structure on the grid.
    pub fn truth(&self) -> &[bool] {
        &self.truth
    }

    pub fn anatomy(&self) -> &PatientAnatomy {
        &self.anatomy
    }

    /// The reconstruction and the truth mask.
    pub fn into_parts(self) -> (Reconstruction, Vec<bool>) {
        (self.reconstruction, self.truth)
    }

    /// The coverage of the truth, `filled` the structure with its cavities filled
    /// ([`Reconstruction::structure_filled`]).
    pub fn coverage_with(&self, filled: &[bool]) -> Coverage {
        coverage(&self.reconstruction, &self.truth, filled)
    }

    pub fn coverage(&self) -> Coverage {
        self.coverage_with(&self.reconstruction.structure_filled())
    }

    /// What the 3-D view draws: the structure's surface as reconstructed and the true surface not
    /// imaged yet.
    pub fn cloud(&self) -> ReconstructionCloud {
        let r = &self.reconstruction;
        let grid = &r.grid;
        let centre = |v: usize| {
            let c = grid.centre(v);
            [c.x as f32, c.y as f32, c.z as f32]
        };
        let structure = r.structure();
        let surface = surface_voxels(&structure, grid.dims)
            .into_iter()
            .map(|v| (centre(v), r.grey(v).map_or(0, |g| g.round() as u8)))
            .collect();
        let unimaged = surface_voxels(&self.truth, grid.dims)
            .into_iter()
            .filter(|&v| r.grey(v).is_none())
            .map(centre)
            .collect();
        ReconstructionCloud {
            task: Some(self.task),
            voxel_m: grid.voxel_m,
            surface,
            unimaged,
            coverage: self.coverage(),
            frames: r.frames,
        }
    }
}

/// Whether each voxel centre of `grid` lies in the structure `label` marks, at end-exhale.
pub fn truth_mask(anatomy: &PatientAnatomy, grid: &VoxelGrid, label: Label) -> Vec<bool> {
    let end_exhale = anatomy.frame(&AnatomyState::default());
    let mut cache = AnatomyCache::default();
    grid.mask(|p| anatomy.tissue_at(p, &end_exhale, &mut cache).1 == label)
}
