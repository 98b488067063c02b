//! # sono_imaging
//!
//! Synthetic B-mode ultrasound and RGB-D cameras from the simulated patient, as plain Rust: procedural
//! anatomy from the subject ([`neck`], [`torso`], joined in [`anatomy`]), tissue acoustics ([`tissue`]),
//! a tissue-indexed scatterer field ([`speckle`]), linear and convex image formation with per-element
//! coupling and tissue compression ([`bmode`], which also samples the label map), the liver standard
//! planes ([`planes`]) and per-frame ground truth ([`truth`]: lumen centres and radii, bifurcation,
//! visible structures, plane class, intercostal flag, pixels per mm; for labels, metrics and the
//! scripted demonstrators, never for a policy's input), and wrist and overhead RGB-D cameras
//! ([`camera`], drawn by [`raster`]), the structural similarity of two frames ([`ssim`]), and 3-D
//! reconstruction from tracked frames with its coverage of the true anatomy ([`reconstruct`]).
//! [`plugin::ImagingPlugin`] renders frames at their own rate (30 Hz) after the physics step.

pub mod anatomy;
pub mod bmode;
pub mod camera;
pub mod neck;
pub mod planes;
pub mod plugin;
pub mod psf;
pub mod raster;
pub mod reconstruct;
pub mod speckle;
pub mod specular;
pub mod ssim;
pub mod tissue;
pub mod torso;
pub mod truth;
pub mod views;

pub mod prelude {
    pub use crate::anatomy::{AnatomyState, PatientAnatomy};
    pub use crate::bmode::{
        ArrayGeometry, BmodeRenderer, ImagingConfig, ProbeView, UltrasoundFrame,
    };
    pub use crate::neck::NeckAnatomy;
    pub use crate::plugin::{ImagingPlugin, LatestUltrasound, UltrasoundImager};
    pub use crate::speckle::ScatterField;
    pub use crate::tissue::{Label, Tissue};
    pub use crate::truth::{FrameTruth, LumenTruth};
}
