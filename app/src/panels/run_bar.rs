//! The top bar: the live episode's run controls (run/pause, single step, reset, speed, fast setup), the
//! camera presets, and replay (open an episode, back to live, the playhead and its speed).

use bevy::prelude::*;
use bevy_egui::egui::{self, Color32};

use super::ReplayState;
use super::UiState;
use crate::link::{SimCommand, SimLink};
use crate::replay::{Playback, Replay};
use crate::scene::{CameraPreset, OrbitCamera, WorldCamera};
use crate::ui_state::RunAction;

/// The top bar's contents.
pub(super) fn run_bar(
    ui: &mut egui::Ui,
    st: &mut UiState,
    link: &SimLink,
    replay: &mut ReplayState,
    cams: &mut Query<&mut OrbitCamera, With<WorldCamera>>,
) {
    ui.horizontal_wrapped(|ui| {
        if replay.replay.is_none() {
            run_controls(ui, st, link);
        }
        ui.separator();
        camera_presets(ui, cams);
        ui.separator();
        replay_picker(ui, st, link, replay);
    });
    playback(ui, replay);
}

/// Run or pause, a single step while paused, reset (applying the pickers), speed, fast setup.
fn run_controls(ui: &mut egui::Ui, st: &mut UiState, link: &SimLink) {
    let label = if st.run.paused {
        "▶ run"
    } else {
        "⏸ pause"
    };
    if ui.button(label).clicked()
        && let Some(c) = st.run.act(RunAction::TogglePause)
    {
        link.send(c);
    }
    if ui
        .add_enabled(st.run.paused, egui::Button::new("step 10 ms"))
        .clicked()
        && let Some(c) = st.run.act(RunAction::Step)
    {
        link.send(c);
    }
    let reset = if st.pickers.dirty() {
        "apply and reset"
    } else {
        "reset episode"
    };
    if ui.button(reset).clicked()
        && let Some(o) = st.pickers.apply(&st.settings)
    {
        link.send(SimCommand::Reset(Box::new(o)));
        link.send(SimCommand::Coach(st.coached_exercise().map(Box::new)));
    }
    ui.label("speed");
    let mut speed = st.run.speed;
    if ui
        .add(egui::Slider::new(&mut speed, 0.1..=8.0).logarithmic(true))
        .changed()
        && let Some(c) = st.run.act(RunAction::Speed(speed))
    {
        link.send(c);
    }
    if ui
        .checkbox(&mut st.fast_setup, "fast setup")
        .on_hover_text("calibration and approach as fast as the CPU allows")
        .changed()
    {
        link.send(SimCommand::FastSetup(st.fast_setup));
    }
}

/// The orbit camera's presets.
fn camera_presets(ui: &mut egui::Ui, cams: &mut Query<&mut OrbitCamera, With<WorldCamera>>) {
    ui.label("camera");
    if let Ok(mut orbit) = cams.single_mut() {
        for p in CameraPreset::ALL {
            if ui.selectable_label(orbit.preset == p, p.label()).clicked() {
                *orbit = OrbitCamera::preset(p);
            }
        }
    }
}

/// The episode to replay: its path, open (pausing the live episode), back to live.
fn replay_picker(ui: &mut egui::Ui, st: &mut UiState, link: &SimLink, replay: &mut ReplayState) {
    ui.label("replay");
    ui.add(egui::TextEdit::singleline(&mut replay.path_text).desired_width(180.0));
    if ui.button("open").clicked() {
        let path = std::path::PathBuf::from(replay.path_text.trim());
        match Replay::open(&path) {
            Ok(r) => {
                replay.playback = Some(Playback::new(r.start_s));
                replay.replay = Some(r);
                replay.error = None;
                // The live episode waits meanwhile ("run" resumes it).
                if !st.run.paused
                    && let Some(c) = st.run.act(RunAction::TogglePause)
                {
                    link.send(c);
                }
            }
            Err(e) => replay.error = Some(format!("{e:#}")),
        }
    }
    if replay.replay.is_some() && ui.button("back to live").clicked() {
        replay.replay = None;
        replay.playback = None;
    }
}

/// The open replay's play/pause, playhead and speed, and the last error opening one.
fn playback(ui: &mut egui::Ui, replay: &mut ReplayState) {
    if let (Some(r), Some(p)) = (&replay.replay, &mut replay.playback) {
        ui.horizontal(|ui| {
            if ui.button(if p.playing { "⏸" } else { "▶" }).clicked() {
                p.playing = !p.playing;
            }
            ui.add(
                egui::Slider::new(&mut p.time_s, r.start_s..=r.end_s.max(r.start_s + 1e-3))
                    .text("s")
                    .fixed_decimals(2),
            );
            ui.add(egui::Slider::new(&mut p.speed, 0.1..=4.0).text("x"));
            ui.label(format!(
                "{} frames, {:.1} s, {}",
                r.frames(),
                r.duration_s(),
                r.result.as_deref().unwrap_or("no result (cut short)")
            ));
        });
    }
    if let Some(e) = &replay.error {
        ui.colored_label(Color32::LIGHT_RED, e);
    }
}
