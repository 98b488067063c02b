//! The interactive app: the live session on a simulation thread, a Bevy window with the 3-D scene, and
//! egui panels. The pure parts (pacing, pickers, recording controls, replay) are tested without a
//! window.

pub mod clock;
pub mod cloud;
pub mod coach;
pub mod link;
pub mod panels;
pub mod reconstruction;
pub mod replay;
pub mod scene;
pub mod smoke;
pub mod trainer;
pub mod ui_state;
pub mod view;
