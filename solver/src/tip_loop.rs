//! The tip's outer loop (`[tip_loop]`): the tracker's measurements of the tip trim the
//! task positions the solver converts, so that what the cables' model gets wrong (the
//! servo's lag amplified by the arm's length, what calibration left) is taken off at the
//! tracker's rate.
//!
//! The error is read against the task the tip was measured at, less the trim that task
//! was given: an estimate of the arm's own offset, unbiased by the loop's delay (the
//! latency and the lead are then no phase in a loop that feeds back on itself). The trim
//! moves a share (`gain`) of the way to minus that offset at each measurement. A dropout
//! holds it; a measurement that would move it by more than `max_jump_m` is refused; it is
//! clamped to `max_trim_m`.
//!
//! Lockstep runs stay a function of their config: a task is converted once the clock is
//! within `lead_ticks` of it, and takes only the measurements published before that
//! tick's feedback ([`TipLoop::trim_for`]), which are then always in the inbox.

use cdhrm_shared::config::Config;
use cdhrm_shared::TipMeasurement;
use nalgebra::Vector3;
use std::collections::VecDeque;
use tracing::warn;

pub struct TipLoop {
    gain: f64,
    lead_ticks: u64,
    /// The tracker's latency, ticks: a measurement of tick m is published at m + this.
    latency_ticks: u64,
    max_trim_m: f64,
    max_jump_m: f64,
    /// The loop's state: the trim it wants (minus the arm's offset, filtered).
    trim: Vector3<f64>,
    /// The trim given to the tasks, which follows `trim` by `ramp` per tick: a new
    /// measurement's change spread over the tracker's period (no step into the cables),
    /// and never faster than `max_trim_speed_m_s` (the arm follows what it is given: a
    /// faster change would be read back as offset before the servo had made it).
    applied: Vector3<f64>,
    ramp: Vector3<f64>,
    /// Ticks between measurements.
    every_ticks: u64,
    max_ramp_m_per_tick: f64,
    /// The tasks converted lately: tick, desired position, the trim it was given.
    given: VecDeque<(u64, Vector3<f64>, Vector3<f64>)>,
    /// Received, not yet taken.
    measurements: VecDeque<TipMeasurement>,
    pub counts: Counts,
}

/// What the loop did with the measurements (said at the solver's stop).
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Counts {
    pub used: u64,
    pub dropouts: u64,
    /// Beyond `max_jump_m`.
    pub refused: u64,
    /// Of a tick no task was converted at (before the stream, or older than remembered).
    pub unmatched: u64,
    /// The trim reached `max_trim_m`.
    pub clamped: u64,
    pub largest_trim_m: f64,
}

/// Tracker periods a measurement may arrive late and still find the task it was taken
/// at (in lockstep none is late; in real time the solver may wake after several).
const LATE_PERIODS_KEPT: u64 = 8;

impl TipLoop {
    /// The loop of a validated config, when `[tip_loop]` enables it.
    pub fn new(config: &Config) -> Option<Self> {
        let c = &config.tip_loop;
        c.enabled.then(|| Self {
            gain: c.gain,
            lead_ticks: c.lead_ticks,
            latency_ticks: config.tracker.latency_ticks(config.clock.rate_hz),
            max_trim_m: c.max_trim_m,
            max_jump_m: c.max_jump_m,
            trim: Vector3::zeros(),
            applied: Vector3::zeros(),
            ramp: Vector3::zeros(),
            every_ticks: config.tracker.every_ticks(config.clock.rate_hz),
            max_ramp_m_per_tick: c.max_trim_speed_m_s * config.clock.period_s(),
            given: VecDeque::new(),
            measurements: VecDeque::new(),
            counts: Counts::default(),
        })
    }

    /// Whether the task of `task_tick` is to be converted with the clock at `clock_tick`.
    pub fn due(&self, task_tick: u64, clock_tick: u64) -> bool {
        task_tick <= clock_tick + self.lead_ticks
    }

    /// A measurement from the tracker's topic (malformed ones are dropped by the caller).
    pub fn receive(&mut self, m: TipMeasurement) {
        self.measurements.push_back(m);
    }

    /// The trim for the task of `task_tick`, after every measurement published before
    /// the tick the task became due at (the clock's tick then was at least `task_tick -
    /// lead_ticks`; hardware publishes the tracker of a tick before the feedback of the
    /// next).
    pub fn trim_for(&mut self, task_tick: u64) -> Vector3<f64> {
        while let Some(m) = self.measurements.front() {
            if m.tick + self.latency_ticks + self.lead_ticks >= task_tick {
                break;
            }
            let m = self.measurements.pop_front().expect("a front");
            if self.take(&m) {
                let spread = (self.trim - self.applied) / self.every_ticks as f64;
                self.ramp = spread.cap_magnitude(self.max_ramp_m_per_tick);
            }
        }
        let remaining = self.trim - self.applied;
        self.applied = if remaining.norm() <= self.ramp.norm() { self.trim } else { self.applied + self.ramp };
        self.applied
    }

