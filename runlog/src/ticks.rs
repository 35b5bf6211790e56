//! A run log as a stream of ticks, in bounded memory: records gathered by clock tick in a
//! short reorder window, each tick handed on as soon as no more of its records can come,
//! and then dropped. What a reader keeps is set by the arm's size (a tick's vectors times
//! the window), not by the run's length. The report, the soak and the fault campaign all
//! read a run through this, and count its ticks with [`crate::counts::RunCounts`].

use crate::log::Record;
use cdhrm_shared::transport::{HISTORY, SUBSCRIBER_BUFFER};
use std::collections::BTreeMap;

/// How far behind the newest clock tick a record can still come: the recorder drains
/// topic by topic, each at most a subscriber's buffer behind; the setpoints run the
/// stream's lead ahead of the clock; a restarted recorder's part starts with the topics'
/// replayed history. A tick this far behind the clock is final. A record that still
/// comes later is counted ([`TickWindow::late`]), not used.
pub const REORDER_TICKS: u64 = 2 * (SUBSCRIBER_BUFFER + HISTORY) as u64;

/// The samples of one clock tick (a sample sent twice for a tick, by a restarted
/// process: the later, but the hardware's first stamp and encoders).
#[derive(Debug, Default, Clone)]
pub struct Tick {
    /// The tick's time on the run's clock, s.
    pub t: f64,
    /// The servo's status: its reference, what it measured, its command, its mode.
    pub desired: Option<Vec<f64>>,
    pub measured: Option<Vec<f64>>,
    pub command: Option<Vec<f64>>,
    pub mode: Option<u8>,
    /// The command's slider speed set values (the tick was answered).
    pub set_value: Option<Vec<f64>>,
    /// The hardware's sample: it came (the clock ticked), its watchdog, its encoders and
    /// when it was sampled, ns.
    pub feedback: bool,
    pub watchdog: bool,
    pub displacement: Option<Vec<f64>>,
    pub sampled_ns: u64,
    /// hal-sim's truth: its sliders, the tip, the tensions, the motors' currents, the
    /// object (position, held).
    pub truth: Option<Vec<f64>>,
    pub truth_position: Option<[f64; 3]>,
    pub tension: Option<Vec<f64>>,
    pub current: Option<Vec<f64>>,
    pub object: Option<([f64; 3], bool)>,
    /// The planner's task point: position, velocity, tool down.
    pub task: Option<([f64; 3], [f64; 3], bool)>,
    /// The solver's joint angles and the servo's pose estimate of the tip.
    pub angles: Option<Vec<f64>>,
    pub estimate: Option<[f64; 3]>,
    /// The external tracker's measurement of the tip at this tick (Some(None): it lost
    /// the marker).
    pub tracker: Option<Option<[f64; 3]>>,
}

impl Tick {
    /// One record's samples into its tick.
    fn fill(&mut self, r: &Record) {
        match r {
            Record::Feedback { watchdog_expired, sampled_ns, displacement, .. } => {
                self.feedback = true;
                self.watchdog = *watchdog_expired;
                if self.sampled_ns == 0 {
                    self.sampled_ns = *sampled_ns;
                }
                self.displacement.get_or_insert_with(|| displacement.to_vec());
            }
            Record::Status { mode, desired, measured, command, .. } => {
                self.desired = Some(desired.to_vec());
                self.measured = Some(measured.to_vec());
                self.command = Some(command.to_vec());
                self.mode = Some(*mode);
            }
            Record::Command { speed_m_s, .. } => self.set_value = Some(speed_m_s.to_vec()),
            Record::Truth { displacement, position, tension, current, object, .. } => {
                self.object = *object;
                self.truth = Some(displacement.to_vec());
                self.truth_position = Some(*position);
                self.tension = Some(tension.to_vec());
                self.current = Some(current.to_vec());
            }
            Record::Task { position, velocity, tool_down, .. } => self.task = Some((*position, *velocity, *tool_down)),
            Record::Cable { angles, .. } => self.angles = Some(angles.to_vec()),
            Record::Pose { position, .. } => self.estimate = Some(*position),
            Record::Tip { position, .. } => self.tracker = Some(*position),
            Record::Health { .. } | Record::Supervision { .. } | Record::Link { .. } => {}
        }
    }
}

/// The ticks that may still get records, and which are final.
#[derive(Debug)]
pub struct TickWindow {
    period_s: f64,
    open: BTreeMap<u64, Tick>,
    /// The newest clock (feedback) tick read.
    clock: u64,
    /// Ticks up to here were handed on.
    closed_through: Option<u64>,
    late: u64,
}

impl TickWindow {
    /// A window for a clock of this period, s.
    pub fn new(period_s: f64) -> Self {
        Self { period_s, open: BTreeMap::new(), clock: 0, closed_through: None, late: 0 }
    }

    /// Take a record into its tick (a Health, Supervision or Link record has no clock
    /// tick: it is left out).
    pub fn add(&mut self, r: &Record) {
        let Some(tick) = r.clock_tick() else { return };
        if self.closed_through.is_some_and(|closed| tick <= closed) {
            self.late += 1;
            return;
        }
        let period_s = self.period_s;
        self.open.entry(tick).or_insert_with(|| Tick { t: tick as f64 * period_s, ..Tick::default() }).fill(r);
        if matches!(r, Record::Feedback { .. }) {
            self.clock = self.clock.max(tick);
        }
    }

    /// The oldest tick no more records can come for, if any.
    pub fn pop_final(&mut self) -> Option<(u64, Tick)> {
        let entry = self.open.first_entry().filter(|e| *e.key() + REORDER_TICKS < self.clock)?;
        let (tick, t) = entry.remove_entry();
        self.closed_through = Some(tick);
        Some((tick, t))
    }

    /// The log is read to its end: the oldest tick left, if any.
    pub fn pop_at_end(&mut self) -> Option<(u64, Tick)> {
        let (tick, t) = self.open.pop_first()?;
        self.closed_through = Some(tick);
        Some((tick, t))
    }

    /// Records that came for a tick already handed on (counted, not used).
    pub fn late(&self) -> u64 {
        self.late
    }
}

/// Every tick of `records`, in tick order, through a [`TickWindow`]: for a log already
/// in memory (a test's, a short run's).
pub fn ticks_of<'a>(records: impl IntoIterator<Item = &'a Record>, period_s: f64) -> Vec<(u64, Tick)> {
    let mut window = TickWindow::new(period_s);
    let mut ticks = Vec::new();
    for r in records {
        window.add(r);
        while let Some(t) = window.pop_final() {
            ticks.push(t);
        }
    }
    while let Some(t) = window.pop_at_end() {
        ticks.push(t);
    }
    ticks
}
