//! The scan-progress panel, while a decision maker of several parts drives (the liver protocol): the
//! policy's step counter, each part with its state and kept frame as a thumbnail (the best so far
//! while it runs), and the classifier's class probabilities for the newest frame.

use bevy_egui::egui::{self, Color32};
use sono_decide::{ClassReading, PartState, Progress};

/// Width of a part's thumbnail in the panel (points), and parts a row.
const THUMB_W: f32 = 92.0;
const PARTS_PER_ROW: usize = 4;

pub(super) fn protocol_panel(
    ui: &mut egui::Ui,
    progress: &Progress,
    classes: &[ClassReading],
    thumbnails: &[Option<egui::TextureId>],
) {
    ui.heading("Scan progress");
    let found = progress
        .parts
        .iter()
        .filter(|p| p.state == PartState::Found)
        .count();
    let planes = progress.parts.iter().filter(|p| p.goal).count();
    ui.label(match progress.moves_limit {
        Some(limit) => format!(
            "policy move {} of {limit} in this plane, {} in all; {found} of {planes} planes found",
            progress.moves, progress.total_moves
        ),
        None => format!(
            "{} policy moves in all; {found} of {planes} planes found",
            progress.total_moves
        ),
    });
    // Four parts a row: the right panel's width.
    egui::Grid::new("scan parts")
        .spacing(egui::vec2(4.0, 4.0))
        .show(ui, |ui| {
            for (k, part) in progress.parts.iter().enumerate() {
                ui.vertical(|ui| {
                    ui.set_width(THUMB_W);
                    if let Some((tex, t)) = thumbnails
                        .get(k)
                        .copied()
                        .flatten()
                        .zip(part.thumbnail.as_ref())
                    {
                        let h = THUMB_W * t.height as f32 / t.width.max(1) as f32;
                        ui.image((tex, egui::vec2(THUMB_W, h)));
                    }
                    let mut caption = format!("{} {}", part.name, state_mark(part.state));
                    if let Some(p) = part.probability {
                        caption.push_str(&format!(" {p:.2}"));
                    }
                    ui.colored_label(state_colour(part.state), caption)
                        .on_hover_text(state_text(part.state));
                });
                if k % PARTS_PER_ROW == PARTS_PER_ROW - 1 {
                    ui.end_row();
                }
            }
        });
    if !classes.is_empty() {
        ui.label("classifier, newest frame:");
        for c in classes {
            let bar = egui::ProgressBar::new(c.probability.clamp(0.0, 1.0) as f32)
                .desired_width(ui.available_width().min(300.0))
                .text(format!("{} {:.2}", c.name, c.probability));
            // Green: more likely than not.
            let bar = if c.probability >= 0.5 {
                bar.fill(Color32::from_rgb(60, 160, 90))
            } else {
                bar
            };
            ui.add(bar);
        }
    }
}

fn state_mark(s: PartState) -> &'static str {
    match s {
        PartState::Found => "✔",
        PartState::Kept => "~",
        PartState::Running => "▶",
        PartState::Missed => "✘",
        PartState::Done => "•",
        PartState::Pending => "",
    }
}

fn state_text(s: PartState) -> &'static str {
    match s {
        PartState::Found => "found: the classifier passed its confidence",
        PartState::Kept => "not found within its moves: the best-rated frame is kept",
        PartState::Running => "under way (the thumbnail: the best frame so far)",
        PartState::Missed => "no start for it on this body: not tried",
        PartState::Done => "done",
        PartState::Pending => "still to come",
    }
}

fn state_colour(s: PartState) -> Color32 {
    match s {
        PartState::Found => Color32::from_rgb(90, 220, 110),
        PartState::Kept => Color32::from_rgb(240, 200, 80),
        PartState::Running => Color32::from_rgb(110, 180, 255),
        PartState::Missed => Color32::from_rgb(240, 110, 100),
        PartState::Done => Color32::LIGHT_GRAY,
        PartState::Pending => Color32::GRAY,
    }
}
