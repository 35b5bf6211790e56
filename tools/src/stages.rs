//! Where a run's time went, stage by stage, read from the stamps its samples carry
//! (CLOCK_MONOTONIC, one clock for every process), streamed: each tick's stamps are
//! joined once no more of them can come ([`REORDER_TICKS`] behind the clock) and then
//! dropped, and every stage is a histogram, so a soak of hours is read in the memory of
//! a minute's run.

use crate::bench::histogram;
use crate::log::Record;
use cdhrm_runlog::ticks::REORDER_TICKS;
use hdrhistogram::Histogram;
use std::collections::BTreeMap;

/// What one run measured, ns, one histogram per stage.
#[derive(Debug)]
pub struct StageLatencies {
    /// Sample to the command's application: the control loop's whole latency.
    pub control: Histogram<u64>,
    pub sample_to_servo: Histogram<u64>,
    /// Its two parts: the hardware's read (sampled to published: on EtherCAT the bus
    /// exchange) and the hand-over (published to the servo's receipt: the wake-up).
    pub hardware_read: Histogram<u64>,
    pub handover: Histogram<u64>,
    pub servo_compute: Histogram<u64>,
    pub command_to_applied: Histogram<u64>,
    pub servo_period_jitter: Histogram<u64>,
    /// The hardware process's own: its samples' intervals against the period (what of
    /// the servo's is the clock's, what the hand-over's).
    pub hardware_period_jitter: Histogram<u64>,
    pub setpoint: Histogram<u64>,
    pub planner_to_kinematics: Histogram<u64>,
    pub ik_solve: Histogram<u64>,
    pub kinematics_holdback: Histogram<u64>,
    pub kinematics_to_servo: Histogram<u64>,
    pub plant_step: Histogram<u64>,
}

/// One tick's stamps, ns: the hardware's sample and its publication, the servo's
/// receipt and its command's publication, the command's application.
#[derive(Debug, Default, Clone, Copy)]
struct Stamps {
    sampled: Option<u64>,
    feedback_published: Option<u64>,
    command: Option<(u64, u64)>,
    applied: Option<u64>,
}

/// The stages of a run, read record by record.
pub struct Stages {
    period_ns: u64,
    latencies: StageLatencies,
    /// Ticks whose stamps may still come.
    open: BTreeMap<u64, Stamps>,
    clock: u64,
    /// The last joined tick's sample, and the servo's last wake-up: (tick, ns).
    previous_sample: Option<(u64, u64)>,
    previous_wake: Option<(u64, u64)>,
    /// The last setpoint's planner stamp (a late stream is held over several ticks: each
    /// setpoint counts once).
    last_setpoint_stamp: u64,
}

/// Record a value (clamped into the histogram's bounds: a count must stay a count).
fn record(h: &mut Histogram<u64>, v: u64) {
    h.saturating_record(v.max(1));
}

impl Stages {
    /// For a clock of this period, ns.
    pub fn new(period_ns: u64) -> Self {
        let latencies = StageLatencies {
            control: histogram(),
            sample_to_servo: histogram(),
            hardware_read: histogram(),
            handover: histogram(),
            servo_compute: histogram(),
            command_to_applied: histogram(),
            servo_period_jitter: histogram(),
            hardware_period_jitter: histogram(),
            setpoint: histogram(),
            planner_to_kinematics: histogram(),
            ik_solve: histogram(),
            kinematics_holdback: histogram(),
            kinematics_to_servo: histogram(),
            plant_step: histogram(),
        };
        Self {
            period_ns,
            latencies,
            open: BTreeMap::new(),
            clock: 0,
            previous_sample: None,
            previous_wake: None,
            last_setpoint_stamp: 0,
        }
    }

    pub fn add(&mut self, r: &Record) {
        let l = &mut self.latencies;
        match r {
            Record::Feedback { tick, sampled_ns, published_ns, .. } => {
                let stamps = self.open.entry(*tick).or_default();
                stamps.sampled = Some(*sampled_ns);
                stamps.feedback_published = Some(*published_ns);
                self.clock = self.clock.max(*tick);
            }
            Record::Command { tick, received_ns, published_ns, .. } => {
                self.open.entry(*tick).or_default().command = Some((*received_ns, *published_ns));
            }
            Record::Truth { applied_tick, applied_ns, plant_step_ns, .. } => {
                if *applied_ns > 0 {
                    self.open.entry(*applied_tick).or_default().applied = Some(*applied_ns);
                }
                if *plant_step_ns > 0 {
                    record(&mut l.plant_step, *plant_step_ns);
                }
            }
            Record::Cable { planner_ns, received_ns, published_ns, solve_ns, .. } => {
                record(&mut l.planner_to_kinematics, received_ns.saturating_sub(*planner_ns));
                record(&mut l.ik_solve, *solve_ns);
                record(&mut l.kinematics_holdback, published_ns.saturating_sub(*received_ns).saturating_sub(*solve_ns));
            }
            Record::Status { setpoint_planner_ns, setpoint_kinematics_ns, setpoint_received_ns, .. }
                if *setpoint_received_ns > 0 && *setpoint_planner_ns != self.last_setpoint_stamp =>
            {
                self.last_setpoint_stamp = *setpoint_planner_ns;
                record(&mut l.setpoint, setpoint_received_ns.saturating_sub(*setpoint_planner_ns));
                record(&mut l.kinematics_to_servo, setpoint_received_ns.saturating_sub(*setpoint_kinematics_ns));
            }
            _ => {}
        }
        while let Some(entry) = self.open.first_entry().filter(|e| *e.key() + REORDER_TICKS < self.clock) {
            let (tick, stamps) = entry.remove_entry();
            self.join(tick, stamps);
        }
    }

    /// A tick's stamps, final: its stages.
    fn join(&mut self, tick: u64, s: Stamps) {
        let l = &mut self.latencies;
        let Some(sample) = s.sampled else { return };
        if let Some((_, at)) = self.previous_sample.filter(|(t, _)| t + 1 == tick) {
            record(&mut l.hardware_period_jitter, sample.saturating_sub(at).abs_diff(self.period_ns));
        }
        self.previous_sample = Some((tick, sample));
        let Some((received, published)) = s.command else { return };
        record(&mut l.sample_to_servo, received.saturating_sub(sample));
        if let Some(feedback_out) = s.feedback_published {
            record(&mut l.hardware_read, feedback_out.saturating_sub(sample));
            record(&mut l.handover, received.saturating_sub(feedback_out));
        }
        record(&mut l.servo_compute, published.saturating_sub(received));
        if let Some(at) = s.applied {
            record(&mut l.control, at.saturating_sub(sample));
            record(&mut l.command_to_applied, at.saturating_sub(published));
        }
        if let Some((_, wake)) = self.previous_wake.filter(|(t, _)| t + 1 == tick) {
            record(&mut l.servo_period_jitter, received.saturating_sub(wake).abs_diff(self.period_ns));
        }
        self.previous_wake = Some((tick, received));
    }

    /// Every tick joined: the run's stages.
    pub fn finish(mut self) -> StageLatencies {
        while let Some((tick, stamps)) = self.open.pop_first() {
            self.join(tick, stamps);
        }
        self.latencies
    }
}
