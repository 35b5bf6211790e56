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
