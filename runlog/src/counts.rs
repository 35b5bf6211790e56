//! What every reader of a run counts, counted once: ticks run, ticks the servo missed,
//! ticks the log lost, watchdog trips, the servo's holds. Folded tick by tick from a
//! [`crate::ticks::TickWindow`], in memory that does not grow with the run. The report's
//! summary, the soak and the fault campaign's judges read these, so one name means one
//! count everywhere.

use crate::ticks::Tick;
use cdhrm_shared::ServoMode;
use serde::Serialize;

/// One hold of the servo: its first tick, how many ticks, and the largest motion of any
/// cable's encoder during it from where it began, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Hold {
    pub start: u64,
    pub ticks: u64,
    pub excursion_m: f64,
}

/// The servo's holds from the task's first setpoint on (before it the servo holds by
/// design while the planner plans and checks the whole task): how many, their ticks, the
/// largest motion during any, and the first of them.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Holds {
    pub count: u64,
    pub ticks: u64,
    pub max_excursion_m: f64,
    #[serde(skip)]
    pub first: Option<Hold>,
}

impl Holds {
    fn add(&mut self, hold: Hold) {
        self.count += 1;
        self.ticks += hold.ticks;
        self.max_excursion_m = self.max_excursion_m.max(hold.excursion_m);
        self.first.get_or_insert(hold);
    }
}

/// A hold still going on: its span so far, and the encoders where it began.
#[derive(Debug)]
struct OpenHold {
    hold: Hold,
    origin: Vec<f64>,
}

/// The run's counts.
#[derive(Debug, Default)]
pub struct RunCounts {
    /// Ticks the hardware sampled (the clock's ticks in the log).
    pub ticks_run: u64,
    /// Sampled ticks the servo left unanswered, from its first answer on.
    pub missed: u64,
    /// Ticks the log lacks samples of: a clock tick skipped between two recorded ones,
    /// or an answered tick (its servo status is there) whose command is not.
    pub lost: u64,
    /// Times the hardware's watchdog expired (a run of expired samples is one trip), and
    /// the tick of the first.
    pub watchdog_trips: u64,
    pub first_trip: Option<u64>,
    pub holds: Holds,
    /// The task's first setpoint: its tick and when the hardware sampled it, ns.
    pub task_began: Option<(u64, u64)>,
    answered_once: bool,
    /// An unanswered sampled tick, counted as missed once a later one is sampled (the
    /// log's last tick may be unanswered only because the run stopped).
    unanswered_pending: u64,
    watchdog_was: bool,
    last_sampled: Option<u64>,
    open_hold: Option<OpenHold>,
}

impl RunCounts {
    /// Count the next tick (ticks come in tick order).
    pub fn add(&mut self, tick: u64, t: &Tick) {
        self.answered_once |= t.set_value.is_some();
        if self.task_began.is_none() && t.task.is_some() {
            self.task_began = Some((tick, t.sampled_ns));
        }
        if t.feedback {
            self.ticks_run += 1;
            self.lost += self.last_sampled.map_or(0, |last| tick.saturating_sub(last + 1));
            self.last_sampled = Some(tick);
            // Every unanswered sampled tick before this sampled one counts. A tick the
            // servo answered (its status is in the log) whose command the log lacks was
            // lost by the recorder, not missed by the servo.
            self.missed += std::mem::take(&mut self.unanswered_pending);
            let answered = t.set_value.is_some() || t.mode.is_some();
            if self.answered_once && !answered {
                self.unanswered_pending = 1;
            }
            self.lost += u64::from(t.set_value.is_none() && t.mode.is_some());
            if t.watchdog && !self.watchdog_was {
                self.watchdog_trips += 1;
                self.first_trip.get_or_insert(tick);
            }
            self.watchdog_was = t.watchdog;
        }
        self.count_hold(tick, t);
    }

    fn count_hold(&mut self, tick: u64, t: &Tick) {
        let holding = self.task_began.is_some() && t.mode == Some(ServoMode::Holding as u8);
        let continues = self.open_hold.as_ref().is_some_and(|h| h.hold.start + h.hold.ticks == tick);
        if !(holding && continues) {
            if let Some(ended) = self.open_hold.take() {
                self.holds.add(ended.hold);
            }
        }
        if !holding {
            return;
        }
        let open = self.open_hold.get_or_insert_with(|| OpenHold {
            hold: Hold { start: tick, ticks: 0, excursion_m: 0.0 },
            origin: t.displacement.clone().unwrap_or_default(),
        });
        open.hold.ticks += 1;
        if let Some(now) = &t.displacement {
            let moved = now.iter().zip(&open.origin).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            open.hold.excursion_m = open.hold.excursion_m.max(moved);
        }
    }

    /// The run is over: a hold still going on is counted.
    pub fn finish(&mut self) {
        if let Some(ended) = self.open_hold.take() {
            self.holds.add(ended.hold);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(feedback: bool, answered: bool, mode: ServoMode, at_m: f64) -> Tick {
        Tick {
            feedback,
            set_value: answered.then(|| vec![0.0; 3]),
            mode: answered.then_some(mode as u8),
            displacement: Some(vec![at_m; 3]),
            task: Some(([0.0; 3], [0.0; 3], false)),
            ..Tick::default()
        }
    }

    #[test]
    fn holds_missed_and_lost_ticks_are_counted_each_once() {
        let mut c = RunCounts::default();
        let track = ServoMode::Tracking;
        let hold = ServoMode::Holding;
        c.add(0, &tick(true, true, track, 0.0));
        c.add(1, &tick(true, false, track, 0.0)); // missed (a later tick is sampled)
        c.add(2, &tick(true, true, hold, 0.0)); // a hold begins at 0
        c.add(3, &tick(true, true, hold, 30e-6)); // moves 30 µm
        c.add(5, &tick(true, true, hold, 0.0)); // tick 4 lost: a new hold
        c.add(6, &tick(true, true, track, 0.0));
        c.add(7, &tick(true, false, track, 0.0)); // unanswered last tick: not missed
        c.finish();
        assert_eq!((c.ticks_run, c.missed, c.lost), (7, 1, 1));
        assert_eq!((c.holds.count, c.holds.ticks), (2, 3));
        assert!((c.holds.max_excursion_m - 30e-6).abs() < 1e-12);
        assert_eq!(c.holds.first, Some(Hold { start: 2, ticks: 2, excursion_m: c.holds.max_excursion_m }));
    }

    #[test]
    fn a_run_of_expired_samples_is_one_trip() {
        let mut c = RunCounts::default();
        for (k, expired) in [false, true, true, false, true].into_iter().enumerate() {
            c.add(k as u64, &Tick { feedback: true, watchdog: expired, ..Tick::default() });
        }
        assert_eq!((c.watchdog_trips, c.first_trip), (2, Some(1)));
    }
}
