//! The run configuration: one TOML file, validated as a whole so that every bad field is
//! named at once. The built-in default is the paper's prototype (Table 1), so nothing
//! needs a file to start.

use crate::messages::MAX_JOINTS;
use crate::scene::Obstacle;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// Everything a run is configured by, one section per concern.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub arm: ArmConfig,
    pub clock: ClockConfig,
    pub servo: ServoConfig,
    pub hardware: HardwareConfig,
    pub planner: PlannerConfig,
    pub board: BoardConfig,
    pub mechanics: MechanicsConfig,
    pub gripper: GripperConfig,
    pub container: ContainerConfig,
    /// Obstacles around the arm (`[[scene.obstacle]]`) and the clearance kept from them.
    pub scene: crate::scene::SceneConfig,
    pub ethercat: EthercatConfig,
    pub plant: PlantConfig,
    pub tracker: TrackerConfig,
    pub tip_loop: TipLoopConfig,
    /// A linear stage under the base and the path its tip leads the body along.
    pub insertion: crate::insertion::InsertionConfig,
    /// The arm as `cdhrm-calibrate` identified it (absent: the drawing alone).
    pub calibration: Option<crate::calibration::CalibrationConfig>,
}

/// `[tracker]`: an external measurement of the tip (a laser tracker, motion capture),
/// simulated by hal-sim from the true tip. The defaults are a laser tracker's: 100 Hz,
/// 20 µm of noise per axis, 5 ms of latency, one sample in a hundred lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    pub present: bool,
    /// Measurements per second (at most the clock's rate).
    pub rate_hz: f64,
    /// Standard deviation of its error on each axis, m.
    pub noise_m: f64,
    /// From the instant measured to the sample published, s.
    pub latency_s: f64,
    /// Share of measurements lost (the marker not seen), 0..1.
    pub dropout_rate: f64,
    /// Seed of its noise and dropouts (a lockstep run stays a function of its config).
    pub seed: u64,
    /// Share of measurements that are glitches, 0..1: `glitch_m` off the tip in a random
    /// direction (a laser tracker locked on a reflection, a motion-capture marker
    /// swapped). None by default.
    pub glitch_rate: f64,
    pub glitch_m: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            present: false,
            rate_hz: 100.0,
            noise_m: 20e-6,
            latency_s: 0.005,
            dropout_rate: 0.01,
            seed: 1,
            glitch_rate: 0.0,
            glitch_m: 0.005,
        }
    }
}

impl TrackerConfig {
    /// Clock ticks from one measurement to the next (at least 1), on a clock of `clock_hz`.
    pub fn every_ticks(&self, clock_hz: f64) -> u64 {
        ((clock_hz / self.rate_hz).round() as u64).max(1)
    }

    /// Clock ticks from the instant measured to the sample published.
    pub fn latency_ticks(&self, clock_hz: f64) -> u64 {
        (self.latency_s * clock_hz).round() as u64
    }

    fn problems(&self, clock_hz: f64, errors: &mut Vec<FieldError>) {
        if !self.present {
            return;
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= clock_hz) {
            errors.push(FieldError::new(
                "tracker.rate_hz",
                self.rate_hz,
                format!("must be > 0 and at most clock.rate_hz = {clock_hz}"),
            ));
        }
        if !(self.noise_m.is_finite() && (0.0..=0.01).contains(&self.noise_m)) {
            errors.push(FieldError::new("tracker.noise_m", self.noise_m, "must be within 0..=0.01 m"));
        }
        if !(self.latency_s.is_finite() && (0.0..=1.0).contains(&self.latency_s)) {
            errors.push(FieldError::new("tracker.latency_s", self.latency_s, "must be within 0..=1 s"));
        }
        if !(self.dropout_rate.is_finite() && (0.0..1.0).contains(&self.dropout_rate)) {
            errors.push(FieldError::new("tracker.dropout_rate", self.dropout_rate, "must be within 0..1"));
        }
        if !(self.glitch_rate.is_finite() && (0.0..1.0).contains(&self.glitch_rate)) {
            errors.push(FieldError::new("tracker.glitch_rate", self.glitch_rate, "must be within 0..1"));
        }
        if !(self.glitch_m.is_finite() && (0.0..=1.0).contains(&self.glitch_m)) {
            errors.push(FieldError::new("tracker.glitch_m", self.glitch_m, "must be within 0..=1 m"));
        }
    }
}

/// `[tip_loop]`: the solver's slow outer loop on the tracker. Each measurement of the tip
/// against the task it was the tip of trims the task setpoints that follow, by a share
/// (`gain`) of the error; a dropout holds the trim; a measurement that would move the
/// trim by more than `max_jump_m` is refused (a tracker's glitch, or the marker moved),
/// and the trim never exceeds `max_trim_m`. Off by default; needs `[tracker]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipLoopConfig {
    pub enabled: bool,
    /// Share of each measured error taken into the trim, 0..=1 (0.3 at 100 Hz: a time
    /// constant of 33 ms, and the tracker's noise passed at 0.42 of its own).
    pub gain: f64,
    /// A task is converted this many ticks before it is due at the servo (not the
    /// planner's 200 ticks ahead), so that the trim is a measurement this recent.
    pub lead_ticks: u64,
    /// The largest trim, m: the loop can never pull the tip further than this.
    pub max_trim_m: f64,
    /// The largest change of the trim one measurement may ask for, m.
    pub max_jump_m: f64,
    /// The trim given to the tasks follows the loop's at most this fast, m/s (each
    /// measurement's change spread over the tracker's period in any case).
    pub max_trim_speed_m_s: f64,
}

impl Default for TipLoopConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            gain: 0.3,
            lead_ticks: 20,
            max_trim_m: 0.005,
            max_jump_m: 0.002,
            max_trim_speed_m_s: 0.005,
        }
    }
}

impl TipLoopConfig {
    fn problems(&self, tracker: &TrackerConfig, planner_lead: u64, errors: &mut Vec<FieldError>) {
        if !self.enabled {
            return;
        }
        if !tracker.present {
            errors.push(FieldError::new("tip_loop.enabled", true, "needs a tracker: [tracker] present = true"));
        }
        if !(self.gain.is_finite() && self.gain > 0.0 && self.gain <= 1.0) {
            errors.push(FieldError::new("tip_loop.gain", self.gain, "must be within (0, 1]"));
        }
        if !(2..planner_lead).contains(&self.lead_ticks) {
            errors.push(FieldError::new(
                "tip_loop.lead_ticks",
                self.lead_ticks,
                format!("must be at least 2 and below planner.lead_ticks = {planner_lead}"),
            ));
        }
        for (field, value) in [("tip_loop.max_trim_m", self.max_trim_m), ("tip_loop.max_jump_m", self.max_jump_m)] {
            if !(value.is_finite() && value > 0.0 && value <= 0.05) {
                errors.push(FieldError::new(field, value, "must be within (0, 0.05] m"));
            }
        }
        if !(self.max_trim_speed_m_s.is_finite() && self.max_trim_speed_m_s > 0.0 && self.max_trim_speed_m_s <= 0.1) {
            errors.push(FieldError::new(
                "tip_loop.max_trim_speed_m_s",
                self.max_trim_speed_m_s,
                "must be within (0, 0.1] m/s",
            ));
        }
    }
}

/// The simulated arm itself (hal-sim's alone: the controller never reads it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// The arm as built: every part off the drawing by its own deviation, drawn from
    /// tolerances with a seed. Absent: the arm is exactly the one drawn in `[arm]`.
    pub as_built: Option<AsBuiltConfig>,
    /// Obstacles in the arm's world that the controller is not told of
    /// (`[[plant.obstacle]]`, the scene's kinds): the planner plans past them, and the
    /// simulated body touching one is a contact fault.
    pub obstacle: Vec<Obstacle>,
    /// Where an insertion stage's carriage truly is at power-up, m from its retracted
    /// end. Its encoder is incremental and reads 0 wherever that is, so the stage must
    /// be homed on its limit switch (at the retracted end) before a run: EtherCAT stage
    /// drives are; the simulated DAQ's ESCON cannot, and refuses a start off 0.
    pub stage_start_m: f64,
}

