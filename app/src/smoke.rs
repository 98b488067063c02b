//! `--frames N --screenshot PATH`: render N frames, save a screenshot with Bevy's screenshot API, write
//! a report beside it (`PATH.json`: simulated time, steps, frame rate, panel rectangles) and exit.

use std::path::PathBuf;

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use serde::Serialize;

use crate::panels::{PanelRects, UiState};
use crate::scene::CurrentView;

#[derive(Resource, Debug, Clone)]
pub struct Smoke {
    pub frames: u64,
    pub screenshot: Option<PathBuf>,
    pub started: Option<std::time::Instant>,
    pub requested: bool,
    /// (wall, frames, sim s) at the first frame with the probe in contact.
    pub contact_at: Option<(std::time::Instant, u64, f64)>,
}

/// What the smoke run measured.
#[derive(Serialize, Debug, Clone)]
pub struct SmokeReport {
    pub frames: u64,
    pub wall_s: f64,
    pub frames_per_s: f64,
    /// Over the last 2 s (the status bar's figure).
    pub frames_per_s_recent: f64,
    /// From the first frame in contact to the end: the steady state after the fast setup.
    pub frames_per_s_in_contact: Option<f64>,
    pub real_time_factor_in_contact: Option<f64>,
    pub in_contact_wall_s: Option<f64>,
    pub sim_time_s: f64,
    pub sim_steps: u64,
    pub real_time_factor: f64,
    pub ultrasound_frames: u64,
    pub phase: String,
    pub window_px: [u32; 2],
    pub panels: PanelRects,
    pub error: Option<String>,
}

#[derive(Resource, Clone)]
struct PendingReport(SmokeReport, PathBuf);

#[derive(Debug)]
pub struct SmokePlugin(pub Smoke);

impl Plugin for SmokePlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(self.0.clone())
            .add_systems(Last, count_frames);
    }
}

fn count_frames(
    mut commands: Commands,
    mut smoke: ResMut<Smoke>,
    ui: Res<UiState>,
    view: Res<CurrentView>,
    rects: Res<PanelRects>,
    windows: Query<&Window>,
    mut exit: MessageWriter<AppExit>,
) {
    let started = *smoke.started.get_or_insert_with(std::time::Instant::now);
    let v = &view.0;
    if smoke.contact_at.is_none() && v.started {
        smoke.contact_at = Some((std::time::Instant::now(), ui.frames, v.time_s));
    }
    if ui.frames < smoke.frames || smoke.requested {
        return;
    }
    smoke.requested = true;
    let wall_s = started.elapsed().as_secs_f64();
    let steady = smoke.contact_at.map(|(w, f, t)| {
        let dw = w.elapsed().as_secs_f64().max(1e-9);
        (dw, (ui.frames - f) as f64 / dw, (v.time_s - t) / dw)
    });
    let report = SmokeReport {
        frames: ui.frames,
        wall_s,
        frames_per_s: ui.frames as f64 / wall_s.max(1e-9),
        frames_per_s_recent: ui.frame_rate.rate().unwrap_or(0.0),
        frames_per_s_in_contact: steady.map(|s| s.1),
        real_time_factor_in_contact: steady.map(|s| s.2),
        in_contact_wall_s: steady.map(|s| s.0),
        sim_time_s: v.time_s,
        sim_steps: v.step,
        real_time_factor: v.real_time_factor,
        ultrasound_frames: v.ultrasound_index,
        phase: v.phase.clone(),
        window_px: windows
            .iter()
            .next()
            .map_or([0, 0], |w| [w.physical_width(), w.physical_height()]),
        panels: *rects,
        error: v.error.clone(),
    };
    let Some(path) = smoke.screenshot.clone() else {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
        exit.write(AppExit::Success);
        return;
    };
    commands.insert_resource(PendingReport(report, path.clone()));
    commands
        .spawn(Screenshot::primary_window())
        .observe(save_and_exit);
}

fn save_and_exit(
    captured: On<ScreenshotCaptured>,
    pending: Option<Res<PendingReport>>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(pending) = pending else { return };
    let (report, path) = (&pending.0, &pending.1);
    let result = captured
        .image
        .clone()
        .try_into_dynamic()
        .map_err(|e| format!("{e:?}"))
        .and_then(|img| img.to_rgb8().save(path).map_err(|e| e.to_string()));
    if let Err(e) = result {
        eprintln!("error: cannot write the screenshot {}: {e}", path.display());
        exit.write(AppExit::error());
        return;
    }
    let json = path.with_extension("json");
    if let Err(e) = std::fs::write(
        &json,
        serde_json::to_string_pretty(report).unwrap_or_default() + "\n",
    ) {
        eprintln!("error: cannot write {}: {e}", json.display());
        exit.write(AppExit::error());
        return;
    }
    println!(
        "screenshot {} ({} frames, {:.1} fps, sim {:.2} s, RTF {:.2})",
        path.display(),
        report.frames,
        report.frames_per_s,
        report.sim_time_s,
        report.real_time_factor
    );
    exit.write(AppExit::Success);
}
