//! UltraDP (Chen et al.): a force-aware diffusion policy over ultrasound, the wrist RGB-D camera, the
//! probe pose and the contact wrench, planning chunks of pose increments and pressing forces, with
//! inference-time guidance that keeps the artery centred; and its behaviour-cloning baseline.
//!
//! - [`features`]: the observation and action vectors, their normalisation and the input ablations;
//! - [`data`]: demonstrations as training windows (two observations, sixteen actions);
//! - [`model`]: the denoiser and the BC network behind one trait, and the configuration a manifest
//!   stores;
//! - [`train`]: training with EMA, validation and checkpoints;
//! - [`policy`]: a trained chunk model as a decision maker, with guidance and the bifurcation stop.

pub mod data;
pub mod features;
pub mod model;
pub mod policy;
pub mod train;
