//! A real tracker's measurements beside a run: `RUN_DIR/tracker.csv`, one row per
//! measurement, `t_s,x_m,y_m,z_m`: the time on the tracker's own clock (s) and the tip in
//! the arm's base frame (m); a row whose position is empty or not a number is a lost
//! measurement. Its clock is aligned to the run's by cross-correlating the motion: the
//! tracker's tip velocity against the tip velocity the cables give, over every offset
//! the two recordings allow, to the tick and then within it.

use nalgebra::Vector3;
use std::path::{Path, PathBuf};

pub const FILE: &str = "tracker.csv";

/// One measurement on the tracker's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub t_s: f64,
    pub position: Vector3<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("{file}: {source}")]
    Read { file: PathBuf, source: csv::Error },
    #[error("{file} row {row}: {field} = '{value}' is not a number")]
    NotANumber { file: PathBuf, row: usize, field: &'static str, value: String },
    #[error("{file} row {row}: t_s = {t} is not after the previous row's {previous}")]
    NotAfter { file: PathBuf, row: usize, t: f64, previous: f64 },
    #[error("{file}: needs the columns t_s, x_m, y_m and z_m; it has {columns}")]
    Columns { file: PathBuf, columns: String },
    #[error("{file}: fewer than 3 measurements")]
    TooFew { file: PathBuf },
}

/// The measurements of `path`, in time order (lost ones left out).
pub fn read(path: &Path) -> Result<Vec<Measurement>, CsvError> {
    let file = || path.to_path_buf();
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|source| CsvError::Read { file: file(), source })?;
    let headers = reader.headers().map_err(|source| CsvError::Read { file: file(), source })?.clone();
    let column = |name: &str| headers.iter().position(|h| h == name);
    let (Some(t), Some(x), Some(y), Some(z)) = (column("t_s"), column("x_m"), column("y_m"), column("z_m")) else {
        return Err(CsvError::Columns { file: file(), columns: headers.iter().collect::<Vec<_>>().join(", ") });
    };
    let mut out: Vec<Measurement> = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|source| CsvError::Read { file: file(), source })?;
        let row = i + 1;
        let cell = |k: usize| record.get(k).unwrap_or("");
        let time = cell(t).parse::<f64>().ok().filter(|v| v.is_finite());
        let time =
            time.ok_or_else(|| CsvError::NotANumber { file: file(), row, field: "t_s", value: cell(t).into() })?;
        if let Some(previous) = out.last().map(|m| m.t_s).filter(|p| time <= *p) {
            return Err(CsvError::NotAfter { file: file(), row, t: time, previous });
        }
        let axes: Vec<Option<f64>> =
            [x, y, z].iter().map(|&k| cell(k).parse::<f64>().ok().filter(|v| v.is_finite())).collect();
        if let [Some(x), Some(y), Some(z)] = axes[..] {
            out.push(Measurement { t_s: time, position: Vector3::new(x, y, z) });
        }
    }
    if out.len() < 3 {
        return Err(CsvError::TooFew { file: file() });
    }
    Ok(out)
}

/// Ticks either side of a tick over which the cables' tip velocity is taken.
const VELOCITY_HALF_WINDOW: usize = 5;
/// The coarse search's step, s, and the fine search's reach either side of its best.
const COARSE_STEP_S: f64 = 0.01;
const FINE_REACH_S: f64 = 0.05;

