//! `cdhrm-bench soak`: one long quiet real-time run at 1 kHz (N = 5, event wake-up), after
//! a bare timer baseline of up to BASELINE_MAX_S on the same core. It reports what a long
//! run must not show: missed ticks and watchdog trips beyond the bare timer's own
//! overruns, a hold that lets the cables move, memory growth of any process, and a log
//! or report that does not check out. Two witnesses run for the whole soak, 1 kHz
//! SCHED_FIFO timers: one on the pair's core above their priority (nothing of the run can
//! delay it, only the machine), one on the other core. Each watchdog trip is explained
//! when the witness on the pair's core was itself stalled at that moment (the core was
//! taken from everything on it), or counted unexplained: the run's own doing.

use crate::bench::{self, Case, HelperOutput, Percentiles};
use crate::error::{context, failed, ToolError};
use crate::log::Record;
use crate::procs;
use crate::stages::{StageLatencies, Stages};
use cdhrm_runlog::counts::{Holds, RunCounts};
use cdhrm_runlog::ticks::TickWindow;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The bare timer's baseline runs this long at most (a rate, not a total, is compared).
const BASELINE_MAX_S: f64 = 120.0;

/// A witness late by this much counts as a stall of its core.
const WITNESS_STALL_NS: u64 = 2_000_000;
/// The core of the real-time pair (servo and hal-sim) and their priority, the witness's
/// priority on that core (above them), and the other core.
const PAIR_CPU: usize = bench::RT_CPU;
const PAIR_PRIORITY: i32 = bench::RT_PRIORITY;
const PAIR_WITNESS_PRIORITY: i32 = PAIR_PRIORITY + 10;
const OTHER_CPU: usize = 1 - PAIR_CPU;
/// The witnesses note every wake-up this much late (a trip names the worst near it).
const WITNESS_LATE_NS: u64 = 200_000;
/// A trip is explained by a stall ending within this before it (the watchdog's W = 5
/// ticks of silence and the tick that sees it).
const TRIP_WINDOW_NS: u64 = 10_000_000;

/// Memory counts as settled this long after the stream began (start-up allocations done).
const SETTLE: Duration = Duration::from_secs(10);

#[derive(Debug, Serialize)]
pub struct Soak {
    pub seconds: f64,
    /// The launcher's (0: the task ran to its end).
    pub exit_code: Option<i32>,
    /// What the launcher recorded (a servo replaced after a watchdog trip, say).
    pub supervision_events: Vec<String>,
    pub missed_ticks: u64,
    pub watchdog_trips: u64,
    /// Each trip (the first feedback that says the watchdog expired), with what the
    /// witnesses saw within TRIP_WINDOW_NS before it.
    pub trips: Vec<Trip>,
    pub unexplained_trips: u64,
    /// Each witness's stalls (late by WITNESS_STALL_NS or more) over the whole run.
    pub pair_core_witness: WitnessSummary,
    pub other_core_witness: WitnessSummary,
    /// The bare timer alone on the same core, over `baseline_seconds`.
    pub baseline_seconds: f64,
    pub baseline_missed_periods: u64,
    /// Missed periods per hour, pipeline and bare timer.
    pub missed_per_hour: f64,
    pub baseline_missed_per_hour: f64,
    pub control_latency_ns: Percentiles,
    pub servo_period_jitter_ns: Percentiles,
    pub baseline_timer_jitter_ns: Percentiles,
    /// The servo's holds after the task began, and the largest cable motion during any.
    pub holds: Holds,
    /// Resident memory of every process of the run.
    pub memory: Memory,
    pub log_bytes: u64,
    pub log_frames: usize,
    /// Whether the report checks out, and what did not.
    pub report_ok: bool,
    pub report_problems: Vec<String>,
}

