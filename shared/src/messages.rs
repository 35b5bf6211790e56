//! Fixed-size samples of the data flow (docs/running.md, "The pipeline"):
//!
//! ```text
//! planner --TaskSetpoint--> kinematics --CableSetpoint--> servo --ActuatorCommand--> hal-sim
//!                                                           ^                           |
//!                                                           +-------SensorFeedback------+
//! every process --Health-->; servo --ServoStatus-->; kinematics --PoseEstimate-->
//! ```
//!
//! Every payload is `#[repr(C)]`, `Copy`, pointer-free and sized by the capacity
//! constants below, with an active-count field saying how much of each array is used.
//! Times are `CLOCK_MONOTONIC` nanoseconds ([`crate::clock::monotonic_ns`]); a stamp of
//! 0 means "not taken". Units are SI.
//!
//! An arm on an insertion stage (`[insertion]`) has one drive more than its cables: its
//! channel rides the same samples in `stage_*` fields beside the cables' arrays, flagged
//! by each sample's `stage` (or `follow`) byte.

use crate::health::{ProcessKind, ProcessState};
use iceoryx2::prelude::ZeroCopySend;

/// Most joints any message can carry. The prototype has 5; 64 leaves room for long
/// arms (the kinematics benchmarks go to 50) at a few KiB per sample.
pub const MAX_JOINTS: usize = 64;
/// Three cables per joint.
pub const MAX_CABLES: usize = 3 * MAX_JOINTS;
/// Two angles (alpha, beta) per joint, ordered `[a1, b1, a2, b2, ...]`.
pub const MAX_ANGLES: usize = 2 * MAX_JOINTS;

/// A sample whose active count exceeds its capacity is malformed and must be dropped.
pub trait ActiveCount {
    /// The count field as sent.
    fn active_count(&self) -> usize;
    /// The capacity of the arrays the count indexes.
    fn capacity(&self) -> usize;
    fn count_is_valid(&self) -> bool {
        self.active_count() <= self.capacity()
    }
}

/// A pose-space target for one tick, from the planner.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct TaskSetpoint {
    /// The hardware tick this setpoint is meant for.
    pub tick: u64,
    /// When the planner published it (origin of the setpoint chain).
    pub planner_published_ns: u64,
    /// End-effector position in the base frame, m.
    pub position: [f64; 3],
    /// End-effector velocity, m/s (for feed-forward).
    pub velocity: [f64; 3],
    /// Desired tool-axis direction (unit vector), used when `has_direction != 0`.
    pub direction: [f64; 3],
    pub has_direction: u8,
    /// 1 when the pen (or tool) is down: the stroke is part of the task.
    pub tool_down: u8,
    /// 1 on the trajectory's last setpoint.
    pub last: u8,
    /// Gripper command: 1 close, 0 open (its own channel, carried with the motion so
    /// it acts at its tick).
    pub gripper: u8,
    /// 1: follow-the-leader on the insertion stage (`[insertion]`): the stage goes to
    /// `stage_m` and the body follows the tip's path; `position` is where that puts the tip.
    pub follow: u8,
    pub _pad: [u8; 3],
    /// Index of this setpoint in its trajectory.
    pub sequence: u64,
    /// The insertion stage's position, m (with `follow`).
    pub stage_m: f64,
}

/// Cable displacement setpoints for one tick, from the IK/cable solver.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct CableSetpoint {
    pub tick: u64,
    pub planner_published_ns: u64,
    pub kinematics_received_ns: u64,
    pub kinematics_published_ns: u64,
    /// How long the inverse kinematics of this setpoint took, ns (a stage time: the
    /// setpoint is published one task later, once its successor gives its rate).
    pub solve_ns: u64,
    /// Active cables (3N).
    pub cable_count: u32,
    /// Active angles (2N).
    pub angle_count: u32,
    /// Desired displacement from the straight pose, L(q) - L(0), m.
    pub displacement: [f64; MAX_CABLES],
    /// Desired displacement rate, m/s.
    pub rate: [f64; MAX_CABLES],
    /// The joint angles the displacements come from, rad.
    pub angles: [f64; MAX_ANGLES],
    /// 0 when the task point was unreachable and the nearest reachable one was sent.
    pub reachable: u8,
    /// 1 on the trajectory's last setpoint: the servo then holds it.
    pub last: u8,
    /// 1 when the rate limit cut this step short.
    pub rate_limited: u8,
    /// Gripper command of the task point: 1 close, 0 open.
    pub gripper: u8,
    /// 1: the arm has an insertion stage, and `stage_m` is its setpoint.
    pub stage: u8,
    pub _pad: [u8; 3],
    /// Distance between the commanded and the reached task point, m.
    pub position_error: f64,
    /// The insertion stage's position from its retracted end, m, and its rate, m/s.
    pub stage_m: f64,
    pub stage_rate_m_s: f64,
}

