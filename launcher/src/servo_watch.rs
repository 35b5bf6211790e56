//! The launcher's policy for the servo under the DAQ watchdog, as a pure state machine fed
//! with what the launcher sees (feedback samples, the servo's death) and asked what to do.
//!
//! - A live servo under an expired watchdog (it stalled): stop it, so that the re-arm is a
//!   deliberate take-over, never a resumed stale loop.
//! - A stopped or dead servo is started again (with `--rearm`) only once the watchdog has
//!   expired: the drives are off and the outputs at 0 V before anyone takes over.
//! - An expiry counts against the servo only if the watchdog was seen armed after that
//!   servo started. Samples published while it was starting still say what the last one
//!   did: a stalled servo that woke and re-armed for a few ticks before it was stopped
//!   left "armed" samples in the queue, and the new servo was stopped for their expiry
//!   the moment it was ready (three restarts in 0.2 s, then "process failed").

/// What the launcher should do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoAction {
    Nothing,
    /// Stop the running servo (the watchdog expired under it).
    Stop,
    /// Start a servo with `--rearm`.
    Restart,
}

#[derive(Debug, Clone)]
pub struct ServoWatch {
    expired: bool,
    /// Whether the watchdog was seen armed since the current servo started.
    armed_under_servo: bool,
    /// No servo runs: it died or was stopped, and one is to be started.
    restart_pending: bool,
    /// Samples up to this tick were published before the current servo started.
    started_after_tick: Option<u64>,
}

impl Default for ServoWatch {
    /// The first servo, started with the run: the watchdog begins armed under it.
    fn default() -> Self {
        Self { expired: false, armed_under_servo: true, restart_pending: false, started_after_tick: None }
    }
}

impl ServoWatch {
    /// A feedback sample of `tick` says whether the watchdog is expired.
    pub fn feedback(&mut self, tick: u64, expired: bool) {
        self.expired = expired;
        let after_start = self.started_after_tick.is_none_or(|t| tick > t);
        if !expired && !self.restart_pending && after_start {
            self.armed_under_servo = true;
        }
    }

    /// The servo process died.
    pub fn died(&mut self) {
        self.restart_pending = true;
    }

    /// What to do, given what was seen.
    pub fn action(&self) -> ServoAction {
        if self.restart_pending {
            if self.expired {
                ServoAction::Restart
            } else {
                ServoAction::Nothing
            }
        } else if self.expired && self.armed_under_servo {
            ServoAction::Stop
        } else {
            ServoAction::Nothing
        }
    }

    /// The launcher stopped the servo ([`ServoAction::Stop`]).
    pub fn stopped(&mut self) {
        self.restart_pending = true;
    }

    /// A new servo is ready; every sample up to `latest_tick` was published before it
    /// started.
    pub fn restarted(&mut self, latest_tick: u64) {
        self.restart_pending = false;
        self.armed_under_servo = false;
        self.started_after_tick = Some(latest_tick);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stalled_servo_is_stopped_and_replaced_once_the_watchdog_has_expired() {
        let mut w = ServoWatch::default();
        w.feedback(10, false);
        assert_eq!(w.action(), ServoAction::Nothing);
        w.feedback(11, true);
        assert_eq!(w.action(), ServoAction::Stop);
        w.stopped();
        assert_eq!(w.action(), ServoAction::Restart, "expired: the outputs are safe");
        w.restarted(11);
        w.feedback(12, true);
        assert_eq!(w.action(), ServoAction::Nothing, "still latched: the new servo has not re-armed it yet");
        w.feedback(13, false);
        w.feedback(20, true);
        assert_eq!(w.action(), ServoAction::Stop, "armed under the new servo, then expired: its doing");
    }

    /// The race that stopped every new servo at once: the old one re-armed for a few
    /// ticks before it was stopped, and those samples were still queued when the new
    /// one started.
    #[test]
    fn samples_from_before_a_restart_do_not_count_against_the_new_servo() {
        let mut w = ServoWatch::default();
        w.feedback(100, true);
        w.stopped();
        // While the new servo starts: the old one's re-arm, then its absence.
        for tick in 101..=106 {
            w.feedback(tick, false);
        }
        for tick in 107..=180 {
            w.feedback(tick, true);
        }
        assert_eq!(w.action(), ServoAction::Restart);
        w.restarted(180);
        w.feedback(181, true);
        assert_eq!(w.action(), ServoAction::Nothing);
    }

    #[test]
    fn a_dead_servo_is_restarted_only_under_an_expired_watchdog() {
        let mut w = ServoWatch::default();
        w.feedback(5, false);
        w.died();
        assert_eq!(w.action(), ServoAction::Nothing, "the drives may still be running on its last outputs");
        w.feedback(6, false);
        assert_eq!(w.action(), ServoAction::Nothing);
        w.feedback(10, true);
        assert_eq!(w.action(), ServoAction::Restart);
    }
}
