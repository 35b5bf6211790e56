//! A run log read once, in bounded memory: its ticks, as the run log's tick window hands
//! them on ([`cdhrm_runlog::ticks`]), each folded into the run's counts (the run log's
//! own, [`RunCounts`]), the task's figures, the channels' CSV and the plots' samples, and
//! then dropped. Memory is set by the arm's size (a tick's vectors times the reorder
//! window, the plots' sample budget), not by the run's length: an afternoon's run reports
//! like a minute's.
//!
//! The sums are taken tick by tick in tick order, as a whole-log pass would, so the
//! figures are the same to the last digit.

use crate::channels::Channels;
use crate::summary::LinkStatuses;
use crate::{dist, rms_of, ReportError, Summary, TRUTH_CHECK_TOLERANCE_M};
use cdhrm_runlog::counts::RunCounts;
use cdhrm_runlog::log::{self, Record};
pub(crate) use cdhrm_runlog::ticks::Tick;
use cdhrm_runlog::ticks::TickWindow;
use std::collections::VecDeque;

/// The plots' samples, bytes: evenly spaced ticks of the task are kept within it (every
/// tick of a minute-long run of the prototype; every few of a long one or a large arm).
const PLOT_BUDGET_BYTES: usize = 64 << 20;

/// FK of hal-sim's true angles against its arm-side cables, every Truth sample.
#[derive(Debug, Default)]
struct TruthCheck {
    checked: u64,
    failures: u64,
    worst: f64,
    slack: u64,
}

impl TruthCheck {
    /// One truth sample: its angles, arm-side displacements, tensions, slack cables.
    fn check(
        &mut self,
        chain: &cdhrm_kinematics::Chain,
        frames: &mut cdhrm_kinematics::Frames,
        fk: &mut [f64],
        (angles, arm_side, tension, slack_cables): (&[f64], &[f64], &[f64], u16),
    ) {
        // FK of the true angles against the arm-side displacements, cable by cable (a
        // slack or broken cable's is what the pose gives anyway).
        chain.frames_into(angles, frames);
        chain.cable_displacements_from(frames, fk);
        let worst = fk
            .iter()
            .zip(arm_side)
            .zip(tension)
            .filter(|(_, t)| **t > 0.0)
            .map(|((a, b), _)| (a - b).abs())
            .fold(0.0, f64::max);
        self.checked += 1;
        self.failures += u64::from(worst > TRUTH_CHECK_TOLERANCE_M);
        self.worst = self.worst.max(worst);
        self.slack += u64::from(slack_cables > 0);
    }
}

/// A root mean square and a maximum, summed in the order given.
#[derive(Debug, Clone, Default)]
struct Rms {
    sum_sq: f64,
    n: u64,
    max: f64,
}

impl Rms {
    fn add(&mut self, v: f64) {
        self.sum_sq += v * v;
        self.n += 1;
        self.max = self.max.max(v);
    }

    fn merge(&mut self, o: &Rms) {
        self.sum_sq += o.sum_sq;
        self.n += o.n;
        self.max = self.max.max(o.max);
    }

    fn rms(&self) -> f64 {
        rms_of(self.sum_sq, self.n)
    }
}

/// The task's figures over a run of consecutive ticks.
#[derive(Debug, Clone)]
struct WindowStats {
    /// Per cable: desired − measured.
    error: Vec<Rms>,
    holds: u64,
    peak_speed: f64,
    peak_accel: f64,
    /// The previous task sample's time and velocity (the acceleration's).
    prev_task: Option<(f64, [f64; 3])>,
    truth_error: Rms,
    estimate_error: Rms,
    estimate_vs_truth: Rms,
    /// The external tracker: its measurements against the desired tip (over the task)
    /// and against the truth (its own error), and the measurements it lost.
    tracker_error: Rms,
    tracker_vs_truth: Rms,
    tracker_dropouts: u64,
    /// The DAQ's first and last sample stamps, and how many.
    first_stamp: Option<u64>,
    last_stamp: Option<u64>,
    stamps: u64,
    tension_min: Vec<f64>,
    tension_max: Vec<f64>,
    peak_current: f64,
    /// The true end-effector's speed between consecutive truth samples.
    practical_peak: f64,
    prev_truth: Option<(f64, [f64; 3])>,
}