    /// The task of `task_tick` was sent for `desired`, its tip moved by `achieved` of the
    /// trim (the arm cannot move its tip along every direction: straight, not along its
    /// axis).
    pub fn given(&mut self, task_tick: u64, desired: Vector3<f64>, achieved: Vector3<f64>) {
        // Remember the tasks as far back as a measurement of them can arrive: one is
        // taken by the task `latency + lead` ticks after it, or, delivered late, by one of
        // the next LATE_PERIODS_KEPT tracker periods' tasks.
        let keep = self.latency_ticks + self.lead_ticks + LATE_PERIODS_KEPT * self.every_ticks;
        while self.given.front().is_some_and(|(t, _, _)| t + keep < task_tick) {
            self.given.pop_front();
        }
        self.given.push_back((task_tick, desired, achieved));
    }

    /// Take a measurement into the trim; whether it moved it.
    fn take(&mut self, m: &TipMeasurement) -> bool {
        if m.valid == 0 {
            self.counts.dropouts += 1;
            return false;
        }
        // `given` is in tick order.
        let Ok(at) = self.given.binary_search_by_key(&m.tick, |(t, _, _)| *t) else {
            self.counts.unmatched += 1;
            return false;
        };
        let (_, desired, given) = self.given[at];
        // The tip is where the trimmed task put it, plus the arm's own offset. The trim is
        // a filtered estimate of minus that offset, not an integral: where the arm cannot
        // follow it (`achieved` short of it), it does not wind up beyond the offset.
        let offset = Vector3::from(m.position) - desired - given;
        // Where the trim is to go, against where it is.
        let innovation = -offset - self.trim;
        if innovation.norm() > self.max_jump_m {
            self.counts.refused += 1;
            if self.counts.refused.is_power_of_two() {
                warn!(
                    tick = m.tick,
                    offset_m = offset.norm(),
                    refused = self.counts.refused,
                    "tip loop: a measurement beyond tip_loop.max_jump_m of the trim refused (trim held)"
                );
            }
            return false;
        }
        self.counts.used += 1;
        self.trim += self.gain * innovation;
        let size = self.trim.norm();
        if size > self.max_trim_m {
            self.trim *= self.max_trim_m / size;
            self.counts.clamped += 1;
        }
        self.counts.largest_trim_m = self.counts.largest_trim_m.max(self.trim.norm());
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        let mut c = Config::default();
        c.tracker.present = true;
        c.tip_loop.enabled = true;
        c.validated().unwrap()
    }

    fn measured(tick: u64, position: Vector3<f64>) -> TipMeasurement {
        TipMeasurement { tick, measured_ns: 0, published_ns: 0, position: position.into(), valid: 1, _pad: [0; 7] }
    }

    /// An arm whose tip is its command plus `offset`, tracked every 10 ticks, 5 late,
    /// converted 10 ahead: the trim goes to minus the offset; a dropout holds it; a
    /// glitch is refused; the clamp holds.
    #[test]
    fn the_trim_takes_off_the_offset_holds_through_dropouts_and_refuses_jumps() {
        let mut l = TipLoop::new(&config()).unwrap();
        let offset = Vector3::new(80e-6, -40e-6, 20e-6);
        let desired = |t: u64| Vector3::new(0.6, 1e-4 * t as f64, 0.0);
        let mut commanded = std::collections::HashMap::new();
        for t in 1..2000u64 {
            // The clock at t - 10: what hardware has published by then.
            let clock = t - 10.min(t);
            if clock >= 5 && (clock - 5).is_multiple_of(10) && commanded.contains_key(&(clock - 5)) {
                let tip: Vector3<f64> = commanded[&(clock - 5)] + offset;
                let mut m = measured(clock - 5, tip);
                if (1000..1100).contains(&clock) {
                    m.valid = 0;
                }
                if clock == 1505 {
                    m.position = (tip + Vector3::new(0.01, 0.0, 0.0)).into();
                }
                l.receive(m);
            }
            assert!(l.due(t, clock));
            let trim = l.trim_for(t);
            l.given(t, desired(t), trim);
            commanded.insert(t, desired(t) + trim);
            if t == 1000 + 30 {
                let held = trim;
                assert!((held + offset).norm() < 1e-9, "settled: {held:?}");
            }
        }
        assert!((l.trim + offset).norm() < 1e-9, "{:?} against the offset {offset:?}", l.trim);
        assert_eq!(l.counts.dropouts, 10);
        assert_eq!(l.counts.refused, 1);
        assert!(l.counts.used > 180, "{:?}", l.counts);

        // A constant offset beyond the trim's limit: clamped there, not followed.
        let mut l = TipLoop::new(&config()).unwrap();
        l.max_trim_m = 1e-3;
        let offset = Vector3::new(1.5e-3, 0.0, 0.0);
        for t in 0..400u64 {
            let trim = l.trim_for(t);
            l.given(t, Vector3::zeros(), trim);
            if t.is_multiple_of(10) {
                l.receive(measured(t, trim + offset));
            }
        }
        assert!((l.trim.norm() - 1e-3).abs() < 1e-12, "{:?}", l.trim);
        assert!(l.counts.refused == 0 && l.counts.clamped > 0, "{:?}", l.counts);
    }
}
