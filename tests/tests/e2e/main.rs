//! The end-to-end scenarios, in one test binary (each module was its own binary: linking the whole stack
//! once instead of eleven times saves minutes of every CI run).

mod approach_clipped_the_chest;
mod collect;
mod contact_stability;
mod controllers;
mod determinism;
mod exercise;
mod faults;
mod force_indentation;
mod safety;
mod safety_properties;
mod teleop;
mod teleop_session;
