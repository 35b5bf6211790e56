//! The EtherCAT backend over a real wire: a veth pair into a network namespace where
//! `cdhrm-hal-sim --ethercat` plays one EPOS4 per cable behind the real protocol (raw
//! EtherType 0x88A4 frames). cdhrm's master (`cdhrm-hal`, on ethercrab) scans, checks
//! and jogs the drives; SOEM (through pysoem), an independent master, finds,
//! identifies, maps, brings to OP and moves them with a mapping of its own.

use cdhrm_hal::ethercat::{arm::EthercatArm, Master};
use cdhrm_hal::Hardware;
use cdhrm_shared::{ActuatorCommand, Config, SensorFeedback};
use cdhrm_system_tests::{bin_dir, scratch};
use cdhrm_test_support::allocations;
use cdhrm_tools::netns::{spawn_drives, EthercatWire, InNamespace};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Counts this thread's allocations (`cdhrm_test_support`).
#[global_allocator]
static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;

/// The emulated drives of `config` (None: the prototype's 15) on `wire`, once they say
/// they are ready. In lockstep: the plant steps once per cycle's process data and never
/// on its own, so how far a cable moves depends on the frames alone, not on how late a
/// loaded machine delivers them.
fn drives(wire: &EthercatWire, dir: &Path, config: Option<&Path>, tag: &str) -> InNamespace {
    let mut args = vec!["--domain".to_string(), format!("ecat-{tag}-{}", std::process::id()), "--lockstep".into()];
    if let Some(c) = config {
        args.extend(["--config".to_string(), c.display().to_string()]);
    }
    spawn_drives(wire, &bin_dir(), &args, &dir.join("drives.log")).expect("the emulated drives ready")
}

fn hal(wire: &EthercatWire, config: Option<&Path>, args: &[&str]) -> Output {
    let mut command = Command::new(bin_dir().join("cdhrm-hal"));
    command.args(["--interface", &wire.master_if]);
    if let Some(c) = config {
        command.arg("--config").arg(c);
    }
    command.args(args).output().expect("cdhrm-hal runs")
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// `cable R ... : +A m asked (...), +M m moved (C counts)`: (asked, moved).
fn jogged(out: &Output) -> (f64, f64) {
    let t = text(out);
    let line = t.lines().find(|l| l.contains(" m moved ")).unwrap_or_else(|| panic!("no jog line: {t}"));
    let number_before = |word: &str| -> f64 {
        let head = &line[..line.find(word).unwrap()];
        head.rsplit(' ').find(|w| !w.is_empty()).unwrap().parse().unwrap()
    };
    (number_before(" m asked"), number_before(" m moved"))
}

/// The real-time runs alone: on two cores, another test's drives, master or SOEM beside
/// them would be measured with them (CI saw 1.9 % of the master's frames pushed near
/// SYNC0 while the SOEM test ran). A real-time test takes the turn whole; every other
/// test of this file takes a share, so those run together, never during a real-time one.
static REAL_TIME: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn real_time_turn() -> std::sync::RwLockWriteGuard<'static, ()> {
    REAL_TIME.write().unwrap_or_else(|e| e.into_inner())
}

fn shared_turn() -> std::sync::RwLockReadGuard<'static, ()> {
    REAL_TIME.read().unwrap_or_else(|e| e.into_inner())
}

fn write_config(dir: &Path, name: &str, toml: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, toml).unwrap();
    path
}

/// The drives' SM watchdog for these tests: a loaded test machine may hold the master
/// off its cycle for tens of milliseconds (the default 10 ms would stop the drives, as
/// it should on a controller that late).
const TEST_WATCHDOG: &str = "sm_watchdog_ms = 1000\n";

