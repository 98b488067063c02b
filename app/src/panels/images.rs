//! The ultrasound and wrist images as egui textures: Bevy image assets updated in place as the view
//! brings new frames.

use bevy::prelude::*;
use bevy_egui::EguiContexts;
use bevy_egui::egui;

use crate::scene::CurrentView;

/// A panel image: a Bevy image asset updated in place when its source changes (egui shows it by id).
/// Replacing an egui-managed texture every frame re-creates it on the GPU, which software Vulkan did not
/// show in time; an asset updated in place is re-uploaded before the frame renders.
#[derive(Debug, Default)]
pub struct PanelImage {
    handle: Option<Handle<Image>>,
    id: Option<egui::TextureId>,
    size: (usize, usize),
    index: u64,
}

impl PanelImage {
    /// Updates the image to `rgba` (width x height) when `index` is new; returns its egui id.
    fn update(
        &mut self,
        contexts: &mut EguiContexts,
        images: &mut Assets<Image>,
        index: u64,
        size: (usize, usize),
        rgba: impl FnOnce() -> Vec<u8>,
    ) -> Option<egui::TextureId> {
        use bevy::render::render_resource::{Extent3d, TextureDimension, TextureFormat};
        if self.handle.is_none() || self.size != size {
            let image = Image::new_fill(
                Extent3d {
                    width: size.0 as u32,
                    height: size.1 as u32,
                    depth_or_array_layers: 1,
                },
                TextureDimension::D2,
                &[0, 0, 0, 255],
                TextureFormat::Rgba8UnormSrgb,
                bevy::asset::RenderAssetUsages::default(),
            );
            let handle = images.add(image);
            self.id =
                Some(contexts.add_image(bevy_egui::EguiTextureHandle::Strong(handle.clone())));
            self.handle = Some(handle);
            self.size = size;
            self.index = u64::MAX;
        }
        if self.index != index
            && let Some(mut img) = self.handle.as_ref().and_then(|h| images.get_mut(h))
        {
            img.data = Some(rgba());
            self.index = index;
        }
        self.id
    }
}

/// The ultrasound and wrist images of the current view, as egui textures.
#[derive(Resource, Debug, Default)]
pub struct PanelImages {
    ultrasound: PanelImage,
    wrist: PanelImage,
    thumbnails: Vec<PanelImage>,
    ghost: PanelImage,
    debrief: Vec<PanelImage>,
    pub ultrasound_id: Option<egui::TextureId>,
    /// The expert ghost's frame beside the trainee's.
    pub ghost_id: Option<egui::TextureId>,
    /// The last debrief's pictures ([`crate::trainer::Trainer::debrief_images`]).
    pub debrief_ids: Vec<Option<egui::TextureId>>,
    pub wrist_id: Option<egui::TextureId>,
    /// The scan parts' kept frames, by part ([`sono_decide::Progress::parts`]).
    pub thumbnail_ids: Vec<Option<egui::TextureId>>,
}

fn grey_to_rgba(grey: &[u8]) -> Vec<u8> {
    grey.iter().flat_map(|&g| [g, g, g, 255]).collect()
}

fn rgb_to_rgba(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect()
}

/// `Update`: the panel images follow the view.
pub(super) fn update_images(
    mut contexts: EguiContexts,
    mut images: ResMut<Assets<Image>>,
    mut panel: ResMut<PanelImages>,
    view: Res<CurrentView>,
    ui: Res<super::UiState>,
) {
    let v = &view.0;
    let p = &mut *panel;
    p.ghost_id = super::trainer::ghost_frame(&ui, v).and_then(|(f, _)| {
        p.ghost.update(
            &mut contexts,
            &mut images,
            f.time_s.to_bits(),
            (f.width, f.height),
            || grey_to_rgba(&f.pixels),
        )
    });
    let t = &ui.trainer;
    p.debrief
        .resize_with(t.debrief_images.len(), PanelImage::default);
    p.debrief_ids = t
        .debrief_images
        .iter()
        .zip(&mut p.debrief)
        .map(|(d, image)| {
            image.update(
                &mut contexts,
                &mut images,
                t.debrief_generation,
                (d.width, d.height),
                || d.rgba.as_ref().clone(),
            )
        })
        .collect();
    if let Some(img) = &v.ultrasound {
        p.ultrasound_id = p.ultrasound.update(
            &mut contexts,
            &mut images,
            v.ultrasound_index,
            (img.width, img.height),
            || grey_to_rgba(&img.pixels),
        );
    }
    if let Some(img) = &v.wrist {
        p.wrist_id = p.wrist.update(
            &mut contexts,
            &mut images,
            v.wrist_index,
            (img.width, img.height),
            || rgb_to_rgba(&img.rgb),
        );
    }
    let parts = v
        .explanation
        .as_ref()
        .and_then(|e| e.progress.as_ref())
        .map_or(&[][..], |p| &p.parts[..]);
    p.thumbnails.resize_with(parts.len(), PanelImage::default);
    p.thumbnail_ids = parts
        .iter()
        .zip(&mut p.thumbnails)
        .map(|(part, image)| {
            let t = part.thumbnail.as_ref()?;
            image.update(
                &mut contexts,
                &mut images,
                t.frame,
                (t.width, t.height),
                || grey_to_rgba(&t.pixels),
            )
        })
        .collect();
}
