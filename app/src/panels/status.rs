//! The status bar: simulated time, real-time factor, frame rate, phase, contact, safety, the run's
//! failure, the devices and the simulation's error.

use bevy_egui::egui::{self, Color32};

use super::UiState;
use crate::view::View;

/// The status bar's contents.
pub(super) fn status_bar(ui: &mut egui::Ui, st: &UiState, v: &View) {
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
}
