//! What a person watching a run reads: how far the task is, in simulated time and as a
//! share, how fast it runs against real time, the hardware clock's overruns, and when it will
//! be done. At a terminal a progress bar (indicatif) under the log, which [`LogWriter`]
//! lifts for each log line; anywhere else (a CI log, a file) a plain line once a second
//! through the log, without colour, so that it reads the same as a screen.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The bar being drawn, if any, for the log writer to lift (each run of `--scenario
/// all` draws its own).
static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// The launcher's log: stderr, with the progress bar (when one is drawn) cleared for
/// each line and drawn again under it, so that neither tears the other.
#[derive(Clone, Copy, Default)]
pub struct LogWriter;

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LogWriter {
    type Writer = LogWriter;
    fn make_writer(&'a self) -> LogWriter {
        LogWriter
    }
}

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = BAR.lock().ok().and_then(|bar| bar.clone());
        match bar.filter(|bar| !bar.is_finished()) {
            Some(bar) => bar.suspend(|| std::io::stderr().write(buf)),
            None => std::io::stderr().write(buf),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// A bar over the task's ticks, drawn on stderr at most 10 times a second.
fn task_bar(ticks: u64, target: ProgressDrawTarget) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(ticks), target);
    let style = ProgressStyle::with_template("{bar:30.cyan/blue} {percent:>3}% {prefix}, {msg}, ETA {eta}")
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// How often a line is written.
pub const EVERY: Duration = Duration::from_secs(1);

pub struct Progress {
    /// The task's length, s (the trajectory check's `duration_s`; 0 when unknown).
    task_s: f64,
    period_s: f64,
    /// The clock's tick and the time when the task began (every process ready).
    start: Option<(u64, Instant)>,
    last_line: Instant,
    /// Ticks the hardware process's own clock overran (its Health's overruns): not the
    /// report's missed ticks, which are ticks the servo left unanswered.
    pub clock_overruns: u64,
    /// At a terminal, the bar that replaces the lines.
    bar: Option<ProgressBar>,
}

impl Progress {
    /// Lines, or a bar when stderr is a terminal and the task's length is known.
    pub fn new(task_s: f64, period_s: f64) -> Self {
        let mut progress = Self::lines(task_s, period_s);
        if std::io::stderr().is_terminal() && task_s > 0.0 {
            let bar = task_bar(progress.task_ticks(), ProgressDrawTarget::stderr_with_hz(10));
            if let Ok(mut drawn) = BAR.lock() {
                *drawn = Some(bar.clone());
            }
            progress.bar = Some(bar);
        }
        progress
    }

    fn lines(task_s: f64, period_s: f64) -> Self {
        Self { task_s, period_s, start: None, last_line: Instant::now(), clock_overruns: 0, bar: None }
    }

    fn task_ticks(&self) -> u64 {
        (self.task_s / self.period_s).round() as u64
    }

    /// The task begins at `tick` (the planner is ready and streams from here).
    pub fn begin(&mut self, tick: u64) {
        self.start = Some((tick, Instant::now()));
        if let Some(bar) = &self.bar {
            bar.reset();
        }
    }

