//! The egui panels: episode pickers, controller, recording controls and log (left); ultrasound with the
//! trainee overlays, score, wrist camera and wrench plots (right); run controls and camera presets
//! (top); status bar (bottom). The 3-D viewport takes what is left.

use bevy::prelude::*;
use bevy::window::PrimaryWindow;
use bevy_egui::egui::{self, Color32, FontId, Pos2, Rect, Stroke, Vec2};
use bevy_egui::{EguiContexts, EguiPrimaryContextPass};
use sono_sim::subject::Split;
use sonodojo_headless::collect::Task;
use sonodojo_headless::live::Decider;

use crate::clock::RateMeter;
use crate::link::{SimCommand, SimLink};
use crate::replay::{Playback, Replay};
use crate::scene::{CameraPreset, CurrentView, OrbitCamera, RenderScale, SceneTarget, WorldCamera};
use crate::score::LiveScore;
use crate::ui_state::{
    Pickers, RecordButton, RunAction, RunControls, SessionSettings, SubjectPick, decider_entries,
    episode_counter, record_buttons, record_command,
};
use crate::view::{Source, View};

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

/// The UI's own state.
#[derive(Debug, Resource)]
pub struct UiState {
    pub pickers: Pickers,
    pub settings: SessionSettings,
    pub run: RunControls,
    pub show_labels: bool,
    pub fast_setup: bool,
    pub score: LiveScore,
    score_index: u64,
    score_source: Source,
    pub frame_rate: RateMeter,
    pub frames: u64,
    keys: std::collections::BTreeSet<String>,
}

impl UiState {
    pub fn new(pickers: Pickers, settings: SessionSettings, paused: bool) -> Self {
        Self {
            pickers,
            settings,
            run: RunControls { paused, speed: 1.0 },
            show_labels: true,
            fast_setup: true,
            score: LiveScore::default(),
            score_index: 0,
            score_source: Source::Starting,
            frame_rate: RateMeter::new(2.0),
            frames: 0,
            keys: Default::default(),
        }
    }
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
            .add_systems(PreUpdate, pull_view)
            .add_systems(Update, (keyboard, update_images))
            .add_systems(EguiPrimaryContextPass, draw_panels);
    }
}

/// The view for this frame: the replay's at its playback time, else the simulation's newest.
fn pull_view(
    link: Res<Link>,
    mut replay: ResMut<ReplayState>,
    mut view: ResMut<CurrentView>,
    mut ui: ResMut<UiState>,
    time: Res<Time>,
) {
    let rs = &mut *replay;
    view.0 = match (&rs.replay, &mut rs.playback) {
        (Some(r), Some(p)) => {
            p.advance(time.delta_secs_f64(), r.start_s, r.end_s);
            let mut v = r.view_at(p.time_s);
            v.real_time_factor = if p.playing { p.speed } else { 0.0 };
            v
        }
        _ => link.0.latest(),
    };
    // The score: from the frames as they come (live), or over the episode up to the playhead (replay).
    let v = &view.0;
    if v.source != ui.score_source || v.ultrasound_index < ui.score_index {
        ui.score = LiveScore::default();
        ui.score_index = 0;
        ui.score_source = v.source.clone();
    }
    match (&rs.replay, &rs.playback) {
        (Some(r), Some(p)) => {
            if v.ultrasound_index != ui.score_index {
                ui.score = r.score_until(p.time_s);
                ui.score_index = v.ultrasound_index;
            }
        }
        _ => {
            if v.ultrasound_index != ui.score_index
                && let Some(img) = &v.ultrasound
                && let Some(truth) = &img.truth
            {
                let (w, t) = (img.width, img.time_s);
                ui.score.push(truth, w, t);
                ui.score_index = v.ultrasound_index;
            }
        }
    }
}

