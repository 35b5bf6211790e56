//! Preview: the planned trajectory as CSV and an SVG (board plane and speed), without
//! running anything.

use crate::trajectory::Trajectory;
use crate::PlanError;
use plotters::prelude::*;
use std::path::Path;

pub fn write(traj: &Trajectory, dir: &Path) -> Result<(), PlanError> {
    let file = |path: &Path| {
        let path = path.to_path_buf();
        move |e: Box<dyn std::error::Error + Send + Sync>| PlanError::File { path, source: e }
    };
    std::fs::create_dir_all(dir).map_err(|e| file(dir)(e.into()))?;
    let csv_path = dir.join("plan.csv");
    let write_csv = || -> Result<(), csv::Error> {
        let mut w = csv::Writer::from_path(&csv_path)?;
        w.write_record(["t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "tool_down"])?;
        for s in &traj.samples {
            let (p, v) = (s.position, s.velocity);
            let row = [s.t, p.x, p.y, p.z, v.x, v.y, v.z, f64::from(u8::from(s.tool_down))];
            w.write_record(row.iter().map(|x| x.to_string()))?;
        }
        Ok(w.flush()?)
    };
    write_csv().map_err(|e| file(&csv_path)(e.into()))?;
    let svg = dir.join("plan.svg");
    plot(traj, &svg).map_err(|e| file(&svg)(e.to_string().into()))
}

fn plot(traj: &Trajectory, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(600);
    // Board plane as seen from the base: u = −y (mm), v = z (mm).
    let uv: Vec<(f64, f64, bool)> =
        traj.samples.iter().map(|s| (-s.position.y * 1e3, s.position.z * 1e3, s.tool_down)).collect();
    let (umin, umax) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (vmin, vmax) = uv.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let pad = 5.0;
    let mut chart = ChartBuilder::on(&left)
        .caption("Planned path on the board (seen from the base)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(umin - pad..umax + pad, vmin - pad..vmax + pad)?;
    chart.configure_mesh().x_desc("u = -y (mm)").y_desc("v = z (mm)").draw()?;
    let mut stroke = Vec::new();
    for &(u, v, down) in &uv {
        if down {
            stroke.push((u, v));
        } else if !stroke.is_empty() {
            chart.draw_series(LineSeries::new(std::mem::take(&mut stroke), BLUE.stroke_width(2)))?;
        }
    }
    if !stroke.is_empty() {
        chart.draw_series(LineSeries::new(stroke, BLUE.stroke_width(2)))?;
    }
    chart.draw_series(
        uv.iter()
            .step_by(10)
            .filter(|p| !p.2)
            .map(|&(u, v, _)| Circle::new((u, v), 1, RGBColor(180, 180, 180).filled())),
    )?;
    let speeds: Vec<(f64, f64)> = traj.samples.iter().map(|s| (s.t, s.velocity.norm() * 1e3)).collect();
    let tmax = speeds.last().map_or(1.0, |s| s.0).max(1e-3);
    let vmax = speeds.iter().map(|s| s.1).fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(&right)
        .caption("Planned end-effector speed", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..tmax, 0.0..vmax * 1.1)?;
    chart.configure_mesh().x_desc("t (s)").y_desc("speed (mm/s)").draw()?;
    chart.draw_series(LineSeries::new(speeds, RED))?;
    root.present()?;
    Ok(())
}