impl WindowStats {
    fn new(cables: usize) -> Self {
        Self {
            error: vec![Rms::default(); cables],
            holds: 0,
            peak_speed: 0.0,
            peak_accel: 0.0,
            prev_task: None,
            truth_error: Rms::default(),
            estimate_error: Rms::default(),
            estimate_vs_truth: Rms::default(),
            tracker_error: Rms::default(),
            tracker_vs_truth: Rms::default(),
            tracker_dropouts: 0,
            first_stamp: None,
            last_stamp: None,
            stamps: 0,
            tension_min: vec![f64::INFINITY; cables],
            tension_max: vec![0.0; cables],
            peak_current: 0.0,
            practical_peak: 0.0,
            prev_truth: None,
        }
    }

    /// Empty figures that go on from these (the same previous samples).
    fn continuation(&self) -> Self {
        Self { prev_task: self.prev_task, prev_truth: self.prev_truth, ..Self::new(self.error.len()) }
    }

    fn add(&mut self, t: &Tick) {
        if let (Some(d), Some(m)) = (&t.desired, &t.measured) {
            for (e, (d, m)) in self.error.iter_mut().zip(d.iter().zip(m)) {
                e.add(d - m);
            }
        }
        self.holds += u64::from(t.mode == Some(cdhrm_shared::ServoMode::Holding as u8));
        if let Some((position, velocity, _)) = t.task {
            self.peak_speed = self.peak_speed.max(dist(&velocity, &[0.0; 3]));
            if let Some((t0, v0)) = self.prev_task {
                self.peak_accel = self.peak_accel.max(dist(&velocity, &v0) / (t.t - t0));
            }
            self.prev_task = Some((t.t, velocity));
            if let Some(truth) = &t.truth_position {
                self.truth_error.add(dist(truth, &position));
            }
            if let Some(estimate) = &t.estimate {
                self.estimate_error.add(dist(estimate, &position));
            }
            if let Some(Some(tracked)) = &t.tracker {
                self.tracker_error.add(dist(tracked, &position));
            }
        }
        match (&t.tracker, &t.truth_position) {
            (Some(Some(tracked)), Some(truth)) => self.tracker_vs_truth.add(dist(tracked, truth)),
            (Some(None), _) => self.tracker_dropouts += 1,
            _ => {}
        }
        if let (Some(estimate), Some(truth)) = (&t.estimate, &t.truth_position) {
            self.estimate_vs_truth.add(dist(estimate, truth));
        }
        if t.sampled_ns > 0 {
            self.first_stamp = self.first_stamp.or(Some(t.sampled_ns));
            self.last_stamp = Some(t.sampled_ns);
            self.stamps += 1;
        }
        if let Some(tension) = &t.tension {
            for (r, v) in tension.iter().enumerate() {
                self.tension_min[r] = self.tension_min[r].min(*v);
                self.tension_max[r] = self.tension_max[r].max(*v);
            }
        }
        if let Some(current) = &t.current {
            self.peak_current = current.iter().map(|v| v.abs()).fold(self.peak_current, f64::max);
        }
        if let Some(position) = t.truth_position {
            if let Some((t0, p0)) = self.prev_truth {
                self.practical_peak = self.practical_peak.max(dist(&position, &p0) / (t.t - t0));
            }
            self.prev_truth = Some((t.t, position));
        }
    }

    /// These figures followed by `later`'s (the ticks right after).
    fn merge(&mut self, later: &WindowStats) {
        for (e, o) in self.error.iter_mut().zip(&later.error) {
            e.merge(o);
        }
        self.holds += later.holds;
        self.peak_speed = self.peak_speed.max(later.peak_speed);
        self.peak_accel = self.peak_accel.max(later.peak_accel);
        self.prev_task = later.prev_task.or(self.prev_task);
        self.truth_error.merge(&later.truth_error);
        self.estimate_error.merge(&later.estimate_error);
        self.estimate_vs_truth.merge(&later.estimate_vs_truth);
        self.tracker_error.merge(&later.tracker_error);
        self.tracker_vs_truth.merge(&later.tracker_vs_truth);
        self.tracker_dropouts += later.tracker_dropouts;
        self.first_stamp = self.first_stamp.or(later.first_stamp);
        self.last_stamp = later.last_stamp.or(self.last_stamp);
        self.stamps += later.stamps;
        for r in 0..self.tension_min.len() {
            self.tension_min[r] = self.tension_min[r].min(later.tension_min[r]);
            self.tension_max[r] = self.tension_max[r].max(later.tension_max[r]);
        }
        self.peak_current = self.peak_current.max(later.peak_current);
        self.practical_peak = self.practical_peak.max(later.practical_peak);
        self.prev_truth = later.prev_truth.or(self.prev_truth);
    }
}