/// `[plant.as_built]`: `seed = 7` alone draws every deviation from the default
/// tolerances; `tolerances = { ... }` overrides them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct AsBuiltConfig {
    pub seed: u64,
    pub tolerances: Tolerances,
}

/// Each deviation is drawn uniformly within ± its tolerance (a machinist's band; the
/// defaults are ordinary ones for turned and drilled aluminium parts and a homed slider).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerances {
    /// Every hole's radius on every plate, mm.
    pub hole_mm: f64,
    /// Every hole's angle on every plate, degrees.
    pub angle_deg: f64,
    /// Every tube's length H and every plate's offset D from its joint's centre, mm.
    pub length_mm: f64,
    /// Every cable's encoder zero (where its slider was homed), mm.
    pub zero_mm: f64,
    /// Every cable's axial stiffness EA, percent.
    pub ea_percent: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self { hole_mm: 0.05, angle_deg: 0.1, length_mm: 0.1, zero_mm: 0.1, ea_percent: 5.0 }
    }
}

impl PlantConfig {
    /// `body_radius_m` and `known`: the body and the scene's obstacles (whose names these
    /// may not take: a contact names its obstacle).
    fn problems(&self, arm: &ArmConfig, body_radius_m: f64, known: &[Obstacle], errors: &mut Vec<FieldError>) {
        crate::scene::obstacle_problems("plant.obstacle", &self.obstacle, known, body_radius_m, errors);
        let Some(b) = &self.as_built else { return };
        let t = &b.tolerances;
        // A deviation may not undo the part: no hole past the plate's centre or a tube
        // of no length, no cable of no stiffness.
        let bounds = [
            ("plant.as_built.tolerances.hole_mm", t.hole_mm, 0.5 * arm.tube_radius_m * 1e3),
            ("plant.as_built.tolerances.angle_deg", t.angle_deg, 10.0),
            ("plant.as_built.tolerances.length_mm", t.length_mm, 0.5 * arm.joint_offset_m.min(arm.tube_length_m) * 1e3),
            ("plant.as_built.tolerances.zero_mm", t.zero_mm, 10.0),
            ("plant.as_built.tolerances.ea_percent", t.ea_percent, 50.0),
        ];
        for (field, value, most) in bounds {
            if !value.is_finite() || value < 0.0 || value > most {
                errors.push(FieldError::new(field, value, format!("must be finite, >= 0 and at most {most}")));
            }
        }
    }
}

/// The DAQ's hardware sample clock: the one clock of the system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockConfig {
    pub rate_hz: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self { rate_hz: 1000.0 }
    }
}

impl ClockConfig {
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// The period in whole nanoseconds, as every clock of a run keeps it.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

/// The cable servo, eq (8): u = Kp·e + Kc·∫e + Kd·(dl_d/dt − dl/dt), with e in metres of
/// cable and u a slider speed command in m/s (then scaled to the drive's set-value volts).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Proportional gain, 1/s (paper: 10).
    pub kp: f64,
    /// Integral gain, 1/s² (paper: 10).
    pub kc: f64,
    /// Gain on the cable speed error, dimensionless (paper: 1).
    pub kd: f64,
    /// Gain of the added speed feed-forward u += k·dl_d/dt (0 = the paper's eq 8 alone).
    pub velocity_feedforward: f64,
    /// Anti-windup: the integral term's contribution is kept within ±this, m/s.
    pub integral_limit_m_s: f64,
    /// A cable setpoint older than this many ticks is stale: hold.
    pub setpoint_stale_ticks: u64,
    /// Real time: no feedback for this many periods means the hardware (or its process)
    /// is gone: stop commanding and say so. Four times the DAQ watchdog's default, so
    /// that the hardware's own watchdog has disabled the drives by then and the servo
    /// only reports what already acted; far below a person's notice.
    pub feedback_stale_ticks: u64,
    /// In lockstep, how long to wait for the setpoint of the current tick before holding.
    pub lockstep_setpoint_timeout_ms: u64,
    /// When tracking resumes after a hold (or a restart), the reference starts at the
    /// held positions and closes its gap to the stream at no more than this, m/s, so it
    /// never steps.
    pub resume_speed_m_s: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            kp: 10.0,
            kc: 10.0,
            kd: 1.0,
            velocity_feedforward: 1.0,
            integral_limit_m_s: 0.01,
            setpoint_stale_ticks: 50,
            feedback_stale_ticks: 20,
            lockstep_setpoint_timeout_ms: 2000,
            resume_speed_m_s: 0.001,
        }
    }
}

/// The simulated hardware: Quanser QPID, ESCON 50/5 (speed mode), Maxon EC-max 30 with a
/// GP 32 C gearhead, lead screw and slider, LM10 encoder. Values are datasheet figures
/// where given (docs/configuration.md lists the sources) and labelled estimates otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    /// DAQ analog output range ±V and resolution (QPID: ±10 V, 16 bit).
    pub analog_out_range_v: f64,
    pub analog_out_bits: u32,
    /// Ticks without a command before the DAQ watchdog trips.
    pub watchdog_ticks: u64,
    /// LM10 resolution after 4X decoding, m per count.
    pub encoder_resolution_m: f64,
    /// ESCON set value: ±analog_out_range_v maps to ±this motor speed, rpm.
    pub drive_max_speed_rpm: f64,
    /// ESCON current limit, A.
    pub drive_current_limit_a: f64,
    /// Closed-loop bandwidth of the ESCON speed controller, Hz (estimate).
    pub speed_loop_bandwidth_hz: f64,
    /// EC-max 30 torque constant, N·m/A.
    pub motor_torque_constant_nm_a: f64,
    /// Rotor inertia plus reflected gear/screw/slider inertia, kg·m².
    pub motor_inertia_kgm2: f64,
    /// Viscous friction at the motor, N·m·s/rad (estimate).
    pub motor_viscous_nms: f64,
    /// Coulomb friction of gearhead, lead screw and slider at the motor, N·m (estimate):
    /// it is what stops a disabled drive's slider within tens of milliseconds.
    pub motor_coulomb_nm: f64,
    /// GP 32 C reduction.
    pub gear_ratio: f64,
    /// Lead-screw lead, m per revolution.
    pub lead_m: f64,
    /// Load-dependent friction of the lead screw and nut, as a fraction of the cable
    /// load's torque at the motor (estimate: a trapezoidal screw of ~43 % efficiency).
    /// At 1 or more the screw is self-locking: cable tension alone cannot turn it, so a
    /// disabled drive holds its cable.
    pub screw_friction_ratio: f64,
    /// Lines per turn of an encoder on each motor (counted ×4), read beside the LM10: the
    /// servo's Kd term then takes the slider's speed from it, 4·lines·gear/lead counts per
    /// metre of slider instead of the LM10's one count per µm. 0: none (the paper's EC-max
    /// 30 has only Hall sensors, six states per turn, 0.115 mm of slider each).
    pub motor_encoder_lines: u32,
    /// Plant integration steps per tick.
    pub substeps: u32,
    /// How far a slider can go either way from where its cable is zeroed, m (the lead
    /// screw's usable length: an estimate, the paper names none). The servo refuses a
    /// setpoint beyond it: no cable of the arm needs more, and none the slider cannot
    /// reach is followed.
    pub slider_travel_m: f64,
}

