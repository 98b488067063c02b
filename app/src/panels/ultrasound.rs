//! The ultrasound panel: the image with the trainee overlays (centre line, marker dot, artery outline,
//! the slide that would centre it, labels), the frame's truth, the landmark encoder's detection with
//! its confidence, and the task's score.

use bevy_egui::egui::{self, Color32, FontId, Pos2, Rect, Stroke, Vec2};

use super::UiState;
use crate::view::{Source, View};

/// The ultrasound image with the trainee overlays; returns its rectangle.
pub(super) fn ultrasound_panel(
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
    match &st.score {
        Some(s) if v.started || v.source != Source::Live => {
            ui.label(format!("score: {}", s.summary()))
        }
        Some(_) => ui.label("score: from the first contact on"),
        None => ui.label(format!("no score for the task `{}`", v.task)),
    };
    Some(r)
}
