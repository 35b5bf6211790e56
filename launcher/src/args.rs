//! The launcher's options: what to run, where, and which faults to inject.

use crate::scenario::Scenario;
pub use cdhrm_shared::faults::{parse_hw_fault, parse_injection, Action, HwFault, Injection, Target, ETHERCAT_CABLE};
use cdhrm_shared::Exit;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// The planner's own tasks `--task` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlannedTask {
    /// Tip waypoints over the arm's reach, as many as the calibration needs.
    Calibration,
    /// Follow-the-leader on the insertion stage along `insertion.path_m`.
    Follow,
}

#[derive(Parser, Clone)]
#[command(
    name = "cdhrm-launch",
    version,
    about = "Run a task on the (simulated) arm and report it",
    after_help = format!("Exit codes:\n{}", Exit::table())
)]
pub struct LaunchArgs {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Configuration TOML (default: the prototype writing "ZJU").
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Lockstep: deterministic and as fast as the machine allows.
    #[arg(long)]
    pub lockstep: bool,
    /// Text to write (overrides board.text).
    #[arg(long)]
    pub text: Option<String>,
    /// Run waypoints from this CSV/TOML file instead of writing.
    #[arg(long, conflicts_with = "task")]
    pub waypoints: Option<PathBuf>,
    /// Run a task of the planner's own instead of writing: `calibration`, the excitation
    /// `cdhrm-calibrate` identifies the arm from (its length chosen from the
    /// identifiability; run it with `[tracker]`).
    #[arg(long, value_enum)]
    pub task: Option<PlannedTask>,
    /// One of the paper's experiments (on top of --config): board (in air), set1 (in
    /// water), set2 (in water, 500 g load), set3 (grasp from the container), or all four
    /// one after the other with a side-by-side report.
    #[arg(long, value_enum)]
    pub scenario: Option<Scenario>,
    /// Service-name domain (default: unique per launch).
    #[arg(long)]
    pub domain: Option<String>,
    /// Directory that receives runs/<id>/.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Run id (default: UTC time and pid).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Where the cdhrm binaries are (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Real time: SCHED_FIFO priority for servo and hal-sim, where permitted.
    #[arg(long, default_value_t = 80)]
    pub rt_priority: i32,
    /// Inject a process fault: `kill:PROCESS@TICK` (SIGKILL) or `stop:PROCESS@TICK+MS`
    /// (SIGSTOP, SIGCONT MS later); with --hal ethercat, `unplug:ethercat@TICK` pulls
    /// the emulated bus's cable. Repeatable.
    #[arg(long, value_parser = parse_injection)]
    pub inject: Vec<Injection>,
    /// Inject a simulated hardware fault, passed to hal-sim: KIND:CABLE@TICK with KIND
    /// encoder-stuck, encoder-jump, motor-stall, drive-fault or cable-break, and CABLE
    /// from 1 or `stage` (an insertion stage's drive); or
    /// clock-stall@TICK+MS (the DAQ's sample clock stops for MS ms). Repeatable.
    #[arg(long, value_parser = parse_hw_fault)]
    pub hw_fault: Vec<HwFault>,
    /// The hardware: `sim` (the simulated DAQ and drives), `ethercat` (the simulated arm
    /// behind emulated EPOS4 drives over real EtherCAT frames on a veth pair this
    /// launcher sets up; root), or `ethercat:IFACE` (real drives on that interface).
    #[arg(long, value_parser = crate::hal::parse_hal, default_value = "sim")]
    pub hal: crate::hal::HalChoice,
    /// With `--hal ethercat[:IFACE]`: list every drive on the bus with its identity and
    /// state, check it against the config, enable nothing, and stop.
    #[arg(long)]
    pub scan: bool,
    /// Real time: how the servo and hal-sim wait for their next sample.
    #[arg(long, value_enum, default_value_t = cdhrm_shared::transport::Wakeup::Event)]
    pub wakeup: cdhrm_shared::transport::Wakeup,
    /// Planning load (latency benchmarks): extra cold IK solves per task point in the
    /// kinematics process.
    #[arg(long, default_value_t = 0)]
    pub planning_load: u32,
    /// Serve the run live over the Foxglove WebSocket protocol (`cdhrm-view`: in
    /// Foxglove, Open connection → Foxglove WebSocket → ws://HOST:PORT). It starts before
    /// the task is planned, so a viewer can connect first.
    #[arg(long)]
    pub view: bool,
    /// `--view`: the address to listen on (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1", requires = "view")]
    pub view_host: String,
    /// `--view`: the port to listen on (0: any free one; the viewer's log says which).
    #[arg(long, default_value_t = 8765, requires = "view")]
    pub view_port: u16,
    /// When the run ends, print one machine-readable summary on stdout (JSON: the run
    /// directory, the exit code and its meaning, the report's headline figures).
    #[arg(long)]
    pub json: bool,
    /// Run one host's part of the run, joined to the other host's part (started there
    /// with the other value) by `cdhrm-bridge` over Zenoh: `base` (the arm's controller)
    /// runs hal-sim, servo and kinematics, `operator` the recorder and the planner (and
    /// the viewer); the operator's part writes the report. Needs --listen or --connect.
    #[arg(long, value_enum)]
    pub host: Option<cdhrm_shared::hosts::Host>,
    /// With --host: the processes on this host, comma-separated (the other host runs the
    /// rest; the servo and hal-sim always share one).
    #[arg(long, value_name = "NAMES", requires = "host")]
    pub local: Option<String>,
    /// With --host: the link's name, the same on both hosts (Zenoh keys `cdhrm/<LINK>/`).
    #[arg(long, default_value = "cdhrm", value_name = "LINK")]
    pub link: String,
    #[command(flatten)]
    pub endpoints: cdhrm_shared::hosts::LinkArgs,
}

#[derive(Subcommand, Clone)]
pub enum Command {
    /// Print the shell completions of cdhrm-launch (e.g. `cdhrm-launch completions bash
    /// > /etc/bash_completion.d/cdhrm-launch`).
    Completions { shell: clap_complete::Shell },
}