/// Drive set values for one tick, from the servo to the DAQ's analog outputs.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ActuatorCommand {
    /// The feedback tick this command answers.
    pub tick: u64,
    /// Copied from the feedback it answers: when the DAQ took the sample.
    pub sampled_ns: u64,
    pub servo_received_ns: u64,
    pub servo_published_ns: u64,
    pub cable_count: u32,
    /// 1 asks the DAQ to re-arm an expired watchdog (sent only by a servo started to
    /// take over after one, with `--rearm`).
    pub rearm: u8,
    /// The gripper's digital output: 1 close, 0 open.
    pub gripper: u8,
    /// The insertion stage's drive enable line (with `stage_speed_m_s`, its channel after
    /// the cables'): 1 enabled.
    pub stage_enable: u8,
    pub _pad: [u8; 1],
    /// Slider speed set value per cable, m/s (a physical unit: each hardware backend
    /// converts it to what its drive takes, volts on an ESCON's analog input or an
    /// EPOS4's target velocity).
    pub speed_m_s: [f64; MAX_CABLES],
    /// Drive enable line per cable: 1 enabled, 0 disabled.
    pub enable: [u8; MAX_CABLES],
    /// The insertion stage's speed set value, m/s.
    pub stage_speed_m_s: f64,
}

/// What the DAQ measured on one hardware tick.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SensorFeedback {
    /// Hardware sample-clock tick number.
    pub tick: u64,
    /// When the DAQ took the sample (origin of the control chain).
    pub sampled_ns: u64,
    pub published_ns: u64,
    pub cable_count: u32,
    /// 1 when the DAQ watchdog has expired and outputs are in their expiration state.
    pub watchdog_expired: u8,
    /// 1 when the DAQ itself ran this tick late (descheduled): the tick before it gave
    /// the servo no chance to answer and does not count toward the watchdog.
    pub clock_overrun: u8,
    /// The gripper's "closed" digital input.
    pub gripper_closed: u8,
    /// 1 when `drive_speed_m_s` holds each drive's measured speed (a motor encoder is
    /// fitted, `hardware.motor_encoder_lines`); 0: there is none, and the servo takes the
    /// speed from the LM10's counts.
    pub drive_speed_read: u8,
    /// 1 when the DAQ's emergency-stop input is open: every drive is held off by the stop
    /// chain, latched for the rest of the run. The simulator opens it when the body
    /// touches an obstacle; a real cell wires its contact sensors and its operator's
    /// button there.
    pub emergency_stop: u8,
    /// 1 when the DAQ reads an insertion stage (the `stage_*` fields), and its drive's
    /// enable read back.
    pub stage: u8,
    pub stage_enabled: u8,
    pub _pad: [u8; 5],
    /// Raw LM10 counts after 4X quadrature decoding.
    pub encoder_counts: [i64; MAX_CABLES],
    /// Measured cable (slider) displacement from the straight pose, m.
    pub displacement: [f64; MAX_CABLES],
    /// Drive enable state read back per cable (0 also when the drive reports a fault).
    pub drive_enabled: [u8; MAX_CABLES],
    /// Motor current from each ESCON's current monitor on the DAQ's analog inputs, A.
    pub motor_current: [f64; MAX_CABLES],
    /// Each slider's speed from its motor's encoder (counts over the last tick, through
    /// gearhead and lead screw), m/s; valid when `drive_speed_read` is 1.
    pub drive_speed_m_s: [f64; MAX_CABLES],
    /// The insertion stage's linear encoder: counts, position from its retracted end, m,
    /// and its motor's current, A.
    pub stage_count: i64,
    pub stage_m: f64,
    pub stage_current_a: f64,
}

/// The servo's per-cycle status: what it commanded and how far each cable was off.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ServoStatus {
    pub tick: u64,
    pub sampled_ns: u64,
    pub servo_published_ns: u64,
    /// Stamps of the cable setpoint the servo used this tick (0 when holding): when the
    /// planner and the solver published it, and when the servo took it from shared memory.
    pub setpoint_planner_published_ns: u64,
    pub setpoint_kinematics_published_ns: u64,
    pub setpoint_received_ns: u64,
    pub cable_count: u32,
    /// A [`ServoMode`] as u8 (an enum read from shared memory could hold any byte).
    pub mode: u8,
    /// 1: the `stage_*` fields hold the insertion stage's channel.
    pub stage: u8,
    pub _pad: [u8; 2],
    /// Desired displacement used this tick, m.
    pub desired: [f64; MAX_CABLES],
    /// Measured displacement, m.
    pub measured: [f64; MAX_CABLES],
    /// desired - measured, m.
    pub error: [f64; MAX_CABLES],
    /// Speed command before conversion to volts, m/s of slider.
    pub command: [f64; MAX_CABLES],
    /// The insertion stage's channel: desired and measured position, m, and command, m/s.
    pub stage_desired_m: f64,
    pub stage_measured_m: f64,
    pub stage_command_m_s: f64,
}

/// How the servo is driving the cables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ServoMode {
    /// Not commanding; drives left to the DAQ watchdog.
    Idle = 0,
    /// Tracking fresh setpoints.
    Tracking = 1,
    /// Setpoints stale or invalid: holding the last measured cable positions.
    Holding = 2,
    /// A hardware fault was detected: every cable held, the faulty one's drive disabled;
    /// latched until the servo is restarted. See `Health::last_fault`.
    Fault = 3,
}