/// The window's held keys go to the simulation (when no text field has the keyboard).
fn keyboard(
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
    pub ultrasound_id: Option<egui::TextureId>,
    pub wrist_id: Option<egui::TextureId>,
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
fn update_images(
    mut contexts: EguiContexts,
    mut images: ResMut<Assets<Image>>,
    mut panel: ResMut<PanelImages>,
    view: Res<CurrentView>,
) {
    let v = &view.0;
    let p = &mut *panel;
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
        ui.horizontal_wrapped(|ui| {
            let live = replay.replay.is_none();
            if live {
                let label = if st.run.paused {
                    "▶ run"
                } else {
                    "⏸ pause"
                };
                if ui.button(label).clicked()
                    && let Some(c) = st.run.act(RunAction::TogglePause)
                {
                    link.0.send(c);
                }
                if ui
                    .add_enabled(st.run.paused, egui::Button::new("step 10 ms"))
                    .clicked()
                    && let Some(c) = st.run.act(RunAction::Step)
                {
                    link.0.send(c);
                }
                let reset = if st.pickers.dirty() {
                    "apply and reset"
                } else {
                    "reset episode"
                };
                if ui.button(reset).clicked()
                    && let Some(o) = st.pickers.apply(&st.settings)
                {
                    link.0.send(SimCommand::Reset(Box::new(o)));
                }
                ui.label("speed");
                let mut speed = st.run.speed;
                if ui
                    .add(egui::Slider::new(&mut speed, 0.1..=8.0).logarithmic(true))
                    .changed()
                    && let Some(c) = st.run.act(RunAction::Speed(speed))
                {
                    link.0.send(c);
                }
                if ui
                    .checkbox(&mut st.fast_setup, "fast setup")
                    .on_hover_text("calibration and approach as fast as the CPU allows")
                    .changed()
                {
                    link.0.send(SimCommand::FastSetup(st.fast_setup));
                }
            }
            ui.separator();
            ui.label("camera");
            if let Ok(mut orbit) = cams.single_mut() {
                for p in CameraPreset::ALL {
                    if ui.selectable_label(orbit.preset == p, p.label()).clicked() {
                        *orbit = OrbitCamera::preset(p);
                    }
                }
            }
            ui.separator();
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
                            link.0.send(c);
                        }
                    }
                    Err(e) => replay.error = Some(format!("{e:#}")),
                }
            }
            if replay.replay.is_some() && ui.button("back to live").clicked() {
                replay.replay = None;
                replay.playback = None;
            }
        });
        let rs = &mut *replay;
        if let (Some(r), Some(p)) = (&rs.replay, &mut rs.playback) {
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
        if let Some(e) = &rs.error {
            ui.colored_label(Color32::LIGHT_RED, e);
        }
    });

    egui::Panel::bottom("status").show(&mut root, |ui| {
        ui.horizontal_wrapped(|ui| {
            ui.label(format!("t = {:.2} s", v.time_s));
            ui.separator();
            ui.label(format!("RTF {:.2}", v.real_time_factor));
            ui.separator();
            ui.label(format!("{:.0} fps", st.frame_rate.rate().unwrap_or(0.0)));
            ui.separator();
            ui.label(format!("phase {}", v.phase));
            ui.separator();
            let contact = if v.in_contact {
                "in contact"
            } else {
                "no contact"
            };
            ui.label(contact);
            ui.separator();
            let safety = format!("safety {} ({} events)", v.safety, v.safety_events);
            if v.safety == "normal" || v.safety == "recorded" {
                ui.label(safety);
            } else {
                ui.colored_label(Color32::YELLOW, safety);
            }
            if let Some(why) = &v.run_failure {
                ui.separator();
                ui.colored_label(Color32::YELLOW, format!("run failed: {why}"));
            }
            ui.separator();
            for (name, status) in &v.devices {
                ui.label(format!("{name}: {status}"));
            }
            if let Some(e) = &v.error {
                ui.separator();
                ui.colored_label(Color32::LIGHT_RED, e);
            }
        });
    });

    egui::Panel::left("episode")
        .default_size(280.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                episode_panel(ui, st, v, &link.0, replay.replay.is_some());
            });
        });

    egui::Panel::right("imaging")
        .default_size(420.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                let r = ultrasound_panel(ui, panel_images.ultrasound_id, st, v);
                rects.ultrasound = r.map(|r| physical(r, scale));
                wrist_panel(ui, panel_images.wrist_id, v);
                plots(ui, v);
            });
        });

    // The 3-D view fills what the panels leave, at the render scale.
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
    rects.viewport = Some(physical(central, scale));
    pointer.0 = ctx.is_pointer_over_egui() && !response.hovered();
    Ok(())
}

