//! The controller panel: the controller, its mode, force target and gains; the operator's buttons and
//! the e-stop.

use bevy_egui::egui::{self, Color32};
use sono_scan::live::Decider;

use super::UiState;
use crate::link::{SimCommand, SimLink};
use crate::view::View;

/// The controller's state, and (live) its buttons.
pub(super) fn controller_panel(
    ui: &mut egui::Ui,
    st: &UiState,
    v: &View,
    link: &SimLink,
    replaying: bool,
) {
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
}
