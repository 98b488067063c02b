//! The trainer panel: pick an exercise (its episode set up for the operator on apply and reset), its
//! goal and hints, the trainee, judging the last recorded attempt (verdicts, score, the debrief beside
//! the episode), and the trainee's scores on the exercise over their attempts.

use bevy_egui::egui::{self, Color32};

use super::UiState;
use crate::ui_state::exercise_choice;
use crate::view::View;

pub(super) fn trainer_panel(ui: &mut egui::Ui, st: &mut UiState, v: &View, replaying: bool) {
    ui.heading("Trainer");
    st.trainer.poll();
    let t = &mut st.trainer;
    let exercises = match &t.exercises {
        Ok(all) => all.clone(),
        Err(e) => {
            ui.colored_label(Color32::LIGHT_RED, format!("no exercises: {e}"));
            return;
        }
    };
    let mut selected = t.selected;
    egui::ComboBox::from_label("exercise")
        .selected_text(t.exercise().map_or("free practice".to_string(), |e| {
            format!("{}. {}", e.level, e.title)
        }))
        .show_ui(ui, |ui| {
            ui.selectable_value(&mut selected, None, "free practice");
            for (i, e) in exercises.iter().enumerate() {
                ui.selectable_value(&mut selected, Some(i), format!("{}. {}", e.level, e.title));
            }
        });
    if selected != t.selected {
        t.select(selected);
        if let Some(e) = t.exercise() {
            // Applied with the run bar's reset, as every pick is.
            st.pickers.pending = exercise_choice(e);
        }
    }
    let t = &mut st.trainer;
    let Some(exercise) = t.exercise().cloned() else {
        ui.small("pick an exercise: its patient and goal, a verdict per criterion, a debrief");
        return;
    };
    ui.label(exercise.goal.describe());
    ui.small(format!(
        "{} probe, {:?} mode, {:.0} s; apply and reset, then record your attempt",
        exercise.setup.probe, exercise.setup.mode, exercise.setup.time_limit_s
    ));
    for hint in &exercise.hints {
        ui.small(format!("- {hint}"));
    }
    ui.horizontal(|ui| {
        ui.label("trainee");
        if ui.text_edit_singleline(&mut t.trainee).lost_focus() {
            t.refresh_scores();
        }
    });
    let last = v.session.last_saved.clone();
    let fresh = last.is_some() && last != t.judged;
    let enabled = !replaying && !t.is_judging() && last.is_some();
    let label = if t.is_judging() {
        "judging..."
    } else if fresh {
        "judge the attempt just recorded"
    } else {
        "judge the last recording again"
    };
    if ui.add_enabled(enabled, egui::Button::new(label)).clicked()
        && let Some(path) = last
    {
        t.judge(path);
    }
    match &t.last {
        Some(Ok(o)) => {
            let a = &o.attempt.assessment;
            let (colour, verdict) = if a.passed {
                (Color32::LIGHT_GREEN, "PASSED")
            } else {
                (Color32::LIGHT_RED, "NOT PASSED")
            };
            ui.colored_label(colour, format!("{verdict}: score {:.0} / 100", a.score));
            for line in &a.verdicts {
                let c = if line.passed {
                    Color32::LIGHT_GREEN
                } else {
                    Color32::LIGHT_RED
                };
                ui.colored_label(c, line.line.as_str());
            }
            ui.small(format!("debrief {}", o.debrief.html.display()));
        }
        Some(Err(e)) => {
            ui.colored_label(Color32::LIGHT_RED, e.as_str());
        }
        None => {}
    }
    if let Some(e) = &t.scores_error {
        ui.colored_label(Color32::LIGHT_RED, e.as_str());
    } else if !t.scores.is_empty() {
        use egui_plot::{Line, Plot, Points};
        let points: Vec<[f64; 2]> = t
            .scores
            .iter()
            .enumerate()
            .map(|(i, s)| [(i + 1) as f64, *s])
            .collect();
        ui.small(format!(
            "{}: {} attempts, best {:.0}",
            t.trainee,
            t.scores.len(),
            t.scores.iter().copied().fold(0.0, f64::max)
        ));
        Plot::new("trainer-progress")
            .height(100.0)
            .include_y(0.0)
            .include_y(100.0)
            .allow_drag(false)
            .show(ui, |p| {
                p.line(Line::new("score", points.clone()));
                p.points(Points::new("", points).radius(3.0));
            });
    }
}