/// One process's resident memory, KiB: its private pages (RssAnon: the heap, where a
/// leak would show) once settled, at the end (last sample before the stop) and the
/// largest, with the growth from settled to end, %; and the shared memory mapped in at
/// the end (RssShmem). The shared part grows as a subscriber first touches the pages
/// of its publishers' sample chunks, up to their segments' size (in a 45 s lockstep run
/// the launcher's RssShmem went 0.3 -> 2.5 MB while its RssAnon stood at 6.2 MB).
#[derive(Debug, Clone, Serialize)]
pub struct Rss {
    pub pid: u32,
    pub start_kib: u64,
    pub end_kib: u64,
    pub max_kib: u64,
    pub growth_percent: f64,
    /// The least-squares line through every settled reading: its rise from the first
    /// reading to the last, % of its value at the first. Unlike two readings' difference,
    /// it tells a steady climb (a leak) from an allocator's pages coming and going.
    pub trend_percent: f64,
    /// The private KiB at each whole minute after settling (the first reading of it).
    pub minutes_kib: Vec<u64>,
    pub shared_start_kib: u64,
    pub shared_end_kib: u64,
    #[serde(skip)]
    fit: LineFit,
}

/// Running sums for a least-squares line of KiB over seconds.
#[derive(Debug, Clone, Copy, Default)]
struct LineFit {
    n: f64,
    t: f64,
    y: f64,
    tt: f64,
    ty: f64,
    first_s: f64,
    last_s: f64,
}

impl LineFit {
    fn add(&mut self, seconds: f64, kib: f64) {
        if self.n == 0.0 {
            self.first_s = seconds;
        }
        self.last_s = seconds;
        self.n += 1.0;
        self.t += seconds;
        self.y += kib;
        self.tt += seconds * seconds;
        self.ty += seconds * kib;
    }