impl Default for HardwareConfig {
    fn default() -> Self {
        Self {
            analog_out_range_v: 10.0,
            analog_out_bits: 16,
            watchdog_ticks: 5,
            encoder_resolution_m: 1e-6,
            drive_max_speed_rpm: 8000.0,
            drive_current_limit_a: 5.0,
            speed_loop_bandwidth_hz: 100.0,
            motor_torque_constant_nm_a: 0.0255,
            motor_inertia_kgm2: 2.3e-6,
            motor_viscous_nms: 1e-6,
            motor_coulomb_nm: 0.015,
            gear_ratio: 5.8,
            lead_m: 0.004,
            screw_friction_ratio: 1.3,
            motor_encoder_lines: 0,
            substeps: 10,
            slider_travel_m: 0.2,
        }
    }
}

impl HardwareConfig {
    /// Slider metres per motor radian: lead / (2π·ratio). A cable tension T loads the
    /// motor with T times this, N·m.
    pub fn m_per_motor_rad(&self) -> f64 {
        self.lead_m / (std::f64::consts::TAU * self.gear_ratio)
    }

    /// Slider metres per count of the motor encoder; none without one.
    pub fn motor_count_m(&self) -> Option<f64> {
        (self.motor_encoder_lines > 0)
            .then(|| self.lead_m / (self.gear_ratio * 4.0 * f64::from(self.motor_encoder_lines)))
    }

    /// Steady motor current to pull a cable in against tension `tension_n`, A: the
    /// motor's Coulomb friction plus the load through the lead screw and its friction
    /// ((1 + screw friction)·T·lead/(2π·ratio)), over the torque constant. The planner's
    /// check predicts with it and the servo's stall/slack monitor thresholds on it.
    pub fn pull_current_a(&self, tension_n: f64) -> f64 {
        (self.motor_coulomb_nm + (1.0 + self.screw_friction_ratio) * tension_n * self.m_per_motor_rad())
            / self.motor_torque_constant_nm_a
    }

    /// Slider speed at full motor speed, m/s.
    pub fn max_slider_speed_m_s(&self) -> f64 {
        self.drive_max_speed_rpm / 60.0 / self.gear_ratio * self.lead_m
    }

    /// The fastest cable motion the solver sends, m/s: 90 % of the slider's top speed,
    /// so that the servo keeps a margin to catch up.
    pub fn cable_rate_limit_m_s(&self) -> f64 {
        0.9 * self.max_slider_speed_m_s()
    }
}

/// The drives on EtherCAT (the `ethercat` hardware backend, and the emulated bus of
/// `cdhrm-hal-sim --ethercat`): one CiA 402 drive per cable (a Maxon EPOS4 by default),
/// and with an insertion stage one more for it, in cyclic synchronous velocity mode,
/// synchronised by distributed clocks (SYNC0 at the clock's rate). The drives are
/// numbered as the servo's channels: cable r (from 0) is drive r, and the stage's is
/// drive 3N, after the cables'.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EthercatConfig {
    /// The network interface the bus is on (`--hal ethercat:IFACE` overrides it).
    pub interface: String,
    /// The identity every drive must report (SII and object 0x1018): vendor id
    /// (Maxon: 0xFB), product code, and revision (0: any revision).
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    /// `csv` (cyclic synchronous velocity: the servo's slider speed, the default) or
    /// `csp` (cyclic synchronous position: the drive integrates it into a position).
    pub mode: DriveMode,
    /// Drive r (cable r, or the stage's at 3N) is at bus position `bus_positions[r]` (0 =
    /// the first drive after the master). Empty: drive r at position r.
    pub bus_positions: Vec<u16>,
    /// +1 or -1 per drive: -1 where a drive's positive direction pays its cable in (or
    /// draws the stage back). Empty: all +1.
    pub directions: Vec<i8>,
    /// Encoder counts per metre of slider travel (the drive's position sensor); 0: from
    /// `hardware.encoder_resolution_m` (the LM10's 1 µm: 1e6).
    pub counts_per_m: f64,
    /// The drive's velocity unit, in motor rpm (object 0x60A9; 0.001 = milli-rpm). Slider
    /// m/s become motor rpm through `hardware.gear_ratio` and `hardware.lead_m`.
    pub velocity_unit_rpm: f64,
    /// Output current limit written to each drive (0x3001:02), A; 0: from
    /// `hardware.drive_current_limit_a`.
    pub current_limit_a: f64,
    /// Each drive's sync-manager watchdog: with no process data for this long the drive
    /// stops on its own (AL status code 0x001B), ms.
    pub sm_watchdog_ms: f64,
    /// Working-counter errors in a row before the master safe-stops.
    pub wkc_errors_in_a_row: u32,
}

/// The drives' cyclic mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriveMode {
    Csv,
    Csp,
}

impl Default for EthercatConfig {
    fn default() -> Self {
        Self {
            interface: String::new(),
            vendor_id: 0x0000_00FB,
            product_code: 0x6350_0000,
            revision: 0,
            mode: DriveMode::Csv,
            bus_positions: Vec::new(),
            directions: Vec::new(),
            counts_per_m: 0.0,
            velocity_unit_rpm: 0.001,
            current_limit_a: 0.0,
            sm_watchdog_ms: 10.0,
            wkc_errors_in_a_row: 3,
        }
    }
}

impl EthercatConfig {
    /// The bus position of drive `r` (cable r, or the stage's at 3N).
    pub fn bus_position(&self, r: usize) -> u16 {
        self.bus_positions.get(r).copied().unwrap_or(r as u16)
    }

    /// The direction sign of drive `r` (cable r, or the stage's at 3N).
    pub fn direction(&self, r: usize) -> f64 {
        f64::from(self.directions.get(r).copied().unwrap_or(1))
    }

    /// Encoder counts per metre of slider, with the hardware's default.
    pub fn counts_per_m(&self, hw: &HardwareConfig) -> f64 {
        if self.counts_per_m > 0.0 {
            self.counts_per_m
        } else {
            1.0 / hw.encoder_resolution_m
        }
    }

    /// Drive velocity units per m/s of slider speed.
    pub fn velocity_units_per_m_s(&self, hw: &HardwareConfig) -> f64 {
        60.0 * hw.gear_ratio / hw.lead_m / self.velocity_unit_rpm
    }

    /// The current limit, A, with the hardware's default.
    pub fn current_limit_a(&self, hw: &HardwareConfig) -> f64 {
        if self.current_limit_a > 0.0 {
            self.current_limit_a
        } else {
            hw.drive_current_limit_a
        }
    }