/// How many ticks after the last task setpoint are kept as ticks, for the task may go on
/// (a setpoint later puts them in the task): beyond that they are folded into figures of
/// their own, merged if the task goes on (the sums then grouped differently, to the
/// last digit only).
const TAIL_TICKS: usize = 4096;

/// The task: from the first tick with a task setpoint to the last. Which tick is last is
/// known only at the end, so the ticks since the latest one wait in `tail`.
struct TaskWindow {
    first: Option<u64>,
    last: u64,
    stats: WindowStats,
    tail: VecDeque<Tick>,
    tail_stats: Option<WindowStats>,
}

impl TaskWindow {
    fn add(&mut self, tick: u64, t: Tick) {
        if self.first.is_none() && t.task.is_none() {
            return;
        }
        self.first = self.first.or(Some(tick));
        if t.task.is_none() {
            self.tail.push_back(t);
            if self.tail.len() > TAIL_TICKS {
                let oldest = self.tail.pop_front().expect("not empty");
                self.tail_stats.get_or_insert_with(|| self.stats.continuation()).add(&oldest);
            }
            return;
        }
        if let Some(folded) = self.tail_stats.take() {
            self.stats.merge(&folded);
        }
        for waiting in self.tail.drain(..) {
            self.stats.add(&waiting);
        }
        self.stats.add(&t);
        self.last = tick;
    }
}

/// Evenly spaced items within a budget: every `stride`-th is kept, and when the budget
/// is full every other kept one goes and the stride doubles.
pub(crate) struct Decimated<T> {
    pub items: Vec<T>,
    stride: u64,
    seen: u64,
    cap: usize,
}

impl<T> Decimated<T> {
    pub fn new(cap: usize) -> Self {
        Self { items: Vec::new(), stride: 1, seen: 0, cap: cap.max(2) }
    }

    /// Offer the next item; `make` builds it only if it is kept.
    pub fn offer(&mut self, make: impl FnOnce() -> T) {
        if self.seen.is_multiple_of(self.stride) {
            self.items.push(make());
            if self.items.len() >= self.cap {
                let mut k = 0;
                self.items.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
                self.stride *= 2;
            }
        }
        self.seen += 1;
    }
}

/// A run log read and folded tick by tick.
pub(crate) struct Samples {
    cables: usize,
    chain: cdhrm_kinematics::Chain,
    frames: cdhrm_kinematics::Frames,
    fk: Vec<f64>,
    ticks: TickWindow,
    malformed: usize,
    truth: TruthCheck,
    link: LinkStatuses,
    run: RunCounts,
    /// The last object sample (position, held), and whether it was ever held.
    final_object: Option<([f64; 3], bool)>,
    object_held: bool,
    task: TaskWindow,
    /// Every tick's channels, as a CSV, written as it closes.
    pub channels: Option<Channels>,
    /// The task's ticks for the plots, evenly spaced (their ticks beside them).
    pub plotted: Decimated<(u64, Tick)>,
    /// The scene's obstacles, the body's radius and the true body's least clearance to
    /// them (with its tick).
    obstacles: Vec<cdhrm_shared::scene::Obstacle>,
    known_obstacles: usize,
    body_radius_m: f64,
    least_clearance: Option<(u64, cdhrm_kinematics::clearance::Clearance)>,
    /// With an insertion stage: how the body followed its tip.
    follow: Option<crate::follow::FollowShape>,
}

