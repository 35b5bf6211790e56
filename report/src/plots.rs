//! The report's SVG plots, in the manner of the paper's Figures 7-9.

use crate::analysis::Tick;
use crate::dist;
use plotters::prelude::*;
use std::path::Path;

/// At most `max` evenly spaced items, so the SVGs stay small.
fn thin<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    let step = v.len().div_ceil(max).max(1);
    v.iter().step_by(step).copied().collect()
}

/// One plotted line: its label, its (t, value) points, its colour.
pub(crate) type Series = (String, Vec<(f64, f64)>, RGBColor);

pub(crate) fn series_chart<'a>(
    path: &'a Path,
    title: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), Box<dyn std::error::Error + 'a>> {
    let root = SVGBackend::new(path, (1000, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let all = series.iter().flat_map(|s| s.1.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 >= x1 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    chart.configure_mesh().light_line_style(WHITE).x_desc("t (s)").y_desc(y_label).draw()?;
    for (name, points, color) in series {
        let color = *color;
        chart
            .draw_series(LineSeries::new(thin(points, 2000), color))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], color));
    }
    if series.len() <= 16 {
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    root.present()?;
    Ok(())
}

pub(crate) fn color(i: usize) -> RGBColor {
    let (r, g, b) = Palette99::COLORS[i % Palette99::COLORS.len()];
    RGBColor(r, g, b)
}

/// A plot that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", file.display())]
pub struct PlotError {
    pub file: std::path::PathBuf,
    message: String,
}

impl PlotError {
    /// The error of drawing `file` (plotters' errors borrow the backend, so kept as text).
    pub(crate) fn of(file: &Path) -> impl Fn(Box<dyn std::error::Error + '_>) -> PlotError + '_ {
        move |e| PlotError { file: file.to_path_buf(), message: e.to_string() }
    }
}

/// Every plot of the report, into `dir`.
pub(crate) fn plots(
    dir: &Path,
    window: &[&Tick],
    cables: usize,
    practical_speed: &[(f64, f64)],
) -> Result<(), PlotError> {
    let path = dir.join("path.svg");
    writing_path(&path, window).map_err(PlotError::of(&path))?;
    let angles = window.iter().find_map(|t| t.angles.as_ref().map(|a| a.len())).unwrap_or(0);
    let angle_series: Vec<Series> = (0..angles)
        .map(|m| {
            let pts = window.iter().filter_map(|t| Some((t.t, t.angles.as_ref()?[m].to_degrees()))).collect();
            (format!("{}{}", if m % 2 == 0 { "α" } else { "β" }, m / 2 + 1), pts, color(m))
        })
        .collect();
    let path = dir.join("joint_angles.svg");
    series_chart(&path, "Desired joint angles", "angle (deg)", &angle_series).map_err(PlotError::of(&path))?;
    let mut cable_series = Vec::new();
    for r in 0..cables {
        let d = window.iter().filter_map(|t| Some((t.t, t.desired.as_ref()?[r] * 1e3))).collect();
        let m = window.iter().filter_map(|t| Some((t.t, t.measured.as_ref()?[r] * 1e3))).collect();
        cable_series.push((format!("l_d{}", r + 1), d, color(r)));
        cable_series.push((format!("l_{}", r + 1), m, color(r).mix(0.5).to_rgba().rgb_tuple_color()));
    }
    let path = dir.join("cable_displacement.svg");
    series_chart(
        &path,
        "Desired (l_d) and practical (l, encoder) cable displacement",
        "displacement (mm)",
        &cable_series,
    )
    .map_err(PlotError::of(&path))?;
    let error_series: Vec<_> = (0..cables)
        .map(|r| {
            let pts = window
                .iter()
                .filter_map(|t| Some((t.t, (t.desired.as_ref()?[r] - t.measured.as_ref()?[r]) * 1e6)))
                .collect();
            (format!("e{}", r + 1), pts, color(r))
        })
        .collect();
    let path = dir.join("tracking_error.svg");
    series_chart(&path, "Tracking error per cable", "e = l_d - l (µm)", &error_series).map_err(PlotError::of(&path))?;
    let desired_speed: Vec<(f64, f64)> =
        window.iter().filter_map(|t| t.task.map(|x| (t.t, dist(&x.1, &[0.0; 3]) * 1e3))).collect();
    let practical: Vec<(f64, f64)> = practical_speed.iter().map(|&(t, v)| (t, v * 1e3)).collect();
    let path = dir.join("velocity.svg");
    series_chart(
        &path,
        "End-effector speed",
        "speed (mm/s)",
        &[("desired".into(), desired_speed, BLUE), ("practical (truth)".into(), practical, RED)],
    )
    .map_err(PlotError::of(&path))
}

/// Figure 7: the writing path on the board, pen-down samples, seen from the base.
fn writing_path<'a>(path: &'a Path, window: &[&Tick]) -> Result<(), Box<dyn std::error::Error + 'a>> {
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let desired: Vec<(f64, f64)> =
        window.iter().filter_map(|t| t.task.filter(|x| x.2).map(|x| (-x.0[1] * 1e3, x.0[2] * 1e3))).collect();
    let practical: Vec<(f64, f64)> = window
        .iter()
        .filter(|t| t.task.is_some_and(|x| x.2))
        .filter_map(|t| t.truth_position.map(|p| (-p[1] * 1e3, p[2] * 1e3)))
        .collect();
    let (u0, u1) = desired.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (v0, v1) = desired.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if !desired.is_empty() {
        let mut chart = ChartBuilder::on(&root)
            .caption("Writing path on the board, seen from the base", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(u0 - 5.0..u1 + 5.0, v0 - 5.0..v1 + 5.0)?;
        chart.configure_mesh().light_line_style(WHITE).x_desc("u = -y (mm)").y_desc("v = z (mm)").draw()?;
        chart
            .draw_series(desired.iter().step_by(3).map(|&p| Circle::new(p, 2, BLUE.filled())))?
            .label("desired")
            .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
        chart
            .draw_series(practical.iter().step_by(3).map(|&p| Circle::new(p, 1, RED.filled())))?
            .label("practical (simulator truth)")
            .legend(|(x, y)| Circle::new((x, y), 3, RED.filled()));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperMiddle)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

trait RgbTuple {
    fn rgb_tuple_color(&self) -> RGBColor;
}

impl RgbTuple for RGBAColor {
    fn rgb_tuple_color(&self) -> RGBColor {
        // Blend toward white by the alpha, so a lighter shade of the same hue.
        let a = self.3;
        let blend = |c: u8| (f64::from(c) * a + 255.0 * (1.0 - a)) as u8;
        RGBColor(blend(self.0), blend(self.1), blend(self.2))
    }
}