/// The pose the kinematics process estimates from the measured cables.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct PoseEstimate {
    /// Feedback tick the estimate is from.
    pub tick: u64,
    pub sampled_ns: u64,
    pub published_ns: u64,
    pub angle_count: u32,
    pub _pad: u32,
    pub angles: [f64; MAX_ANGLES],
    pub position: [f64; 3],
    /// Rows of the base-to-end rotation.
    pub rotation: [[f64; 3]; 3],
    /// RMS cable residual of the estimate, m.
    pub residual: f64,
}

/// What only a simulator knows: the true cable (slider) displacements before the
/// encoder quantises them, their speeds and motor currents, and (where the plant models
/// them apart from the cables) the true joint angles and tip position; zero angles and
/// position mean "follow from the displacements". Published by hal-sim for the report;
/// no control process may subscribe to it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SimTruth {
    pub tick: u64,
    pub sampled_ns: u64,
    pub cable_count: u32,
    pub angle_count: u32,
    pub displacement: [f64; MAX_CABLES],
    /// True slider speed, m/s.
    pub velocity: [f64; MAX_CABLES],
    /// Motor current, A.
    pub current: [f64; MAX_CABLES],
    /// Cable tension at the slider, N.
    pub tension: [f64; MAX_CABLES],
    /// Arm-side cable displacement (slider plus stretch), m: what FK of `angles` must
    /// reproduce for every taut cable (the report checks it independently).
    pub arm_side: [f64; MAX_CABLES],
    pub angles: [f64; MAX_ANGLES],
    pub position: [f64; 3],
    /// Largest disagreement of the plant's pose/tension/stretch solve over the taut
    /// cables, m, and how many cables were slack.
    pub compatibility_residual_m: f64,
    /// The last command hal-sim applied: the tick it answered and when it was taken
    /// (CLOCK_MONOTONIC ns; 0 for none), and how long the plant step took, ns.
    pub applied_tick: u64,
    pub applied_ns: u64,
    pub plant_step_ns: u64,
    /// The simulated object (SET3): where it is, m, and whether the gripper holds it
    /// (1) or not (0); `object_present` 0 when the scenario has none.
    pub object_position: [f64; 3],
    pub object_grasped: u8,
    pub object_present: u8,
    pub slack_cables: u16,
    pub _pad: [u8; 4],
    /// The insertion stage's true position, m (0 without one): the base's origin is at
    /// (stage_m, 0, 0), and `position` is in that world frame.
    pub stage_m: f64,
}

/// The end-effector as an external tracker measures it (a laser tracker, motion capture,
/// a camera with a marker), at its own rate, with its own noise and latency, and with
/// dropouts when it loses the marker. Simulated by hal-sim from the true tip; the report
/// and calibration read it, and with `[tip_loop]` the solver trims the tasks by it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct TipMeasurement {
    /// The clock's tick the tracker measured at (it is published its latency later).
    pub tick: u64,
    /// When it measured and when it was published (CLOCK_MONOTONIC ns).
    pub measured_ns: u64,
    pub published_ns: u64,
    /// The measured tip in the base frame, m (meaningless in a dropout).
    pub position: [f64; 3],
    /// 1: a measurement; 0: a dropout (the tracker did not see the marker).
    pub valid: u8,
    pub _pad: [u8; 7],
}

impl TipMeasurement {
    /// A dropout, or a measurement whose position is finite.
    pub fn is_well_formed(&self) -> bool {
        self.valid <= 1 && (self.valid == 0 || self.position.iter().all(|v| v.is_finite()))
    }
}

/// Periodic liveness and counters of one process.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Health {
    pub tick: u64,
    pub published_ns: u64,
    pub pid: u32,
    /// A [`ProcessKind`] as u8.
    pub kind: u8,
    /// A [`ProcessState`] as u8.
    pub state: u8,
    pub _pad: [u8; 2],
    /// Samples handled since start.
    pub cycles: u64,
    /// Inputs rejected (stale, invalid, malformed).
    pub rejected: u64,
    /// Deadlines missed (own overruns).
    pub overruns: u64,
    /// Code of the last fault (0 = none), see [`crate::Fault`].
    pub last_fault: u32,
    /// The fault's detail, raw (read it with [`Health::report`]): the cable (0-based) of
    /// a hardware fault, the OS error number of a `LogWrite`, else 0.
    pub fault_detail: u32,
}

macro_rules! impl_u8_enum {
    ($($ty:ident { $($variant:ident),* })*) => {$(
        impl TryFrom<u8> for $ty {
            type Error = u8;
            fn try_from(v: u8) -> Result<Self, u8> {
                $(if v == $ty::$variant as u8 { return Ok($ty::$variant); })*
                Err(v)
            }
        }
    )*};
}

impl_u8_enum! {
    ServoMode { Idle, Tracking, Holding, Fault }
    ProcessKind { HalSim, Servo, Kinematics, Planner, Recorder }
    ProcessState { Starting, Ready, Running, Degraded, Fault, Stopping }
}

