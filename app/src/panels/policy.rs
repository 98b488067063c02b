//! The policy panel, while a policy drives: what it is doing and why it stopped, what it sees with
//! its confidence, the plan overlays' switch, other plans on demand (the diffusion's spread, for a
//! policy that can draw them), and the operator's take-over (assist mode) and hand-back.

use bevy_egui::egui::{self, Color32};

use super::UiState;
use crate::link::{SimCommand, SimLink};
use crate::view::View;

/// Plans drawn per request.
const SAMPLES: usize = 5;

pub(super) fn policy_panel(ui: &mut egui::Ui, st: &mut UiState, v: &View, link: &SimLink) {
    let Some(e) = &v.explanation else {
        return;
    };
    ui.heading("Policy");
    ui.label(&e.activity);
    if let Some(why) = &e.finished {
        ui.colored_label(Color32::from_rgb(255, 230, 90), format!("stopped: {why}"));
    }
    for l in &e.seen {
        ui.label(format!(
            "{}: confidence {:.2}{}",
            l.name,
            l.confidence,
            if l.detected { " (detected)" } else { "" }
        ));
    }
    ui.checkbox(
        &mut st.show_plan,
        "show the plan (3-D path, track on the image)",
    );
    ui.horizontal(|ui| {
        if !e.samples_plans {
            return;
        }
        let button = ui
            .add_enabled(
                e.plan.is_some(),
                egui::Button::new(format!("sample {SAMPLES} plans")),
            )
            .on_hover_text("other plans the policy could have made from the same observation");
        if button.clicked() {
            link.send(SimCommand::SamplePlans(SAMPLES));
        }
        if !v.sampled_plans.is_empty() {
            ui.label(format!("{} shown", v.sampled_plans.len()));
        }
    });
    if v.can_take_over {
        let (label, take) = if v.operator_has_probe {
            ("hand back to the policy", false)
        } else {
            ("take over (assist mode)", true)
        };
        if ui.button(label).clicked() {
            link.send(SimCommand::TakeOver(take));
        }
        if v.operator_has_probe {
            ui.label("the operator has the probe: the policy waits");
        }
    }
}
