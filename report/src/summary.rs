//! What a report says of a run, as `summary.json` holds it, and the link's part of it.

use cdhrm_runlog::log::Record;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub mode: String,
    /// The hardware the run drove (`sim`, or `ethercat:IFACE`, emulated or real drives),
    /// as the launcher wrote it in the run's `hardware` file.
    #[serde(default)]
    pub hardware: String,
    pub joints: usize,
    pub cables: usize,
    pub ticks_run: u64,
    pub task_ticks: u64,
    pub missed_ticks: u64,
    pub watchdog_trips: u64,
    pub hold_ticks_in_task: u64,
    /// Wall and simulated time of the task (first to last task tick).
    pub wall_time_s: f64,
    pub simulated_time_s: f64,
    pub real_time_factor: f64,
    pub log_frames: usize,
    pub log_torn_tail: Option<String>,
    /// Log parts that could not be read at all, with why (skipped; the rest reported).
    #[serde(default)]
    pub log_skipped_parts: Vec<String>,
    /// Records with counts that do not fit the arm or non-finite values (dropped).
    pub malformed_records: usize,
    /// Records of a tick the report had already folded in, far behind the clock (a log
    /// written out of order beyond any subscriber's buffer; dropped).
    #[serde(default)]
    pub late_records: u64,
    /// Ticks the log lacks samples of (the recorder fell a subscriber's buffer behind
    /// and the oldest were overwritten): a clock tick skipped between two recorded ones,
    /// or an answered tick (its servo status recorded) without its command. Not counted
    /// as missed ticks, which are the servo's.
    #[serde(default)]
    pub log_lost_ticks: u64,
    /// RMSE of (desired − measured) cable displacement over the task, m, per cable.
    pub per_cable_rmse_m: Vec<f64>,
    /// Per joint: RMS over its three cables, m.
    pub per_joint_rmse_m: Vec<f64>,
    pub max_cable_rmse_m: f64,
    /// Largest per-cable RMSE as a percentage of that cable's length (Table 4).
    pub tracking_error_percent_of_cable_length: f64,
    pub peak_ee_speed_m_s: f64,
    pub peak_ee_accel_m_s2: f64,
    pub practical_peak_ee_speed_m_s: f64,
    /// End-effector position error, truth vs desired, m.
    pub ee_error_truth_rms_m: f64,
    pub ee_error_truth_max_m: f64,
    /// Cable-based estimate vs desired, m.
    pub ee_error_estimate_rms_m: f64,
    pub ee_error_estimate_max_m: f64,
    /// Estimate vs truth, m: mostly the water drag, which the estimator's statics leave
    /// out (on "ZJU" in water 10.4 µm RMS from the exact slider positions, 10.8 µm from
    /// the 1 µm counts; in air 2.2 and 3.6 µm).
    pub estimate_vs_truth_rms_m: f64,
    /// The external tracker over the task, where the run had one: its measurements and
    /// the ones it lost, its own error against the truth, and the tip's error against
    /// the desired path as it measured it (what a lab sees).
    #[serde(default)]
    pub tracker_measurements: u64,
    #[serde(default)]
    pub tracker_dropouts: u64,
    #[serde(default)]
    pub tracker_vs_truth_rms_m: f64,
    #[serde(default)]
    pub ee_error_tracker_rms_m: f64,
    /// hal-sim's truth checked here, apart from any estimator: ticks where FK of the
    /// true angles (this report's own kinematics) reproduces every taut cable's
    /// arm-side displacement within `TRUTH_CHECK_TOLERANCE_M`, ticks where it does not,
    /// the worst disagreement (m), and ticks with a slack cable (not checked on it).
    pub truth_check_ticks: u64,
    pub truth_check_failures: u64,
    pub truth_check_worst_m: f64,
    pub slack_cable_ticks: u64,
    pub load_kg: f64,
    /// Per cable, the least and the largest tension over the task, N.
    pub tension_min_n: Vec<f64>,
    pub tension_max_n: Vec<f64>,
    /// Largest motor current magnitude over the task, A.
    pub peak_motor_current_a: f64,
    /// The object (SET3): where it ended, whether the gripper held it then, and whether
    /// it ended above the container's rim.
    pub object_final_position_m: Option<[f64; 3]>,
    pub object_grasped_at_end: Option<bool>,
    pub object_lifted_out: Option<bool>,
    /// The link to the other host, for a run across two hosts (none on one host).
    #[serde(default)]
    pub link: Option<LinkSummary>,
    /// The true body's closest approach to the scene's obstacles over the run (none
    /// without obstacles).
    #[serde(default)]
    pub obstacle_clearance: Option<TrueClearance>,
    /// The safe stop that ended the run (a hardware fault, a contact), as the launcher's
    /// `supervision.json` recorded it; none when it ended otherwise.
    #[serde(default)]
    pub safe_stop: Option<SafeStop>,
    /// With an insertion stage: how the body followed its tip (none without one).
    #[serde(default)]
    pub follow: Option<FollowSummary>,
}

