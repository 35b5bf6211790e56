//! How a process waits, chosen once from the run's options: in lockstep the clock is the
//! servo's answer, in real time CLOCK_MONOTONIC (waking by event or by spinning).

use cdhrm_shared::clock::{monotonic_ns, sleep_until};
use cdhrm_shared::transport::{Error, Inbox, Wakeup, SPIN_LEAD};
use std::time::Duration;

/// In lockstep, poll this long for the next sample before blocking on its event: the
/// servo and hal-sim hand every tick to each other, and a blocking wake-up costs tens of
/// µs on a VM while a poll costs nanoseconds.
pub const LOCKSTEP_SPIN: Duration = Duration::from_micros(50);

/// How this run's processes wait for their next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// The next tick starts when the servo has answered this one (deterministic).
    Lockstep,
    /// Ticks follow the wall clock; a waiting process wakes this way.
    RealTime(Wakeup),
}

impl Pacing {
    pub fn of(args: &crate::RunArgs) -> Self {
        if args.lockstep {
            Pacing::Lockstep
        } else {
            Pacing::RealTime(args.wakeup)
        }
    }

    pub fn is_lockstep(self) -> bool {
        self == Pacing::Lockstep
    }

    /// Wait up to `timeout` for a sample on `inbox`; true when one is pending. `due_ns`
    /// is when the next one is expected, if known: a spinning real-time process sleeps
    /// until just before it (a process that never slept would be throttled by the kernel).
    pub fn await_sample<
        T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + cdhrm_shared::messages::Payload + 'static,
    >(
        self,
        inbox: &Inbox<T>,
        due_ns: Option<u64>,
        timeout: Duration,
    ) -> Result<bool, Error> {
        match self {
            Pacing::Lockstep => inbox.spin_wait(LOCKSTEP_SPIN, timeout),
            Pacing::RealTime(wakeup) => {
                if let (Wakeup::Spin, Some(due)) = (wakeup, due_ns) {
                    sleep_until(due.saturating_sub(SPIN_LEAD.as_nanos() as u64));
                }
                inbox.await_sample(wakeup, timeout)
            }
        }
    }
}

/// A sample clock on CLOCK_MONOTONIC: a tick every period, kept by absolute sleeps so
/// that the loop does not drift by its own work.
#[derive(Debug, Clone, Copy)]
pub struct TickClock {
    next_ns: u64,
    period_ns: u64,
}

impl TickClock {
    /// The first tick ends a period from now.
    pub fn start(period_ns: u64) -> Self {
        Self { next_ns: monotonic_ns() + period_ns, period_ns }
    }

    /// When the current tick ends.
    pub fn deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// End the current tick: sleep to its deadline; or, when this process itself is
    /// already more than half a period past it (it was descheduled), start the next tick
    /// now instead of bursting to catch up. True for such an overrun.
    pub fn end_tick(&mut self) -> bool {
        let overrun = self.end_tick_at(monotonic_ns());
        if !overrun {
            sleep_until(self.next_ns - self.period_ns);
        }
        overrun
    }

    /// The clock's decision at `now_ns` (without sleeping): the next deadline moves on
    /// a period, from the old deadline or, after an overrun, from `now_ns`.
    fn end_tick_at(&mut self, now_ns: u64) -> bool {
        let overrun = now_ns > self.next_ns + self.period_ns / 2;
        if overrun {
            self.next_ns = now_ns;
        }
        self.next_ns += self.period_ns;
        overrun
    }

    /// Follow the hardware's clock: `due_ns`, when the hardware says the next tick
    /// starts (an EtherCAT bus: the master's cycle half a period after the drives'
    /// SYNC0), pulls the next deadline towards it. The phase error is taken modulo the
    /// period (a tick due one period later is the same phase) and corrected by an
    /// eighth a tick, at most a fiftieth of a period: `due_ns` carries the frame's own
    /// jitter, which must not become the period's, and no tick is cut short by more
    /// than 2 %. A clock that drifts against this host's by d per tick is followed
    /// within 8·d (8 µs at 1 000 ppm and 1 kHz). Without this the master's cycle
    /// walks through the drives' SYNC0 as the two quartzes drift apart (at 50 ppm,
    /// once every 20 s), and around each crossing the drives miss outputs.
    pub fn follow(&mut self, due_ns: u64) {
        let period = self.period_ns as i64;
        let mut error = (due_ns as i64).wrapping_sub(self.next_ns as i64).rem_euclid(period);
        if error > period / 2 {
            error -= period;
        }
        let most = period / 50;
        self.next_ns = self.next_ns.wrapping_add_signed((error / 8).clamp(-most, most));
    }

