//! What a person watching a run reads once a second: how far the task is, in simulated
//! time and as a share, how fast it runs against real time, the ticks hal-sim missed, and
//! when it will be done. Plain lines through the log (no colour when it is not a
//! terminal), so a CI log or a file reads the same as a screen.

use std::time::{Duration, Instant};

/// How often a line is written.
pub const EVERY: Duration = Duration::from_secs(1);

pub struct Progress {
    /// The task's length, s (the trajectory check's `duration_s`; 0 when unknown).
    task_s: f64,
    period_s: f64,
    /// The clock's tick and the time when the task began (every process ready).
    start: Option<(u64, Instant)>,
    last_line: Instant,
    /// Ticks hal-sim reported late (its Health's overruns).
    pub missed: u64,
}

impl Progress {
    pub fn new(task_s: f64, period_s: f64) -> Self {
        Self { task_s, period_s, start: None, last_line: Instant::now(), missed: 0 }
    }

    /// The task begins at `tick` (the planner is ready and streams from here).
    pub fn begin(&mut self, tick: u64) {
        self.start = Some((tick, Instant::now()));
    }

    /// The line for `tick`, once every EVERY.
    pub fn line(&mut self, tick: u64) -> Option<String> {
        if self.last_line.elapsed() < EVERY {
            return None;
        }
        self.last_line = Instant::now();
        let Some((first, began)) = self.start else { return Some(format!("starting: tick {tick}")) };
        let simulated = tick.saturating_sub(first) as f64 * self.period_s;
        let wall = began.elapsed().as_secs_f64();
        let speed = if wall > 0.0 { simulated / wall } else { 0.0 };
        if self.task_s <= 0.0 {
            return Some(format!("simulated {simulated:.1} s, {speed:.1}x real time, missed ticks {}", self.missed));
        }
        let share = (simulated / self.task_s).min(1.0);
        let eta = if speed > 0.0 { (self.task_s - simulated).max(0.0) / speed } else { f64::INFINITY };
        Some(format!(
            "task {:.0} %: simulated {simulated:.1} s of {:.1} s, {speed:.1}x real time, missed ticks {}, ETA {eta:.0} s",
            share * 100.0,
            self.task_s,
            self.missed
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_says_share_speed_and_eta() {
        let mut p = Progress::new(10.0, 0.001);
        p.begin(1000);
        p.start = Some((1000, Instant::now() - Duration::from_secs(2)));
        p.last_line = Instant::now() - EVERY;
        p.missed = 3;
        // 4 s simulated in 2 s of wall time: 40 %, 2x, 6 s left at 2x = 3 s.
        let line = p.line(5000).unwrap();
        assert!(
            line.starts_with("task 40 %: simulated 4.0 s of 10.0 s, 2.0x real time, missed ticks 3, ETA 3 s"),
            "{line}"
        );
        assert_eq!(p.line(5001), None, "once a second");
    }
}
