//! The simulated hardware: the `sim` backend of the hardware boundary
//! ([`cdhrm_hal::Hardware`]), run by the pipeline's hardware process
//! ([`cdhrm_hal::process::HardwareProcess`], which keeps the clock and moves samples).
//! Each tick it samples the encoders (the DAQ's sample clock), then, while the servo
//! answers, solves the arm and publishes the simulator's truth, then integrates the
//! plant over the tick with the command that answered it. The per-tick logic is
//! [`Daq`]; the servo's slider speed (`ActuatorCommand::speed_m_s`) reaches the ESCONs
//! as volts on the QPID's analog outputs.

use crate::daq::{ArmNews, Daq, ScheduledFault};
use crate::tracker::Tracker;
use cdhrm_hal::{Applied, HalError, Hardware, Sample};
use cdhrm_runtime::Runtime;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{Error, Outbox};
use cdhrm_shared::{ActuatorCommand, Fault, FaultDetail, SensorFeedback, SimTruth, TipMeasurement};
use std::ops::Range;
use tracing::{error, info, warn};

/// What the process is asked to do beyond the config.
#[derive(Debug, Clone, Default)]
pub struct HalSimOptions {
    /// Stop after this many ticks.
    pub ticks: Option<u64>,
    /// Hardware faults to inject.
    pub faults: Vec<ScheduledFault>,
    /// Stall the sample clock at TICK for MS milliseconds (real time only).
    pub clock_stall: Option<(u64, u64)>,
}

/// The simulated DAQ, drives, motors and arm, and the truth they publish.
pub struct SimHardware {
    truth_out: Outbox<SimTruth>,
    /// The external tracker, where the config has one, and its topic.
    tracker: Option<(Tracker, Outbox<TipMeasurement>)>,
    daq: Daq,
    stall: Option<Range<u64>>,
}

impl SimHardware {
    pub fn new(rt: &mut Runtime, options: &HalSimOptions) -> Result<Self, Error> {
        if options.clock_stall.is_some() && rt.pacing.is_lockstep() {
            return Err("--clock-stall: a stalled clock is about wall time; it needs real-time mode".into());
        }
        let (node, domain, config) = (&rt.node, &rt.domain, &rt.config);
        let period_ns = config.clock.period_ns();
        let ticks_of = |ms: u64| (ms as f64 * 1e6 / period_ns as f64).round() as u64;
        Ok(Self {
            truth_out: Outbox::producing(node, domain, Topic::SimTruth)?,
            tracker: match Tracker::new(&config.tracker, config.clock.rate_hz) {
                Some(t) => Some((t, Outbox::producing(node, domain, Topic::Tracker)?)),
                None => None,
            },
            daq: Daq::new(config, &options.faults)?,
            stall: options.clock_stall.map(|(at, ms)| at..at + ticks_of(ms)),
        })
    }
}

impl Hardware for SimHardware {
    /// The simulated arm is the config's, by construction.
    fn configure(&mut self) -> Result<(), HalError> {
        Ok(())
    }

    /// The ESCONs stay disabled until a command enables them.
    fn enable(&mut self) -> Result<(), HalError> {
        Ok(())
    }

    fn sample(&mut self, tick: u64, sampled_ns: u64, fb: &mut SensorFeedback) -> Result<Sample, HalError> {
        for (kind, r) in self.daq.inject_due(tick) {
            let on = cdhrm_shared::faults::channel_name(r, self.daq.cables());
            warn!(tick, on, "injected hardware fault: {kind:?}");
        }
        if let Some(stall) = self.stall.as_ref().filter(|s| s.contains(&tick)) {
            if stall.start == tick {
                warn!(tick, "injected sample-clock stall: no samples, outputs held");
            }
            // A tick of the stalled board: the drives run on, the watchdog counts.
            return Ok(Sample::Stalled { expired: self.daq.stalled_tick() });
        }
        *fb = self.daq.sample(tick, sampled_ns);
        Ok(Sample::Taken)
    }

    /// The simulator's own physics: not on the control path (a real DAQ would not
    /// compute it).
    fn meanwhile(&mut self, tick: u64, sampled_ns: u64) -> Result<(), HalError> {
        let (truth, news) = self.daq.simulate(tick, sampled_ns);
        report_news(tick, &news);
        self.truth_out.send(&truth)?;
        if let Some((tracker, out)) = self.tracker.as_mut() {
            if let Some(mut m) = tracker.step(tick, sampled_ns, truth.position) {
                m.published_ns = monotonic_ns();
                out.send(&m)?;
            }
        }
        Ok(())
    }

    fn apply(
        &mut self,
        command: Option<(&ActuatorCommand, u64)>,
        sampled_ns: u64,
        lockstep: bool,
        own_overrun: bool,
    ) -> Result<Applied, HalError> {
        Ok(self.daq.apply(command.map(|(c, at)| (*c, at)), sampled_ns, lockstep, own_overrun))
    }

    /// The watchdog's expiration state: every ESCON disabled, 0 V.
    fn disable(&mut self) -> Result<(), HalError> {
        self.safe_stop();
        Ok(())
    }

    fn safe_stop(&mut self) {
        let d = &self.daq;
        let ticks = d.watchdog.trips;
        info!(
            watchdog_trips = ticks,
            truth_jacobian_refreshes = d.arm.jacobian_refreshes,
            truth_residual_evaluations = d.arm.residual_evaluations,
            "simulated drives disabled"
        );
    }

    fn emergency_stop(&self) -> Option<(Fault, FaultDetail)> {
        let c = self.daq.contact.as_ref()?;
        Some((Fault::Contact, FaultDetail::Contact { part: c.part, obstacle: c.obstacle }))
    }

    fn name(&self) -> String {
        "sim".into()
    }
}

/// Log what the arm's solve found.
fn report_news(tick: u64, news: &ArmNews) {
    if let Some(e) = &news.statics_error {
        warn!(tick, "statics: {e}; tensions kept from the last tick");
    }
    if let Some(grasped) = news.grasp_changed {
        info!(tick, "object {}", if grasped { "grasped" } else { "released" });
    }
    if let Some(c) = &news.contact {
        error!(
            tick,
            depth_mm = c.depth_m * 1e3,
            "contact: {}; the emergency stop opened, every drive held off",
            c.text
        );
    }
    for joint in news.unheld_changed.iter().flatten() {
        warn!(tick, joint = joint + 1, "a joint's intact cables can no longer hold it (one would have to push)");
    }
}