    /// The run is over: the bar goes (the log and the report say the rest).
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }

    /// The line for `tick`, once every EVERY; with a bar, the bar moves instead.
    pub fn line(&mut self, tick: u64) -> Option<String> {
        if let (Some(bar), Some((first, began))) = (&self.bar, self.start) {
            let simulated = tick.saturating_sub(first) as f64 * self.period_s;
            let wall = began.elapsed().as_secs_f64();
            let speed = if wall > 0.0 { simulated / wall } else { 0.0 };
            bar.set_position(tick.saturating_sub(first).min(self.task_ticks()));
            bar.set_prefix(format!("simulated {simulated:.1} s of {:.1} s", self.task_s));
            bar.set_message(format!("{speed:.1}x real time, clock overruns {}", self.clock_overruns));
            return None;
        }
        if self.last_line.elapsed() < EVERY {
            return None;
        }
        self.last_line = Instant::now();
        let Some((first, began)) = self.start else { return Some(format!("starting: tick {tick}")) };
        let simulated = tick.saturating_sub(first) as f64 * self.period_s;
        let wall = began.elapsed().as_secs_f64();
        let speed = if wall > 0.0 { simulated / wall } else { 0.0 };
        if self.task_s <= 0.0 {
            return Some(format!(
                "simulated {simulated:.1} s, {speed:.1}x real time, clock overruns {}",
                self.clock_overruns
            ));
        }
        let share = (simulated / self.task_s).min(1.0);
        let eta = if speed > 0.0 { (self.task_s - simulated).max(0.0) / speed } else { f64::INFINITY };
        Some(format!(
            "task {:.0} %: simulated {simulated:.1} s of {:.1} s, {speed:.1}x real time, clock overruns {}, ETA {eta:.0} s",
            share * 100.0,
            self.task_s,
            self.clock_overruns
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
        p.clock_overruns = 3;
        // 4 s simulated in 2 s of wall time: 40 %, 2x, 6 s left at 2x = 3 s.
        let line = p.line(5000).unwrap();
        assert!(
            line.starts_with("task 40 %: simulated 4.0 s of 10.0 s, 2.0x real time, clock overruns 3, ETA 3 s"),
            "{line}"
        );
        assert_eq!(p.line(5001), None, "once a second");
    }

    #[test]
    fn the_bar_follows_the_task_and_says_speed_and_misses() {
        let mut p = Progress::lines(10.0, 0.001);
        p.bar = Some(task_bar(p.task_ticks(), ProgressDrawTarget::hidden()));
        p.begin(1000);
        p.start = Some((1000, Instant::now() - Duration::from_secs(2)));
        p.clock_overruns = 3;
        assert_eq!(p.line(5000), None, "no lines while a bar is drawn");
        let bar = p.bar.as_ref().unwrap();
        assert_eq!((bar.position(), bar.length()), (4000, Some(10_000)));
        assert_eq!(bar.prefix(), "simulated 4.0 s of 10.0 s");
        assert!(bar.message().starts_with("2.0x real time, clock overruns 3"), "{}", bar.message());
        // Past the task's end the bar stays full.
        p.line(20_000);
        assert_eq!(p.bar.as_ref().unwrap().position(), 10_000);
    }
}

/// Progress over a list of steps (the fault campaign's scenarios, the benchmark's cases,
/// the sweep's arms and tasks): at a terminal a bar with the step's name, how many are
/// done and an ETA from the mean step so far; anywhere else one plain line as each step
/// begins, with the same figures.
pub struct Steps {
    what: &'static str,
    total: u64,
    done: u64,
    started: Instant,
    bar: Option<ProgressBar>,
}

impl Steps {
    pub fn new(what: &'static str, total: usize) -> Self {
        let total = total as u64;
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(4));
            let style = ProgressStyle::with_template("{bar:30.cyan/blue} {pos}/{len} {prefix}: {msg}, ETA {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.set_prefix(what);
            bar
        });
        Self { what, total, done: 0, started: Instant::now(), bar }
    }

    /// Step `name` begins.
    pub fn begin(&mut self, name: &str) {
        match &self.bar {
            Some(bar) => bar.set_message(name.to_string()),
            None => eprintln!("{}", self.line(name)),
        }
    }

    /// The plain line of step `name`: its number, the share done, the ETA.
    fn line(&self, name: &str) -> String {
        let elapsed = self.started.elapsed().as_secs_f64();
        let eta = match self.done {
            0 => "ETA unknown".to_string(),
            d => format!("ETA {:.0} s", elapsed / d as f64 * (self.total - d) as f64),
        };
        let share = (100 * self.done).checked_div(self.total).unwrap_or(0);
        format!("{} {}/{} ({share} % done, {eta}): {name}", self.what, self.done + 1, self.total)
    }

    /// The step begun last is over; `result` is said with it (kept above the bar).
    pub fn end(&mut self, result: &str) {
        self.done += 1;
        match &self.bar {
            Some(bar) => {
                if !result.is_empty() {
                    bar.println(result);
                }
                bar.inc(1);
            }
            None if !result.is_empty() => eprintln!("  {result}"),
            None => {}
        }
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod steps_tests {
    use super::*;

    #[test]
    fn a_plain_line_counts_the_steps_and_estimates_from_those_done() {
        let mut steps = Steps { what: "scenario", total: 4, done: 0, started: Instant::now(), bar: None };
        assert_eq!(steps.line("kill servo"), "scenario 1/4 (0 % done, ETA unknown): kill servo");
        steps.started = Instant::now() - Duration::from_secs(10);
        steps.done = 2;
        assert_eq!(steps.line("cut"), "scenario 3/4 (50 % done, ETA 10 s): cut");
    }
}
