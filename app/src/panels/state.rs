//! The UI's own state, and what it follows each frame: the view (the replay's at its playhead, else the
//! simulation's newest), the task's score over it, and the held keys it forwards to the simulation.

use bevy::prelude::*;
use bevy_egui::EguiContexts;
use sono_scan::metrics::TaskScore;
use sono_scan::task::Task;

use super::{Link, ReplayState};
use crate::clock::RateMeter;
use crate::link::SimCommand;
use crate::scene::CurrentView;
use crate::ui_state::{Pickers, RunControls, SessionSettings};
use crate::view::Source;

/// Where the trainees' histories are (as `sonodojo-headless` keeps them).
pub const TRAINEES_DIR: &str = "out/trainees";

/// The UI's own state.
#[derive(Debug, Resource)]
pub struct UiState {
    pub pickers: Pickers,
    pub settings: SessionSettings,
    pub run: RunControls,
    pub show_labels: bool,
    /// Draw the policy's plan (3-D path, the artery's track on the image) and sampled plans.
    pub show_plan: bool,
    /// Draw the policy's segmentation over the ultrasound image.
    pub show_segmentation: bool,
    /// Draw the reconstruction in the 3-D view (the skin turns translucent).
    pub show_reconstruction: bool,
    pub fast_setup: bool,
    /// The task's score over the frames since the decision maker took the probe in contact (live) or
    /// up to the playhead (replay); none for a recording of an unknown task.
    pub score: Option<TaskScore>,
    score_index: u64,
    score_source: Source,
    pub frame_rate: RateMeter,
    pub frames: u64,
    keys: std::collections::BTreeSet<String>,
    /// The exercise picked, the trainee, the last attempt judged.
    pub trainer: crate::trainer::Trainer,
}

impl UiState {
    pub fn new(pickers: Pickers, settings: SessionSettings, paused: bool) -> Self {
        let trainer = crate::trainer::Trainer::new(
            &settings.operator,
            std::path::PathBuf::from(TRAINEES_DIR),
        );
        Self {
            pickers,
            settings,
            run: RunControls { paused, speed: 1.0 },
            show_labels: true,
            show_plan: true,
            show_segmentation: true,
            show_reconstruction: true,
            fast_setup: true,
            score: None,
            score_index: 0,
            score_source: Source::Starting,
            frame_rate: RateMeter::new(2.0),
            frames: 0,
            keys: Default::default(),
            trainer,
        }
    }
}

impl UiState {
    /// The exercise whose episode runs (picked in the trainer and applied), which the simulation
    /// coaches.
    pub fn coached_exercise(&self) -> Option<sono_scan::exercise::Exercise> {
        match &self.pickers.active.subject {
            crate::ui_state::SubjectPick::Exercise(name) => {
                self.trainer.exercise().filter(|e| e.name == *name).cloned()
            }
            _ => None,
        }
    }
}

/// The view for this frame: the replay's at its playback time, else the simulation's newest.
pub(super) fn pull_view(
    link: Res<Link>,
    mut replay: ResMut<ReplayState>,
    mut view: ResMut<CurrentView>,
    mut ui: ResMut<UiState>,
    time: Res<Time>,
) {
    let rs = &mut *replay;
    view.0 = match (&mut rs.replay, &mut rs.playback) {
        (Some(r), Some(p)) => {
            p.advance(time.delta_secs_f64(), r.start_s, r.end_s);
            let mut v = r.view_at(p.time_s);
            v.reconstruction = r.reconstruction_at(p.time_s);
            v.real_time_factor = if p.playing { p.speed } else { 0.0 };
            v
        }
        _ => link.0.latest(),
    };
    // The score: from the frames as they come (live), or over the episode up to the playhead (replay).
    let v = &view.0;
    let task = v.task.parse::<Task>().ok();
    if v.source != ui.score_source
        || v.ultrasound_index < ui.score_index
        || ui.score.as_ref().map(|s| s.task) != task
    {
        ui.score = task.map(TaskScore::new);
        ui.score_index = 0;
        ui.score_source = v.source.clone();
    }
    if v.ultrasound_index != ui.score_index {
        ui.score_index = v.ultrasound_index;
        match (&rs.replay, &rs.playback, task) {
            (Some(r), Some(p), Some(task)) => ui.score = Some(r.score_until(task, p.time_s)),
            // Live: scored from the hand-over in contact on, as the demonstrations are.
            (None, _, _) | (_, None, _) if v.started => {
                if let (Some(img), Some(score)) = (&v.ultrasound, ui.score.as_mut())
                    && let Some(truth) = &img.truth
                {
                    score.push(truth, img.width, img.time_s);
                }
            }
            _ => {}
        }
    }
}

/// The window's held keys go to the simulation (when no text field has the keyboard).
pub(super) fn keyboard(
    keys: Res<ButtonInput<KeyCode>>,
    mut contexts: EguiContexts,
    link: Res<Link>,
    mut ui: ResMut<UiState>,
) {
    let typing = contexts
        .ctx_mut()
        .map(|c| c.egui_wants_keyboard_input())
        .unwrap_or(false);
    let held: std::collections::BTreeSet<String> = if typing {
        Default::default()
    } else {
        keys.get_pressed().map(|k| format!("{k:?}")).collect()
    };
    if held != ui.keys {
        ui.keys = held.clone();
        link.0.send(SimCommand::Keys(held));
    }
}
