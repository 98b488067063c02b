//! The 3-D view: the scene's render target, sized to the space the panels leave at the render scale,
//! shown as an image in the central area.

use bevy::prelude::*;
use bevy_egui::EguiContexts;
use bevy_egui::egui::{self, Rect};

use crate::scene::{RenderScale, SceneLabels, SceneTarget};

/// Fills what the panels leave in `root` with the 3-D view (resizing its target to that area, `scale`
/// physical pixels a point); returns the area and whether the pointer is over it.
pub(super) fn viewport(
    root: &mut egui::Ui,
    contexts: &mut EguiContexts,
    target: &mut ResMut<SceneTarget>,
    images: &mut ResMut<Assets<Image>>,
    render_scale: &RenderScale,
    scale: f32,
    labels: &SceneLabels,
) -> (Rect, bool) {
    let central = root.available_rect_before_wrap();
    let render_scale = render_scale.0.unwrap_or(1.0);
    let want = UVec2::new(
        ((central.width() * scale * render_scale) as u32).max(16),
        ((central.height() * scale * render_scale) as u32).max(16),
    );
    if target.size_px != want
        && let Some(mut img) = images.get_mut(&target.image)
    {
        img.resize(bevy::render::render_resource::Extent3d {
            width: want.x,
            height: want.y,
            depth_or_array_layers: 1,
        });
        target.size_px = want;
    }
    let image_id = target.image.id();
    let id = *target
        .egui_id
        .get_or_insert_with(|| contexts.add_image(bevy_egui::EguiTextureHandle::Weak(image_id)));
    let response = root.put(
        central,
        egui::Image::new((id, central.size())).sense(egui::Sense::hover()),
    );
    // The scene's labels, over its image.
    let painter = root.painter_at(central);
    for (name, share) in &labels.0 {
        let at = central.min + egui::vec2(share.x * central.width(), share.y * central.height());
        painter.text(
            at + egui::vec2(6.0, -6.0),
            egui::Align2::LEFT_BOTTOM,
            name,
            egui::FontId::proportional(12.0),
            egui::Color32::WHITE,
        );
    }
    (central, response.hovered())
}
