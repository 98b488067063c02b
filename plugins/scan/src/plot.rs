//! PNG plots: the training runs' loss curves (from their `loss.csv`). Drawn by plotters into a pixel
//! buffer and written by `image`; the text uses a bundled font (egui's Ubuntu Light), so plotting needs
//! no system fonts.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

const WIDTH_PX: u32 = 1200;
const HEIGHT_PX: u32 = 520;
const FONT: &str = "sans-serif";
const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One line of a chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// One panel: its titles, a logarithmic y axis or not, an x to mark (the selected step), and x
/// ranges to shade (the moments that cost points).
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_y: bool,
    pub mark_x: Option<f64>,
    pub spans: Vec<(f64, f64)>,
    pub series: Vec<Series>,
}

fn fonts() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
            .is_ok()
    });
    if ok {
        Ok(())
    } else {
        bail!("the bundled plot font does not parse")
    }
}

/// Writes the panels side by side as one PNG at `path`.
pub fn write_png(path: &Path, panels: &[Panel]) -> Result<()> {
    if panels.is_empty() {
        bail!("{}: nothing to plot", path.display());
    }
    fonts()?;
    let mut pixels = vec![255u8; (WIDTH_PX * HEIGHT_PX * 3) as usize];
    {
        let root =
            BitMapBackend::with_buffer(&mut pixels, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
        let areas = root.split_evenly((1, panels.len()));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, panel).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        }
        root.present()
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    }
    image::RgbImage::from_raw(WIDTH_PX, HEIGHT_PX, pixels)
        .context("the plot's pixel buffer does not match its size")?
        .save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The value drawn for `y`: its log10 on a logarithmic axis (where only positive values show).
fn axis_y(y: f64, log_y: bool) -> Option<f64> {
    match (y.is_finite(), log_y) {
        (false, _) => None,
        (true, false) => Some(y),
        (true, true) => (y > 0.0).then(|| y.log10()),
    }
}

fn draw_panel(area: &DrawingArea<BitMapBackend<'_>, Shift>, panel: &Panel) -> Result<()> {
    let err = |e: DrawingAreaErrorKind<_>| anyhow!("panel {:?}: {e}", panel.title);
    let lines: Vec<(String, Vec<(f64, f64)>)> = panel
        .series
        .iter()
        .map(|s| {
            let points = s
                .points
                .iter()
                .filter(|(x, _)| x.is_finite())
                .filter_map(|&(x, y)| axis_y(y, panel.log_y).map(|y| (x, y)))
                .collect();
            (s.label.clone(), points)
        })
        .collect();
    let all = || lines.iter().flat_map(|(_, p)| p.iter());
    let Some((x0, x1, y0, y1)) = all().fold(None, |b: Option<(f64, f64, f64, f64)>, &(x, y)| {
        Some(b.map_or((x, x, y, y), |(a, b, c, d)| {
            (a.min(x), b.max(x), c.min(y), d.max(y))
        }))
    }) else {
        bail!("panel {:?}: no finite values to plot", panel.title);
    };
    let pad_y = ((y1 - y0) * 0.05).max(1e-9);
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let log_y = panel.log_y;
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 22))
        .margin(14)
        .x_label_area_size(42)
        .y_label_area_size(72)
        .build_cartesian_2d(x0..x1, (y0 - pad_y)..(y1 + pad_y))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT, 14))
        .y_label_formatter(&|v| {
            if log_y {
                format!("{:.3e}", 10f64.powf(*v))
            } else {
                format!("{v:.3}")
            }
        })
        .draw()
        .map_err(err)?;
    for &(a, b) in &panel.spans {
        // A moment of no length still shows: at least a thousandth of the axis.
        let b = b.max(a + (x1 - x0) * 1e-3);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a, y0 - pad_y), (b, y1 + pad_y)],
                RGBColor(214, 39, 40).mix(0.15).filled(),
            )))
            .map_err(err)?;
    }
    if let Some(x) = panel.mark_x {
        chart
            .draw_series(LineSeries::new(
                [(x, y0 - pad_y), (x, y1 + pad_y)],
                BLACK.mix(0.35).stroke_width(1),
            ))
            .map_err(err)?
            .label(format!("selected ({x})"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.mix(0.35)));
    }
    for (i, (label, points)) in lines.into_iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// The loss curves of a training run: `loss.csv` (first column the step or epoch, then one column per
/// figure) drawn as `loss.png` beside it: the losses and errors (columns named `*loss*` or `*mse*`) on a
/// logarithmic axis, the other figures (accuracy, F1, ...) on a linear one; `seconds` is left out.
pub fn loss_curves(
    csv_path: &Path,
    png_path: &Path,
    title: &str,
    mark_x: Option<f64>,
) -> Result<()> {
    let mut reader = csv::Reader::from_path(csv_path)
        .with_context(|| format!("cannot read {}", csv_path.display()))?;
    let header: Vec<String> = reader
        .headers()
        .with_context(|| format!("{}: no header", csv_path.display()))?
        .iter()
        .map(str::to_string)
        .collect();
    let Some(x_name) = header.first().cloned() else {
        bail!("{}: empty header", csv_path.display());
    };
    let mut columns: Vec<Vec<(f64, f64)>> = vec![Vec::new(); header.len()];
    for (row, record) in reader.records().enumerate() {
        let record = record.with_context(|| format!("{}: row {}", csv_path.display(), row + 2))?;
        let values: Vec<f64> = record
            .iter()
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| anyhow!("{}: row {}: {e}", csv_path.display(), row + 2))?;
        if values.len() != header.len() {
            bail!(
                "{}: row {} has {} values for {} columns",
                csv_path.display(),
                row + 2,
                values.len(),
                header.len()
            );
        }
        for (c, v) in values.iter().enumerate() {
            columns[c].push((values[0], *v));
        }
    }
    let (mut losses, mut others) = (Vec::new(), Vec::new());
    for (name, points) in header.iter().zip(columns).skip(1) {
        let series = Series {
            label: name.replace('_', " "),
            points,
        };
        if name.contains("loss") || name.contains("mse") {
            losses.push(series);
        } else if name != "seconds" {
            others.push(series);
        }
    }
    let panel = |title: String, y_label: &str, log_y: bool, series| Panel {
        title,
        x_label: x_name.clone(),
        y_label: y_label.into(),
        log_y,
        mark_x,
        series,
        ..Panel::default()
    };
    let mut panels = Vec::new();
    if !losses.is_empty() {
        panels.push(panel(
            format!("{title}: losses"),
            "loss (log scale)",
            true,
            losses,
        ));
    }
    if !others.is_empty() {
        panels.push(panel(
            format!("{title}: validation figures"),
            "value",
            false,
            others,
        ));
    }
    write_png(png_path, &panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loss_curves_draw_a_png_and_bad_logs_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("loss.csv");
        std::fs::write(
            &csv,
            "step,train_loss,validation_loss,bifurcation_f1,seconds\n500,0.8,0.4,0.5,10\n1000,0.2,0.1,0.8,11\n",
        )
        .unwrap();
        let png = dir.path().join("loss.png");
        loss_curves(&csv, &png, "test", Some(1000.0)).unwrap();
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (WIDTH_PX, HEIGHT_PX));
        // Lines in the series' colours were drawn (not a blank canvas).
        let coloured = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        assert!(coloured > 100, "{coloured} pixels of the first series");
        std::fs::write(&csv, "step,loss\n1,abc\n").unwrap();
        let e = loss_curves(&csv, &png, "test", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("loss.csv") && e.contains("row 2"), "{e}");
    }
}
