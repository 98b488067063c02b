//! The trainer panel: pick an exercise (its episode set up for the operator on apply and reset), its
//! goal and hints, the trainee, the verdicts so far and what to do now while at work, the expert's
//! ghost (shown or hidden, who the expert is, which of its frames to show), judging the last recorded
//! attempt (verdicts, score, the debrief beside the episode and in its window), and the trainee's
//! scores on the exercise over their attempts. Also here: the ghost's image beside the trainee's,
//! and the debrief's window.

use bevy_egui::egui::{self, Color32};
use sono_scan::exercise::coach::Standing;
use sono_scan::exercise::trainee::Trainee;

use super::UiState;
use crate::trainer::GhostImage;
use crate::ui_state::exercise_choice;
use crate::view::{Source, View};

/// The ghost's colour, in the panels as in the 3-D view.
pub const GHOST_COLOUR: Color32 = Color32::from_rgb(110, 230, 150);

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
    coach_lines(ui, v);
    ghost_controls(ui, t, exercise.task);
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
            if !t.debrief_images.is_empty() {
                ui.checkbox(&mut t.show_debrief, "show the debrief");
            }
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

/// The verdicts so far and the hints now (while the trainee is at work on the exercise).
fn coach_lines(ui: &mut egui::Ui, v: &View) {
    if let Some(e) = &v.coach_error {
        ui.colored_label(Color32::LIGHT_RED, e.as_str());
    }
    let Some(c) = &v.coach else {
        if v.source == Source::Live && !v.started {
            ui.small("the coaching starts when the probe is in contact");
        }
        return;
    };
    let recording = v.session.recording.is_some();
    ui.label(format!(
        "{}: {:.0} of {:.0} s, score so far {:.0}",
        if recording {
            "this attempt"
        } else {
            "practice"
        },
        c.elapsed_s,
        c.time_limit_s,
        c.score
    ));
    for h in &c.hints {
        ui.colored_label(Color32::YELLOW, format!("> {h}"));
    }
    for line in &c.verdicts {
        let colour = match line.standing {
            Standing::Passing => Color32::LIGHT_GREEN,
            Standing::Failing => Color32::LIGHT_RED,
            Standing::NotYet => Color32::GRAY,
        };
        let text = match line.standing {
            Standing::NotYet => format!("{} (not yet)", line.line.trim_end_matches(": FAIL")),
            _ => line.line.clone(),
        };
        ui.colored_label(colour, text);
    }
    if !recording {
        ui.small("record to make it an attempt: the coaching starts again with the recording");
    }
}

/// Show or hide the expert's ghost, who it is and which of its frames to show.
fn ghost_controls(ui: &mut egui::Ui, t: &mut crate::trainer::Trainer, task: sono_scan::task::Task) {
    t.want_ghost();
    ui.horizontal(|ui| {
        ui.checkbox(&mut t.ghost.show, "expert's ghost")
            .on_hover_text("the expert's probe and path in the 3-D view, its image beside yours");
        egui::ComboBox::from_id_salt("ghost-expert")
            .selected_text(t.ghost.expert.as_str())
            .show_ui(ui, |ui| {
                // Listed when the box opens, not every frame.
                let mut experts = vec![Trainee::Scripted];
                if task == sono_scan::task::Task::Carotid {
                    experts.extend(
                        sono_scan::policies::PolicyRegistry::builtin()
                            .names()
                            .into_iter()
                            .filter(|n| *n != "hold")
                            .map(|n| Trainee::Policy(n.to_string())),
                    );
                }
                for e in experts {
                    let label = e.as_str();
                    ui.selectable_value(&mut t.ghost.expert, e, label);
                }
            });
    });
    if !t.ghost.show {
        return;
    }
    ui.horizontal(|ui| {
        ui.label("its image");
        ui.radio_value(
            &mut t.ghost.image,
            GhostImage::NearYourProbe,
            "near your probe",
        );
        ui.radio_value(&mut t.ghost.image, GhostImage::AtItsTime, "at its time");
    });
    if t.ghost.is_running() {
        ui.small("recording the expert's attempt...");
    } else if let Some(e) = &t.ghost.error {
        ui.colored_label(Color32::LIGHT_RED, e.as_str());
    } else if let Some(g) = t.ghost_track() {
        ui.colored_label(
            GHOST_COLOUR,
            format!(
                "ghost: {}, {:.1} s from its hand-over",
                g.expert,
                g.duration_s()
            ),
        );
    }
}

