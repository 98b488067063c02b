//! The contact wrench plots: force and torque over the last 10 s.

use bevy_egui::egui;

use crate::view::View;

/// Points per plotted line.
pub const PLOT_POINTS: usize = 250;

pub(super) fn plots(ui: &mut egui::Ui, v: &View) {
    use egui_plot::{Legend, Line, Plot};
    ui.heading("Contact wrench (last 10 s)");
    let h = &v.history;
    // At most PLOT_POINTS points a line: the 100 Hz history has 1000 over 10 s.
    let stride = h.len().div_ceil(PLOT_POINTS).max(1);
    let series = |f: &dyn Fn(&sono_sim::ft_sensor::Wrench) -> f64| -> Vec<[f64; 2]> {
        h.iter()
            .step_by(stride)
            .map(|s| [s.time_s, f(&s.wrench)])
            .collect()
    };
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
            ("Fx N", series(&|w| w.force_n.x)),
            ("Fy N", series(&|w| w.force_n.y)),
            ("Fz N", series(&|w| w.force_n.z)),
        ],
    );
    plot(
        ui,
        "torque",
        110.0,
        [
            ("Tx N m", series(&|w| w.torque_nm.x)),
            ("Ty N m", series(&|w| w.torque_nm.y)),
            ("Tz N m", series(&|w| w.torque_nm.z)),
        ],
    );
}