    /// `cables` and, with `stage`, the insertion stage's drive after them.
    fn problems(&self, cables: usize, stage: bool, errors: &mut Vec<FieldError>) {
        let drives = cables + usize::from(stage);
        let one_each = if stage {
            format!("one per drive ({drives}: the {cables} cables', then the insertion stage's)")
        } else {
            format!("one per cable ({cables})")
        };
        if !self.bus_positions.is_empty() {
            if self.bus_positions.len() != drives {
                errors.push(FieldError::new(
                    "ethercat.bus_positions",
                    format!("{} entries", self.bus_positions.len()),
                    format!("must be empty or {one_each}"),
                ));
            }
            let mut seen = std::collections::BTreeSet::new();
            for (r, &p) in self.bus_positions.iter().enumerate() {
                if usize::from(p) >= drives.max(self.bus_positions.len()) || !seen.insert(p) {
                    errors.push(FieldError::new(
                        format!("ethercat.bus_positions[{r}]"),
                        p,
                        format!("must be a distinct position 0..{}", drives.max(1) - 1),
                    ));
                }
            }
        }
        if !self.directions.is_empty() && self.directions.len() != drives {
            errors.push(FieldError::new(
                "ethercat.directions",
                format!("{} entries", self.directions.len()),
                format!("must be empty or {one_each}"),
            ));
        }
        for (r, &d) in self.directions.iter().enumerate() {
            if d != 1 && d != -1 {
                errors.push(FieldError::new(format!("ethercat.directions[{r}]"), d, "must be 1 or -1"));
            }
        }
        for (field, value) in
            [("ethercat.counts_per_m", self.counts_per_m), ("ethercat.current_limit_a", self.current_limit_a)]
        {
            if !value.is_finite() || value < 0.0 {
                errors.push(FieldError::new(field, value, "must be finite and >= 0 (0: the hardware section's)"));
            }
        }
        for (field, value) in
            [("ethercat.velocity_unit_rpm", self.velocity_unit_rpm), ("ethercat.sm_watchdog_ms", self.sm_watchdog_ms)]
        {
            if !value.is_finite() || value <= 0.0 {
                errors.push(FieldError::new(field, value, "must be finite and > 0"));
            }
        }
        if self.sm_watchdog_ms.is_finite() && self.sm_watchdog_ms > 6553.5 {
            errors.push(FieldError::new(
                "ethercat.sm_watchdog_ms",
                self.sm_watchdog_ms,
                "must be at most 6553.5 (the ESC's 16-bit count of 100 µs)",
            ));
        }
        if self.wkc_errors_in_a_row == 0 {
            errors.push(FieldError::new("ethercat.wkc_errors_in_a_row", 0, "must be at least 1"));
        }
    }
}

/// Trajectory limits (defaults: the paper's Table 4) and streaming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
    pub max_jerk_m_s3: f64,
    /// How many ticks ahead of the clock setpoints are streamed: the planner and solver
    /// may be descheduled this long without the servo running dry (these VMs stall
    /// processes for 20-30 ms at p99).
    pub lead_ticks: u64,
    /// Rest before the first and after the last motion, s.
    pub settle_s: f64,
    /// How long the streamed IK's posture drift (toward least bending, at up to
    /// 0.02 rad/s per angle) takes to stop as it reaches its optimum, s; the solver and
    /// this planner's check alike. 0 (the default): at once, a step in every cable's
    /// rate. A long arm with a stiff servo wants it: N = 16, `[servo] kp = 50`, 0.1 s
    /// takes the tip from 41.6 to 34.3 µm RMS on "ZJU" (an exact arm, the tip loop on;
    /// docs/calibration.md).
    pub posture_stop_s: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.086,
            max_accel_m_s2: 0.43,
            max_jerk_m_s3: 5.0,
            lead_ticks: 200,
            settle_s: 0.3,
            posture_stop_s: 0.0,
        }
    }
}

/// Where the white board is and what is written on it. The board is the plane
/// x = `distance_m`, facing the arm; text runs along +y, letters up along +z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoardConfig {
    pub text: String,
    pub distance_m: f64,
    pub center_y_m: f64,
    pub center_z_m: f64,
    pub letter_height_m: f64,
    /// How far the pen leaves the board between strokes, m.
    pub pen_lift_m: f64,
    /// Let the planner place the board from the arm's workspace: the distance (and, if
    /// need be, the letter height) moved until every letter is reachable. Off as soon
    /// as a file gives `distance_m`, `letter_height_m` or a centre, unless it sets this.
    pub auto_place: bool,
}

impl Default for BoardConfig {
    /// The prototype's board: 0.58 m in front of its base, 4 cm letters.
    fn default() -> Self {
        Self::for_arm(&ArmConfig::default())
    }
}

/// Where the board stands, as a share of the straight arm's reach: the prototype's 0.58 m
/// of 0.65 m. At that distance the bend that moves the tip across the board is spread
/// over every joint, far from the limits, for any number of joints.
pub const BOARD_REACH_SHARE: f64 = 0.58 / 0.65;
/// Letter height: 4 cm (the prototype's), smaller only on arms shorter than the
/// prototype (in proportion to their reach), m.
pub const LETTER_HEIGHT_M: f64 = 0.04;

impl BoardConfig {
    /// The default board for `arm`: on the arm's axis at `BOARD_REACH_SHARE` of its
    /// reach, letters of `LETTER_HEIGHT_M` (scaled down with a reach below the
    /// prototype's), rounded to 0.1 mm.
    pub fn for_arm(arm: &ArmConfig) -> Self {
        let reach = arm.straight_length();
        let prototype_reach = ArmConfig::default().straight_length();
        let round = |x: f64| (x * 1e4).round() / 1e4;
        Self {
            text: "ZJU".into(),
            distance_m: round(BOARD_REACH_SHARE * reach),
            center_y_m: 0.0,
            center_z_m: 0.0,
            letter_height_m: round(LETTER_HEIGHT_M * (reach / prototype_reach).min(1.0)),
            pen_lift_m: 0.01,
            auto_place: true,
        }
    }
}

/// What the arm carries and the water it moves in: the loads its cables must hold.
/// The base frame has x along the straight arm and z up (the board's letters run up z).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MechanicsConfig {
    /// Mass of one tubular link with its joint parts, kg (estimate: aluminium tube and
    /// plates of the prototype's size).
    pub link_mass_kg: f64,
    /// Water one link displaces, m³ (estimate: a flooded tube, its walls and plates).
    pub link_volume_m3: f64,
    /// Mass and volume of what the end-effector carries, kg and m³ (SET2: 0.5 kg).
    pub payload_mass_kg: f64,
    pub payload_volume_m3: f64,
    /// Density of the fluid around the arm, kg/m³ (the paper's container: fresh water).
    pub fluid_density_kg_m3: f64,
    /// Gravity in the base frame, m/s².
    pub gravity_m_s2: [f64; 3],
    /// Every cable is kept at least this tight, N (estimate): the tension distribution
    /// adds a common pretension so that no cable goes slack.
    pub min_tension_n: f64,
    /// Highest tension a cable may carry, N (estimate: a 1 mm steel rope is rated for
    /// several times this).
    pub max_tension_n: f64,
    /// Axial stiffness EA of a cable, N (estimate: 1 mm 7x19 stainless rope, ~0.4 mm² of
    /// steel at an effective 100 GPa). A cable of length L stretches T·L/EA.
    pub cable_axial_stiffness_n: f64,
    /// Cable from the slider to the base plate, m (estimate), added to the arm-side
    /// length of every cable when it stretches.
    pub cable_run_m: f64,
    /// Outer diameter of a link and its drag coefficient across its axis (estimates:
    /// tube of the hole circle plus walls; a cylinder in cross-flow).
    pub link_diameter_m: f64,
    pub drag_coefficient: f64,
    /// The solver adds each cable's predicted stretch to its setpoint (the statics at the
    /// desired pose, with the payload the gripper holds), so the arm-side lengths, not
    /// only the sliders, follow the plan.
    pub compensate_stretch: bool,
}

impl Default for MechanicsConfig {
    fn default() -> Self {
        Self {
            link_mass_kg: 0.2,
            link_volume_m3: 8e-5,
            payload_mass_kg: 0.0,
            payload_volume_m3: 0.0,
            fluid_density_kg_m3: 1000.0,
            gravity_m_s2: [0.0, 0.0, -9.81],
            min_tension_n: 40.0,
            max_tension_n: 400.0,
            cable_axial_stiffness_n: 40_000.0,
            cable_run_m: 0.3,
            link_diameter_m: 0.08,
            drag_coefficient: 1.2,
            compensate_stretch: true,
        }
    }
}