#[test]
fn cdhrms_master_finds_identifies_and_moves_every_emulated_drive() {
    let _turn = shared_turn();
    let dir = scratch("ecat-default");
    let wire = EthercatWire::create("ecdef").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, None, "default");
    let master = write_config(&dir, "master.toml", &format!("[ethercat]\n{TEST_WATCHDOG}"));
    let out = hal(&wire, Some(&master), &["scan"]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("15 drives on"), "{t}");
    assert_eq!(t.matches("EPOS4      vendor 0x000000fb  product 0x63500000").count(), 15, "{t}");
    assert!(t.contains("Pre-Operational") && t.contains("the bus matches the config"), "{t}");
    // Out and back: the encoder says the cable went as far as asked, both ways.
    for speed in ["0.002", "-0.002"] {
        let out = hal(&wire, Some(&master), &["jog", "--cable", "4", "--speed", speed, "--seconds", "0.5"]);
        assert!(out.status.success(), "{}", text(&out));
        let (asked, moved) = jogged(&out);
        assert!((moved - asked).abs() < 0.05 * asked.abs(), "asked {asked} m, moved {moved} m: {}", text(&out));
        assert!(text(&out).contains(" 0 working-counter errors"), "{}", text(&out));
    }
}

/// The EtherCAT backend's tick, as the hardware process runs it (one frame out and in,
/// the feedback written into the process's buffer, the servo's command into every
/// drive's outputs), allocates nothing once the bus is in OP: a real-time loop that
/// allocates can wait on the allocator's locks and page faults. In this process (one
/// master per process: ethercrab's frame storage is static).
#[test]
fn a_tick_of_the_ethercat_backend_allocates_nothing() {
    let _turn = shared_turn();
    let dir = scratch("ecat-alloc");
    let wire = EthercatWire::create("ecall").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, None, "alloc");
    let config = Config::default();
    let cables = config.arm.cables();
    let master = Master::open(&wire.master_if).expect("the master opens its interface");
    let mut arm = EthercatArm::new(master, &config, false);
    arm.configure().expect("the bus is the config's");
    arm.enable().expect("every drive switched on");
    let mut cmd = ActuatorCommand { cable_count: cables as u32, ..ActuatorCommand::zeroed() };
    cmd.enable[..cables].fill(1);
    cmd.speed_m_s[..cables].fill(0.002);
    let mut fb = SensorFeedback::zeroed();
    let mut tick = |t: u64, fb: &mut SensorFeedback| {
        arm.sample(t, 0, fb).expect("a cycle");
        cmd.tick = t;
        arm.apply(Some((&cmd, 0)), 0, true, false).expect("the command applied");
    };
    // The drives enable over the first cycles (CiA 402's handshake).
    for t in 0..100 {
        tick(t, &mut fb);
    }
    assert!(
        fb.drive_enabled[..cables].iter().all(|&e| e == 1),
        "every drive enabled: {:?}",
        &fb.drive_enabled[..cables]
    );
    let start = fb.displacement[0];
    let before = allocations();
    for t in 100..1100 {
        tick(t, &mut fb);
    }
    let allocated = allocations() - before;
    assert!(fb.displacement[0] > start, "the sliders moved ({start} -> {} m)", fb.displacement[0]);
    assert_eq!(allocated, 0, "allocations in 1000 ticks of the EtherCAT backend");
    arm.disable().expect("disabled");
}

#[test]
fn in_cyclic_synchronous_position_mode_the_drive_follows_the_integrated_target() {
    let _turn = shared_turn();
    let dir = scratch("ecat-csp");
    let wire = EthercatWire::create("eccsp").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, None, "csp");
    let master = write_config(&dir, "csp.toml", &format!("[ethercat]\nmode = \"csp\"\n{TEST_WATCHDOG}"));
    for speed in ["0.002", "-0.002"] {
        let out = hal(&wire, Some(&master), &["jog", "--cable", "5", "--speed", speed, "--seconds", "0.5"]);
        assert!(out.status.success(), "{}", text(&out));
        let (asked, moved) = jogged(&out);
        assert!((moved - asked).abs() < 0.05 * asked.abs(), "CSP: asked {asked} m, moved {moved} m: {}", text(&out));
    }
}