macro_rules! impl_active_count {
    ($($ty:ty => $field:ident, $cap:expr;)*) => {$(
        impl ActiveCount for $ty {
            fn active_count(&self) -> usize { self.$field as usize }
            fn capacity(&self) -> usize { $cap }
        }
    )*};
}

impl_active_count! {
    CableSetpoint => cable_count, MAX_CABLES;
    ActuatorCommand => cable_count, MAX_CABLES;
    SensorFeedback => cable_count, MAX_CABLES;
    ServoStatus => cable_count, MAX_CABLES;
    PoseEstimate => angle_count, MAX_ANGLES;
    SimTruth => cable_count, MAX_CABLES;
}

/// Which count says how much of an array is in use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CountedBy {
    Cables,
    Angles,
}

/// An array of a payload of which only the first `count` entries are in use.
#[derive(Debug, Clone, Copy)]
pub struct CountedArray {
    /// Byte offset of the array in the payload.
    pub offset: usize,
    pub element_bytes: usize,
    pub capacity: usize,
    pub counted_by: CountedBy,
}

impl CountedArray {
    const fn new<E>(offset: usize, capacity: usize, counted_by: CountedBy) -> Self {
        Self { offset, element_bytes: std::mem::size_of::<E>(), capacity, counted_by }
    }

    fn end(&self) -> usize {
        self.offset + self.capacity * self.element_bytes
    }
}

/// How a sample moves through shared memory: only its header and the active part of
/// each counted array (`count` entries, at most the capacity). A whole sample is up to
/// 9 KB where an arm of 5 joints uses 120 bytes per array: whole copies, into shared
/// memory and out of it, cost the lockstep loop's two processes more of a tick than the
/// servo's whole control law.
///
/// # Safety
/// Implementors are `#[repr(C)]` plain data for which every byte pattern is a valid
/// value (shared memory can hold any bytes: enums travel as u8, flags as u8), and
/// `ARRAYS` lists counted arrays of the type, by field offset, in field order.
pub unsafe trait Payload: Copy {
    /// The counted arrays, in field order (none: the whole sample is always in use).
    const ARRAYS: &'static [CountedArray] = &[];

    /// The cables and angles in use, as the sample says (each array clamps them to its
    /// capacity).
    fn counts(&self) -> (usize, usize) {
        (0, 0)
    }

    /// The sample with its active part, and the rest zero.
    fn active_copy(&self) -> Self {
        if Self::ARRAYS.is_empty() {
            return *self;
        }
        let mut out = std::mem::MaybeUninit::<Self>::zeroed();
        // SAFETY: `out` is zeroed (a valid value, per the trait's contract) and
        // `write_active` writes bytes of a valid value over parts of it.
        unsafe {
            self.write_active(out.as_mut_ptr());
            out.assume_init()
        }
    }

    /// Write the active part of `self` to `dst`, leaving the unused tail of every counted
    /// array as it was.
    ///
    /// # Safety
    /// `dst` is valid for writes of `Self`. The bytes not written stay what they were:
    /// to read `*dst` as a `Self` afterwards they must have been initialised before (a
    /// shared-memory chunk is: the OS zeroes it when mapped, and only samples are
    /// written over it since).
    unsafe fn write_active(&self, dst: *mut Self) {
        let (cables, angles) = self.counts();
        let (src, dst) = ((self as *const Self).cast::<u8>(), dst.cast::<u8>());
        let copy = |from: usize, to: usize| {
            // SAFETY: from <= to <= size_of::<Self>() (ARRAYS lie inside Self, in order:
            // see the unit test); both pointers are valid for Self and do not overlap;
            // copy_nonoverlapping copies padding bytes as they are.
            unsafe { std::ptr::copy_nonoverlapping(src.add(from), dst.add(from), to - from) }
        };
        let mut from = 0;
        for array in Self::ARRAYS {
            let count = match array.counted_by {
                CountedBy::Cables => cables,
                CountedBy::Angles => angles,
            };
            copy(from, array.offset + count.min(array.capacity) * array.element_bytes);
            from = array.end();
        }
        copy(from, std::mem::size_of::<Self>());
    }
}

macro_rules! counted_arrays {
    ($ty:ident { $($field:ident: $elem:ty, $cap:expr, $by:ident;)* }) => {
        &[$(CountedArray::new::<$elem>(std::mem::offset_of!($ty, $field), $cap, CountedBy::$by)),*]
    };
}

// SAFETY (every impl below): repr(C) structs of integers, floats and arrays of them, for
// which any bytes are a value; ARRAYS in field order inside the struct (checked by
// `counted_arrays_lie_in_field_order_inside_their_payload`).
unsafe impl Payload for TaskSetpoint {}
unsafe impl Payload for Health {}
unsafe impl Payload for SupervisionNote {}
unsafe impl Payload for LinkStatus {}
unsafe impl Payload for TipMeasurement {}

unsafe impl Payload for CableSetpoint {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(CableSetpoint {
        displacement: f64, MAX_CABLES, Cables;
        rate: f64, MAX_CABLES, Cables;
        angles: f64, MAX_ANGLES, Angles;
    });
    fn counts(&self) -> (usize, usize) {
        (self.cable_count as usize, self.angle_count as usize)
    }
}