impl Samples {
    pub fn new(config: &cdhrm_shared::Config, channels: Option<Channels>) -> Self {
        let cables = config.arm.cables();
        // A tick's vectors (7 of the cables, the angles) and their allocations.
        let tick_bytes = std::mem::size_of::<Tick>() + 8 * (7 * cables + 2 * config.arm.joints) + 8 * 64;
        Self {
            cables,
            // The truth is checked against the arm hal-sim simulated (as built, if so).
            chain: cdhrm_kinematics::as_built::plant_chain(config),
            frames: cdhrm_kinematics::Frames::default(),
            fk: vec![0.0; cables],
            ticks: TickWindow::new(config.clock.period_s()),
            malformed: 0,
            truth: TruthCheck::default(),
            link: LinkStatuses::default(),
            run: RunCounts::default(),
            final_object: None,
            object_held: false,
            task: TaskWindow {
                first: None,
                last: 0,
                stats: WindowStats::new(cables),
                tail: VecDeque::new(),
                tail_stats: None,
            },
            channels,
            plotted: Decimated::new(PLOT_BUDGET_BYTES / tick_bytes),
            obstacles: config.world_obstacles(),
            known_obstacles: config.scene.obstacle.len(),
            body_radius_m: config.body_radius_m(),
            least_clearance: None,
            follow: config
                .insertion
                .present
                .then(|| crate::follow::FollowShape::new(&cdhrm_kinematics::as_built::plant_chain(config))),
        }
    }

    pub fn add(&mut self, r: &Record) {
        // The recorder keeps every sample as sent; the report uses the well-formed ones
        // (a malformed one was dropped by its consumers too) and counts the rest.
        if !crate::well_formed(r, self.cables, self.chain.angle_count()) {
            self.malformed += 1;
            return;
        }
        self.link.add(r);
        if let Record::Truth { tick, angles, arm_side, tension, slack_cables, stage_m, .. } = r {
            self.truth.check(&self.chain, &mut self.frames, &mut self.fk, (angles, arm_side, tension, *slack_cables));
            // The true body (its frames just computed) in the world, where the stage
            // carried it, against the obstacles.
            self.frames.translate(&nalgebra::Vector3::new(*stage_m, 0.0, 0.0));
            if let Some(follow) = &mut self.follow {
                follow.add_truth(*tick, &self.frames, *stage_m);
            }
            let c = cdhrm_kinematics::clearance::least_clearance(&self.frames, self.body_radius_m, &self.obstacles);
            if let Some(c) = c.filter(|c| self.least_clearance.is_none_or(|(_, l)| c.metres < l.metres)) {
                self.least_clearance = Some((*tick, c));
            }
        }
        if let (Record::Status { stage: Some([desired, measured, _]), .. }, Some(follow)) = (r, &mut self.follow) {
            follow.add_stage_status(*desired, *measured);
        }
        self.ticks.add(r);
        while let Some((tick, t)) = self.ticks.pop_final() {
            self.close(tick, t);
        }
    }

    /// Fold a tick no more records can come for.
    fn close(&mut self, tick: u64, t: Tick) {
        self.run.add(tick, &t);
        if t.object.is_some() {
            self.final_object = t.object;
        }
        self.object_held |= t.object.is_some_and(|(_, held)| held);
        if let Some(channels) = &mut self.channels {
            channels.row(tick, &t);
        }
        if self.task.first.is_some() || t.task.is_some() {
            self.plotted.offer(|| (tick, t.clone()));
        }
        self.task.add(tick, t);
    }

