//! The egui panels: episode pickers, controller, policy, recording controls and log, the trainer
//! (left); ultrasound
//! with the trainee overlays, score, a multi-part scan's progress, wrist camera, and the pressing force
//! and wrench plots (right); run controls, camera presets and
//! replay (top); status bar (bottom). The 3-D viewport takes what is left.
//!
//! This module holds the panels' resources, the plugin and the layout; each panel is its own module.

mod controller;
mod episode;
mod images;
mod plots;
mod policy;
mod protocol;
mod recording;
mod run_bar;
mod state;
mod status;
mod trainer;
mod ultrasound;
mod viewport;
mod wrist;

use bevy::prelude::*;
use bevy::window::PrimaryWindow;
use bevy_egui::egui::{self, Rect};
use bevy_egui::{EguiContexts, EguiPrimaryContextPass};

pub use images::{PanelImage, PanelImages};
pub use plots::PLOT_POINTS;
pub use state::UiState;

use crate::link::SimLink;
use crate::replay::{Playback, Replay};
use crate::scene::{CurrentView, OrbitCamera, RenderScale, SceneLabels, SceneTarget, WorldCamera};

/// The simulation thread, as a resource.
#[derive(Debug, Resource)]
pub struct Link(pub SimLink);

/// Replay mode: the open episode and its playback.
#[derive(Debug, Resource, Default)]
pub struct ReplayState {
    pub replay: Option<Replay>,
    pub playback: Option<Playback>,
    pub path_text: String,
    pub error: Option<String>,
}

/// Whether the pointer is over a panel (the orbit camera ignores the mouse then).
#[derive(Debug, Resource, Default)]
pub struct PointerOverUi(pub bool);

/// Where the panels are, in physical pixels (x0, y0, x1, y1): the smoke test reads them.
#[derive(Resource, Default, Debug, Clone, Copy, serde::Serialize)]
pub struct PanelRects {
    pub ultrasound: Option<[f32; 4]>,
    pub viewport: Option<[f32; 4]>,
}

#[derive(Debug)]
pub struct PanelsPlugin;

impl Plugin for PanelsPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<PointerOverUi>()
            .init_resource::<PanelRects>()
            .init_resource::<ReplayState>()
            .init_resource::<PanelImages>()
            .add_systems(PreUpdate, state::pull_view)
            .add_systems(Update, (state::keyboard, images::update_images))
            .add_systems(EguiPrimaryContextPass, draw_panels);
    }
}

#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn draw_panels(
    mut contexts: EguiContexts,
    mut ui_state: ResMut<UiState>,
    view: Res<CurrentView>,
    link: Res<Link>,
    mut replay: ResMut<ReplayState>,
    mut rects: ResMut<PanelRects>,
    mut pointer: ResMut<PointerOverUi>,
    mut cams: Query<&mut OrbitCamera, With<WorldCamera>>,
    window: Single<&Window, With<PrimaryWindow>>,
    time: Res<Time>,
    panel_images: Res<PanelImages>,
    mut target: ResMut<SceneTarget>,
    mut images: ResMut<Assets<Image>>,
    render_scale: Res<RenderScale>,
    labels: Res<SceneLabels>,
) -> Result {
    let ctx = contexts.ctx_mut()?.clone();
    let st = &mut *ui_state;
    st.frames += 1;
    st.frame_rate
        .push(time.elapsed_secs_f64(), st.frames as f64);
    let v = &view.0;
    let scale = window.scale_factor();
    let mut root = egui::Ui::new(
        ctx.clone(),
        "root".into(),
        egui::UiBuilder::new()
            .layer_id(egui::LayerId::background())
            .max_rect(ctx.viewport_rect()),
    );

    egui::Panel::top("run").show(&mut root, |ui| {
        run_bar::run_bar(ui, st, &link.0, &mut replay, &mut cams);
    });

    egui::Panel::bottom("status").show(&mut root, |ui| {
        status::status_bar(ui, st, v);
    });

    egui::Panel::left("episode")
        .default_size(280.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                let replaying = replay.replay.is_some();
                episode::episode_panel(ui, st, v, replaying);
                ui.separator();
                controller::controller_panel(ui, st, v, &link.0, replaying);
                ui.separator();
                if v.explanation.is_some() {
                    policy::policy_panel(ui, st, v, &link.0);
                    ui.separator();
                }
                recording::recording_panel(ui, st, v, &link.0, replaying);
                ui.separator();
                trainer::trainer_panel(ui, st, v, replaying);
            });
        });

    egui::Panel::right("imaging")
        .default_size(420.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                let r = ultrasound::ultrasound_panel(ui, panel_images.ultrasound_id, st, v);
                rects.ultrasound = r.map(|r| physical(r, scale));
                trainer::ghost_image(ui, st, v, panel_images.ghost_id);
                if let Some(e) = &v.explanation
                    && let Some(progress) = &e.progress
                {
                    protocol::protocol_panel(ui, progress, &e.classes, &panel_images.thumbnail_ids);
                }
                wrist::wrist_panel(ui, panel_images.wrist_id, v);
                plots::plots(ui, v);
            });
        });

    trainer::debrief_window(&ctx, st, &panel_images.debrief_ids);

    // The 3-D view fills what the panels leave, at the render scale.
    let (central, hovered) = viewport::viewport(
        &mut root,
        &mut contexts,
        &mut target,
        &mut images,
        &render_scale,
        scale,
        &labels,
    );
    rects.viewport = Some(physical(central, scale));
    pointer.0 = ctx.is_pointer_over_egui() && !hovered;
    Ok(())
}

/// `r` in physical pixels, `scale` of them a point.
fn physical(r: Rect, scale: f32) -> [f32; 4] {
    [
        r.min.x * scale,
        r.min.y * scale,
        r.max.x * scale,
        r.max.y * scale,
    ]
}