unsafe impl Payload for ActuatorCommand {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(ActuatorCommand {
        speed_m_s: f64, MAX_CABLES, Cables;
        enable: u8, MAX_CABLES, Cables;
    });
    fn counts(&self) -> (usize, usize) {
        (self.cable_count as usize, 0)
    }
}

unsafe impl Payload for SensorFeedback {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(SensorFeedback {
        encoder_counts: i64, MAX_CABLES, Cables;
        displacement: f64, MAX_CABLES, Cables;
        drive_enabled: u8, MAX_CABLES, Cables;
        motor_current: f64, MAX_CABLES, Cables;
        drive_speed_m_s: f64, MAX_CABLES, Cables;
    });
    fn counts(&self) -> (usize, usize) {
        (self.cable_count as usize, 0)
    }
}

unsafe impl Payload for ServoStatus {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(ServoStatus {
        desired: f64, MAX_CABLES, Cables;
        measured: f64, MAX_CABLES, Cables;
        error: f64, MAX_CABLES, Cables;
        command: f64, MAX_CABLES, Cables;
    });
    fn counts(&self) -> (usize, usize) {
        (self.cable_count as usize, 0)
    }
}

unsafe impl Payload for PoseEstimate {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(PoseEstimate { angles: f64, MAX_ANGLES, Angles; });
    fn counts(&self) -> (usize, usize) {
        (0, self.angle_count as usize)
    }
}

unsafe impl Payload for SimTruth {
    const ARRAYS: &'static [CountedArray] = counted_arrays!(SimTruth {
        displacement: f64, MAX_CABLES, Cables;
        velocity: f64, MAX_CABLES, Cables;
        current: f64, MAX_CABLES, Cables;
        tension: f64, MAX_CABLES, Cables;
        arm_side: f64, MAX_CABLES, Cables;
        angles: f64, MAX_ANGLES, Angles;
    });
    fn counts(&self) -> (usize, usize) {
        (self.cable_count as usize, self.angle_count as usize)
    }
}

/// The link to the other host as this host's bridge (`cdhrm-bridge`) sees it: published
/// on `Topic::Link` at every change and every 50 ms. iceoryx2's node liveness ends at the
/// host; across the link a neighbour's life is its Zenoh liveliness token, which this
/// carries, so that a process can tell "the link is down" (`link_up` 0: the peer bridge's
/// token is gone, or never came) from "the remote process died" (link up, its bit clear).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct LinkStatus {
    pub published_ns: u64,
    /// Counts up with every status published.
    pub sequence: u64,
    /// Samples sent to the peer, received from it, and refused (malformed, or of another
    /// layout or config: see the bridge's log).
    pub sent: u64,
    pub received: u64,
    pub refused: u64,
    /// This host's monotonic time when the last sample from the peer arrived (0: none).
    pub last_received_ns: u64,
    /// The stream toward the other host's control process (the task's setpoints, in the
    /// default split), bridge to bridge and back: each sample carries this host's send
    /// time, the peer echoes it as it delivers the sample, so that a round trip is read
    /// on one clock (two hosts' clocks are never subtracted). Echoes received so far,
    /// and their round trip's median, 99th percentile and largest, ns (0: none yet).
    pub round_trips: u64,
    pub round_trip_p50_ns: u64,
    pub round_trip_p99_ns: u64,
    pub round_trip_max_ns: u64,
    /// Bit k set: the peer host's process of `ProcessKind` k is alive.
    pub remote_alive: u32,
    /// 1 while the peer's bridge is reachable (its liveliness token is seen).
    pub link_up: u8,
    pub _pad: [u8; 3],
}

impl LinkStatus {
    pub const fn zeroed() -> Self {
        Self {
            published_ns: 0,
            sequence: 0,
            sent: 0,
            received: 0,
            refused: 0,
            last_received_ns: 0,
            round_trips: 0,
            round_trip_p50_ns: 0,
            round_trip_p99_ns: 0,
            round_trip_max_ns: 0,
            remote_alive: 0,
            link_up: 0,
            _pad: [0; 3],
        }
    }

    /// Whether the peer host's `kind` is alive, as its liveliness token says.
    pub fn remote_alive(&self, kind: ProcessKind) -> bool {
        self.link_up != 0 && self.remote_alive & (1 << kind as u32) != 0
    }
}

/// Longest text of a [`SupervisionNote`], bytes of UTF-8.
pub const NOTE_TEXT_BYTES: usize = 240;

/// One event of the launcher's supervision (a process died, was restarted, a safe stop,
/// a lost log...), published for the run's record: the recorder logs it, and the MCAP
/// carries it on `/log` beside the processes' own state changes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SupervisionNote {
    /// The newest DAQ tick the launcher had seen.
    pub tick: u64,
    pub published_ns: u64,
    /// Bytes of `text` in use.
    pub text_len: u32,
    /// 1 information, 2 warning, 3 error (foxglove.Log's levels less one).
    pub level: u8,
    pub _pad: [u8; 3],
    /// "process event: detail", UTF-8, cut at a character boundary to fit.
    pub text: [u8; NOTE_TEXT_BYTES],
}