    /// Every tick folded in; the summary (its hardware left for the caller).
    pub fn finish(mut self, meta: &log::RunMeta, config: &cdhrm_shared::Config) -> Result<Analysis, ReportError> {
        while let Some((tick, t)) = self.ticks.pop_at_end() {
            self.close(tick, t);
        }
        self.run.finish();
        let Some(first) = self.task.first else { return Err(ReportError::NoTask) };
        let last = self.task.last;
        let w = &self.task.stats;
        let cables = config.arm.cables();
        let per_cable: Vec<f64> = w.error.iter().map(Rms::rms).collect();
        let per_joint: Vec<f64> =
            (0..config.arm.joints).map(|k| crate::rms(per_cable[3 * k..3 * k + 3].iter().copied())).collect();
        let link = 2.0 * config.arm.joint_offset_m + config.arm.tube_length_m;
        let percent = (0..cables).map(|r| per_cable[r] / ((r / 3 + 1) as f64 * link) * 100.0).fold(0.0, f64::max);
        let wall = match (w.first_stamp, w.last_stamp) {
            (Some(a), Some(b)) if b > a => (b - a) as f64 * 1e-9,
            _ => 0.0,
        };
        let simulated = w.stamps.saturating_sub(1) as f64 * config.clock.period_s();
        let final_object = self.final_object;
        let summary = Summary {
            mode: if meta.header.lockstep { "lockstep".into() } else { "real time".into() },
            hardware: String::new(),
            joints: config.arm.joints,
            cables,
            ticks_run: self.run.ticks_run,
            task_ticks: last - first + 1,
            missed_ticks: self.run.missed,
            watchdog_trips: self.run.watchdog_trips,
            hold_ticks_in_task: w.holds,
            wall_time_s: wall,
            simulated_time_s: simulated,
            real_time_factor: if wall > 0.0 { simulated / wall } else { 0.0 },
            log_frames: meta.records,
            malformed_records: self.malformed,
            late_records: self.ticks.late(),
            log_lost_ticks: self.run.lost,
            log_torn_tail: meta.torn.clone(),
            log_skipped_parts: meta.skipped_parts.clone(),
            max_cable_rmse_m: per_cable.iter().copied().fold(0.0, f64::max),
            per_cable_rmse_m: per_cable,
            per_joint_rmse_m: per_joint,
            tracking_error_percent_of_cable_length: percent,
            peak_ee_speed_m_s: w.peak_speed,
            peak_ee_accel_m_s2: w.peak_accel,
            practical_peak_ee_speed_m_s: w.practical_peak,
            ee_error_truth_rms_m: w.truth_error.rms(),
            ee_error_truth_max_m: w.truth_error.max,
            ee_error_estimate_rms_m: w.estimate_error.rms(),
            ee_error_estimate_max_m: w.estimate_error.max,
            estimate_vs_truth_rms_m: w.estimate_vs_truth.rms(),
            tracker_measurements: w.tracker_vs_truth.n + w.tracker_dropouts,
            tracker_dropouts: w.tracker_dropouts,
            tracker_vs_truth_rms_m: w.tracker_vs_truth.rms(),
            ee_error_tracker_rms_m: w.tracker_error.rms(),
            truth_check_ticks: self.truth.checked,
            truth_check_failures: self.truth.failures,
            truth_check_worst_m: self.truth.worst,
            slack_cable_ticks: self.truth.slack,
            // The payload, and the object once the gripper holds it (SET3).
            load_kg: config.mechanics.payload_mass_kg
                + if self.object_held { config.gripper.object_mass_kg } else { 0.0 },
            tension_min_n: w.tension_min.clone(),
            tension_max_n: w.tension_max.clone(),
            object_final_position_m: final_object.map(|(p, _)| p),
            object_grasped_at_end: final_object.map(|(_, held)| held),
            object_lifted_out: final_object.map(|(p, held)| held && p[2] > config.container.max_m[2]),
            link: self.link.summary,
            peak_motor_current_a: w.peak_current,
            obstacle_clearance: self.least_clearance.map(|(tick, c)| crate::summary::TrueClearance {
                metres: c.metres,
                tick,
                part: cdhrm_kinematics::clearance::part_name(c.part),
                obstacle: self.obstacles[c.obstacle].name().to_string(),
                known_to_planner: c.obstacle < self.known_obstacles,
            }),
            safe_stop: None,
            follow: self.follow.and_then(crate::follow::FollowShape::finish),
        };
        let plotted = self.plotted.items.into_iter().filter(|(k, _)| (first..=last).contains(k)).map(|(_, t)| t);
        Ok(Analysis { summary, window: plotted.collect(), channels: self.channels })
    }
}

/// A run's summary, the task's ticks for the plots, and the channels' CSV (to be
/// finished).
pub(crate) struct Analysis {
    pub summary: Summary,
    pub window: Vec<Tick>,
    pub channels: Option<Channels>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_evenly_spaced_items_within_its_budget() {
        let mut d = Decimated::new(8);
        for k in 0..100u64 {
            d.offer(|| k);
        }
        assert!(d.items.len() < 8);
        let step = d.items[1] - d.items[0];
        assert!(d.items.windows(2).all(|w| w[1] - w[0] == step), "{:?}", d.items);
        assert_eq!(d.items[0], 0);
    }
}