/// The ghost's image beside the trainee's (right panel), and how far the trainee is from its path.
pub(super) fn ghost_image(
    ui: &mut egui::Ui,
    st: &UiState,
    v: &View,
    texture: Option<egui::TextureId>,
) {
    let Some((frame, caption)) = ghost_frame(st, v) else {
        return;
    };
    let Some(tex) = texture else {
        return;
    };
    ui.colored_label(GHOST_COLOUR, caption);
    let w = ui.available_width().min(400.0);
    let size = egui::Vec2::new(w, w * frame.height as f32 / frame.width.max(1) as f32);
    ui.image((tex, size));
}

/// The ghost frame to show now, and what it is.
pub(super) fn ghost_frame<'a>(
    st: &'a UiState,
    v: &View,
) -> Option<(&'a sono_scan::exercise::trace::TraceFrame, String)> {
    let g = st.trainer.ghost_track()?;
    let position = v.world_from_probe.translation.vector;
    let from_path = g.distance_to_path_m(&position).map_or(String::new(), |d| {
        format!("; you are {:.1} mm from its path", d * 1e3)
    });
    match st.trainer.ghost.image {
        GhostImage::AtItsTime => {
            let since = v.time_s - v.started_at_s?;
            let f = g.frame_at(since)?;
            Some((
                f,
                format!(
                    "expert ({}) at {:.1} s{from_path}",
                    g.expert,
                    f.time_s - g.trace.start_s
                ),
            ))
        }
        GhostImage::NearYourProbe => {
            let (f, d) = g.nearest_frame(&position)?;
            Some((
                f,
                format!(
                    "expert ({}) nearest your probe: {:.1} mm away{from_path}",
                    g.expert,
                    d * 1e3
                ),
            ))
        }
    }
}

/// The last debrief in its own window: the plots, the best and worst frames, the moments that cost
/// points, and the comparison with the ghost.
pub(super) fn debrief_window(
    ctx: &egui::Context,
    st: &mut UiState,
    textures: &[Option<egui::TextureId>],
) {
    let t = &mut st.trainer;
    if !t.show_debrief {
        return;
    }
    let Some(Ok(o)) = &t.last else {
        return;
    };
    let a = &o.attempt.assessment;
    let mut open = true;
    egui::Window::new("Debrief")
        .open(&mut open)
        .default_width(640.0)
        .show(ctx, |ui| {
            ui.label(format!(
                "{}: {} ({:.0} / 100), {:.1} s",
                o.attempt.exercise,
                if a.passed { "passed" } else { "not passed" },
                a.score,
                a.metrics.time_s
            ));
            egui::ScrollArea::vertical().show(ui, |ui| {
                let shown = t.debrief_images.iter().zip(textures);
                let mut frames = Vec::new();
                for (img, tex) in shown {
                    let Some(tex) = tex else { continue };
                    if img.label == "plots" {
                        let w = ui.available_width().min(900.0);
                        let h = w * img.height as f32 / img.width.max(1) as f32;
                        ui.image((*tex, egui::Vec2::new(w, h)));
                    } else {
                        frames.push((img, *tex));
                    }
                }
                ui.horizontal(|ui| {
                    for (img, tex) in frames {
                        ui.vertical(|ui| {
                            ui.label(img.label);
                            let w = 240.0;
                            let h = w * img.height as f32 / img.width.max(1) as f32;
                            ui.image((tex, egui::Vec2::new(w, h)));
                        });
                    }
                });
                if !a.moments.is_empty() {
                    ui.label("moments that cost points");
                    for m in &a.moments {
                        ui.small(format!("{:.1}-{:.1} s: {}", m.from_s, m.to_s, m.what));
                    }
                }
                if let Some(g) = &o.attempt.ghost {
                    ui.colored_label(
                        GHOST_COLOUR,
                        format!(
                            "against the expert ({}): {} frames matched, SSIM {:.2}, {:.1} mm from its path",
                            g.expert, g.matched_frames, g.ssim_mean, g.path_distance_mean_mm
                        ),
                    );
                }
            });
        });
    t.show_debrief = open;
}