impl SupervisionNote {
    pub fn new(tick: u64, published_ns: u64, level: u8, text: &str) -> Self {
        let mut end = text.len().min(NOTE_TEXT_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0; NOTE_TEXT_BYTES];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self { tick, published_ns, text_len: end as u32, level, _pad: [0; 3], text: bytes }
    }

    /// The text; None when it is not what [`SupervisionNote::new`] writes (a length beyond
    /// the capacity, bytes that are not UTF-8).
    pub fn text(&self) -> Option<&str> {
        let bytes = self.text.get(..self.text_len as usize)?;
        std::str::from_utf8(bytes).ok()
    }
}

/// Whether a sample from shared memory is one its consumers may act on (any byte
/// pattern can arrive there): its count is the arm's, and every value a consumer uses is
/// finite. One rule per payload, used by every consumer.
/// No slider displaces its cable this far, m, nor draws this much current, A: a
/// feedback sample beyond either is not a reading (finite values of 1e190 made the
/// servo's speed estimate overflow to a NaN command).
pub const FEEDBACK_DISPLACEMENT_LIMIT_M: f64 = 1.0;
pub const FEEDBACK_CURRENT_LIMIT_A: f64 = 1e3;
/// A drive's measured slider speed beyond this is corrupt, m/s (sliders top out near 0.1).
pub const FEEDBACK_SPEED_LIMIT_M_S: f64 = 10.0;
/// No insertion stage reaches this far, m.
pub const FEEDBACK_STAGE_LIMIT_M: f64 = 100.0;

impl SensorFeedback {
    pub fn is_well_formed(&self, cables: usize) -> bool {
        self.count_is_valid()
            && self.cable_count as usize == cables
            && self.displacement[..cables].iter().all(|d| d.is_finite() && d.abs() <= FEEDBACK_DISPLACEMENT_LIMIT_M)
            && self.motor_current[..cables].iter().all(|i| i.is_finite() && i.abs() <= FEEDBACK_CURRENT_LIMIT_A)
            && self.drive_speed_read <= 1
            && self.drive_speed_m_s[..cables].iter().all(|v| v.is_finite() && v.abs() <= FEEDBACK_SPEED_LIMIT_M_S)
            && self.stage <= 1
            && [self.stage_m, self.stage_current_a].iter().all(|v| v.is_finite())
            && self.stage_m.abs() <= FEEDBACK_STAGE_LIMIT_M
    }
}

impl ActuatorCommand {
    pub fn is_well_formed(&self, cables: usize) -> bool {
        self.count_is_valid()
            && self.cable_count as usize == cables
            && self.speed_m_s[..cables].iter().all(|v| v.is_finite())
            && self.stage_speed_m_s.is_finite()
    }
}

impl CableSetpoint {
    pub fn is_well_formed(&self, cables: usize) -> bool {
        self.count_is_valid()
            && self.cable_count as usize == cables
            && self.displacement[..cables].iter().chain(&self.rate[..cables]).all(|v| v.is_finite())
            && self.stage <= 1
            && self.stage_m.is_finite()
            && self.stage_rate_m_s.is_finite()
    }
}

impl TaskSetpoint {
    /// Position and velocity finite, and the direction when it is used.
    pub fn is_well_formed(&self) -> bool {
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        finite(&self.position)
            && finite(&self.velocity)
            && (self.has_direction == 0 || finite(&self.direction))
            && self.follow <= 1
            && self.stage_m.is_finite()
    }
}

impl SensorFeedback {
    /// All zero: no cables, tick 0.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            sampled_ns: 0,
            published_ns: 0,
            cable_count: 0,
            watchdog_expired: 0,
            clock_overrun: 0,
            gripper_closed: 0,
            drive_speed_read: 0,
            emergency_stop: 0,
            stage: 0,
            stage_enabled: 0,
            _pad: [0; 5],
            encoder_counts: [0; MAX_CABLES],
            displacement: [0.0; MAX_CABLES],
            drive_enabled: [0; MAX_CABLES],
            motor_current: [0.0; MAX_CABLES],
            drive_speed_m_s: [0.0; MAX_CABLES],
            stage_count: 0,
            stage_m: 0.0,
            stage_current_a: 0.0,
        }
    }
}

impl ActuatorCommand {
    /// All zero: no cables, every drive off.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            sampled_ns: 0,
            servo_received_ns: 0,
            servo_published_ns: 0,
            cable_count: 0,
            rearm: 0,
            gripper: 0,
            stage_enable: 0,
            _pad: [0; 1],
            speed_m_s: [0.0; MAX_CABLES],
            enable: [0; MAX_CABLES],
            stage_speed_m_s: 0.0,
        }
    }
}

impl TaskSetpoint {
    /// All zero: the base origin, at rest, tick 0.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            planner_published_ns: 0,
            position: [0.0; 3],
            velocity: [0.0; 3],
            direction: [0.0; 3],
            has_direction: 0,
            tool_down: 0,
            last: 0,
            gripper: 0,
            follow: 0,
            _pad: [0; 3],
            sequence: 0,
            stage_m: 0.0,
        }
    }
}

