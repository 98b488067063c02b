//! `reconstruct`: an episode's 3-D reconstruction written out (the volumes as NRRD, the surface as PLY,
//! the metrics as JSON, slices and the surface from above as PNG).

use std::path::Path;

use anyhow::Result;
use sono_scan::reconstruct::{ReconstructOptions, reconstruct_episode, write_outputs};

/// Reconstructs `episode` into `out`; returns a one-line summary.
pub fn run(episode: &Path, options: &ReconstructOptions, out: &Path) -> Result<String> {
    let e = reconstruct_episode(episode, options)?;
    write_outputs(&e, out)?;
    let r = &e.report;
    let c = &r.coverage;
    let carotid = r.carotid.as_ref().map_or(String::new(), |k| {
        format!(
            "; common carotid {:.0} of {:.0} mm, centreline error {:.1} mm mean",
            k.reconstructed_length_mm, k.true_length_mm, k.centreline_error_mean_mm
        )
    });
    Ok(format!(
        "{}: {} frames over {:.1} s; {} ({:?} labels): volume ratio {:.3} ({:.3} filled, surface {:.3}), \
         {:.1} % of the true volume imaged, precision {:.3}{carotid}; {:.1} s to reconstruct; wrote {}",
        episode.display(),
        r.frames_used,
        r.frames_span_s,
        r.structure,
        r.label_source,
        c.volume_ratio,
        c.filled_volume_ratio,
        r.surface_volume_ratio,
        100.0 * c.imaged_share,
        c.precision,
        r.read_s + r.compound_s + r.surface_s,
        out.display()
    ))
}
