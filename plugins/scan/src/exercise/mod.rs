//! Trainer mode: exercises with a goal ([`spec`], data files in `assets/exercises/`), an attempt judged
//! with the evaluations' metrics ([`assess`]: a verdict per threshold with the reason), the expert's
//! ghost ([`ghost`]) and a debrief beside the recorded episode ([`debrief`]), and each trainee's
//! progress ([`history`]). [`run`] does an exercise without a window, with a headless [`trainee`]:
//! the scripted sonographer, or a deliberately bad operator. [`coach`] judges an attempt as it goes
//! (the app's live verdicts and hints).

pub mod assess;
pub mod coach;
pub mod debrief;
pub mod ghost;
pub mod history;
pub mod run;
pub mod spec;
pub mod trace;
pub mod trainee;

pub use spec::{Exercise, shipped};
