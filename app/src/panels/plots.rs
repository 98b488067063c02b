//! The contact plots over the last 10 s: the pressing force against the controller's target with the
//! inspiration the breathing detection saw (shaded; the target rises by its increase there), and the
//! wrench's force and torque components.

use bevy_egui::egui;

use crate::view::{View, inspiration_spans};

/// Points per plotted line.
pub const PLOT_POINTS: usize = 250;

pub(super) fn plots(ui: &mut egui::Ui, v: &View) {
    use egui_plot::{Legend, Line, Plot, Span};
    let h = &v.history;
    // At most PLOT_POINTS points a line: the 100 Hz history has 1000 over 10 s.
    let stride = h.len().div_ceil(PLOT_POINTS).max(1);
    let series = |f: &dyn Fn(&crate::view::WrenchSample) -> Option<f64>| -> Vec<[f64; 2]> {
        h.iter()
            .step_by(stride)
            .filter_map(|s| f(s).map(|y| [s.time_s, y]))
            .collect()
    };
    let target = series(&|s| s.force_target_n);
    if !target.is_empty() {
        ui.heading("Pressing force (last 10 s)");
        let spans = inspiration_spans(h);
        Plot::new("pressing")
            .height(110.0)
            .legend(Legend::default())
            .include_y(0.0)
            .allow_drag(false)
            .show(ui, |p| {
                for (k, (from, to)) in spans.iter().enumerate() {
                    // One legend entry for all the spans.
                    let name = if k == 0 { "inspiration" } else { "" };
                    p.span(
                        Span::new(name, *from..=*to)
                            .fill(egui::Color32::from_rgba_unmultiplied(90, 170, 255, 40)),
                    );
                }
                p.line(Line::new(
                    "pressing N",
                    series(&|s| Some(-s.wrench.force_n.z)),
                ));
                p.line(Line::new("target N", target));
            });
    }
    ui.heading("Contact wrench (last 10 s)");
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
            ("Fx N", series(&|s| Some(s.wrench.force_n.x))),
            ("Fy N", series(&|s| Some(s.wrench.force_n.y))),
            ("Fz N", series(&|s| Some(s.wrench.force_n.z))),
        ],
    );
    plot(
        ui,
        "torque",
        110.0,
        [
            ("Tx N m", series(&|s| Some(s.wrench.torque_nm.x))),
            ("Ty N m", series(&|s| Some(s.wrench.torque_nm.y))),
            ("Tz N m", series(&|s| Some(s.wrench.torque_nm.z))),
        ],
    );
}