#[test]
fn off_the_default_a_ten_joint_arm_wired_in_reverse_order_with_a_reversed_drive() {
    let _turn = shared_turn();
    let dir = scratch("ecat-ten");
    // 30 drives; cable r on bus position 29 - r, and cable 7's drive mounted reversed:
    // the emulated bus is wired so, and the master is told so.
    let positions: Vec<String> = (0..30).rev().map(|p| p.to_string()).collect();
    let mut directions = vec!["1"; 30];
    directions[6] = "-1";
    let toml = format!(
        "[arm]\njoints = 10\n\n[ethercat]\nbus_positions = [{}]\ndirections = [{}]\n{TEST_WATCHDOG}",
        positions.join(", "),
        directions.join(", ")
    );
    let config = write_config(&dir, "ten.toml", &toml);
    let wire = EthercatWire::create("ecten").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, Some(&config), "ten");
    let out = hal(&wire, Some(&config), &["scan"]);
    assert!(out.status.success() && text(&out).contains("30 drives on"), "{}", text(&out));
    for cable in ["7", "30"] {
        let out = hal(&wire, Some(&config), &["jog", "--cable", cable, "--speed", "0.003", "--seconds", "0.4"]);
        let t = text(&out);
        assert!(out.status.success(), "{t}");
        let expected_position = 30 - cable.parse::<usize>().unwrap();
        assert!(t.contains(&format!("(drive at bus position {expected_position})")), "{t}");
        let (asked, moved) = jogged(&out);
        assert!((moved - asked).abs() < 0.05 * asked, "cable {cable}: asked {asked} m, moved {moved} m: {t}");
    }
}