fn physical(r: Rect, scale: f32) -> [f32; 4] {
    [
        r.min.x * scale,
        r.min.y * scale,
        r.max.x * scale,
        r.max.y * scale,
    ]
}

fn episode_panel(ui: &mut egui::Ui, st: &mut UiState, v: &View, link: &SimLink, replaying: bool) {
    ui.heading("Episode");
    if !replaying {
        let p = &mut st.pickers.pending;
        egui::ComboBox::from_label("task")
            .selected_text(p.task.as_str())
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut p.task, Task::Carotid, "carotid (UltraDP)");
                ui.selectable_value(&mut p.task, Task::Liver, "liver (abdominal)");
            });
        let mut generated = matches!(p.subject, SubjectPick::Generated { .. });
        ui.horizontal(|ui| {
            ui.label("subject");
            if ui.radio_value(&mut generated, false, "preset").clicked() {
                p.subject = SubjectPick::Preset("default".into());
            }
            if ui.radio_value(&mut generated, true, "generated").clicked()
                && !matches!(p.subject, SubjectPick::Generated { .. })
            {
                p.subject = SubjectPick::Generated {
                    split: Split::Unseen,
                    seed: 0,
                    bmi: None,
                };
            }
        });
        match &mut p.subject {
            SubjectPick::Preset(name) => {
                egui::ComboBox::from_label("preset")
                    .selected_text(name.clone())
                    .show_ui(ui, |ui| {
                        for n in ["default", "high_bmi"] {
                            ui.selectable_value(name, n.to_string(), n);
                        }
                    });
            }
            SubjectPick::Generated { split, seed, bmi } => {
                egui::ComboBox::from_label("split")
                    .selected_text(split.as_str())
                    .show_ui(ui, |ui| {
                        for s in [Split::Train, Split::Val, Split::Unseen] {
                            ui.selectable_value(split, s, s.as_str());
                        }
                    });
                ui.horizontal(|ui| {
                    ui.label("seed");
                    ui.add(egui::DragValue::new(seed));
                });
                let mut filter = bmi.is_some();
                ui.checkbox(&mut filter, "BMI range");
                if filter && bmi.is_none() {
                    *bmi = Some((18.5, 25.0));
                } else if !filter {
                    *bmi = None;
                }
                if let Some((lo, hi)) = bmi {
                    ui.horizontal(|ui| {
                        ui.add(egui::DragValue::new(lo).range(15.0..=45.0).speed(0.1));
                        ui.label("to");
                        ui.add(egui::DragValue::new(hi).range(15.0..=45.0).speed(0.1));
                    });
                }
            }
        }
        ui.label("decision maker");
        for entry in decider_entries() {
            match entry.decider {
                Some(d) => {
                    ui.radio_value(&mut p.decider, d, entry.label);
                }
                None => {
                    ui.add_enabled(false, egui::RadioButton::new(false, entry.label))
                        .on_disabled_hover_text(entry.unavailable.unwrap_or_default());
                }
            }
        }
        ui.horizontal(|ui| {
            ui.label("episode seed");
            ui.add(egui::DragValue::new(&mut p.seed));
        });
        if st.pickers.dirty() {
            ui.colored_label(Color32::YELLOW, "changes apply on reset");
        }
        if let Some(e) = &st.pickers.error {
            ui.colored_label(Color32::LIGHT_RED, e);
        }
    }
    ui.label(format!(
        "{} · {} ({}){} · {}",
        v.task,
        v.subject,
        v.split,
        v.bmi.map(|b| format!(", BMI {b:.1}")).unwrap_or_default(),
        v.decider
    ));
    ui.separator();
    ui.heading("Controller");
    ui.label(format!("{} · mode {:?}", v.controller, v.drive_mode));
    ui.label(format!("force target {:.2} N", v.force_target_n));
    egui::Grid::new("gains").striped(true).show(ui, |ui| {
        for (k, val) in &v.gains {
            ui.label(k);
            ui.label(val);
            ui.end_row();
        }
    });
    if !replaying && st.pickers.active.decider == Decider::Operator {
        ui.horizontal(|ui| {
            if ui.button("assist / teleop").clicked() {
                link.send(SimCommand::Button(
                    sono_teleop::mapping::DeviceAction::ModeToggle,
                ));
            }
            if ui.button("force +").clicked() {
                link.send(SimCommand::Button(
                    sono_teleop::mapping::DeviceAction::ForceUp,
                ));
            }
            if ui.button("force -").clicked() {
                link.send(SimCommand::Button(
                    sono_teleop::mapping::DeviceAction::ForceDown,
                ));
            }
        });
    }
    if !replaying
        && ui
            .add(egui::Button::new("E-STOP").fill(Color32::DARK_RED))
            .clicked()
    {
        link.send(SimCommand::Button(
            sono_teleop::mapping::DeviceAction::EStop,
        ));
    }
    ui.separator();
    ui.heading("Recording");
    if !replaying {
        let b = record_buttons(&v.session, st.pickers.active.decider, v.started);
        ui.horizontal(|ui| {
            for (button, enabled, label) in [
                (RecordButton::Start, b.start, "record"),
                (RecordButton::Stop, b.stop, "stop"),
                (RecordButton::Discard, b.discard, "discard"),
                (RecordButton::Mark, b.mark, "mark"),
            ] {
                if ui.add_enabled(enabled, egui::Button::new(label)).clicked() {
                    link.send(record_command(button));
                }
            }
        });
        if let Some(h) = b.hint {
            ui.small(h);
        }
        ui.label(episode_counter(&v.session));
        ui.small(format!("folder {}", st.settings.out.display()));
    }
    for line in v.session.log.iter().rev().take(8) {
        ui.small(line);
    }
    if st.pickers.active.decider == Decider::Operator && !replaying {
        ui.separator();
        ui.small(
            "keys (assets/devices/keyboard.toml): W/S A/D slide, Q/E yaw, R/F pitch, T/G roll, \
             Shift clutch, +/- force, Tab assist/teleop, Enter record, Backspace discard, M mark, \
             Esc e-stop",
        );
    }
}