impl PoseEstimate {
    /// All zero: no angles, tick 0.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            sampled_ns: 0,
            published_ns: 0,
            angle_count: 0,
            _pad: 0,
            angles: [0.0; MAX_ANGLES],
            position: [0.0; 3],
            rotation: [[0.0; 3]; 3],
            residual: 0.0,
        }
    }
}

impl SimTruth {
    /// All zero: no cables, tick 0.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            sampled_ns: 0,
            cable_count: 0,
            angle_count: 0,
            displacement: [0.0; MAX_CABLES],
            velocity: [0.0; MAX_CABLES],
            current: [0.0; MAX_CABLES],
            tension: [0.0; MAX_CABLES],
            arm_side: [0.0; MAX_CABLES],
            angles: [0.0; MAX_ANGLES],
            position: [0.0; 3],
            compatibility_residual_m: 0.0,
            applied_tick: 0,
            applied_ns: 0,
            plant_step_ns: 0,
            object_position: [0.0; 3],
            object_grasped: 0,
            object_present: 0,
            slack_cables: 0,
            _pad: [0; 4],
            stage_m: 0.0,
        }
    }
}

impl Health {
    /// All zero: kind 0, state 0, no counts, no fault.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            published_ns: 0,
            pid: 0,
            kind: 0,
            state: 0,
            _pad: [0; 2],
            cycles: 0,
            rejected: 0,
            overruns: 0,
            last_fault: 0,
            fault_detail: 0,
        }
    }
}

impl ServoStatus {
    /// All zero: no cables, tick 0.
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            sampled_ns: 0,
            servo_published_ns: 0,
            setpoint_planner_published_ns: 0,
            setpoint_kinematics_published_ns: 0,
            setpoint_received_ns: 0,
            cable_count: 0,
            mode: 0,
            stage: 0,
            _pad: [0; 2],
            desired: [0.0; MAX_CABLES],
            measured: [0.0; MAX_CABLES],
            error: [0.0; MAX_CABLES],
            command: [0.0; MAX_CABLES],
            stage_desired_m: 0.0,
            stage_measured_m: 0.0,
            stage_command_m_s: 0.0,
        }
    }
}

impl CableSetpoint {
    pub const fn zeroed() -> Self {
        Self {
            tick: 0,
            planner_published_ns: 0,
            kinematics_received_ns: 0,
            kinematics_published_ns: 0,
            solve_ns: 0,
            cable_count: 0,
            angle_count: 0,
            displacement: [0.0; MAX_CABLES],
            rate: [0.0; MAX_CABLES],
            angles: [0.0; MAX_ANGLES],
            reachable: 1,
            last: 0,
            rate_limited: 0,
            gripper: 0,
            stage: 0,
            _pad: [0; 3],
            position_error: 0.0,
            stage_m: 0.0,
            stage_rate_m_s: 0.0,
        }
    }
}

// Compile-time checks: every payload is Copy and pointer-free (ZeroCopySend requires
// that of every field), and has the size the other processes were built with. A size
// change is a protocol change: update the number here on purpose, never by accident.
const _: () = {
    const fn payload<T: Copy + ZeroCopySend>(expected: usize) {
        assert!(core::mem::size_of::<T>() == expected);
        assert!(core::mem::align_of::<T>() == 8);
    }
    payload::<TaskSetpoint>(112);
    payload::<CableSetpoint>(48 + 2 * 8 * MAX_CABLES + 8 * MAX_ANGLES + 32);
    payload::<ActuatorCommand>(40 + 9 * MAX_CABLES + 8);
    payload::<SensorFeedback>(40 + 33 * MAX_CABLES + 24);
    payload::<ServoStatus>(56 + 32 * MAX_CABLES + 24);
    payload::<PoseEstimate>(32 + 8 * MAX_ANGLES + 24 + 72 + 8);
    payload::<Health>(56);
    payload::<SupervisionNote>(24 + NOTE_TEXT_BYTES);
    payload::<SimTruth>(24 + 40 * MAX_CABLES + 8 * MAX_ANGLES + 56 + 40);
    payload::<LinkStatus>(88);
    payload::<TipMeasurement>(56);
};

/// A payload whose every field is an integer, a float or an array of them, so that any
/// byte pattern of its size is a value of it: what shared memory may hold when a
/// publisher is faulty or hostile. Consumers validate it (`is_well_formed`).
///
/// # Safety
/// Only for `#[repr(C)]` structs whose fields are all integers, floats or arrays of
/// them (no `bool`, `char`, enum, reference or pointer).
pub unsafe trait PlainData: Copy + Sized {
    /// The value these bytes hold; None unless exactly `size_of::<Self>()` of them.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        // SAFETY: the length is checked, the read is unaligned, and every bit pattern is
        // a value of Self (the trait's contract).
        (bytes.len() == std::mem::size_of::<Self>()).then(|| unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast()) })
    }
}

