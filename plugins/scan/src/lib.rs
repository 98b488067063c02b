//! # sono_scan
//!
//! Scan tasks as plain Rust. [`sonographer::ScriptedSonographer`] is the demonstration source for
//! training: it sees privileged ground truth (where the artery is, whether the bifurcation is in view)
//! with a human's reaction delay, and acts only as a person in assist mode does, with a hand wrench on
//! the probe and a force target ([`sono_control::target::OperatorInput`]). [`liver`] visits the eight
//! liver standard planes the same way; both push through a [`hand::Hand`]. [`metrics`] scores a
//! carotid scan by the papers' criteria.

pub mod hand;
pub mod liver;
pub mod metrics;
pub mod sonographer;
pub mod status;