    /// The line's rise over the readings, % of its value at the first (0 with fewer
    /// than two readings).
    fn rise_percent(&self) -> f64 {
        let spread = self.n * self.tt - self.t * self.t;
        if self.n < 2.0 || spread <= 0.0 {
            return 0.0;
        }
        let slope = (self.n * self.ty - self.t * self.y) / spread;
        let at_first = (self.y - slope * self.t) / self.n + slope * self.first_s;
        100.0 * slope * (self.last_s - self.first_s) / at_first.max(1.0)
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Trip {
    /// Seconds since the run's first sample.
    pub at_s: f64,
    /// The most each witness woke late within TRIP_WINDOW_NS before the trip, ns.
    pub pair_core_late_ns: u64,
    pub other_core_late_ns: u64,
    /// The pair's core itself was taken then: its witness late by WITNESS_STALL_NS or more.
    pub explained: bool,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct WitnessSummary {
    pub cpu: usize,
    pub priority: i32,
    pub stalls: u64,
    pub longest_stall_ns: u64,
}

impl WitnessSummary {
    fn of(cpu: usize, priority: i32, late: &[Stall]) -> Self {
        let stalls = late.iter().filter(|s| s.late_ns >= WITNESS_STALL_NS);
        Self {
            cpu,
            priority,
            stalls: stalls.clone().count() as u64,
            longest_stall_ns: stalls.map(|s| s.late_ns).max().unwrap_or(0),
        }
    }
}

/// A wake-up of a witness that came late: when it was due, and by how much, ns.
#[derive(Debug, Clone, Copy)]
struct Stall {
    due_ns: u64,
    late_ns: u64,
}

/// A witness, on this thread until `stop`: a 1 kHz SCHED_FIFO timer at `priority` pinned
/// to `cpu`; its wake-ups late by `at_least_ns` or more.
fn witness(cpu: usize, priority: i32, at_least_ns: u64, stop: &AtomicBool) -> Vec<Stall> {
    cdhrm_runtime::apply_realtime(&format!("soak-witness-cpu{cpu}"), Some(priority), Some(cpu));
    let mut stalls = Vec::new();
    bench::pace(1000, |due_ns, now_ns| {
        let late_ns = now_ns.saturating_sub(due_ns);
        if late_ns >= at_least_ns {
            stalls.push(Stall { due_ns, late_ns });
        }
        !stop.load(Ordering::Relaxed)
    });
    stalls
}

/// The run's watchdog trips, from each feedback's (sampled_ns, watchdog expired) in
/// order (a trip: the flag rising), each with the worst late wake-up of either witness
/// that ended within TRIP_WINDOW_NS before it.
fn trips(feedback: impl IntoIterator<Item = (u64, bool)>, pair_core: &[Stall], other_core: &[Stall]) -> Vec<Trip> {
    let worst_before = |late: &[Stall], t: u64| {
        late.iter().filter(|s| s.due_ns <= t && s.due_ns + s.late_ns + TRIP_WINDOW_NS >= t).map(|s| s.late_ns).max()
    };
    let (mut first_ns, mut expired, mut trips) = (None, false, Vec::new());
    for (t, now_expired) in feedback {
        let first = *first_ns.get_or_insert(t);
        if now_expired && !expired {
            let pair_core_late_ns = worst_before(pair_core, t).unwrap_or(0);
            trips.push(Trip {
                at_s: t.saturating_sub(first) as f64 * 1e-9,
                pair_core_late_ns,
                other_core_late_ns: worst_before(other_core, t).unwrap_or(0),
                explained: pair_core_late_ns >= WITNESS_STALL_NS,
            });
        }
        expired = now_expired;
    }
    trips
}

pub fn soak(seconds: f64, work: &Path) -> Result<Soak, ToolError> {
    let case = Case { rate_hz: 1000, joints: 5, wakeup: "event", seconds, hal: "sim" };
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let baseline_seconds = seconds.min(BASELINE_MAX_S);
    let baseline = bare_timer(baseline_seconds, work)?;

    let bin_dir = bench::me().parent().expect("binary directory").to_path_buf();
    let (mut launch, run_dir) = bench::pipeline_command(&bin_dir, &work.join("soak"), &case, 0, None)?;
    let stderr_path = work.join("soak-launch.log");
    let stderr = std::fs::File::create(&stderr_path).map_err(context(stderr_path.display()))?;
    let stop_witness = AtomicBool::new(false);
    let (watched, other_core_late, pair_core_late) = std::thread::scope(|scope| {
        let other_core = scope.spawn(|| witness(OTHER_CPU, PAIR_PRIORITY, WITNESS_LATE_NS, &stop_witness));
        let pair_core = scope.spawn(|| witness(PAIR_CPU, PAIR_WITNESS_PRIORITY, WITNESS_LATE_NS, &stop_witness));
        let watched = (|| {
            let mut child = launch.stdout(Stdio::null()).stderr(stderr).spawn().map_err(context("cdhrm-launch"))?;
            let (readings, report_peak_kib) = watch_memory(&mut child, seconds)?;
            let status = child.wait().map_err(context("cdhrm-launch"))?;
            Ok::<_, ToolError>((readings, report_peak_kib, status))
        })();
        stop_witness.store(true, Ordering::Relaxed);
        (watched, other_core.join().unwrap_or_default(), pair_core.join().unwrap_or_default())
    });
    let (readings, report_peak_kib, status) = watched?;
    // However the run ended, what it did is the soak's result.
    let log = LogRead::of(&run_dir)?;
    // Settled: SETTLE after the stream began, not after the processes came up (the
    // planner plans a 30 min task for 20 s, and the servo's setpoint queue, the
    // recorder's buffers and the solver's state fill only once the stream runs).
    let settled_from = log.counts.task_began.map_or(0, |(_, ns)| ns + SETTLE.as_nanos() as u64);
    let memory = Memory::of(&readings, settled_from, report_peak_kib);
    let summary = cdhrm_report::read_summary(&run_dir)?;
    let log_bytes = log_bytes(&run_dir)?;
    let report_problems = report_problems(&run_dir, &summary, log.records);
    let per_hour = |n: u64, s: f64| n as f64 * 3600.0 / s;
    let events = cdhrm_launcher::supervision::read(&run_dir).unwrap_or_default();
    let trips = trips(log.watchdog_changes.iter().copied(), &pair_core_late, &other_core_late);
    Ok(Soak {
        unexplained_trips: trips.iter().filter(|t| !t.explained).count() as u64,
        trips,
        pair_core_witness: WitnessSummary::of(PAIR_CPU, PAIR_WITNESS_PRIORITY, &pair_core_late),
        other_core_witness: WitnessSummary::of(OTHER_CPU, PAIR_PRIORITY, &other_core_late),
        seconds,
        exit_code: status.code(),
        supervision_events: events
            .iter()
            .map(|e| format!("{:.1} s tick {} {} {}: {}", e.time_s, e.tick, e.process, e.event, e.detail))
            .collect(),
        missed_ticks: summary.missed_ticks,
        watchdog_trips: summary.watchdog_trips,
        baseline_seconds,
        baseline_missed_periods: baseline.overruns,
        missed_per_hour: per_hour(summary.missed_ticks, seconds),
        baseline_missed_per_hour: per_hour(baseline.overruns, baseline_seconds),
        control_latency_ns: bench::percentiles(&log.stages.control),
        servo_period_jitter_ns: bench::percentiles(&log.stages.servo_period_jitter),
        baseline_timer_jitter_ns: bench::percentiles(&bench::histogram_of(baseline.samples_ns.iter().copied())),
        holds: log.counts.holds.clone(),
        memory,
        log_bytes,
        log_frames: log.records,
        report_ok: report_problems.is_empty(),
        report_problems,
    })
}

/// The bytes of the run's log files.
fn log_bytes(run_dir: &Path) -> Result<u64, ToolError> {
    Ok(std::fs::read_dir(run_dir)
        .map_err(context(run_dir.display()))?
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with("log"))
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .sum())
}

/// What is wrong with the run's report (none: it checks out): missing, short of the
/// log's `records`, or counting malformed records, skipped parts or truth failures.
fn report_problems(run_dir: &Path, summary: &cdhrm_report::Summary, records: usize) -> Vec<String> {
    let mut problems = Vec::new();
    if !run_dir.join("report.md").is_file() {
        problems.push("no report.md".into());
    }
    if summary.log_frames != records {
        problems.push(format!("the report read {} frames, the log holds {records}", summary.log_frames));
    }
    for (what, n) in [
        ("malformed records", summary.malformed_records as u64),
        ("skipped log parts", summary.log_skipped_parts.len() as u64),
        ("truth check failures", summary.truth_check_failures),
    ] {
        if n > 0 {
            problems.push(format!("{what}: {n}"));
        }
    }
    problems
}

/// The bare timer at 1 kHz on the servo's core and priority.
fn bare_timer(seconds: f64, work: &Path) -> Result<HelperOutput, ToolError> {
    let out = work.join("soak-timer.json");
    let status = Command::new(bench::me())
        .args(["timer", "--rate", "1000", "--seconds", &seconds.to_string(), "--out", &out.display().to_string()])
        .args(bench::rt_args())
        .status()?;
    if !status.success() {
        return Err(failed(format!("soak timer failed: {status}")));
    }
    HelperOutput::read(&out)
}

/// One reading of one process's memory: when (CLOCK_MONOTONIC, ns, the clock the
/// log's samples are stamped with), which process, its private and shared KiB.
struct Reading {
    at_ns: u64,
    name: String,
    pid: u32,
    private_kib: u64,
    shared_kib: u64,
}

/// Read the memory of the launcher and its children once a second until it exits, while
/// all five children run (a restarted process, another pid, starts its own record);
/// after that the launcher writes the report, whose peak, KiB, is kept apart.
/// A person watching sees the soak's minutes go by (a bar at a terminal, else a line a
/// minute), with an ETA.
fn watch_memory(launcher: &mut std::process::Child, seconds: f64) -> Result<(Vec<Reading>, u64), ToolError> {
    let (mut readings, mut report_peak_kib, mut all_up) = (Vec::new(), 0, false);
    let minutes = (seconds / 60.0).ceil() as usize;
    let mut steps = cdhrm_launcher::progress::Steps::new("soak minute", minutes + 1);
    let (mut minute, started) = (0, std::time::Instant::now());
    steps.begin("planning and starting");
    while launcher.try_wait()?.is_none() {
        let now = (started.elapsed().as_secs_f64() / 60.0) as usize;
        if now > minute && minute < minutes {
            minute = now;
            steps.end("");
            steps.begin(&format!("minute {minute} of {minutes}, {} memory readings", readings.len()));
        }
        let mut processes = procs::children(launcher.id());
        let running = processes.len() >= 5;
        all_up |= running;
        processes.push((launcher.id(), "cdhrm-launch".into()));
        if running {
            let at_ns = cdhrm_shared::clock::monotonic_ns();
            for (pid, name) in processes {
                if let Some((private_kib, shared_kib)) = procs::resident_kib(pid) {
                    readings.push(Reading { at_ns, name, pid, private_kib, shared_kib });
                }
            }
        } else if all_up {
            let kib = procs::resident_kib(launcher.id()).map_or(0, |(private, shared)| private + shared);
            report_peak_kib = report_peak_kib.max(kib);
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    steps.finish();
    Ok((readings, report_peak_kib))
}

/// When the stream began: the sample time of the tick of the first task setpoint.
/// What the soak reads from its run's log, in one streaming pass (a 30 min log is
/// 3.6 GB): the counts, the stages' latencies, the watchdog's changes (the first
/// feedback sample and each change of its watchdog flag: sampled ns, expired), the
/// number of records.
struct LogRead {
    counts: RunCounts,
    stages: StageLatencies,
    watchdog_changes: Vec<(u64, bool)>,
    records: usize,
}

impl LogRead {
    fn of(run_dir: &Path) -> Result<Self, ToolError> {
        let mut ticks = TickWindow::new(1e-3);
        let mut counts = RunCounts::default();
        let mut stages = Stages::new(1_000_000);
        let mut watchdog_changes: Vec<(u64, bool)> = Vec::new();
        let meta = cdhrm_runlog::run::for_each_in_run(run_dir, |r| {
            if let Record::Feedback { sampled_ns, watchdog_expired, .. } = r {
                if watchdog_changes.last().is_none_or(|(_, was)| *was != watchdog_expired) {
                    watchdog_changes.push((sampled_ns, watchdog_expired));
                }
            }
            stages.add(&r);
            ticks.add(&r);
            while let Some((tick, t)) = ticks.pop_final() {
                counts.add(tick, &t);
            }
        })
        .map_err(context(run_dir.display()))?;
        while let Some((tick, t)) = ticks.pop_at_end() {
            counts.add(tick, &t);
        }
        counts.finish();
        Ok(Self { counts, stages: stages.finish(), watchdog_changes, records: meta.records })
    }
}

#[derive(Debug, Default, Serialize)]
pub struct Memory {
    pub processes: BTreeMap<String, Rss>,
    /// The launcher's peak while it writes the report (it reads the log once, streaming), KiB.
    pub report_peak_kib: u64,
}

impl Memory {
    /// Each process's memory from the readings taken from `settled_from_ns` on.
    fn of(readings: &[Reading], settled_from_ns: u64, report_peak_kib: u64) -> Self {
        let mut memory = Memory { report_peak_kib, ..Memory::default() };
        for r in readings.iter().filter(|r| r.at_ns >= settled_from_ns) {
            let seconds = (r.at_ns - settled_from_ns) as f64 * 1e-9;
            memory.sample(r.name.clone(), r.pid, seconds, r.private_kib, r.shared_kib);
        }
        memory
    }

    /// One reading, `seconds` after settling.
    fn sample(&mut self, name: String, pid: u32, seconds: f64, kib: u64, shared_kib: u64) {
        let fresh = Rss {
            pid,
            start_kib: kib,
            end_kib: kib,
            max_kib: kib,
            growth_percent: 0.0,
            trend_percent: 0.0,
            minutes_kib: Vec::new(),
            shared_start_kib: shared_kib,
            shared_end_kib: shared_kib,
            fit: LineFit::default(),
        };
        let entry = self.processes.entry(name).or_insert_with(|| fresh.clone());
        if entry.pid != pid {
            *entry = fresh;
        }
        entry.end_kib = kib;
        entry.shared_end_kib = shared_kib;
        entry.max_kib = entry.max_kib.max(kib);
        entry.growth_percent = 100.0 * (kib as f64 - entry.start_kib as f64) / entry.start_kib.max(1) as f64;
        entry.fit.add(seconds, kib as f64);
        entry.trend_percent = entry.fit.rise_percent();
        if (seconds / 60.0) as usize >= entry.minutes_kib.len() {
            entry.minutes_kib.push(kib);
        }
    }
}

/// The soak as one markdown paragraph.
pub fn markdown(s: &Soak) -> String {
    let mut out = format!(
        "Soak {:.0} min at 1 kHz (N = 5, event wake-up), exit code {}: {} missed ticks ({:.0}/h; the bare timer alone {:.0}/h over {:.0} s), {} watchdog trips; control p99 {:.1} µs, servo period jitter p99 {:.1} µs (bare timer {:.1} µs). Holds after the task began: {} ({} ticks), largest cable motion during one {:.2} µm. Log {:.1} MB, {} frames; report {}.\n\n| process | private RSS settled | end | max | growth | trend | shared memory mapped, settled -> end |\n|---|---|---|---|---|---|---|\n",
        s.seconds / 60.0,
        s.exit_code.map_or("none (killed)".into(), |c| c.to_string()),
        s.missed_ticks,
        s.missed_per_hour,
        s.baseline_missed_per_hour,
        s.baseline_seconds,
        s.watchdog_trips,
        s.control_latency_ns.p99 as f64 / 1e3,
        s.servo_period_jitter_ns.p99 as f64 / 1e3,
        s.baseline_timer_jitter_ns.p99 as f64 / 1e3,
        s.holds.count,
        s.holds.ticks,
        s.holds.max_excursion_m * 1e6,
        s.log_bytes as f64 / 1e6,
        s.log_frames,
        if s.report_ok { "checks out".to_string() } else { format!("does not check out: {}", s.report_problems.join("; ")) },
    );
    for (name, r) in &s.memory.processes {
        out.push_str(&format!(
            "| {name} | {} KiB | {} KiB | {} KiB | {:+.2} % | {:+.2} % | {} -> {} KiB |\n",
            r.start_kib, r.end_kib, r.max_kib, r.growth_percent, r.trend_percent, r.shared_start_kib, r.shared_end_kib
        ));
    }
    let (pair, other) = (&s.pair_core_witness, &s.other_core_witness);
    out.push_str(&format!(
        "\nWatchdog trips unexplained: {} of {} (a trip is explained when the witness on the pair's core, a 1 kHz \
         SCHED_FIFO timer at priority {} on CPU {}, woke {} ms late or more within {} ms before it: the core itself was \
         taken). Over the run it stalled {} times by {} ms or more, at most {:.1} ms; the witness on CPU {} (priority {}) \
         {} times, at most {:.1} ms.\n",
        s.unexplained_trips,
        s.watchdog_trips,
        pair.priority,
        pair.cpu,
        WITNESS_STALL_NS / 1_000_000,
        TRIP_WINDOW_NS / 1_000_000,
        pair.stalls,
        WITNESS_STALL_NS / 1_000_000,
        pair.longest_stall_ns as f64 / 1e6,
        other.cpu,
        other.priority,
        other.stalls,
        other.longest_stall_ns as f64 / 1e6,
    ));
    for t in &s.trips {
        out.push_str(&format!(
            "\nTrip at {:.1} s: {} (pair's core witness late by at most {:.2} ms, other core's {:.2} ms)",
            t.at_s,
            if t.explained { "explained" } else { "unexplained" },
            t.pair_core_late_ns as f64 / 1e6,
            t.other_core_late_ns as f64 / 1e6
        ));
    }
    for e in &s.supervision_events {
        out.push_str(&format!("\nSupervision: {e}"));
    }
    out.push_str(&format!(
        "\nThe launcher's peak while it writes the report (it reads the log once, streaming): {:.0} MB.\n",
        s.memory.report_peak_kib as f64 / 1024.0
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trip_is_explained_only_by_a_stall_of_the_pairs_core_just_before_it() {
        let ms = 1_000_000;
        // Expired from 100 ms to 110 ms, and from 500 ms on: two trips.
        let feedback = (0..1000u64).map(|i| (i * ms, (100..110).contains(&i) || i >= 500));
        // The pair's core witness stalled 6 ms from 92 ms (ends 98 ms, 2 ms before the
        // first trip), and at 300 ms, long before the second; just before the second it
        // was only 0.5 ms late. The other core's witness stalled 3 ms just before the
        // second: that explains nothing on the pair's core.
        let pair = [
            Stall { due_ns: 92 * ms, late_ns: 6 * ms },
            Stall { due_ns: 300 * ms, late_ns: 6 * ms },
            Stall { due_ns: 497 * ms, late_ns: ms / 2 },
        ];
        let other = [Stall { due_ns: 495 * ms, late_ns: 3 * ms }];
        let t = trips(feedback, &pair, &other);
        assert_eq!(t.len(), 2);
        assert!((t[0].at_s - 0.1).abs() < 1e-9 && t[0].explained && t[0].pair_core_late_ns == 6 * ms, "{t:?}");
        assert!((t[1].at_s - 0.5).abs() < 1e-9 && !t[1].explained, "{t:?}");
        assert_eq!((t[1].pair_core_late_ns, t[1].other_core_late_ns), (ms / 2, 3 * ms));
    }

    #[test]
    fn the_trend_is_a_steady_climb_not_the_ups_and_downs() {
        let mut memory = Memory::default();
        // 30 min of readings a second: pages that come and go by 1 MB around 16 MB.
        for s in 0..1800 {
            let kib = 16_000 + if s % 20 < 10 { 1_000 } else { 0 };
            memory.sample("cdhrm-record".into(), 7, f64::from(s), kib, 0);
        }
        let flat = &memory.processes["cdhrm-record"];
        assert!(flat.trend_percent.abs() < 0.2, "{}", flat.trend_percent);
        // Two readings, one at a high and one at a low, differ by 6 % with nothing leaking.
        assert!(flat.growth_percent < -5.0 && flat.max_kib == 17_000, "{}", flat.growth_percent);
        assert_eq!(flat.minutes_kib.len(), 30);
        // A leak of 1 KiB a second: 10 MB/h.
        for s in 0..180 {
            memory.sample("cdhrm-servo".into(), 8, f64::from(s), 4_000 + s as u64, 0);
        }
        let leaking = &memory.processes["cdhrm-servo"];
        assert!((leaking.trend_percent - 100.0 * 179.0 / 4_000.0).abs() < 1e-6, "{}", leaking.trend_percent);
        assert_eq!(leaking.minutes_kib, vec![4_000, 4_060, 4_120]);
    }
}