    /// A tick in which nothing is sampled (a stalled board): sleep through it.
    pub fn skip_tick(&mut self) {
        sleep_until(self.next_ns);
        self.next_ns += self.period_ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_ended_in_time_keeps_the_schedule() {
        let mut clock = TickClock { next_ns: 1_000_000, period_ns: 1_000_000 };
        assert!(!clock.end_tick_at(900_000));
        assert_eq!(clock.deadline_ns(), 2_000_000);
        // Up to half a period late is still the schedule's tick (no burst, no skip).
        assert!(!clock.end_tick_at(2_400_000));
        assert_eq!(clock.deadline_ns(), 3_000_000);
    }

    #[test]
    fn an_overrun_restarts_the_schedule_from_now() {
        let mut clock = TickClock { next_ns: 1_000_000, period_ns: 1_000_000 };
        assert!(clock.end_tick_at(1_600_000));
        assert_eq!(clock.deadline_ns(), 2_600_000, "a period from the late end, not from the missed deadline");
    }

    /// The hardware's clock `due` ns after this one's next deadline, drifting by `drift`
    /// ns a tick: the phase error after `ticks` ticks of following it.
    fn follow_for(ticks: u64, offset: i64, drift: i64) -> (i64, i64) {
        let period = 1_000_000;
        let mut clock = TickClock { next_ns: 10 * period, period_ns: period };
        let mut largest_step = 0;
        let mut error = 0;
        for k in 0..ticks as i64 {
            let hardware_next = (10 * period) as i64 + k * period as i64 + offset + k * drift;
            let before = clock.next_ns;
            clock.follow(hardware_next as u64);
            largest_step = largest_step.max((clock.next_ns as i64 - before as i64).abs());
            error = hardware_next - clock.next_ns as i64;
            clock.next_ns += period;
        }
        (error, largest_step)
    }

    #[test]
    fn a_hardware_clock_out_of_phase_is_caught_up_gradually() {
        let (error, largest_step) = follow_for(200, 300_000, 0);
        assert!(error.abs() < 1_000, "locked within 1 µs after 200 ticks, {error} ns left");
        assert_eq!(largest_step, 20_000, "no tick moves by more than 2 % of the period");
    }

    #[test]
    fn the_phase_error_is_taken_modulo_the_period() {
        // 0.9 periods late is 0.1 periods early: the clock steps back, not forward.
        let mut clock = TickClock { next_ns: 5_000_000, period_ns: 1_000_000 };
        clock.follow(5_900_000);
        assert_eq!(clock.next_ns, 5_000_000 - 12_500);
        clock.follow(clock.next_ns + 3_000_000 + 80_000);
        assert_eq!(clock.next_ns, 5_000_000 - 12_500 + 10_000);
    }

    #[test]
    fn a_drifting_hardware_clock_is_followed_within_eight_drifts() {
        for drift in [-1_000, -50, 50, 1_000] {
            let (error, _) = follow_for(2_000, 0, drift);
            assert!((error - 7 * drift).abs() <= 8, "drift {drift} ns a tick: error {error} ns");
        }
    }

    #[test]
    fn pacing_follows_the_run_options() {
        use clap::Parser;
        #[derive(Parser)]
        struct Args {
            #[command(flatten)]
            run: crate::RunArgs,
        }
        let of = |argv: &[&str]| Pacing::of(&Args::parse_from(argv).run);
        assert_eq!(of(&["p", "--lockstep"]), Pacing::Lockstep);
        assert_eq!(of(&["p"]), Pacing::RealTime(Wakeup::Event));
        assert_eq!(of(&["p", "--wakeup", "spin"]), Pacing::RealTime(Wakeup::Spin));
        assert!(!of(&["p", "--wakeup", "spin"]).is_lockstep());
    }
}