/// A gripper at the end-effector and the object it is to pick (SET3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GripperConfig {
    /// Whether the arm carries a gripper (and the scene an object).
    pub present: bool,
    /// Time from fully open to closed, s (estimate).
    pub close_time_s: f64,
    /// The gripper closes on the object when its centre is within this of the
    /// end-effector, m: the grasp success criterion.
    pub grasp_tolerance_m: f64,
    /// Where the object rests, m (base frame), its mass and volume.
    pub object_position_m: [f64; 3],
    pub object_mass_kg: f64,
    pub object_volume_m3: f64,
    /// How far above the object the approach starts, and where it is lifted to, m.
    pub approach_height_m: f64,
    pub lift_to_m: [f64; 3],
    /// Points the end-effector passes on its way from the start to above the object (and
    /// back, after the grasp), m: the default bends the arm down inside the far wall.
    pub approach_via_m: Vec<[f64; 3]>,
}

impl Default for GripperConfig {
    fn default() -> Self {
        Self {
            present: false,
            close_time_s: 0.3,
            grasp_tolerance_m: 0.01,
            object_position_m: [0.45, 0.0, -0.41],
            object_mass_kg: 0.1,
            object_volume_m3: 4e-5,
            approach_height_m: 0.06,
            lift_to_m: [0.64, 0.0, 0.05],
            approach_via_m: vec![[0.62, 0.0, -0.05], [0.55, 0.0, -0.25]],
        }
    }
}

impl GripperConfig {
    /// Weight less buoyancy of the object, N along gravity's direction, in `mechanics`'s fluid.
    pub fn object_wet_weight(&self, mechanics: &MechanicsConfig) -> [f64; 3] {
        mechanics
            .gravity_m_s2
            .map(|g| g * (self.object_mass_kg - mechanics.fluid_density_kg_m3 * self.object_volume_m3))
    }
}

/// The water container (SET3): an open-topped box below the arm's base (the base sits 5
/// cm above the rim, 10 cm behind the wall at x = `min_m.x`; the straight arm reaches out
/// over the water and bends down into it). Its far and side walls and its floor are obstacles: below the rim
/// every link must keep `clearance_m` (a tube's radius and a margin) from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContainerConfig {
    pub present: bool,
    /// Inner corners, m (base frame): the paper's 60 x 40 x 40 cm container.
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
    pub clearance_m: f64,
}

impl Default for ContainerConfig {
    fn default() -> Self {
        Self { present: false, min_m: [0.1, -0.2, -0.45], max_m: [0.7, 0.2, -0.05], clearance_m: 0.045 }
    }
}

impl MechanicsConfig {
    /// Weight less buoyancy of one link, N, in the base frame.
    pub fn link_wet_weight(&self) -> [f64; 3] {
        self.gravity_m_s2.map(|g| g * (self.link_mass_kg - self.fluid_density_kg_m3 * self.link_volume_m3))
    }
    /// Weight less buoyancy of the payload, N, in the base frame.
    pub fn payload_wet_weight(&self) -> [f64; 3] {
        self.gravity_m_s2.map(|g| g * (self.payload_mass_kg - self.fluid_density_kg_m3 * self.payload_volume_m3))
    }
}

/// Geometry of the arm (the paper's Table 1 symbols in brackets) and its joint limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Number of universal joints [N].
    pub joints: usize,
    /// Radius of the cable holes' circle on the tube's end plate [R], m.
    pub tube_radius_m: f64,
    /// Distance from a tube's end plate to the universal joint's centre [D], m.
    pub joint_offset_m: f64,
    /// Length of one tubular link [H], m.
    pub tube_length_m: f64,
    /// Number of holes in each end plate [M]; cable j of joint k uses hole angle
    /// k·360°/M + (j-1)·120°.
    pub holes: usize,
    /// Limits applied to every joint not listed in `joint_limits`.
    pub default_limits: JointLimits,
    /// Per-joint limits, base first. Empty: every joint uses `default_limits`;
    /// otherwise exactly `joints` entries.
    pub joint_limits: Vec<JointLimits>,
}

/// Box limits of one universal joint's two angles, rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    pub alpha_min_rad: f64,
    pub alpha_max_rad: f64,
    pub beta_min_rad: f64,
    pub beta_max_rad: f64,
}

impl JointLimits {
    /// The same symmetric range on both axes.
    pub fn symmetric(limit_rad: f64) -> Self {
        Self { alpha_min_rad: -limit_rad, alpha_max_rad: limit_rad, beta_min_rad: -limit_rad, beta_max_rad: limit_rad }
    }
}

/// Default joint range, ±25° on each axis (an estimate: the paper gives none). Two tubes
/// whose plates are 2D apart touch at radius R when the total bend reaches 2·atan(D/R) =
/// 39.1° for the prototype; ±25° on both axes at once bends 34.8° (cos = cos²25°).
pub const DEFAULT_JOINT_LIMIT_RAD: f64 = 25.0 * std::f64::consts::PI / 180.0;

impl Default for ArmConfig {
    /// The prototype of the paper's Table 1.
    fn default() -> Self {
        Self {
            joints: 5,
            tube_radius_m: 0.0338,
            joint_offset_m: 0.012,
            tube_length_m: 0.106,
            holes: 15,
            default_limits: JointLimits::symmetric(DEFAULT_JOINT_LIMIT_RAD),
            joint_limits: Vec::new(),
        }
    }
}

impl ArmConfig {
    /// Limits of joint `k` (0-based).
    pub fn limits(&self, k: usize) -> JointLimits {
        self.joint_limits.get(k).copied().unwrap_or(self.default_limits)
    }

    /// Number of cables, 3N.
    pub fn cables(&self) -> usize {
        3 * self.joints
    }

    /// Length of the straight arm, N·(2D + H), m.
    pub fn straight_length(&self) -> f64 {
        self.joints as f64 * (2.0 * self.joint_offset_m + self.tube_length_m)
    }

    /// The same arm with `joints` joints: M becomes 3N (the prototype's pattern), and
    /// per-joint limits must already match (they cannot be guessed).
    pub fn with_joints(&self, joints: usize) -> Self {
        Self { joints, holes: 3 * joints, ..self.clone() }
    }

    /// Every problem with this arm, each naming its field and value.
    pub fn problems(&self) -> Vec<FieldError> {
        let mut errors = Vec::new();
        let n = self.joints;
        if n == 0 || n > MAX_JOINTS {
            errors.push(FieldError::new("arm.joints", n, format!("must be 1..={MAX_JOINTS}")));
        }
        for (field, value) in [
            ("arm.tube_radius_m", self.tube_radius_m),
            ("arm.joint_offset_m", self.joint_offset_m),
            ("arm.tube_length_m", self.tube_length_m),
        ] {
            if !value.is_finite() || value <= 0.0 {
                errors.push(FieldError::new(field, value, "must be a finite length > 0 m"));
            }
        }
        if !self.holes.is_multiple_of(3) {
            errors.push(FieldError::new(
                "arm.holes",
                self.holes,
                "must be a multiple of 3 (each joint's three cables sit 120° apart on holes)",
            ));
        }
        if self.holes < 3 * n {
            errors.push(FieldError::new(
                "arm.holes",
                self.holes,
                format!("must be at least 3·joints = {} so that no two cables share a hole", 3 * n),
            ));
        }
        check_limits("arm.default_limits", &self.default_limits, &mut errors);
        if !self.joint_limits.is_empty() && self.joint_limits.len() != n {
            errors.push(FieldError::new(
                "arm.joint_limits",
                format!("{} entries", self.joint_limits.len()),
                format!("must be empty or have one entry per joint ({n})"),
            ));
        }
        for (k, limits) in self.joint_limits.iter().enumerate() {
            check_limits(&format!("arm.joint_limits[{k}]"), limits, &mut errors);
        }
        errors
    }
}