/// The ultrasound image with the trainee overlays; returns its rectangle.
fn ultrasound_panel(
    ui: &mut egui::Ui,
    texture: Option<egui::TextureId>,
    st: &mut UiState,
    v: &View,
) -> Option<Rect> {
    ui.horizontal(|ui| {
        ui.heading("Ultrasound");
        ui.checkbox(&mut st.show_labels, "labels");
    });
    let img = v.ultrasound.as_ref()?;
    let tex = texture?;
    let w = ui.available_width().min(400.0);
    let size = Vec2::new(w, w * img.height as f32 / img.width as f32);
    let r = ui.image((tex, size)).rect;
    let p = ui.painter_at(r);
    let sx = r.width() / img.width as f32;
    let sy = r.height() / img.height as f32;
    let to = |u: f64, vv: f64| Pos2::new(r.min.x + u as f32 * sx, r.min.y + vv as f32 * sy);
    // Image centre line, and the marker dot (image left = probe marker side).
    let cx = r.center().x;
    p.line_segment(
        [Pos2::new(cx, r.min.y), Pos2::new(cx, r.max.y)],
        Stroke::new(1.0, Color32::from_rgba_unmultiplied(80, 200, 255, 150)),
    );
    p.circle_filled(
        r.min + Vec2::new(8.0, 8.0),
        4.0,
        Color32::from_rgb(255, 140, 25),
    );
    if let Some(t) = &img.truth {
        if let Some(a) = t.artery() {
            let c = to(a.centre_px[0], a.centre_px[1]);
            p.circle_stroke(
                c,
                (a.radius_px[0] as f32 * sx).max(3.0),
                Stroke::new(2.0, Color32::RED),
            );
            p.line_segment(
                [c - Vec2::X * 5.0, c + Vec2::X * 5.0],
                Stroke::new(1.0, Color32::RED),
            );
            // Guidance: the way the probe should slide to bring the artery to the centre line.
            if let Some(o) = t.artery_offset(img.width)
                && o.lateral_m.abs() > sono_scan::metrics::CENTRED_TOLERANCE_M
            {
                let dir = if o.lateral_px > 0.0 { 1.0 } else { -1.0 };
                let y = r.min.y + 18.0;
                p.arrow(
                    Pos2::new(cx, y),
                    Vec2::new(
                        dir * (o.lateral_px.abs() as f32 * sx).min(r.width() / 2.0 - 4.0),
                        0.0,
                    ),
                    Stroke::new(3.0, Color32::YELLOW),
                );
            }
        }
        if st.show_labels {
            for l in &t.lumens {
                p.text(
                    to(l.centre_px[0] + l.radius_px[0] + 3.0, l.centre_px[1]),
                    egui::Align2::LEFT_CENTER,
                    format!("{:?}", l.label),
                    FontId::proportional(11.0),
                    Color32::WHITE,
                );
            }
            let names: Vec<String> = t.visible.iter().map(|l| format!("{l:?}")).collect();
            p.text(
                r.left_bottom() + Vec2::new(4.0, -4.0),
                egui::Align2::LEFT_BOTTOM,
                names.join(", "),
                FontId::proportional(10.0),
                Color32::LIGHT_GREEN,
            );
        }
        match t.artery_offset(img.width) {
            Some(o) => ui.label(format!(
                "artery offset {:+.2} mm ({:+.1} px), depth {:.1} mm",
                o.lateral_m * 1e3,
                o.lateral_px,
                o.depth_m * 1e3
            )),
            None => ui.label("artery not in view"),
        };
        if t.liver_plane > 0 {
            ui.label(format!("liver standard plane {}", t.liver_plane));
        }
    }
    let s = &st.score;
    ui.label(format!(
        "score: centred {:.1} % of {} frames (±{:.1} mm), mean offset {:.2} mm, bifurcation {}",
        100.0 * s.centring.centred_share(),
        s.centring.frames,
        LiveScore::tolerance_mm(),
        s.centring.mean_offset_mm(),
        s.bifurcation_at_s
            .map_or("not yet".to_string(), |t| format!("reached at {t:.1} s"))
    ));
    if !s.planes_seen.is_empty() {
        ui.label(format!("planes seen: {:?}", s.planes_seen));
    }
    Some(r)
}

