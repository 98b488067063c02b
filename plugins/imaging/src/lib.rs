//! # sono_imaging
//!
//! Synthetic B-mode ultrasound from the simulated patient, as plain Rust: procedural anatomy from the
//! subject ([`neck`]), tissue acoustics ([`tissue`]), a tissue-indexed scatterer field ([`speckle`]) and
//! linear-probe image formation with per-element coupling and tissue compression ([`bmode`]), with
//! per-frame ground truth (lumen centres and radii, bifurcation, label map, pixels per mm).
//! [`plugin::ImagingPlugin`] renders frames at their own rate (30 Hz) after the physics step.
//!
//! Status: the neck and the linear probe are here; the abdomen (liver, ribs, kidney), the curvilinear
//! probe and the RGB-D cameras are still to come.

pub mod bmode;
pub mod camera;
pub mod neck;
pub mod plugin;
pub mod speckle;
pub mod tissue;
pub mod views;

pub mod prelude {
    pub use crate::bmode::{
        FrameTruth, LinearImagingConfig, LumenTruth, ProbeView, UltrasoundFrame, render_linear,
    };
    pub use crate::neck::{NeckAnatomy, NeckState};
    pub use crate::plugin::{ImagingPlugin, LatestUltrasound, UltrasoundImager};
    pub use crate::speckle::ScatterField;
    pub use crate::tissue::{Label, Tissue};
}