/// Follow-the-leader's shape deviation: each true joint centre's distance to the path
/// the true tip swept (the straight arm's axis before it), over the run, as a share of
/// the arm's straight length; and the stage's travel and tracking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FollowSummary {
    pub arm_length_m: f64,
    pub shape_deviation_mean_percent: f64,
    pub shape_deviation_max_percent: f64,
    pub shape_deviation_max_m: f64,
    /// Where the largest was: the tick and the joint (1-based).
    pub worst_tick: u64,
    pub worst_joint: usize,
    /// How far the stage moved, m, and its RMS error against the servo's reference, m.
    pub stage_travel_m: f64,
    pub stage_rmse_m: f64,
}

/// A safe stop the launcher recorded: at which tick, by which process, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafeStop {
    pub tick: u64,
    pub process: String,
    pub detail: String,
}

/// Where the true body came closest to an obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrueClearance {
    /// From the body's surface to the obstacle's, m (negative: they overlapped).
    pub metres: f64,
    pub tick: u64,
    /// The body's part and the obstacle, as the planner names them.
    pub part: String,
    pub obstacle: String,
    /// The obstacle is the scene's, which the planner plans around (false: the plant's,
    /// unknown to it).
    #[serde(default = "known")]
    pub known_to_planner: bool,
}

fn known() -> bool {
    true
}

/// The link to the other host as this host's bridge saw it (its `LinkStatus` records).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// The timed stream toward the other host's control process (the task's setpoints,
    /// in the default split), bridge to bridge and back, read on this host's clock alone:
    /// how many round trips, their median, 99th percentile and largest, ms. The one-way
    /// setpoint latency is about half, and the stream's lead must exceed it.
    pub round_trips: u64,
    pub round_trip_p50_ms: f64,
    pub round_trip_p99_ms: f64,
    pub round_trip_max_ms: f64,
    /// Outages the link came back from (after it first came up), and their time in all,
    /// s. (At a run's end the peer's bridge stops first: that is not an outage.)
    pub outages: u64,
    pub down_s: f64,
    /// The longest the peer was silent while the link was up (nothing received), ms: a
    /// link cut shorter than Zenoh's lease shows here, not as an outage.
    pub longest_silence_ms: f64,
    /// Samples sent across, received, and refused by this host's bridge.
    pub sent: u64,
    pub received: u64,
    pub refused: u64,
}

/// The bridge's statuses, folded as they are read.
#[derive(Debug, Default)]
pub(crate) struct LinkStatuses {
    pub(crate) summary: Option<LinkSummary>,
    /// Since when the link has been down (after it was up), and whether it ever was up.
    down_since: Option<u64>,
    was_up: bool,
}

impl LinkStatuses {
    pub(crate) fn add(&mut self, r: &Record) {
        let Record::Link {
            published_ns,
            link_up,
            sent,
            received,
            refused,
            last_received_ns,
            round_trips,
            round_trip_p50_ns,
            round_trip_p99_ns,
            round_trip_max_ns,
            ..
        } = r
        else {
            return;
        };
        let s = self.summary.get_or_insert_with(LinkSummary::default);
        match (*link_up, self.down_since) {
            (true, Some(since)) => {
                s.outages += 1;
                s.down_s += published_ns.saturating_sub(since) as f64 * 1e-9;
                self.down_since = None;
            }
            (false, None) if self.was_up => self.down_since = Some(*published_ns),
            _ => {}
        }
        self.was_up |= *link_up;
        if *link_up && *last_received_ns > 0 {
            s.longest_silence_ms =
                s.longest_silence_ms.max(published_ns.saturating_sub(*last_received_ns) as f64 * 1e-6);
        }
        let ms = |ns: &u64| *ns as f64 * 1e-6;
        (s.round_trips, s.round_trip_p50_ms, s.round_trip_p99_ms, s.round_trip_max_ms) =
            (*round_trips, ms(round_trip_p50_ns), ms(round_trip_p99_ns), ms(round_trip_max_ns));
        (s.sent, s.received, s.refused) = (*sent, *received, *refused);
    }
}