fn wrist_panel(ui: &mut egui::Ui, texture: Option<egui::TextureId>, v: &View) {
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

/// Points per plotted line.
pub const PLOT_POINTS: usize = 250;

fn plots(ui: &mut egui::Ui, v: &View) {
    use egui_plot::{Legend, Line, Plot};
    ui.heading("Contact wrench (last 10 s)");
    let h = &v.history;
    // At most PLOT_POINTS points a line: the 100 Hz history has 1000 over 10 s.
    let stride = h.len().div_ceil(PLOT_POINTS).max(1);
    let series = |f: &dyn Fn(&sono_sim::ft_sensor::Wrench) -> f64| -> Vec<[f64; 2]> {
        h.iter()
            .step_by(stride)
            .map(|s| [s.time_s, f(&s.wrench)])
            .collect()
    };
    let plot = |ui: &mut egui::Ui, id: &str, height: f32, lines: [(&str, Vec<[f64; 2]>); 3]| {
        Plot::new(id)
            .height(height)
            .legend(Legend::default())
            .include_y(0.0)
            .allow_drag(false)
            .show(ui, |p| {
                for (name, points) in lines {
                    p.line(Line::new(name, points));
                }
            });
    };
    plot(
        ui,
        "force",
        130.0,
        [
            ("Fx N", series(&|w| w.force_n.x)),
            ("Fy N", series(&|w| w.force_n.y)),
            ("Fz N", series(&|w| w.force_n.z)),
        ],
    );
    plot(
        ui,
        "torque",
        110.0,
        [
            ("Tx N m", series(&|w| w.torque_nm.x)),
            ("Ty N m", series(&|w| w.torque_nm.y)),
            ("Tz N m", series(&|w| w.torque_nm.z)),
        ],
    );
}