/// The offset to add to the tracker's times to put them on the run's clock, s: where the
/// tracker's tip velocity correlates best (normalised over the overlap) with the velocity
/// of the cables' tip (`tips`, every tick, `period_s` apart from tick 0). Coarse over
/// every offset the two recordings allow, every 10 ms; then tick by tick within 50 ms of
/// that, and within the tick by the parabola through the best and its neighbours. The
/// velocities, not the positions: the arm is not calibrated yet, and its geometry's
/// error (0.8 mm on the prototype, varying with the pose) pulled a position match 3.9 ms
/// off; the velocity match was 0.4 ms off, which the fit's tracker delay takes up.
pub fn align(measurements: &[Measurement], tips: &[Vector3<f64>], period_s: f64) -> Option<f64> {
    let h = VELOCITY_HALF_WINDOW;
    if tips.len() < 2 * h + 2 || measurements.len() < 3 {
        return None;
    }
    let tick_of = |t: f64, offset: f64| {
        let k = ((t + offset) / period_s).round();
        (k >= 0.0 && (k as usize) < tips.len()).then_some(k as usize)
    };
    let velocity: Vec<Vector3<f64>> = (0..tips.len())
        .map(|k| {
            let (a, b) = (k.saturating_sub(h), (k + h).min(tips.len() - 1));
            (tips[b] - tips[a]) / ((b - a) as f64 * period_s)
        })
        .collect();
    let tracker: Vec<(f64, Vector3<f64>)> =
        measurements.windows(3).map(|w| (w[1].t_s, (w[2].position - w[0].position) / (w[2].t_s - w[0].t_s))).collect();
    let correlation = |offset: f64, stride: usize| {
        let (mut dot, mut a, mut b, mut count) = (0.0, 0.0, 0.0, 0usize);
        for (t, v) in tracker.iter().step_by(stride) {
            if let Some(k) = tick_of(*t, offset) {
                dot += v.dot(&velocity[k]);
                a += v.norm_squared();
                b += velocity[k].norm_squared();
                count += 1;
            }
        }
        // An overlap of a tenth of the tracker's record or less is no candidate.
        if count * stride * 10 < tracker.len() || a * b <= 0.0 {
            f64::NEG_INFINITY
        } else {
            dot / (a * b).sqrt()
        }
    };
    let run_s = tips.len() as f64 * period_s;
    let (first, last) = (measurements[0].t_s, measurements[measurements.len() - 1].t_s);
    let grid = |from: f64, to: f64, step: f64| {
        let steps = ((to - from) / step).ceil() as usize;
        (0..=steps).map(move |i| from + i as f64 * step)
    };
    let best = |from: f64, to: f64, step: f64, stride: usize| {
        grid(from, to, step)
            .map(|o| (o, correlation(o, stride)))
            .filter(|(_, c)| c.is_finite())
            .max_by(|a, b| a.1.total_cmp(&b.1))
    };
    let (coarse, _) = best(-last, run_s - first, COARSE_STEP_S, 4)?;
    let (fine, peak) = best(coarse - FINE_REACH_S, coarse + FINE_REACH_S, period_s, 1)?;
    let (before, after) = (correlation(fine - period_s, 1), correlation(fine + period_s, 1));
    let curvature = before - 2.0 * peak + after;
    let shift = if curvature < 0.0 { 0.5 * (before - after) / curvature } else { 0.0 };
    Some(fine + shift.clamp(-0.5, 0.5) * period_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> PathBuf {
        let path = std::env::temp_dir().join(format!("cdhrm-tracker-csv-{}-{}.csv", std::process::id(), text.len()));
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn rows_are_read_lost_ones_skipped_and_a_bad_one_named() {
        let ok = read(&file("t_s,x_m,y_m,z_m\n0.0,1,2,3\n0.01,,,\n0.02,1,2,3.5\n0.03,1,2,4\n")).unwrap();
        assert_eq!(ok.len(), 3);
        assert_eq!(ok[1].position, Vector3::new(1.0, 2.0, 3.5));
        let e = read(&file("t_s,x_m,y_m,z_m\n0.0,1,2,3\nsoon,1,2,3\n")).unwrap_err().to_string();
        assert!(e.contains("row 2") && e.contains("t_s = 'soon'"), "{e}");
        let e = read(&file("t_s,x_m,y_m,z_m\n0.1,1,2,3\n0.05,1,2,3\n")).unwrap_err().to_string();
        assert!(e.contains("row 2") && e.contains("not after"), "{e}");
        let e = read(&file("time,x,y,z\n0.1,1,2,3\n")).unwrap_err().to_string();
        assert!(e.contains("needs the columns t_s, x_m, y_m and z_m"), "{e}");
    }
}
