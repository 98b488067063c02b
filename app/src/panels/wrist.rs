//! The wrist camera panel.

use bevy_egui::egui::{self, Vec2};

use crate::view::View;

pub(super) fn wrist_panel(ui: &mut egui::Ui, texture: Option<egui::TextureId>, v: &View) {
    ui.heading("Wrist camera");
    let Some(img) = v.wrist.as_ref() else {
        ui.label("no frame yet");
        return;
    };
    if let Some(tex) = texture {
        let w = ui.available_width().min(320.0);
        ui.image((tex, Vec2::new(w, w * img.height as f32 / img.width as f32)));
    }
}
