//! The ultrasound panel: the image with the trainee overlays (centre line, marker dot, artery outline,
//! the slide that would centre it, labels), the frame's truth, the landmark encoder's detection with
//! its confidence, the driving policy's own reading with its plan and guidance, and the task's score.

use bevy_egui::egui::{self, Color32, FontId, Pos2, Rect, Stroke, Vec2};

use super::UiState;
use sono_decide::Explanation;

use crate::view::{Source, View};

/// The ultrasound image with the trainee overlays; returns its rectangle.
pub(super) fn ultrasound_panel(
    ui: &mut egui::Ui,
    texture: Option<egui::TextureId>,
    st: &mut UiState,
    v: &View,
) -> Option<Rect> {
    let segmentation = v.explanation.as_ref().and_then(|e| e.segmentation.as_ref());
    ui.horizontal(|ui| {
        ui.heading("Ultrasound");
        ui.checkbox(&mut st.show_labels, "labels");
        if segmentation.is_some() {
            ui.checkbox(&mut st.show_segmentation, "segmentation")
                .on_hover_text("the policy's organ segmentation of its newest frame");
        }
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
    if let Some(seg) = segmentation.filter(|_| st.show_segmentation) {
        segmentation_overlay(ui, &p, r, seg);
    }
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
    // The shipped landmark encoder's reading of the image (what `vs` steers by), drawn in green beside
    // the truth's red.
    match &img.detection {
        Some(Ok(d)) => {
            if d.artery_probability > 0.5 {
                let c = to(
                    d.lateral_share * img.width as f64,
                    d.depth_share * img.height as f64,
                );
                let green = Stroke::new(2.0, Color32::from_rgb(60, 230, 90));
                p.line_segment([c - Vec2::X * 7.0, c + Vec2::X * 7.0], green);
                p.line_segment([c - Vec2::Y * 7.0, c + Vec2::Y * 7.0], green);
            }
            ui.label(format!(
                "encoder: artery p {:.2}{}, bifurcation p {:.2}",
                d.artery_probability,
                if d.artery_probability > 0.5 {
                    format!(" at {:+.1} px", (d.lateral_share - 0.5) * img.width as f64)
                } else {
                    String::new()
                },
                d.bifurcation_probability
            ));
        }
        Some(Err(why)) => {
            ui.label(format!("encoder unavailable: {why}"));
        }
        None => {}
    }
    if let Some(e) = &v.explanation {
        policy_overlay(&p, img, st.show_plan, v, e, &to);
    }
    match &st.score {
        Some(s) if v.started || v.source != Source::Live => {
            ui.label(format!("score: {}", s.summary()))
        }
        Some(_) => ui.label("score: from the first contact on"),
        None => ui.label(format!("no score for the task `{}`", v.task)),
    };
    ui.horizontal(|ui| {
        ui.checkbox(&mut st.show_reconstruction, "3-D")
            .on_hover_text("the reconstruction in the 3-D view (the skin turns translucent)");
        ui.label(reconstruction_line(v.reconstruction.as_deref()));
    });
    Some(r)
}

/// The reconstruction's coverage in a line: how much of the true structure the frames imaged, and the
/// reconstructed over the true volume (the abdominal paper's ratio).
pub fn reconstruction_line(p: Option<&crate::reconstruction::Published>) -> String {
    let Some(p) = p else {
        return "reconstruction: starting".into();
    };
    if let Some(e) = &p.error {
        return e.clone();
    }
    let c = &p.cloud;
    let structure = match c.task {
        Some(sono_scan::task::Task::Carotid) => "common carotid",
        _ => "liver",
    };
    format!(
        "reconstruction: {:.0} % of the {structure} imaged, volume ratio {:.2} ({} frames, {}, {:.0} mm voxels)",
        100.0 * c.coverage.imaged_share,
        c.coverage.volume_ratio,
        c.frames,
        if p.labels.is_empty() {
            "no labels yet"
        } else {
            p.labels
        },
        c.voxel_m * 1e3
    )
}

/// A label's colour in the segmentation overlay (0, the background, is not drawn).
fn label_colour(label: u8) -> Color32 {
    const PALETTE: [(u8, u8, u8); 11] = [
        (200, 120, 60),
        (60, 120, 255),
        (60, 220, 255),
        (150, 60, 255),
        (255, 60, 60),
        (90, 230, 90),
        (255, 220, 60),
        (240, 240, 240),
        (120, 120, 120),
        (255, 120, 200),
        (160, 200, 255),
    ];
    let (r, g, b) = PALETTE[usize::from(label.max(1) - 1) % PALETTE.len()];
    Color32::from_rgb(r, g, b)
}

/// The policy's segmentation as translucent cells over the image `r`, and a legend of the classes it
/// shows.
fn segmentation_overlay(
    ui: &mut egui::Ui,
    p: &egui::Painter,
    r: Rect,
    seg: &sono_decide::LabelMap,
) {
    if seg.side == 0 {
        return;
    }
    let cell = Vec2::new(r.width(), r.height()) / seg.side as f32;
    let mut shown = [false; 256];
    for (k, &label) in seg.labels.iter().enumerate() {
        if label == 0 {
            continue;
        }
        shown[usize::from(label)] = true;
        let (row, col) = (k / seg.side, k % seg.side);
        let min = r.min + Vec2::new(col as f32 * cell.x, row as f32 * cell.y);
        p.rect_filled(
            Rect::from_min_size(min, cell),
            0.0,
            label_colour(label).linear_multiply(0.4),
        );
    }
    ui.horizontal_wrapped(|ui| {
        for (label, name) in seg.names.iter().enumerate().skip(1) {
            if shown.get(label).copied().unwrap_or(false) {
                ui.colored_label(label_colour(label as u8), name);
            }
        }
    });
}

/// What the driving policy sees and plans, drawn over the image: its artery (green when detected,
/// grey below its threshold) with the confidence, the artery's track over the planned poses (filled:
/// the executed part), the guidance's push, and why it stopped.
fn policy_overlay(
    p: &egui::Painter,
    img: &crate::view::UltrasoundImage,
    show_plan: bool,
    v: &View,
    e: &Explanation,
    to: &dyn Fn(f64, f64) -> Pos2,
) {
    let r = p.clip_rect();
    let (w, h) = (img.width as f64, img.height as f64);
    let Some(artery) = e.seen.first() else {
        return;
    };
    let at = to(artery.lateral_share * w, artery.depth_share * h);
    let colour = if artery.detected {
        Color32::from_rgb(60, 230, 90)
    } else {
        Color32::GRAY
    };
    let stroke = Stroke::new(2.0, colour);
    p.line_segment([at - Vec2::X * 7.0, at + Vec2::X * 7.0], stroke);
    p.line_segment([at - Vec2::Y * 7.0, at + Vec2::Y * 7.0], stroke);
    p.text(
        at + Vec2::new(9.0, -9.0),
        egui::Align2::LEFT_BOTTOM,
        format!("p {:.2}", artery.confidence),
        FontId::proportional(11.0),
        colour,
    );
    if show_plan {
        let executed = e.plan.as_ref().map_or(0, |p| p.executed);
        let orange = Color32::from_rgb(255, 160, 40);
        for (k, share) in v.plan_track_shares.iter().enumerate().skip(1) {
            let c = to(share * w, artery.depth_share * h) + Vec2::Y * 12.0;
            if k <= executed {
                p.circle_filled(c, 2.5, orange);
            } else {
                p.circle_stroke(c, 2.5, Stroke::new(1.0, orange));
            }
        }
        if let Some(shift) = v.guidance_shift_share
            && (shift * w).abs() > 0.5
        {
            let dx = (shift * r.width() as f64) as f32;
            p.arrow(
                at + Vec2::Y * 22.0,
                Vec2::new(dx, 0.0),
                Stroke::new(2.0, Color32::from_rgb(90, 170, 255)),
            );
            p.text(
                at + Vec2::new(dx, 22.0),
                if dx > 0.0 {
                    egui::Align2::LEFT_CENTER
                } else {
                    egui::Align2::RIGHT_CENTER
                },
                "guidance",
                FontId::proportional(10.0),
                Color32::from_rgb(90, 170, 255),
            );
        }
    }
    if let Some(why) = &e.finished {
        p.text(
            r.center_bottom() - Vec2::Y * 8.0,
            egui::Align2::CENTER_BOTTOM,
            format!("stopped: {why}"),
            FontId::proportional(15.0),
            Color32::from_rgb(255, 230, 90),
        );
    }
}