#[test]
fn a_bus_unlike_the_config_is_refused_before_anything_is_enabled() {
    let _turn = shared_turn();
    let dir = scratch("ecat-mismatch");
    let wire = EthercatWire::create("ecmis").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, None, "mismatch");
    // The wrong product code: named with the position and both identities.
    let wrong = write_config(&dir, "wrong.toml", "[ethercat]\nproduct_code = 0x12345678\n");
    let out = hal(&wire, Some(&wrong), &["jog", "--cable", "1", "--speed", "0.001"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(2), "{t}");
    assert!(t.contains("bus position 0") && t.contains("0x12345678") && t.contains("0x63500000"), "{t}");
    assert!(t.contains("nothing was enabled"), "{t}");
    // An arm of 4 joints (12 cables) on a bus of 15 drives: the extra three named.
    let short = write_config(&dir, "short.toml", "[arm]\njoints = 4\n");
    let out = hal(&wire, Some(&short), &["scan"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(2), "{t}");
    assert!(t.contains("15 drives, the arm 12 cables") && t.contains("extra at bus positions 12"), "{t}");
    // And a bus of 15 for an arm of 6 joints (18): the missing ones.
    let long = write_config(&dir, "long.toml", "[arm]\njoints = 6\n");
    let out = hal(&wire, Some(&long), &["scan"]);
    assert!(text(&out).contains("missing from bus position 15 on"), "{}", text(&out));
    // The prototype on a stage has a 16th drive, the stage's, which this bus lacks.
    let staged = write_config(&dir, "staged.toml", &on_a_stage());
    let out = hal(&wire, Some(&staged), &["scan"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(2), "{t}");
    assert!(t.contains("the arm 15 cables and an insertion stage (16 drives)") && t.contains("position 15"), "{t}");
    // And the stage's drive jogged on an arm that has none.
    let out = hal(&wire, None, &["jog", "--stage", "--speed", "0.001"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("--stage: the config has no insertion stage"), "{}", text(&out));
}

/// The prototype on an insertion stage, its tip's path straight on 0.2 m.
fn on_a_stage() -> String {
    let end = Config::default().arm.straight_length() + 0.2;
    format!("[insertion]\npresent = true\npath_m = [[{end}, 0.0, 0.0]]\n")
}

/// An arm on an insertion stage: the stage's drive is on the bus with the cables' (here
/// first on the line and mounted reversed), and `jog --stage` moves it as `--cable`
/// moves a cable's, the others holding.
#[test]
fn the_stages_drive_is_found_and_jogged_like_a_cables() {
    let _turn = shared_turn();
    let dir = scratch("ecat-stage");
    let positions: Vec<String> = (1..=15).chain([0]).map(|p| p.to_string()).collect();
    let directions: Vec<&str> = std::iter::repeat_n("1", 15).chain(["-1"]).collect();
    let toml = format!(
        "{}\n[ethercat]\nbus_positions = [{}]\ndirections = [{}]\n{TEST_WATCHDOG}",
        on_a_stage(),
        positions.join(", "),
        directions.join(", ")
    );
    let config = write_config(&dir, "stage.toml", &toml);
    let wire = EthercatWire::create("ecstg").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, Some(&config), "stage");
    let out = hal(&wire, Some(&config), &["scan"]);
    let t = text(&out);
    assert!(out.status.success() && t.contains("16 drives, one per cable and the insertion stage's"), "{t}");
    for (what, args, position) in [("the insertion stage", ["--stage", ""], 0), ("cable 1", ["--cable", "1"], 1)] {
        let mut jog = vec!["jog"];
        jog.extend(args.iter().filter(|a| !a.is_empty()));
        jog.extend(["--speed", "0.003", "--seconds", "0.4"]);
        let out = hal(&wire, Some(&config), &jog);
        let t = text(&out);
        assert!(out.status.success(), "{t}");
        assert!(t.contains(&format!("{what} (drive at bus position {position})")), "{t}");
        let (asked, moved) = jogged(&out);
        assert!((moved - asked).abs() < 0.05 * asked, "{what}: asked {asked} m, moved {moved} m: {t}");
    }
}

/// A Python with pysoem: the machine's if it has it, else a virtual environment under
/// the target directory, made (from PyPI) on first use.
fn python_with_pysoem() -> PathBuf {
    let has = |python: &Path| {
        Command::new(python).args(["-c", "import pysoem"]).output().map(|o| o.status.success()).unwrap_or(false)
    };
    if has(Path::new("python3")) {
        return "python3".into();
    }
    let venv = bin_dir().join("pysoem-venv");
    let python = venv.join("bin/python3");
    if !has(&python) {
        let made = Command::new("python3").args(["-m", "venv"]).arg(&venv).output().expect("python3 runs");
        assert!(made.status.success(), "python3 -m venv: {}", String::from_utf8_lossy(&made.stderr));
        let pip = Command::new(venv.join("bin/pip")).args(["install", "--quiet", "pysoem==1.1.13"]).output().unwrap();
        assert!(
            pip.status.success(),
            "pip install pysoem==1.1.13 (SOEM, the independent master this test checks against): {}",
            String::from_utf8_lossy(&pip.stderr)
        );
    }
    python
}

#[test]
fn soem_an_independent_master_finds_maps_and_moves_the_emulated_drives() {
    let _turn = shared_turn();
    let python = python_with_pysoem();
    let dir = scratch("ecat-soem");
    let wire = EthercatWire::create("ecsoem").expect("veth pair and namespace (root, iproute2)");
    let _drives = drives(&wire, &dir, None, "soem");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("ethercat/soem_conformance.py");
    // Cable 4 at 1000 rpm (in milli-rpm, the unit the script sets) for 300 cycles.
    let out = Command::new(&python).arg(&script).args([&wire.master_if, "4", "1000000"]).output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    let report: serde_json::Value =
        serde_json::from_str(t.lines().last().unwrap()).unwrap_or_else(|e| panic!("{e}: {t}"));
    assert_eq!(report["found"], 15, "{t}");
    for s in report["slaves"].as_array().unwrap() {
        assert_eq!(
            (s["name"].as_str(), s["vendor"].as_u64(), s["product"].as_u64()),
            (Some("EPOS4"), Some(0xFB), Some(0x6350_0000))
        );
    }
    // SOEM's own mapping (6 bytes out, 10 in) took effect; DC, SAFE-OP, OP reached.
    assert_eq!(report["image"], serde_json::json!([6, 10]), "{t}");
    for key in ["dc", "safe_op", "op"] {
        assert_eq!(report[key], true, "{key}: {t}");
    }
    assert_eq!(report["sdo_vendor"], 0xFB);
    // Every LRW answered by every drive (3 each: read and write).
    assert_eq!((report["expected_wkc"].as_u64(), report["wkc_min"].as_u64()), (Some(45), Some(45)), "{t}");
    assert!(report["statuswords"].as_array().unwrap().iter().all(|s| s.as_u64().unwrap() & 0x6F == 0x27), "{t}");
    // 1000 rpm motor: 0.0115 m/s at the slider; 300 cycles of at least 1 ms each.
    let moved = report["moved_counts"].as_f64().unwrap() * 1e-6;
    assert!(moved > 0.9 * 0.3 * 0.011_49, "moved {moved} m: {t}");
    assert_eq!(report["others_moved"], 0, "{t}");
}

/// The whole pipeline over EtherCAT (`--hal ethercat`: the launcher's veth pair, the
/// emulated drives, `cdhrm-hal run` as the hardware process) against the same task on
/// the simulated DAQ, both in lockstep: the same cable tracking to 2 %, the truth
/// where the sim's is, the report naming the backend. Off the default too: a 10-joint
/// arm (30 drives), and an arm on an insertion stage. `task`: the launcher's task
/// options. The two runs' directories.
fn lockstep_over_ethercat_tracks_as_the_shared_memory_run(tag: &str, config_toml: &str, task: &[&str]) -> [PathBuf; 2] {
    let dir = scratch(&format!("ecat-pipeline-{tag}"));
    let config = write_config(&dir, "config.toml", &format!("[planner]\nsettle_s = 0.1\n{config_toml}"));
    let config = config.to_str().unwrap();
    let run = |id: &str, hal: &str| {
        let mut args = vec!["--lockstep", "--hal", hal, "--config", config];
        args.extend_from_slice(task);
        let out = cdhrm_system_tests::launch(&dir, id, &args);
        assert!(out.status.success(), "{id}: {}", String::from_utf8_lossy(&out.stderr));
        cdhrm_system_tests::summary(&dir.join(id))
    };
    let (sim, ecat) = (run(&format!("{tag}-sim"), "sim"), run(&format!("{tag}-ecat"), "ethercat"));
    assert!(ecat["hardware"].as_str().unwrap().starts_with("ethercat:"), "{}", ecat["hardware"]);
    assert!(sim["hardware"].as_str().unwrap().starts_with("sim"), "{}", sim["hardware"]);
    let f = |s: &serde_json::Value, k: &str| s[k].as_f64().unwrap_or_else(|| panic!("{k}: {s}"));
    let (a, b) = (f(&sim, "max_cable_rmse_m"), f(&ecat, "max_cable_rmse_m"));
    assert!(b > 0.0 && (b - a).abs() <= 0.02 * a, "cable RMSE: shared memory {a} m, EtherCAT {b} m");
    let (a, b) = (f(&sim, "ee_error_truth_rms_m"), f(&ecat, "ee_error_truth_rms_m"));
    assert!(b > 0.0 && (b - a).abs() <= 0.05 * a, "end-effector error against the truth: {a} m and {b} m");
    for s in [&sim, &ecat] {
        assert_eq!((s["watchdog_trips"].as_u64(), s["missed_ticks"].as_u64()), (Some(0), Some(0)), "{s}");
        assert_eq!(s["truth_check_failures"], 0, "{s}");
    }
    [dir.join(format!("{tag}-sim")), dir.join(format!("{tag}-ecat"))]
}

#[test]
fn lockstep_over_ethercat_tracks_as_the_shared_memory_run_on_the_prototype() {
    let _turn = shared_turn();
    let [_, ecat] = lockstep_over_ethercat_tracks_as_the_shared_memory_run("proto", "", &["--text", "ZJ"]);
    assert!(drive_speeds(&ecat).is_empty(), "Hall sensors only: the drives' velocity is not a reading");
}

/// With motor encoders the servo's Kd takes each drive's speed: over EtherCAT from its
/// velocity actual value (0x606C), which must carry what the DAQ measures, a whole
/// number of the motor encoder's counts a tick (to within 0x606C's unit, 11.5 nm/s
/// against a count a tick's 84 µm/s).
#[test]
fn lockstep_over_ethercat_tracks_as_the_shared_memory_run_on_a_ten_joint_arm_with_motor_encoders() {
    let _turn = shared_turn();
    let config = "[arm]\njoints = 10\n[hardware]\nmotor_encoder_lines = 2048\n";
    let [sim, ecat] = lockstep_over_ethercat_tracks_as_the_shared_memory_run("ten", config, &["--text", "Z"]);
    let (sim, ecat) = (drive_speeds(&sim), drive_speeds(&ecat));
    let mut hardware = Config::default().hardware;
    hardware.motor_encoder_lines = 2048;
    let count_a_tick = hardware.motor_count_m().unwrap() / Config::default().clock.period_s();
    let speeds =
        |runs: &std::collections::BTreeMap<u64, Vec<f64>>| -> Vec<f64> { runs.values().flatten().copied().collect() };
    let (a, b) = (speeds(&sim), speeds(&ecat));
    assert!(b.len() >= 30 * 1000 && b.len() >= a.len() * 9 / 10, "{} and {} drive speeds", a.len(), b.len());
    let off_a_count = b.iter().map(|v| (v / count_a_tick - (v / count_a_tick).round()).abs()).fold(0.0, f64::max);
    assert!(off_a_count < 1e-3, "an EtherCAT drive speed {off_a_count} counts off a whole number of counts a tick");
    // The same motion: the sliders' travel, Σ|v|·dt, alike (1.5-7e-5 apart in two runs;
    // tick by tick the runs differ by when the task began, and each count's edge may
    // fall a tick apart).
    let dt = Config::default().clock.period_s();
    let travel = |v: &[f64]| v.iter().map(|x| x.abs() * dt).sum::<f64>();
    let (on_daq, on_wire) = (travel(&a), travel(&b));
    assert!(
        on_wire > 1e-3 && (on_wire / on_daq - 1.0).abs() < 0.005,
        "the sliders' travel by their drive speeds: {on_daq} m on the DAQ, {on_wire} m over EtherCAT"
    );
}

/// The insertion stage's drive is one more on the bus (drive 3N, after the cables'):
/// follow-the-leader into the pipe over EtherCAT as on the DAQ, the stage's travel and
/// tracking and the body's shape alike. Wired off the default: the stage's drive first
/// on the bus and turning the other way, the cables' after it.
#[test]
fn over_ethercat_the_stage_is_one_more_drive_and_the_pipe_is_threaded_as_on_the_daq() {
    let _turn = shared_turn();
    let cables = Config::default().arm.cables();
    let positions: Vec<String> = (1..=cables).chain([0]).map(|p| p.to_string()).collect();
    let directions: Vec<&str> = std::iter::repeat_n("1", cables).chain(["-1"]).collect();
    let config =
        format!("[ethercat]\nbus_positions = [{}]\ndirections = [{}]\n", positions.join(", "), directions.join(", "));
    let [sim, ecat] = lockstep_over_ethercat_tracks_as_the_shared_memory_run("stage", &config, &["--scenario", "pipe"]);
    let (sim, ecat) = (cdhrm_system_tests::summary(&sim), cdhrm_system_tests::summary(&ecat));
    let f = |s: &serde_json::Value, k: &str| s["follow"][k].as_f64().unwrap_or_else(|| panic!("follow.{k}: {s}"));
    let (a, b) = (f(&sim, "stage_travel_m"), f(&ecat, "stage_travel_m"));
    assert!(a > 0.45 && (b - a).abs() < 1e-5, "the stage travelled {a} m on the DAQ, {b} m over EtherCAT");
    let (a, b) = (f(&sim, "stage_rmse_m"), f(&ecat, "stage_rmse_m"));
    assert!(b > 0.0 && (b - a).abs() <= 0.05 * a, "the stage's tracking error {a} m on the DAQ, {b} m over EtherCAT");
    let (a, b) = (f(&sim, "shape_deviation_max_m"), f(&ecat, "shape_deviation_max_m"));
    assert!(b <= 2.0 * a.max(1e-5), "the largest shape deviation {a} m on the DAQ, {b} m over EtherCAT");
    for s in [&sim, &ecat] {
        assert!(s["safe_stop"].is_null(), "{s}");
        assert_eq!(s["obstacle_clearance"]["obstacle"], "pipe", "{s}");
    }
}

/// A stage powered up part-way out (its incremental encoder reads 0 wherever that is) is
/// homed on its limit switch before the run, so the pipe is threaded from the stage's
/// true retracted end: the true tip where the DAQ run's is to µm, where unhomed it would
/// be 50 mm on. On the DAQ, whose ESCON cannot home, the same config is refused before
/// anything starts.
#[test]
fn a_stage_powered_up_part_way_out_is_homed_before_the_pipe_is_threaded() {
    let _turn = shared_turn();
    let dir = scratch("ecat-homing");
    let config = write_config(&dir, "config.toml", "[planner]\nsettle_s = 0.1\n\n[plant]\nstage_start_m = 0.05\n");
    let config = config.to_str().unwrap();
    let run = |id: &str, hal: &str| {
        cdhrm_system_tests::launch(&dir, id, &["--lockstep", "--hal", hal, "--config", config, "--scenario", "pipe"])
    };
    let out = run("homed", "ethercat");
    assert!(out.status.success(), "{}", text(&out));
    let log = std::fs::read_to_string(dir.join("homed").join("hal-sim.log")).unwrap();
    let line = log.lines().find(|l| l.contains("homed on its limit switch")).unwrap_or_else(|| panic!("{log}"));
    let out_m: f64 = line.rsplit("out_m=").next().unwrap().trim().parse().unwrap();
    assert!((out_m - 0.05).abs() < 1e-4, "homed from {out_m} m out: {line}");
    let s = cdhrm_system_tests::summary(&dir.join("homed"));
    let f = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("{k}: {s}"));
    assert!(f("ee_error_truth_rms_m") < 1e-5, "the true tip {} m from the task", f("ee_error_truth_rms_m"));
    assert!(s["safe_stop"].is_null() && s["obstacle_clearance"]["metres"].as_f64().unwrap() > 0.01, "{s}");
    assert!(s["follow"]["shape_deviation_max_percent"].as_f64().unwrap() < 0.1, "{}", s["follow"]);
    let out = run("daq", "sim");
    assert_eq!(out.status.code().and_then(cdhrm_shared::Exit::from_code), Some(cdhrm_shared::Exit::BadConfig));
    assert!(
        text(&out).contains("plant.stage_start_m = 0.05: the simulated DAQ's stage cannot be homed"),
        "{}",
        text(&out)
    );
    assert!(!dir.join("daq").join("log.bin").exists(), "a process was started");
}

/// Each feedback's drive speeds by tick, where the run read them.
fn drive_speeds(run: &Path) -> std::collections::BTreeMap<u64, Vec<f64>> {
    let log = cdhrm_runlog::run::read_run(run).unwrap();
    log.records
        .into_iter()
        .filter_map(|r| match r {
            cdhrm_runlog::log::Record::Feedback { tick, drive_speed_m_s: Some(v), .. } => Some((tick, v.into_owned())),
            _ => None,
        })
        .collect()
}

/// A real-time launch (`args`, run `id` under `dir`), repeated (three times at most)
/// while the machine disturbed it before tick 2000, where every fault here is injected:
/// a safe stop (a loaded VM that holds the master off its cycle for several periods
/// lets the drives run on, and the servo sees the jump), or the hardware process ended
/// (held off long enough, the emulated drives' sync-manager watchdog trips and the
/// master names it: seen once in CI at tick 1485, and once before the first). As the
/// fault campaign's `run_undisturbed`; each disturbance is said.
fn launch_undisturbed(dir: &Path, id: &str, args: &[&str]) -> Output {
    for attempt in 1.. {
        let _ = std::fs::remove_dir_all(dir.join(id));
        let out = cdhrm_system_tests::launch(dir, id, args);
        let err = String::from_utf8_lossy(&out.stderr);
        let tick_after = |l: &str, marker: &str| l.split(marker).nth(1)?.split([':', ' ']).next()?.parse::<u64>().ok();
        // Or held off before the first tick: the hardware process failed at start (the
        // drives' watchdog again, seen in CI), and the launcher names the planner, which
        // then waited for a pose in vain.
        let hal_log = std::fs::read_to_string(dir.join(id).join("hal-sim.log")).unwrap_or_default();
        let failed_at_start = err.contains("before it was ready") && hal_log.contains("hal-sim failed");
        let early = err
            .lines()
            .filter_map(|l| tick_after(l, "safe stop at tick ").or_else(|| tick_after(l, "hal-sim died at tick ")))
            .find(|&tick| tick < 2000)
            .or(failed_at_start.then_some(0));
        match early {
            Some(tick) if attempt < 3 => eprintln!("attempt {attempt} disturbed (stopped at tick {tick}), again"),
            _ => return out,
        }
    }
    unreachable!()
}

/// A seized motor behind an emulated drive (cable 14's): the servo sees the stall
/// (the drive at its current limit, the slider not moving), names the cable and
/// safe-stops the arm (exit 5), as on the simulated DAQ. The EtherCAT faults of the
/// campaign (the master killed, the cable pulled, a drive faulting, leaving OP or of
/// the wrong identity) are its rows: `tests/tests/faults.rs`.
#[test]
fn a_seized_motor_is_named_and_the_arm_safe_stopped() {
    let _turn = real_time_turn();
    let dir = scratch("ecat-motor-stall");
    let args = ["--hal", "ethercat", "--text", "-", "--hw-fault", "motor-stall:14@2000"];
    let out = launch_undisturbed(&dir, "motor-stall", &args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(5), "{err}");
    assert!(err.contains("motor stall on cable 14"), "{err}");
}

/// The control pair's real-time priority, as the launcher's default.
const RT_PRIORITY: i32 = 80;

/// The phases after SYNC0 of `cdhrm-hal bench`'s frames over `seconds` in real time
/// against drives whose quartzes run `drift_ppm` fast, µs, sorted (the first 0.3 s, the
/// lock's catching up, left out).
fn phases_after_sync0(tag: &str, drift_ppm: i64, seconds: f64, extra: &[&str]) -> Vec<f64> {
    let dir = scratch(tag);
    let wire = EthercatWire::create(tag).expect("veth pair and namespace (root, iproute2)");
    // Placed as in a real-time run (SCHED_FIFO, the drives on CPU 0, the master on the
    // control core): what is measured is the clocks, not this machine's other load.
    let mut args = vec!["--domain".to_string(), format!("ecat-{tag}-{}", std::process::id())];
    args.extend(["--dc-drift-ppm".into(), drift_ppm.to_string()]);
    args.extend(cdhrm_launcher::hal::drives_realtime(RT_PRIORITY));
    let _drives = spawn_drives(&wire, &bin_dir(), &args, &dir.join("drives.log")).expect("the emulated drives ready");
    let master = write_config(&dir, "master.toml", &format!("[ethercat]\n{TEST_WATCHDOG}"));
    let cpu = cdhrm_launcher::children::CONTROL_CPU.to_string();
    let (seconds, priority) = (seconds.to_string(), RT_PRIORITY.to_string());
    let mut bench = vec!["bench", "--seconds", &seconds, "--rt-priority", &priority, "--cpu", &cpu];
    bench.extend_from_slice(extra);
    let out = hal(&wire, Some(&master), &bench);
    assert!(out.status.success(), "{}", text(&out));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the bench's JSON");
    let all = json["after_sync0_ns"].as_array().expect("after_sync0_ns");
    let mut phases: Vec<f64> = all.iter().skip(300).map(|v| v.as_f64().unwrap() / 1e3).collect();
    assert!(phases.len() > 1000, "{} cycles", phases.len());
    phases.sort_by(f64::total_cmp);
    phases
}

/// The drives act on SYNC0 of their own (distributed) clock, which runs on its own
/// quartz: the master's cycle must follow it, half a period after SYNC0, or it walks
/// across SYNC0 and the drives miss outputs around each crossing. Here the drives run
/// 1 000 ppm fast (real quartzes differ by tens of ppm: the same walk, slower).
/// Followed, the frames pass the drives at the aim (the median within 100 µs of it) and
/// not one in a hundred comes within a tenth of a period of SYNC0; on the host's clock
/// alone (`--free-running`) the phase walks 2.7 ms in 2.7 s, through every SYNC0, and a
/// fifth of the frames come that close.
#[test]
fn the_masters_cycle_follows_the_drives_drifting_clock() {
    let _turn = real_time_turn();
    let near_sync0 = |v: &[f64]| v.iter().filter(|&&p| !(100.0..900.0).contains(&p)).count() as f64 / v.len() as f64;
    let followed = phases_after_sync0("ecdcf", 1000, 3.0, &[]);
    let at = |q: f64| followed[((followed.len() - 1) as f64 * q) as usize];
    let (p1, p50, p99) = (at(0.01), at(0.5), at(0.99));
    let summary = format!("p1 {p1:.0} µs, p50 {p50:.0} µs, p99 {p99:.0} µs after SYNC0 (aim 500 µs)");
    assert!((400.0..600.0).contains(&p50), "followed: {summary}");
    assert!(near_sync0(&followed) < 0.01, "followed: {:.1} % near SYNC0; {summary}", near_sync0(&followed) * 100.0);
    let free = phases_after_sync0("ecdcr", 1000, 3.0, &["--free-running"]);
    assert!(near_sync0(&free) > 0.1, "free-running: only {:.1} % near SYNC0", near_sync0(&free) * 100.0);
    eprintln!(
        "followed: {summary}, {:.1} % near SYNC0; free-running: {:.1} % near SYNC0",
        near_sync0(&followed) * 100.0,
        near_sync0(&free) * 100.0
    );
}