fn check_limits(prefix: &str, l: &JointLimits, errors: &mut Vec<FieldError>) {
    let half_pi = std::f64::consts::FRAC_PI_2;
    for (axis, min, max) in [("alpha", l.alpha_min_rad, l.alpha_max_rad), ("beta", l.beta_min_rad, l.beta_max_rad)] {
        for (bound, value) in [("min", min), ("max", max)] {
            if !value.is_finite() || value.abs() >= half_pi {
                errors.push(FieldError::new(
                    format!("{prefix}.{axis}_{bound}_rad"),
                    value,
                    "must be finite and inside (-π/2, π/2)",
                ));
            }
        }
        if min.is_finite() && max.is_finite() && min > max {
            errors.push(FieldError::new(
                format!("{prefix}.{axis}_min_rad"),
                min,
                format!("is above {axis}_max_rad = {max}"),
            ));
        }
    }
}

impl Config {
    /// Parse and validate a TOML document. `origin` names it in errors. What the file
    /// leaves out follows the arm it describes: `arm.holes` is 3·joints, and the board's
    /// distance, centre and letter height are placed from the arm's reach
    /// ([`BoardConfig::for_arm`]).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        Self::parsed(text, origin)?.validated()
    }

    /// A TOML document parsed as [`Config::from_toml_str`] does, not yet validated: for a
    /// caller that adds to it first (the launcher's scenario, which may add the stage
    /// the file's `[ethercat]` wiring counts) and validates the whole.
    pub fn parsed(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let parse_error =
            |e: toml::de::Error| ConfigError::Parse { origin: origin.to_string(), message: e.to_string() };
        let table: toml::Table = toml::from_str(text).map_err(parse_error)?;
        let given = |section: &str, key: &str| table.get(section).and_then(|s| s.get(key)).is_some();
        let mut config: Config = toml::from_str(text).map_err(parse_error)?;
        if !given("arm", "holes") {
            config.arm.holes = 3 * config.arm.joints;
        }
        let placed = BoardConfig::for_arm(&config.arm);
        let board = &mut config.board;
        let placement_keys = ["distance_m", "center_y_m", "center_z_m", "letter_height_m"];
        if !given("board", "auto_place") && placement_keys.iter().any(|k| given("board", k)) {
            board.auto_place = false;
        }
        for (key, field, value) in [
            ("distance_m", &mut board.distance_m, placed.distance_m),
            ("center_y_m", &mut board.center_y_m, placed.center_y_m),
            ("center_z_m", &mut board.center_z_m, placed.center_z_m),
            ("letter_height_m", &mut board.letter_height_m, placed.letter_height_m),
        ] {
            if !given("board", key) {
                *field = value;
            }
        }
        Ok(config)
    }

    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::load_unvalidated(path)?.validated()
    }

    /// Read and parse a TOML file, not yet validated (see [`Config::parsed`]).
    pub fn load_unvalidated(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Io { path: path.display().to_string(), source })?;
        Self::parsed(&text, &path.display().to_string())
    }

    /// The drives the arm has (the servo's channels): one per cable, then the insertion
    /// stage's where there is one.
    pub fn drives(&self) -> usize {
        self.arm.cables() + usize::from(self.insertion.present)
    }

    /// The radius of the arm's body about its axis, m: its plates, the holes' circle R
    /// and the rim beyond it (`scene.plate_rim_m`). What obstacles are kept clear of.
    pub fn body_radius_m(&self) -> f64 {
        self.arm.tube_radius_m + self.scene.plate_rim_m
    }

    /// Every obstacle in the arm's world: the scene's (the controller's), then the
    /// plant's (unknown to it). A contact's obstacle index counts in this order.
    pub fn world_obstacles(&self) -> Vec<Obstacle> {
        self.scene.obstacle.iter().chain(&self.plant.obstacle).cloned().collect()
    }

    /// Every problem in every section.
    pub fn problems(&self) -> Vec<FieldError> {
        let mut errors = self.arm.problems();
        self.ethercat.problems(self.arm.cables(), self.insertion.present, &mut errors);
        self.plant.problems(&self.arm, self.body_radius_m(), &self.scene.obstacle, &mut errors);
        self.tracker.problems(self.clock.rate_hz, &mut errors);
        self.tip_loop.problems(&self.tracker, self.planner.lead_ticks, &mut errors);
        self.scene.problems(self.body_radius_m(), &mut errors);
        let top_speed = self.hardware.max_slider_speed_m_s();
        self.insertion.problems(self.arm.straight_length(), top_speed, &mut errors);
        let start = self.plant.stage_start_m;
        if !(start.is_finite() && (0.0..=self.insertion.travel_m).contains(&start)) {
            errors.push(FieldError::new(
                "plant.stage_start_m",
                start,
                format!("must be within the stage's travel, 0..={} m (insertion.travel_m)", self.insertion.travel_m),
            ));
        } else if start != 0.0 && !self.insertion.present {
            errors.push(FieldError::new(
                "plant.stage_start_m",
                start,
                "needs an insertion stage (insertion.present = true)",
            ));
        }
        if let Some(c) = &self.calibration {
            c.problems(&self.arm, &mut errors);
        }
        self.sign_problems(&mut errors);
        self.vector_problems(&mut errors);
        self.tension_and_board_centre_problems(&mut errors);
        self.count_problems(&mut errors);
        self.board_problems(&mut errors);
        errors
    }

    /// The quantities that must be finite and positive, or at least not negative.
    fn sign_problems(&self, errors: &mut Vec<FieldError>) {
        let positive = [
            ("clock.rate_hz", self.clock.rate_hz),
            ("servo.integral_limit_m_s", self.servo.integral_limit_m_s),
            ("servo.resume_speed_m_s", self.servo.resume_speed_m_s),
            ("hardware.analog_out_range_v", self.hardware.analog_out_range_v),
            ("hardware.encoder_resolution_m", self.hardware.encoder_resolution_m),
            ("hardware.drive_max_speed_rpm", self.hardware.drive_max_speed_rpm),
            ("hardware.drive_current_limit_a", self.hardware.drive_current_limit_a),
            ("hardware.speed_loop_bandwidth_hz", self.hardware.speed_loop_bandwidth_hz),
            ("hardware.motor_torque_constant_nm_a", self.hardware.motor_torque_constant_nm_a),
            ("hardware.motor_inertia_kgm2", self.hardware.motor_inertia_kgm2),
            ("hardware.gear_ratio", self.hardware.gear_ratio),
            ("hardware.lead_m", self.hardware.lead_m),
            ("hardware.slider_travel_m", self.hardware.slider_travel_m),
            ("planner.max_speed_m_s", self.planner.max_speed_m_s),
            ("planner.max_accel_m_s2", self.planner.max_accel_m_s2),
            ("planner.max_jerk_m_s3", self.planner.max_jerk_m_s3),
            ("board.distance_m", self.board.distance_m),
            ("board.letter_height_m", self.board.letter_height_m),
            ("mechanics.cable_axial_stiffness_n", self.mechanics.cable_axial_stiffness_n),
            ("mechanics.cable_run_m", self.mechanics.cable_run_m),
            ("mechanics.link_diameter_m", self.mechanics.link_diameter_m),
            ("gripper.close_time_s", self.gripper.close_time_s),
            ("gripper.grasp_tolerance_m", self.gripper.grasp_tolerance_m),
            ("gripper.approach_height_m", self.gripper.approach_height_m),
        ];
        for (field, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                errors.push(FieldError::new(field, value, "must be finite and > 0"));
            }
        }
        let non_negative = [
            ("servo.kp", self.servo.kp),
            ("servo.kc", self.servo.kc),
            ("servo.kd", self.servo.kd),
            ("servo.velocity_feedforward", self.servo.velocity_feedforward),
            ("hardware.motor_viscous_nms", self.hardware.motor_viscous_nms),
            ("hardware.motor_coulomb_nm", self.hardware.motor_coulomb_nm),
            ("planner.settle_s", self.planner.settle_s),
            ("planner.posture_stop_s", self.planner.posture_stop_s),
            ("board.pen_lift_m", self.board.pen_lift_m),
            ("hardware.screw_friction_ratio", self.hardware.screw_friction_ratio),
            ("mechanics.link_mass_kg", self.mechanics.link_mass_kg),
            ("mechanics.link_volume_m3", self.mechanics.link_volume_m3),
            ("mechanics.payload_mass_kg", self.mechanics.payload_mass_kg),
            ("mechanics.payload_volume_m3", self.mechanics.payload_volume_m3),
            ("mechanics.fluid_density_kg_m3", self.mechanics.fluid_density_kg_m3),
            ("mechanics.drag_coefficient", self.mechanics.drag_coefficient),
            ("gripper.object_mass_kg", self.gripper.object_mass_kg),
            ("gripper.object_volume_m3", self.gripper.object_volume_m3),
            ("container.clearance_m", self.container.clearance_m),
        ];
        for (field, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                errors.push(FieldError::new(field, value, "must be finite and >= 0"));
            }
        }
    }

    /// Gravity and the scene's points finite, and the container's box not inside out.
    fn vector_problems(&self, errors: &mut Vec<FieldError>) {
        for (axis, g) in ["x", "y", "z"].iter().zip(self.mechanics.gravity_m_s2) {
            if !g.is_finite() {
                errors.push(FieldError::new(format!("mechanics.gravity_m_s2.{axis}"), g, "must be finite"));
            }
        }
        for (name, v) in [
            ("gripper.object_position_m", self.gripper.object_position_m),
            ("gripper.lift_to_m", self.gripper.lift_to_m),
            ("gripper.approach_via_m", self.gripper.approach_via_m.first().copied().unwrap_or_default()),
            ("container.min_m", self.container.min_m),
            ("container.max_m", self.container.max_m),
        ] {
            for (axis, x) in ["x", "y", "z"].iter().zip(v) {
                if !x.is_finite() {
                    errors.push(FieldError::new(format!("{name}.{axis}"), x, "must be finite"));
                }
            }
        }
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            let (lo, hi) = (self.container.min_m[k], self.container.max_m[k]);
            if lo.is_finite() && hi.is_finite() && lo >= hi {
                errors.push(FieldError::new(
                    format!("container.max_m.{axis}"),
                    hi,
                    format!("must be above container.min_m.{axis} = {lo}"),
                ));
            }
        }
    }

    /// The tension band, and the board's centre finite.
    fn tension_and_board_centre_problems(&self, errors: &mut Vec<FieldError>) {
        let m = &self.mechanics;
        if !m.min_tension_n.is_finite() || m.min_tension_n <= 0.0 {
            errors.push(FieldError::new("mechanics.min_tension_n", m.min_tension_n, "must be finite and > 0"));
        }
        if !m.max_tension_n.is_finite() || m.max_tension_n <= m.min_tension_n {
            errors.push(FieldError::new(
                "mechanics.max_tension_n",
                m.max_tension_n,
                "must be finite and above mechanics.min_tension_n",
            ));
        }
        for (field, value) in [("board.center_y_m", self.board.center_y_m), ("board.center_z_m", self.board.center_z_m)]
        {
            if !value.is_finite() {
                errors.push(FieldError::new(field, value, "must be finite"));
            }
        }
    }

    /// The clock's rate and the counts (bits, ticks, substeps) within their ranges.
    fn count_problems(&self, errors: &mut Vec<FieldError>) {
        if self.clock.rate_hz.is_finite() && !(10.0..=20_000.0).contains(&self.clock.rate_hz) {
            errors.push(FieldError::new("clock.rate_hz", self.clock.rate_hz, "must be within 10..=20000 Hz"));
        }
        if !(2..=24).contains(&self.hardware.analog_out_bits) {
            errors.push(FieldError::new("hardware.analog_out_bits", self.hardware.analog_out_bits, "must be 2..=24"));
        }
        if self.hardware.watchdog_ticks == 0 {
            errors.push(FieldError::new("hardware.watchdog_ticks", 0, "must be at least 1"));
        }
        if self.hardware.substeps == 0 || self.hardware.substeps > 1000 {
            errors.push(FieldError::new("hardware.substeps", self.hardware.substeps, "must be 1..=1000"));
        }
        if self.servo.setpoint_stale_ticks == 0 {
            errors.push(FieldError::new("servo.setpoint_stale_ticks", 0, "must be at least 1"));
        }
        if self.servo.feedback_stale_ticks == 0 {
            errors.push(FieldError::new("servo.feedback_stale_ticks", 0, "must be at least 1"));
        }
        if self.planner.lead_ticks == 0 || self.planner.lead_ticks as usize > crate::transport::SUBSCRIBER_BUFFER / 4 {
            errors.push(FieldError::new(
                "planner.lead_ticks",
                self.planner.lead_ticks,
                format!("must be 1..={}", crate::transport::SUBSCRIBER_BUFFER / 4),
            ));
        }
    }

    /// The board within the arm's reach, and its text printable.
    fn board_problems(&self, errors: &mut Vec<FieldError>) {
        let reach = self.arm.straight_length();
        let b = &self.board;
        let farthest = (b.distance_m.powi(2)
            + (b.center_y_m.abs() + b.letter_height_m).powi(2)
            + (b.center_z_m.abs() + b.letter_height_m).powi(2))
        .sqrt();
        if reach.is_finite() && farthest.is_finite() && farthest >= reach {
            errors.push(FieldError::new(
                "board.distance_m",
                b.distance_m,
                format!(
                    "puts the board's letters {farthest:.4} m from the base (centre y {}, z {}, letter height {}), beyond the arm's reach of {reach:.4} m (straight, {} joints)",
                    b.center_y_m, b.center_z_m, b.letter_height_m, self.arm.joints
                ),
            ));
        }
        if let Some(c) = self.board.text.chars().find(|c| !c.is_ascii() || c.is_ascii_control()) {
            errors.push(FieldError::new(
                "board.text",
                format!("{:?}", self.board.text),
                format!("has {c:?}, not printable ASCII"),
            ));
        }
    }

    /// Self if every field is valid, else every problem found.
    pub fn validated(self) -> Result<Self, ConfigError> {
        let problems = self.problems();
        if problems.is_empty() {
            Ok(self)
        } else {
            Err(ConfigError::Invalid(problems))
        }
    }

    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a Config always serialises")
    }
}

