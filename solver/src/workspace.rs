//! The reachable workspace written out (the paper's Figure 6b): the kinematics
//! library's sampled tips (`cdhrm_kinematics::workspace::sample`) as CSV, an SVG of three
//! projections, and the reach figures.

use cdhrm_kinematics::workspace::sample;
use cdhrm_kinematics::Chain;
use nalgebra::Vector3;
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

/// Reach figures of a sampled workspace, m.
#[derive(Debug, Clone, Serialize)]
pub struct WorkspaceSummary {
    pub samples: usize,
    pub seed: u64,
    pub straight_reach_m: f64,
    /// Largest distance of a sampled tip from the base origin.
    pub max_reach_m: f64,
    pub min_reach_m: f64,
    pub x_range_m: [f64; 2],
    pub y_range_m: [f64; 2],
    pub z_range_m: [f64; 2],
    pub csv: String,
    pub svg: String,
}

/// A workspace file that could not be written: which, and why.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct WriteError {
    pub path: std::path::PathBuf,
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

/// Sample the workspace and write `workspace.csv` and `workspace.svg` into `dir`.
pub fn write(chain: &Chain, samples: usize, seed: u64, dir: &Path) -> Result<WorkspaceSummary, WriteError> {
    let failed = |path: &Path| {
        let path = path.to_path_buf();
        move |e: Box<dyn std::error::Error + Send + Sync>| WriteError { path, source: e }
    };
    std::fs::create_dir_all(dir).map_err(|e| failed(dir)(e.into()))?;
    let points = sample(chain, samples, seed);
    let csv_path = dir.join("workspace.csv");
    let write_csv = || -> Result<(), csv::Error> {
        let mut w = csv::Writer::from_path(&csv_path)?;
        w.write_record(["x_m", "y_m", "z_m"])?;
        for p in &points {
            w.write_record([p.x.to_string(), p.y.to_string(), p.z.to_string()])?;
        }
        Ok(w.flush()?)
    };
    write_csv().map_err(|e| failed(&csv_path)(e.into()))?;

    let range = |f: fn(&Vector3<f64>) -> f64| {
        points.iter().map(f).fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| [lo.min(v), hi.max(v)])
    };
    let reach = range(|p| p.norm());
    let summary = WorkspaceSummary {
        samples,
        seed,
        straight_reach_m: chain.straight_length(),
        max_reach_m: reach[1],
        min_reach_m: reach[0],
        x_range_m: range(|p| p.x),
        y_range_m: range(|p| p.y),
        z_range_m: range(|p| p.z),
        csv: csv_path.display().to_string(),
        svg: dir.join("workspace.svg").display().to_string(),
    };
    let svg = dir.join("workspace.svg");
    plot(&points, &summary, &svg).map_err(|e| failed(&svg)(e.to_string().into()))?;
    Ok(summary)
}

fn plot(points: &[Vector3<f64>], s: &WorkspaceSummary, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(path, (1500, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Reachable workspace: {} samples, reach {:.0}-{:.0} mm (straight {:.0} mm)",
            s.samples,
            s.min_reach_m * 1e3,
            s.max_reach_m * 1e3,
            s.straight_reach_m * 1e3
        ),
        ("sans-serif", 20),
    )?;
    let panels = root.split_evenly((1, 3));
    let mm = |v: f64| v * 1e3;
    let pad = |r: [f64; 2]| {
        let m = (r[1] - r[0]).max(1e-3) * 0.05;
        mm(r[0] - m)..mm(r[1] + m)
    };
    // (x label, y label, x range, y range, projection)
    type View<'l> = (&'l str, &'l str, [f64; 2], [f64; 2], fn(&Vector3<f64>) -> (f64, f64));
    let views: [View; 3] = [
        ("x (mm)", "y (mm)", s.x_range_m, s.y_range_m, |p| (p.x, p.y)),
        ("x (mm)", "z (mm)", s.x_range_m, s.z_range_m, |p| (p.x, p.z)),
        ("y (mm)", "z (mm)", s.y_range_m, s.z_range_m, |p| (p.y, p.z)),
    ];
    for (panel, (xl, yl, xr, yr, project)) in panels.iter().zip(views) {
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(pad(xr), pad(yr))?;
        chart.configure_mesh().light_line_style(WHITE).x_desc(xl).y_desc(yl).draw()?;
        chart.draw_series(points.iter().map(|p| {
            let (u, v) = project(p);
            Circle::new((mm(u), mm(v)), 2, BLUE.mix(0.35).filled())
        }))?;
    }
    root.present()?;
    Ok(())
}
