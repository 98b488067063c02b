//! The episode panel: the pickers for the next episode (task, subject, decision maker, seed; applied on
//! reset), and what the current one is.

use bevy_egui::egui::{self, Color32};
use sono_scan::task::Task;
use sono_sim::subject::Split;

use super::UiState;
use crate::ui_state::{SubjectPick, decider_entries};
use crate::view::View;

/// The pickers (not while replaying) and the current episode's line.
pub(super) fn episode_panel(ui: &mut egui::Ui, st: &mut UiState, v: &View, replaying: bool) {
    ui.heading("Episode");
    if !replaying {
        let p = &mut st.pickers.pending;
        egui::ComboBox::from_label("task")
            .selected_text(p.task.as_str())
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut p.task, Task::Carotid, "carotid (UltraDP)");
                ui.selectable_value(&mut p.task, Task::Liver, "liver (abdominal)");
            });
        ui.horizontal(|ui| {
            ui.label("subject");
            let preset = matches!(p.subject, SubjectPick::Preset(_));
            let generated = matches!(p.subject, SubjectPick::Generated { .. });
            if ui.radio(preset, "preset").clicked() && !preset {
                p.subject = SubjectPick::Preset("default".into());
            }
            if ui.radio(generated, "generated").clicked() && !generated {
                p.subject = SubjectPick::Generated {
                    split: Split::Unseen,
                    seed: 0,
                    bmi: None,
                };
            }
        });
        match &mut p.subject {
            SubjectPick::Exercise(name) => {
                ui.label(format!("the subject of exercise {name}"));
            }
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
}