/// One bad field: where, what it held, and what it must be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {problem}")]
pub struct FieldError {
    pub field: String,
    pub value: String,
    pub problem: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, value: impl fmt::Display, problem: impl Into<String>) -> Self {
        Self { field: field.into(), value: value.to_string(), problem: problem.into() }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("config {origin} is not valid TOML for cdhrm: {message}")]
    Parse { origin: String, message: String },
    #[error("invalid config: {}", .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    Invalid(Vec<FieldError>),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_the_papers_prototype_and_valid() {
        let c = Config::default().validated().unwrap();
        assert_eq!(c.arm.joints, 5);
        assert_eq!(c.arm.holes, 15);
        assert_eq!(c.arm.cables(), 15);
        assert!((c.arm.straight_length() - 0.65).abs() < 1e-12);
    }

    #[test]
    fn toml_round_trip() {
        let c = Config::default();
        let back = Config::from_toml_str(&c.to_toml_string(), "test").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn partial_file_keeps_defaults() {
        let c = Config::from_toml_str("[arm]\njoints = 4\nholes = 12\n", "test").unwrap();
        assert_eq!(c.arm.joints, 4);
        assert_eq!(c.arm.tube_radius_m, 0.0338);
    }

    fn problems_of(text: &str) -> Vec<FieldError> {
        match Config::from_toml_str(text, "test") {
            Err(ConfigError::Invalid(p)) => p,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    /// A stage's start off its travel, or without a stage, and a homing speed the drive
    /// train cannot give, each named; so is an EtherCAT wiring that leaves out the
    /// stage's drive.
    #[test]
    fn a_stages_start_homing_speed_and_drive_are_checked_by_name() {
        let staged = "[insertion]\npresent = true\npath_m = [[1.0, 0.0, 0.0]]\nhoming_speed_m_s = 0.0\n";
        let p = problems_of(&format!("{staged}\n[plant]\nstage_start_m = 0.7\n"));
        assert!(p.iter().any(|e| e.field == "insertion.homing_speed_m_s" && e.value == "0"), "{p:?}");
        assert!(p.iter().any(|e| e.field == "plant.stage_start_m" && e.problem.contains("0..=0.6")), "{p:?}");
        let p = problems_of("[plant]\nstage_start_m = 0.1\n");
        assert!(p.iter().any(|e| e.field == "plant.stage_start_m" && e.problem.contains("insertion.present")), "{p:?}");
        let cables: Vec<String> = (0..15).map(|p| p.to_string()).collect();
        let p = problems_of(&format!("{staged}\n[ethercat]\nbus_positions = [{}]\n", cables.join(", ")));
        assert!(p.iter().any(|e| e.field == "ethercat.bus_positions" && e.problem.contains("16")), "{p:?}");
    }

    #[test]
    fn every_bad_field_is_named_with_its_value() {
        let p = problems_of(
            "[arm]\njoints = 0\ntube_radius_m = nan\njoint_offset_m = -0.01\ntube_length_m = inf\nholes = 14\n",
        );
        let fields: Vec<&str> = p.iter().map(|e| e.field.as_str()).collect();
        assert!(fields.contains(&"arm.joints"), "{p:?}");
        assert!(fields.contains(&"arm.tube_radius_m"));
        assert!(fields.contains(&"arm.joint_offset_m"));
        assert!(fields.contains(&"arm.tube_length_m"));
        assert!(fields.contains(&"arm.holes"));
        let radius = p.iter().find(|e| e.field == "arm.tube_radius_m").unwrap();
        assert_eq!(radius.value, "NaN");
        let offset = p.iter().find(|e| e.field == "arm.joint_offset_m").unwrap();
        assert_eq!(offset.value, "-0.01");
        let p = problems_of("[planner]\nposture_stop_s = -0.1\n");
        assert!(p.iter().any(|e| e.field == "planner.posture_stop_s" && e.value == "-0.1"), "{p:?}");
    }

    #[test]
    fn a_bad_tip_loop_is_named_field_by_field() {
        let p =
            problems_of("[tip_loop]\nenabled = true\ngain = 1.5\nlead_ticks = 200\nmax_trim_m = 0\nmax_jump_m = nan\n");
        let named = |field: &str, value: &str| p.iter().any(|e| e.field == field && e.value == value);
        assert!(named("tip_loop.enabled", "true"), "no tracker: {p:?}");
        assert!(named("tip_loop.gain", "1.5"), "{p:?}");
        assert!(named("tip_loop.lead_ticks", "200"), "not below the planner's lead: {p:?}");
        assert!(named("tip_loop.max_trim_m", "0"), "{p:?}");
        assert!(named("tip_loop.max_jump_m", "NaN"), "{p:?}");
        assert!(Config::from_toml_str("[tracker]\npresent = true\n[tip_loop]\nenabled = true\n", "test").is_ok());
    }

    #[test]
    fn a_bad_ethercat_section_is_named_field_by_field() {
        let p = problems_of(
            "[ethercat]\nbus_positions = [0, 1]\ndirections = [1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\nsm_watchdog_ms = 0\nwkc_errors_in_a_row = 0\nvelocity_unit_rpm = -1\n",
        );
        let named = |field: &str, value: &str| p.iter().any(|e| e.field == field && e.value == value);
        assert!(named("ethercat.bus_positions", "2 entries"), "{p:?}");
        assert!(named("ethercat.directions[1]", "0"), "{p:?}");
        assert!(named("ethercat.sm_watchdog_ms", "0"), "{p:?}");
        assert!(named("ethercat.wkc_errors_in_a_row", "0"), "{p:?}");
        assert!(named("ethercat.velocity_unit_rpm", "-1"), "{p:?}");
        let p = problems_of("[ethercat]\nbus_positions = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 13]\n");
        assert!(p.iter().any(|e| e.field == "ethercat.bus_positions[14]" && e.value == "13"), "{p:?}");
        let c = Config::default();
        assert_eq!((c.ethercat.bus_position(3), c.ethercat.direction(3)), (3, 1.0));
        // 60 s/min x 5.8 / 4 mm, in milli-rpm: 87 million units per m/s.
        assert!((c.ethercat.velocity_units_per_m_s(&c.hardware) - 8.7e7).abs() < 1.0);
        assert_eq!(c.ethercat.counts_per_m(&c.hardware), 1e6);
    }

    #[test]
    fn holes_and_board_follow_the_arm_unless_given() {
        let c = Config::from_toml_str("[arm]\njoints = 10\n", "test").unwrap();
        assert_eq!(c.arm.holes, 30);
        assert!((c.board.distance_m - 1.16).abs() < 1e-12, "{}", c.board.distance_m);
        assert_eq!(c.board.letter_height_m, 0.04);
        let c = Config::from_toml_str("[arm]\njoints = 3\n", "test").unwrap();
        assert!((c.board.distance_m - 0.348).abs() < 1e-12, "{}", c.board.distance_m);
        assert!((c.board.letter_height_m - 0.024).abs() < 1e-12);
        let c = Config::from_toml_str("[arm]\njoints = 10\nholes = 33\n[board]\ndistance_m = 0.9\n", "test").unwrap();
        assert_eq!((c.arm.holes, c.board.distance_m), (33, 0.9));
        assert_eq!(Config::default().board, Config::from_toml_str("", "test").unwrap().board);
        assert_eq!(Config::default().board.distance_m, 0.58);
    }

    #[test]
    fn a_board_beyond_the_reach_is_refused_naming_the_reach() {
        let p = problems_of("[arm]\njoints = 3\n[board]\ndistance_m = 0.58\n");
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].field, "board.distance_m");
        assert_eq!(p[0].value, "0.58");
        assert!(p[0].problem.contains("reach of 0.3900 m"), "{}", p[0].problem);
    }

    #[test]
    fn too_few_holes_and_too_many_joints() {
        let p = problems_of("[arm]\njoints = 6\nholes = 15\n");
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].field, "arm.holes");
        assert_eq!(p[0].value, "15");
        let p = problems_of(&format!("[arm]\njoints = {}\nholes = {}\n", MAX_JOINTS + 1, 3 * (MAX_JOINTS + 1)));
        assert_eq!(p[0].field, "arm.joints");
    }

    #[test]
    fn limits_out_of_order_or_wrong_count() {
        let p = problems_of(
            "[arm]\njoints = 2\nholes = 6\n[[arm.joint_limits]]\nalpha_min_rad = 0.3\nalpha_max_rad = -0.3\nbeta_min_rad = -0.3\nbeta_max_rad = 0.3\n",
        );
        let fields: Vec<&str> = p.iter().map(|e| e.field.as_str()).collect();
        assert!(fields.contains(&"arm.joint_limits"), "{p:?}");
        assert!(fields.contains(&"arm.joint_limits[0].alpha_min_rad"), "{p:?}");
    }

    #[test]
    fn unknown_field_is_a_parse_error_naming_it() {
        match Config::from_toml_str("[arm]\njionts = 5\n", "x.toml") {
            Err(ConfigError::Parse { message, .. }) => assert!(message.contains("jionts"), "{message}"),
            other => panic!("{other:?}"),
        }
    }
}
