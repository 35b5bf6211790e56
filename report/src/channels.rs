//! `channels.csv`: every channel of every tick, a row written as each tick is folded in
//! (nothing of the run held for it).

use crate::analysis::Tick;
use std::fs::File;
use std::path::{Path, PathBuf};

pub(crate) struct Channels {
    path: PathBuf,
    writer: Option<csv::Writer<File>>,
    /// The first write error: the CSV stops there, the report goes on without it.
    error: Option<String>,
    cables: usize,
    angles: usize,
}

impl Channels {
    /// The CSV at `dir/channels.csv`, its header written: the cables' six channels each,
    /// the desired joint angles, the end-effector desired, true and estimated.
    pub fn create(dir: &Path, cables: usize, angles: usize) -> Self {
        let path = dir.join("channels.csv");
        let mut header = vec!["tick".to_string(), "t_s".into(), "servo_mode".into()];
        for r in 1..=cables {
            for f in ["desired_m", "measured_m", "true_m", "error_m", "command_m_s", "set_value_m_s"] {
                header.push(format!("cable{r}_{f}"));
            }
        }
        for m in 0..angles {
            header.push(format!("{}{}_desired_rad", if m % 2 == 0 { "a" } else { "b" }, m / 2 + 1));
        }
        for p in ["desired", "true", "estimate"] {
            for c in ["x", "y", "z"] {
                header.push(format!("ee_{p}_{c}_m"));
            }
        }
        header.push("tool_down".into());
        let mut channels = Self { path, writer: None, error: None, cables, angles };
        match csv::Writer::from_path(&channels.path) {
            Ok(w) => channels.writer = Some(w),
            Err(e) => channels.error = Some(e.to_string()),
        }
        channels.write(&header);
        channels
    }

    pub fn row(&mut self, tick: u64, t: &Tick) {
        if self.writer.is_none() {
            return;
        }
        let cell = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
        let mut row = vec![tick.to_string(), t.t.to_string(), t.mode.map_or(String::new(), |m| m.to_string())];
        for r in 0..self.cables {
            let d = t.desired.as_ref().map(|v| v[r]);
            let m = t.measured.as_ref().map(|v| v[r]);
            row.push(cell(d));
            row.push(cell(m));
            row.push(cell(t.truth.as_ref().map(|v| v[r])));
            row.push(cell(d.zip(m).map(|(d, m)| d - m)));
            row.push(cell(t.command.as_ref().map(|v| v[r])));
            row.push(cell(t.set_value.as_ref().map(|v| v[r])));
        }
        for m in 0..self.angles {
            row.push(cell(t.angles.as_ref().and_then(|a| a.get(m).copied())));
        }
        for p in [t.task.map(|x| x.0), t.truth_position, t.estimate] {
            for c in 0..3 {
                row.push(cell(p.map(|p| p[c])));
            }
        }
        row.push(t.task.map_or(String::new(), |x| u8::from(x.2).to_string()));
        self.write(&row);
    }

    fn write(&mut self, row: &[String]) {
        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.write_record(row)) {
            self.error = Some(e.to_string());
            self.writer = None;
        }
    }

    /// Flushed; the first error, naming the file.
    pub fn finish(mut self) -> Result<(), (PathBuf, String)> {
        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.flush()) {
            self.error = Some(e.to_string());
        }
        match self.error {
            Some(e) => Err((self.path, e)),
            None => Ok(()),
        }
    }
}