// SAFETY: each is #[repr(C)] with integer and float fields (and arrays of them) only.
unsafe impl PlainData for TaskSetpoint {}
unsafe impl PlainData for CableSetpoint {}
unsafe impl PlainData for ActuatorCommand {}
unsafe impl PlainData for SensorFeedback {}
unsafe impl PlainData for ServoStatus {}
unsafe impl PlainData for PoseEstimate {}
unsafe impl PlainData for SimTruth {}
unsafe impl PlainData for Health {}
unsafe impl PlainData for SupervisionNote {}
unsafe impl PlainData for LinkStatus {}
unsafe impl PlainData for TipMeasurement {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_note_keeps_its_text_cut_at_a_character_boundary() {
        let n = SupervisionNote::new(5, 6, 2, "servo died: SIGKILL");
        assert_eq!((n.tick, n.level, n.text()), (5, 2, Some("servo died: SIGKILL")));
        let long = "é".repeat(NOTE_TEXT_BYTES);
        let cut = SupervisionNote::new(0, 0, 1, &long);
        assert_eq!(cut.text().map(|t| t.chars().count()), Some(NOTE_TEXT_BYTES / 2));
        let mut bad = cut;
        bad.text_len = NOTE_TEXT_BYTES as u32 + 1;
        assert_eq!(bad.text(), None);
        bad.text_len = 1;
        assert_eq!(bad.text(), None, "half a character is not text");
    }

    #[test]
    fn an_active_copy_keeps_the_header_and_the_active_entries_and_zeroes_the_rest() {
        let mut truth = SimTruth::zeroed();
        (truth.tick, truth.cable_count, truth.angle_count) = (7, 15, 10);
        truth.displacement = [1.5; MAX_CABLES];
        truth.angles = [0.25; MAX_ANGLES];
        (truth.position, truth.compatibility_residual_m, truth.plant_step_ns) = ([1.0, 2.0, 3.0], 1e-9, 42);
        let copy = truth.active_copy();
        assert_eq!((copy.tick, copy.cable_count, copy.angle_count), (7, 15, 10));
        assert_eq!((copy.position, copy.compatibility_residual_m, copy.plant_step_ns), ([1.0, 2.0, 3.0], 1e-9, 42));
        assert!(copy.displacement[..15].iter().all(|&d| d == 1.5) && copy.displacement[15..].iter().all(|&d| d == 0.0));
        assert!(copy.angles[..10].iter().all(|&a| a == 0.25) && copy.angles[10..].iter().all(|&a| a == 0.0));
        // A count beyond the capacity copies everything and stays malformed.
        let mut feedback = SensorFeedback::zeroed();
        feedback.cable_count = u32::MAX;
        feedback.displacement = [2.0; MAX_CABLES];
        let copy = feedback.active_copy();
        assert!(copy.displacement.iter().all(|&d| d == 2.0) && !copy.count_is_valid());
    }

    #[test]
    fn counted_arrays_lie_in_field_order_inside_their_payload() {
        fn check<T: Payload>(name: &str, arrays: usize) {
            assert_eq!(T::ARRAYS.len(), arrays, "{name}");
            let mut end = 0;
            for a in T::ARRAYS {
                assert!(a.offset >= end && a.end() <= std::mem::size_of::<T>(), "{name}: {a:?}");
                end = a.end();
            }
        }
        check::<CableSetpoint>("CableSetpoint", 3);
        check::<ActuatorCommand>("ActuatorCommand", 2);
        check::<SensorFeedback>("SensorFeedback", 5);
        check::<ServoStatus>("ServoStatus", 4);
        check::<PoseEstimate>("PoseEstimate", 1);
        check::<SimTruth>("SimTruth", 6);
    }

    #[test]
    fn writing_the_active_part_leaves_the_tails_as_they_were() {
        let mut sent = ServoStatus::zeroed();
        (sent.tick, sent.cable_count, sent.mode) = (9, 15, 2);
        sent.desired = [1.0; MAX_CABLES];
        sent.command = [4.0; MAX_CABLES];
        let mut chunk = ServoStatus::zeroed();
        chunk.desired = [-1.0; MAX_CABLES];
        chunk.command = [-4.0; MAX_CABLES];
        // SAFETY: `chunk` is a valid, initialised ServoStatus.
        unsafe { sent.write_active(&mut chunk) };
        assert_eq!((chunk.tick, chunk.cable_count, chunk.mode), (9, 15, 2));
        assert!(chunk.desired[..15].iter().all(|&d| d == 1.0) && chunk.desired[15..].iter().all(|&d| d == -1.0));
        assert!(chunk.command[..15].iter().all(|&c| c == 4.0) && chunk.command[15..].iter().all(|&c| c == -4.0));
        assert_eq!(chunk.active_copy(), sent.active_copy(), "what a receiver reads is what was sent");
    }

    #[test]
    fn enums_round_trip_and_reject_unknown_bytes() {
        assert_eq!(ServoMode::try_from(ServoMode::Holding as u8), Ok(ServoMode::Holding));
        assert_eq!(ProcessState::try_from(4), Ok(ProcessState::Fault));
        assert_eq!(ProcessKind::try_from(200), Err(200));
    }

    #[test]
    fn oversize_count_is_invalid() {
        let mut s = CableSetpoint::zeroed();
        s.cable_count = 15;
        assert!(s.count_is_valid());
        s.cable_count = (MAX_CABLES + 1) as u32;
        assert!(!s.count_is_valid());
    }
}
