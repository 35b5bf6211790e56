//! The fault campaign's scenarios, one test each: real processes, real signals (through
//! the launcher's `--inject`), the real shared memory, judged from the run log and the
//! supervision record (`cdhrm_tools::faults`). Real time, as these faults are about
//! timing; the bounds are the safety contract's (watchdog W + 1 ticks, hold drift
//! <= 10 µm, nothing published before the fault lost).

use cdhrm_system_tests::{bin_dir, scratch};
use cdhrm_tools::faults::{self, Kind};

/// One scenario at a time: each pins its servo and hal-sim to CPU 1 with SCHED_FIFO, and
/// two real-time runs side by side on two cores would measure each other, not the fault.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn check(kind: Kind) {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch(&format!("fault-{kind:?}"));
    let o = faults::run_undisturbed(kind, &bin_dir(), &dir);
    println!("{}", faults::table(std::slice::from_ref(&o)));
    assert!(o.detected, "{kind:?} not detected: {o:?}");
    assert!(o.pass, "{kind:?} failed: {o:?}");
}

#[test]
fn sigkill_servo() {
    check(Kind::KillServo);
}
#[test]
fn sigstop_servo() {
    check(Kind::StopServo);
}
#[test]
fn sigkill_hal_sim() {
    check(Kind::KillHalSim);
}
#[test]
fn sigstop_hal_sim() {
    check(Kind::StopHalSim);
}
#[test]
fn sigkill_planner() {
    check(Kind::KillPlanner);
}
#[test]
fn sigkill_kinematics() {
    check(Kind::KillKinematics);
}
#[test]
fn sigkill_recorder() {
    check(Kind::KillRecorder);
}
#[test]
fn sigstop_planner() {
    check(Kind::StopPlanner);
}
#[test]
fn sigstop_kinematics() {
    check(Kind::StopKinematics);
}
#[test]
fn bad_config() {
    check(Kind::BadConfig);
}
#[test]
fn nan_waypoint() {
    check(Kind::NanWaypoint);
}
#[test]
fn unreachable_waypoint() {
    check(Kind::UnreachableWaypoint);
}
#[test]
fn too_fast_waypoint() {
    check(Kind::TooFastWaypoint);
}
#[test]
fn encoder_stuck() {
    check(Kind::EncoderStuck);
}
#[test]
fn encoder_jump() {
    check(Kind::EncoderJump);
}
#[test]
fn motor_stall() {
    check(Kind::MotorStall);
}
#[test]
fn drive_fault() {
    check(Kind::DriveFault);
}
#[test]
fn sigkill_planner_lockstep() {
    check(Kind::KillPlannerLockstep);
}
#[test]
fn sigkill_kinematics_lockstep() {
    check(Kind::KillKinematicsLockstep);
}

#[test]
fn cable_break() {
    check(Kind::CableBreak);
}

/// The body touches a sphere only the plant knows of: hal-sim's emergency stop on the
/// tick of the touch, named for the part and the obstacle.
#[test]
fn contact_with_an_unknown_obstacle() {
    check(Kind::Contact);
}

#[test]
fn sample_clock_stall() {
    check(Kind::ClockStall);
}

// Around the control processes (`cdhrm_tools::faults::around`).

#[test]
fn bad_hw_fault_option() {
    check(Kind::BadHwFault);
}

/// Every child gone within 1 s of the launcher's SIGKILL, stopped the normal way: the
/// drives disabled (or the clock stopped) within W + 1 ticks of the servo's last
/// command, the log whole to its end.
#[test]
fn sigkill_launcher_mid_task() {
    check(Kind::KillLauncher);
}

#[test]
fn sigkill_launcher_during_start_up() {
    check(Kind::KillLauncherStartUp);
}

/// Needs root (a tmpfs is mounted), as CI has.
#[test]
fn disk_full_mid_task() {
    check(Kind::FullDisk);
}

#[test]
fn run_directory_removed_mid_task() {
    check(Kind::LostLogDir);
}

#[test]
fn two_launchers_racing_for_a_domain() {
    check(Kind::RacingLaunchers);
}
/// Across two hosts (two network namespaces joined by a veth pair: root and `ip`).
#[test]
fn link_cut_500_ms() {
    check(Kind::LinkCut);
}
/// Needs `iptables-legacy` besides (the packets are delayed and dropped in user space
/// through NFQUEUE: this kernel has no netem).
#[test]
fn lossy_slow_link() {
    check(Kind::LossyLink);
}
#[test]
fn sigkill_bridge_on_the_base() {
    check(Kind::KillBridge);
}
/// The EtherCAT backend's faults, on the simulated arm behind emulated EPOS4 drives on
/// a veth pair into a namespace (`--hal ethercat`: root and `ip`).
#[test]
fn ethercat_master_sigkilled() {
    check(Kind::EcatKillMaster);
}
#[test]
fn ethercat_cable_pulled_mid_task() {
    check(Kind::EcatUnplug);
}
#[test]
fn ethercat_drive_fault() {
    check(Kind::EcatDriveFault);
}
#[test]
fn ethercat_drive_leaves_op() {
    check(Kind::EcatBusError);
}
#[test]
fn ethercat_drive_of_the_wrong_identity() {
    check(Kind::EcatWrongDrive);
}
