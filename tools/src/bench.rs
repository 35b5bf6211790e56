//! Latency benchmark: where the time of the real pipeline goes, measured against the
//! machine's own limits in the same run.
//!
//! For each case (clock rate, joints, wake-up mechanism) it runs, one after the other:
//! 1. a bare timer loop at the rate, paced like hal-sim (absolute sleeps, SCHED_FIFO,
//!    CPU 1): its period jitter is the floor for the servo's;
//! 2. a raw two-process iceoryx2 ping-pong with the pipeline's own payloads
//!    (SensorFeedback out, ActuatorCommand back), transport and wake-up, placed like
//!    hal-sim and the servo: its round trip is the floor for the control latency;
//! 3. the same computations in-process, no IPC (PID + fault monitor, plant + statics,
//!    warm IK); on EtherCAT also the master's frames against a bare raw-socket
//!    ping-pong on the same wire (`crate::ecat_bench`);
//! 4. the real pipeline through the launcher in real time, then again with a heavy
//!    planning load (extra cold IK solves per task point in the kinematics process), and
//!    again with the live view (`--view`) serving a Foxglove client subscribed to every
//!    channel (`cdhrm_viewer::client`).
//!
//! Every figure is an HdrHistogram summarised as p50/p90/p99/p99.9/max. Stage stamps
//! come from the samples themselves (CLOCK_MONOTONIC, one clock for all processes), read
//! back from the run log.

use crate::error::{context, failed, ToolError};
use crate::stages::{StageLatencies, Stages};
use cdhrm_shared::clock::{monotonic_ns, sleep_until};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Inbox, Outbox, Wakeup};
use cdhrm_shared::{ActuatorCommand, Config, Exit, SensorFeedback, MAX_CABLES};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

/// Percentiles of one histogram, ns.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub count: u64,
}

/// A latency histogram, 1 ns to 100 s at 3 significant digits.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds")
}

pub fn histogram_of(values: impl IntoIterator<Item = u64>) -> Histogram<u64> {
    let mut h = histogram();
    for v in values {
        // Values beyond the bounds are clamped, never dropped (a count must stay a count).
        h.saturating_record(v.max(1));
    }
    h
}

pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    let q = |q: f64| if h.is_empty() { 0 } else { h.value_at_quantile(q) };
    Percentiles { p50: q(0.5), p90: q(0.9), p99: q(0.99), p999: q(0.999), max: h.max(), count: h.len() }
}

/// One configuration to measure.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Case {
    pub rate_hz: u32,
    pub joints: usize,
    /// `Wakeup::as_str` of the mechanism: what the processes' `--wakeup` takes.
    pub wakeup: &'static str,
    pub seconds: f64,
    /// The hardware backend the pipeline runs on: `sim`, or `ethercat` (the simulated
    /// arm behind emulated drives on a veth pair: root).
    pub hal: &'static str,
}

impl Case {
    /// The run configuration: the prototype with this case's joints and clock; the
    /// stream lead and the watchdog keep their durations (100 ms, 5 ms) at any rate.
    pub fn config(&self) -> Config {
        let mut c = Config::default();
        c.arm.joints = self.joints;
        // Every cable its own hole: the prototype's 15-hole plates fit five joints.
        c.arm.holes = c.arm.holes.max(3 * self.joints);
        c.clock.rate_hz = f64::from(self.rate_hz);
        c.planner.lead_ticks = u64::from(self.rate_hz / 10).max(1);
        c.hardware.watchdog_ticks = u64::from(self.rate_hz / 200).max(5);
        c
    }

    fn id(&self) -> String {
        format!("{}hz-n{}-{}-{}", self.rate_hz, self.joints, self.wakeup, self.hal)
    }
}

/// Intervals of a bare timer loop at `rate_hz` over `seconds` (see [`pace`]):
/// |interval − period| per tick, and the periods it overran by more than half a period.
pub fn timer_loop(rate_hz: u32, seconds: f64) -> (Vec<u64>, u64) {
    let ticks = (seconds * f64::from(rate_hz)) as usize;
    let period = 1_000_000_000 / u64::from(rate_hz);
    let mut jitter = Vec::with_capacity(ticks);
    let mut previous: Option<u64> = None;
    let missed = pace(rate_hz, |_, now| {
        if let Some(p) = previous {
            jitter.push((now - p).abs_diff(period));
        }
        previous = Some(now);
        jitter.len() + 1 < ticks
    });
    (jitter, missed)
}

/// A timer at `rate_hz` on this thread, paced as hal-sim paces its clock (absolute sleeps;
/// a wake-up more than half a period late starts the next period from then, no burst to
/// catch up): `on_wake(due_ns, now_ns)` after each sleep, until it returns false. The
/// periods it overran.
pub fn pace(rate_hz: u32, mut on_wake: impl FnMut(u64, u64) -> bool) -> u64 {
    let period = 1_000_000_000 / u64::from(rate_hz);
    let mut missed = 0;
    let mut next = monotonic_ns() + period;
    loop {
        sleep_until(next);
        let (due, now) = (next, monotonic_ns());
        next += period;
        if now > due + period / 2 {
            missed += 1;
            next = now + period;
        }
        if !on_wake(due, now) {
            return missed;
        }
    }
}

/// The ping side of the baseline: at `rate_hz`, publish a SensorFeedback and wait for
/// the ActuatorCommand that answers it; the round trips, ns.
pub fn ping(domain: &str, rate_hz: u32, seconds: f64, cables: usize, wakeup: Wakeup) -> Result<Vec<u64>, ToolError> {
    let node = node(domain, "ping")?;
    let out = Outbox::<SensorFeedback>::new(&node, domain, Topic::SensorFeedback)?;
    let back = Inbox::<ActuatorCommand>::new(&node, domain, Topic::ActuatorCommand)?;
    let mut fb = SensorFeedback::zeroed();
    fb.cable_count = cables as u32;
    // Until the pong answers, probe (it may not have subscribed yet).
    let mut answered = false;
    for probe in 0..500u64 {
        fb.tick = u64::MAX - probe;
        out.send(&fb)?;
        if back.await_sample(Wakeup::Event, Duration::from_millis(10))? {
            while back.try_recv()?.is_some() {}
            answered = true;
            break;
        }
    }
    if !answered {
        return Err(failed("pong never answered"));
    }
    let period = 1_000_000_000 / u64::from(rate_hz);
    let ticks = (seconds * f64::from(rate_hz)) as u64;
    let mut rtt = Vec::with_capacity(ticks as usize);
    let mut next = monotonic_ns() + period;
    for tick in 0..ticks {
        sleep_until(next);
        next += period;
        let sent = monotonic_ns();
        fb.tick = tick;
        fb.sampled_ns = sent;
        out.send(&fb)?;
        // As hal-sim does: the answer must come within the tick.
        loop {
            if let Some(cmd) = back.try_recv()? {
                if cmd.tick == tick {
                    rtt.push(monotonic_ns() - sent);
                    break;
                }
                continue;
            }
            // As hal-sim waits for its command: to the deadline, polling.
            if !back.await_until(wakeup, next)? || !keep_running(&node) {
                break;
            }
        }
        let now = monotonic_ns();
        if now > next + period / 2 {
            next = now + period;
        }
    }
    Ok(rtt)
}

/// The pong side: answer every SensorFeedback with an ActuatorCommand, until stopped.
pub fn pong(domain: &str, cables: usize, wakeup: Wakeup, rate_hz: u32) -> Result<(), ToolError> {
    let node = node(domain, "pong")?;
    let inbox = Inbox::<SensorFeedback>::new(&node, domain, Topic::SensorFeedback)?;
    let out = Outbox::<ActuatorCommand>::new(&node, domain, Topic::ActuatorCommand)?;
    let mut cmd = ActuatorCommand::zeroed();
    cmd.cable_count = cables as u32;
    let period = 1_000_000_000 / u64::from(rate_hz);
    let mut last_ping: Option<u64> = None;
    while keep_running(&node) {
        if let (Wakeup::Spin, Some(sent)) = (wakeup, last_ping) {
            // As the servo does: sleep until just before the next ping is due.
            sleep_until((sent + period).saturating_sub(cdhrm_shared::transport::SPIN_LEAD.as_nanos() as u64));
        }
        inbox.await_sample(wakeup, Duration::from_millis(100))?;
        while let Some(fb) = inbox.try_recv()? {
            last_ping = (fb.sampled_ns > 0).then_some(fb.sampled_ns);
            cmd.tick = fb.tick;
            cmd.sampled_ns = fb.sampled_ns;
            out.send(&cmd)?;
        }
    }
    Ok(())
}

/// The pipeline's per-tick computations in this process, no IPC: ns per call of the
/// servo's (PID + fault monitor over every cable), hal-sim's (statics + plant step) and
/// the kinematics process's (warm IK + cable displacements).
pub fn compute_in_process(config: &Config, samples: usize) -> BTreeMap<&'static str, Vec<u64>> {
    use cdhrm_kinematics::{Chain, IkSolver, IkTarget};
    let cables = config.arm.cables();
    let dt = config.clock.period_s();
    let chain = Chain::new(&config.arm);
    let mut out = BTreeMap::new();

    let mut pid = cdhrm_servo::Pid::new(&config.servo, config.hardware.max_slider_speed_m_s(), dt, cables);
    let mut monitor = cdhrm_servo::FaultMonitor::new(config);
    let (mut measured, readback, current, mut command) =
        (vec![0.0; cables], vec![1u8; cables], vec![1.0; cables], vec![0.0; cables]);
    let mut pid_ns = Vec::with_capacity(samples);
    for k in 0..samples {
        let t0 = monotonic_ns();
        std::hint::black_box(monitor.check(k as u64, &measured, &readback, &current, &command, true, false));
        for r in 0..cables {
            let desired = 1e-3 * (k as f64 * dt + r as f64).sin();
            command[r] = pid.update(r, k as u64, desired, 0.0, measured[r]);
        }
        pid_ns.push(monotonic_ns() - t0);
        for r in 0..cables {
            measured[r] += command[r] * dt;
        }
    }
    out.insert("pid", pid_ns);

    let mut plant = cdhrm_hal_sim::Plant::new(&config.hardware, cables);
    let mut arm = cdhrm_hal_sim::Arm::new(config);
    let (volts, enabled, broken) = (vec![0.5; cables], vec![true; cables], vec![false; cables]);
    let mut positions = vec![0.0; cables];
    let mut plant_ns = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t0 = monotonic_ns();
        for (p, ch) in positions.iter_mut().zip(&plant.channels) {
            *p = ch.position;
        }
        let _ = arm.update(&positions, &broken, false, dt);
        plant.set_tensions(&arm.tension);
        plant.step(&volts, &enabled, dt);
        plant_ns.push(monotonic_ns() - t0);
    }
    out.insert("plant", plant_ns);

    let mut solver = IkSolver::new(chain.clone());
    let mut angles = vec![0.0; chain.angle_count()];
    let start = chain.forward(&vec![0.02; chain.angle_count()]).position;
    let mut ik_ns = Vec::with_capacity(samples);
    for k in 0..samples {
        // A 2 cm circle walked at 1 kHz steps, warm-started, as the serve process does.
        let phase = k as f64 * 1e-3;
        let target = IkTarget {
            position: start + nalgebra::Vector3::new(0.0, 0.02 * phase.cos(), 0.02 * phase.sin()),
            direction: None,
        };
        let t0 = monotonic_ns();
        if let Ok(s) = solver.solve(&target, &angles) {
            std::hint::black_box(chain.cable_displacements(&s.angles));
            angles = s.angles;
        }
        ik_ns.push(monotonic_ns() - t0);
    }
    out.insert("ik", ik_ns);
    out
}

/// What one real-time pipeline run measured: its stages (ns), its missed ticks and
/// watchdog trips.
#[derive(Debug)]
pub struct PipelineRun {
    pub stages: StageLatencies,
    pub missed_ticks: u64,
    pub watchdog_trips: u64,
    pub run_dir: PathBuf,
}

/// A waypoint file for `seconds` of motion: a 2 cm circle, 16 sides of 0.5 s each,
/// around a point at 90 % of the straight reach (the ZJU board's distance for N = 5).
fn waypoints(config: &Config, seconds: f64) -> String {
    let reach = config.arm.straight_length();
    let mut csv = String::from("x,y,z,t\n");
    let sides = (seconds / 0.5).ceil().max(2.0) as usize;
    for k in 0..=sides {
        let phase = k as f64 * std::f64::consts::TAU / 16.0;
        csv.push_str(&format!(
            "{:.6},{:.6},{:.6},{:.3}\n",
            0.9 * reach,
            0.02 * phase.sin(),
            0.02 * (1.0 - phase.cos()),
            k as f64 * 0.5
        ));
    }
    csv
}

/// Run the pipeline in real time through the launcher and read its stamps back.
pub fn run_pipeline(bin_dir: &Path, work: &Path, case: &Case, planning_load: u32) -> Result<PipelineRun, ToolError> {
    let (mut launch, run_dir) = pipeline_command(bin_dir, work, case, planning_load, None)?;
    let out = launch.output().map_err(context("cdhrm-launch"))?;
    finish_pipeline(out.status, &String::from_utf8_lossy(&out.stderr), &run_dir, case)
}

/// [`run_pipeline`] with the live view (`--view`) serving a client that subscribes to
/// every channel, as a Foxglove app showing the whole layout would; also how many
/// messages the client received.
pub fn run_pipeline_viewed(bin_dir: &Path, work: &Path, case: &Case) -> Result<(PipelineRun, u64), ToolError> {
    use cdhrm_viewer::client::{FoxgloveClient, Next};
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(context("no free port"))?
        .port();
    let (mut launch, run_dir) = pipeline_command(bin_dir, work, case, 0, Some(port))?;
    let stderr_path = work.join(format!("{}-viewed-launch.log", case.id()));
    let stderr = std::fs::File::create(&stderr_path).map_err(context(stderr_path.display()))?;
    let mut child = launch.stdout(Stdio::null()).stderr(stderr).spawn().map_err(context("cdhrm-launch"))?;
    let watched = FoxgloveClient::connect(&format!("ws://127.0.0.1:{port}"), Duration::from_secs(120))
        .map_err(ToolError::from)
        .and_then(|mut client| {
            client.subscribe(|_| true)?;
            let mut messages = 0;
            loop {
                match client.receive()? {
                    Next::Message(_) => messages += 1,
                    Next::Closed => return Ok(messages),
                    Next::Idle if child.try_wait()?.is_some() => return Ok(messages),
                    Next::Idle => {}
                }
            }
        });
    let status = child.wait().map_err(context("cdhrm-launch"))?;
    let messages = watched.map_err(context("the benchmark's viewer"))?;
    let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    Ok((finish_pipeline(status, &stderr, &run_dir, case)?, messages))
}

/// The launcher command of one case's run (config and waypoint file written into
/// `work`), and the run directory it will write.
pub fn pipeline_command(
    bin_dir: &Path,
    work: &Path,
    case: &Case,
    planning_load: u32,
    view_port: Option<u16>,
) -> Result<(Command, PathBuf), ToolError> {
    let config = case.config();
    let variant = match (planning_load > 0, view_port.is_some()) {
        (true, _) => "-loaded",
        (false, true) => "-viewed",
        (false, false) => "",
    };
    let id = format!("{}{variant}", case.id());
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let config_file = work.join(format!("{id}.toml"));
    let waypoint_file = work.join(format!("{id}.csv"));
    std::fs::write(&config_file, toml::to_string(&config)?)?;
    std::fs::write(&waypoint_file, waypoints(&config, case.seconds))?;
    let run_dir = work.join(&id);
    let _ = std::fs::remove_dir_all(&run_dir);
    let mut launch = Command::new(bin_dir.join("cdhrm-launch"));
    launch
        .args(["--bin-dir", &bin_dir.display().to_string(), "--runs-dir", &work.display().to_string(), "--run-id", &id])
        .args(["--domain", &format!("bench-{id}-{}", std::process::id())])
        .args(["--config", &config_file.display().to_string(), "--waypoints", &waypoint_file.display().to_string()])
        .args(["--wakeup", case.wakeup, "--planning-load", &planning_load.to_string()]);
    if let Some(port) = view_port {
        launch.args(["--view", "--view-port", &port.to_string()]);
    }
    launch.args(["--hal", case.hal]);
    Ok((launch, run_dir))
}

/// Read back what a finished launcher run wrote: its stage latencies from the log, its
/// missed ticks and watchdog trips from the summary.
fn finish_pipeline(status: ExitStatus, stderr: &str, run_dir: &Path, case: &Case) -> Result<PipelineRun, ToolError> {
    // 5: a watchdog trip ended the run; 7: the launcher replaced a stalled servo. Both
    // are what this run did (the trips are counted), so their stamps count too.
    if !matches!(status.code().and_then(Exit::from_code), Some(Exit::Done | Exit::Faults | Exit::Recovered)) {
        return Err(failed(format!(
            "pipeline run {} failed ({status}): {}",
            run_dir.display(),
            stderr.lines().last().unwrap_or("")
        )));
    }
    let mut stages = Stages::new(1_000_000_000 / u64::from(case.rate_hz));
    cdhrm_runlog::run::for_each_in_run(run_dir, |r| stages.add(&r))?;
    let summary = cdhrm_report::read_summary(run_dir)?;
    Ok(PipelineRun {
        stages: stages.finish(),
        missed_ticks: summary.missed_ticks,
        watchdog_trips: summary.watchdog_trips,
        run_dir: run_dir.to_path_buf(),
    })
}

/// This binary's path, to start its helper modes as child processes.
pub(crate) fn me() -> PathBuf {
    std::env::current_exe().expect("own path")
}

fn spawn_helper(args: &[String]) -> Result<Child, ToolError> {
    Command::new(me()).args(args).spawn().map_err(context(format!("spawn {}", args.join(" "))))
}

/// What a helper process measured: its samples, ns, and (timer) the overrun periods.
#[derive(Debug, Default, Serialize, serde::Deserialize)]
pub struct HelperOutput {
    pub samples_ns: Vec<u64>,
    pub overruns: u64,
}

impl HelperOutput {
    pub fn write(&self, path: &Path) -> Result<(), ToolError> {
        std::fs::write(path, serde_json::to_vec(self)?).map_err(context(path.display()))
    }

    pub fn read(path: &Path) -> Result<Self, ToolError> {
        let bytes = std::fs::read(path).map_err(context(path.display()))?;
        serde_json::from_slice(&bytes).map_err(context(path.display()))
    }
}

/// Real-time placement of the helpers: as the launcher places servo and hal-sim.
pub(crate) fn rt_args() -> Vec<String> {
    vec!["--rt-priority".into(), RT_PRIORITY.to_string(), "--cpu".into(), RT_CPU.to_string()]
}

/// Where and at which SCHED_FIFO priority the pipeline's real-time pair runs (the
/// launcher's CONTROL_CPU and default `--rt-priority`), and so the baselines beside it.
pub(crate) const RT_CPU: usize = cdhrm_launcher::children::CONTROL_CPU;
pub(crate) const RT_PRIORITY: i32 = 80;

/// Everything measured for one case.
#[derive(Debug, Serialize)]
pub struct CaseResult {
    #[serde(flatten)]
    pub case: Case,
    pub cables: usize,
    pub control_latency_ns: Percentiles,
    pub setpoint_latency_ns: Percentiles,
    pub servo_period_jitter_ns: Percentiles,
    /// The hardware process's sample clock's (see `PipelineRun::hardware_period_jitter`).
    pub hardware_period_jitter_ns: Percentiles,
    pub baseline_ipc_ns: Percentiles,
    pub baseline_timer_jitter_ns: Percentiles,
    /// Stages of the two paths.
    pub stages_ns: BTreeMap<&'static str, Percentiles>,
    /// Compute per tick inside the pipeline's processes and, for the same work, in-process.
    pub compute_pipeline_ns: BTreeMap<&'static str, Percentiles>,
    pub compute_in_process_ns: BTreeMap<&'static str, Percentiles>,
    /// The same pipeline with the planning load.
    pub loaded_control_latency_ns: Percentiles,
    pub loaded_servo_period_jitter_ns: Percentiles,
    pub planning_load_ik_solves_per_task: u32,
    pub missed_ticks: u64,
    pub watchdog_trips: u64,
    pub loaded_missed_ticks: u64,
    pub loaded_watchdog_trips: u64,
    /// The same pipeline with the live view serving a client subscribed to everything.
    pub viewed_control_latency_ns: Percentiles,
    pub viewed_servo_period_jitter_ns: Percentiles,
    pub viewed_missed_ticks: u64,
    pub viewed_watchdog_trips: u64,
    pub viewer_messages: u64,
    pub timer_missed_periods: u64,
    /// On EtherCAT: the master's frame round trips and cycle against a bare raw-socket
    /// ping-pong on the same wire (`cdhrm-bench ethercat`'s figures for this arm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ethercat: Option<crate::ecat_bench::EthercatCase>,
    pub ratios: Ratios,
    #[serde(skip)]
    pub histograms: BTreeMap<&'static str, Histogram<u64>>,
}

#[derive(Debug, Serialize)]
pub struct Ratios {
    /// Targets: ≤ 2.
    pub control_vs_ipc_p99: f64,
    /// ≤ 1.2.
    pub jitter_vs_timer_p99: f64,
    /// ≤ 1.1.
    pub loaded_vs_quiet_control_p99: f64,
    pub loaded_vs_quiet_jitter_p99: f64,
    /// ≤ 1.1.
    pub viewed_vs_quiet_control_p99: f64,
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        a as f64 / b as f64
    }
}

/// Measure one case: baselines, then the pipeline quiet and loaded.
pub fn measure(case: &Case, work: &Path, planning_load: u32) -> Result<CaseResult, ToolError> {
    let bin_dir = me().parent().expect("binary directory").to_path_buf();
    let config = case.config();
    let cables = config.arm.cables();
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    // (b) the bare timer.
    let HelperOutput { samples_ns: timer, overruns: timer_missed } = timer_baseline(case, work)?;
    // (a) the raw ping-pong.
    let ipc = ping_pong_baseline(case, work, cables)?;

    // (d) on EtherCAT, the master's frames against a bare ping-pong on the same wire.
    let ethercat = match case.hal {
        "ethercat" => Some(crate::ecat_bench::measure(
            &bin_dir,
            &work.join("ethercat"),
            case.joints,
            f64::from(case.rate_hz),
            case.seconds,
        )?),
        _ => None,
    };

    // (c) the same computation in-process.
    let samples = ((case.seconds * f64::from(case.rate_hz)) as usize).clamp(1000, 20_000);
    let in_process = compute_in_process(&config, samples);

    // The pipeline, quiet and loaded.
    let quiet = run_pipeline(&bin_dir, work, case, 0)?;
    let loaded = run_pipeline(&bin_dir, work, case, planning_load)?;
    let (viewed, viewer_messages) = run_pipeline_viewed(&bin_dir, work, case)?;
    let baselines = Baselines { timer, timer_missed, ipc, in_process };
    Ok(CaseResult::of(case, cables, &baselines, [&quiet, &loaded, &viewed], viewer_messages, planning_load, ethercat))
}

/// The baselines a case's pipeline is compared with.
struct Baselines {
    /// The bare timer's periods, ns, and the periods it missed.
    timer: Vec<u64>,
    timer_missed: u64,
    /// The raw ping-pong's round trips, ns.
    ipc: Vec<u64>,
    /// The same computation in one process, per stage, ns.
    in_process: BTreeMap<&'static str, Vec<u64>>,
}

/// The bare timer at the case's rate, in a helper process.
fn timer_baseline(case: &Case, work: &Path) -> Result<HelperOutput, ToolError> {
    let (secs, rate) = (case.seconds.to_string(), case.rate_hz.to_string());
    let timer_file = work.join(format!("{}-timer.json", case.id()));
    let status = Command::new(me())
        .args(["timer", "--rate", &rate, "--seconds", &secs, "--out", &timer_file.display().to_string()])
        .args(rt_args())
        .status()?;
    if !status.success() {
        return Err(failed(format!("timer baseline failed: {status}")));
    }
    HelperOutput::read(&timer_file)
}

/// The raw ping-pong of the case's sample sizes between two helper processes: its round
/// trips, ns.
fn ping_pong_baseline(case: &Case, work: &Path, cables: usize) -> Result<Vec<u64>, ToolError> {
    let (secs, rate) = (case.seconds.to_string(), case.rate_hz.to_string());
    let domain = format!("bench-pingpong-{}-{}", case.id(), std::process::id());
    let cables_arg = cables.to_string();
    let mut pong = spawn_helper(
        &[
            vec![
                "pong".to_string(),
                "--domain".into(),
                domain.clone(),
                "--cables".into(),
                cables_arg.clone(),
                "--wakeup".into(),
                case.wakeup.into(),
                "--rate".into(),
                rate.clone(),
            ],
            rt_args(),
        ]
        .concat(),
    )?;
    let ping_file = work.join(format!("{}-ping.json", case.id()));
    let ping_status = Command::new(me())
        .args([
            "ping",
            "--domain",
            &domain,
            "--cables",
            &cables_arg,
            "--wakeup",
            case.wakeup,
            "--rate",
            &rate,
            "--seconds",
            &secs,
        ])
        .args(["--out", &ping_file.display().to_string()])
        .args(rt_args())
        .status();
    // SAFETY: signalling our own child by its pid.
    unsafe { libc::kill(pong.id() as i32, libc::SIGTERM) };
    let _ = pong.wait();
    match ping_status {
        Ok(s) if s.success() => {}
        other => return Err(failed(format!("ping-pong baseline failed: {other:?}"))),
    }
    Ok(HelperOutput::read(&ping_file)?.samples_ns)
}

impl CaseResult {
    /// The case's figures from its baselines and its pipeline runs (quiet, under
    /// planning load, watched live).
    fn of(
        case: &Case,
        cables: usize,
        baselines: &Baselines,
        [quiet, loaded, viewed]: [&PipelineRun; 3],
        viewer_messages: u64,
        planning_load: u32,
        ethercat: Option<crate::ecat_bench::EthercatCase>,
    ) -> Self {
        let Baselines { timer, timer_missed, ipc, in_process } = baselines;
        // The baselines are samples, the pipeline's stages histograms already.
        let h = |v: &[u64]| histogram_of(v.iter().copied());
        let p = percentiles;
        let control = p(&quiet.stages.control);
        let jitter = p(&quiet.stages.servo_period_jitter);
        let ipc_p = p(&h(ipc));
        let timer_p = p(&h(timer));
        let loaded_control = p(&loaded.stages.control);
        let loaded_jitter = p(&loaded.stages.servo_period_jitter);
        let viewed_control = p(&viewed.stages.control);
        let (stages_ns, compute_pipeline_ns) = stage_percentiles(&quiet.stages);
        let compute_in_process_ns = in_process.iter().map(|(k, v)| (*k, p(&h(v)))).collect();
        let histograms = BTreeMap::from([
            ("control latency (pipeline)", quiet.stages.control.clone()),
            ("ping-pong round trip (baseline)", h(ipc)),
            ("servo period jitter (pipeline)", quiet.stages.servo_period_jitter.clone()),
            ("timer period jitter (baseline)", h(timer)),
            ("control latency, planning load", loaded.stages.control.clone()),
            ("control latency, live view", viewed.stages.control.clone()),
        ]);
        CaseResult {
            case: *case,
            cables,
            control_latency_ns: control,
            setpoint_latency_ns: p(&quiet.stages.setpoint),
            servo_period_jitter_ns: jitter,
            hardware_period_jitter_ns: p(&quiet.stages.hardware_period_jitter),
            baseline_ipc_ns: ipc_p,
            baseline_timer_jitter_ns: timer_p,
            stages_ns,
            compute_pipeline_ns,
            compute_in_process_ns,
            loaded_control_latency_ns: loaded_control,
            loaded_servo_period_jitter_ns: loaded_jitter,
            planning_load_ik_solves_per_task: planning_load,
            missed_ticks: quiet.missed_ticks,
            watchdog_trips: quiet.watchdog_trips,
            loaded_missed_ticks: loaded.missed_ticks,
            loaded_watchdog_trips: loaded.watchdog_trips,
            viewed_control_latency_ns: viewed_control,
            viewed_servo_period_jitter_ns: p(&viewed.stages.servo_period_jitter),
            viewed_missed_ticks: viewed.missed_ticks,
            viewed_watchdog_trips: viewed.watchdog_trips,
            viewer_messages,
            timer_missed_periods: *timer_missed,
            ethercat,
            ratios: Ratios {
                control_vs_ipc_p99: ratio(control.p99, ipc_p.p99),
                jitter_vs_timer_p99: ratio(jitter.p99, timer_p.p99),
                loaded_vs_quiet_control_p99: ratio(loaded_control.p99, control.p99),
                loaded_vs_quiet_jitter_p99: ratio(loaded_jitter.p99, jitter.p99),
                viewed_vs_quiet_control_p99: ratio(viewed_control.p99, control.p99),
            },
            histograms,
        }
    }
}

/// The quiet pipeline's stages (the control and setpoint paths, by step) and its
/// computations (PID, plant, IK), as percentiles.
type StagePercentiles = BTreeMap<&'static str, Percentiles>;
fn stage_percentiles(stages: &crate::stages::StageLatencies) -> (StagePercentiles, StagePercentiles) {
    let p = percentiles;
    let stages_ns = BTreeMap::from([
        ("control_1_sample_to_servo", p(&stages.sample_to_servo)),
        ("control_1a_hardware_read", p(&stages.hardware_read)),
        ("control_1b_handover", p(&stages.handover)),
        ("control_2_servo_compute", p(&stages.servo_compute)),
        ("control_3_command_to_applied", p(&stages.command_to_applied)),
        ("setpoint_1_planner_to_kinematics", p(&stages.planner_to_kinematics)),
        ("setpoint_2_ik_solve", p(&stages.ik_solve)),
        ("setpoint_3_kinematics_holdback", p(&stages.kinematics_holdback)),
        ("setpoint_4_kinematics_to_servo", p(&stages.kinematics_to_servo)),
    ]);
    let compute_pipeline_ns = BTreeMap::from([
        ("pid", p(&stages.servo_compute)),
        ("plant", p(&stages.plant_step)),
        ("ik", p(&stages.ik_solve)),
    ]);
    (stages_ns, compute_pipeline_ns)
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// The results as a markdown table (µm... µs), one row per case.
pub fn markdown(results: &[CaseResult]) -> String {
    let mut md = String::from(
        "| rate | N | wake-up | hardware | control p50 / p99 / max (µs) | ping-pong p99 | ratio (≤ 2) | servo jitter p99 | its sample clock's | timer jitter p99 | ratio (≤ 1.2) | setpoint p99 | loaded / quiet control p99 (≤ 1.1) | viewed / quiet control p99 (≤ 1.1) | EtherCAT frame / bare p99 (≤ 1.5) | missed / trips |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        md.push_str(&format!(
            "| {} Hz | {} | {} | {} | {} / {} / {} | {} | {:.2} | {} | {} | {} | {:.2} | {} | {:.2} | {:.2} ({} messages) | {} | {} / {} |\n",
            r.case.rate_hz,
            r.case.joints,
            r.case.wakeup,
            r.case.hal,
            us(r.control_latency_ns.p50),
            us(r.control_latency_ns.p99),
            us(r.control_latency_ns.max),
            us(r.baseline_ipc_ns.p99),
            r.ratios.control_vs_ipc_p99,
            us(r.servo_period_jitter_ns.p99),
            us(r.hardware_period_jitter_ns.p99),
            us(r.baseline_timer_jitter_ns.p99),
            r.ratios.jitter_vs_timer_p99,
            us(r.setpoint_latency_ns.p99),
            r.ratios.loaded_vs_quiet_control_p99,
            r.ratios.viewed_vs_quiet_control_p99,
            r.viewer_messages,
            r.ethercat.as_ref().map_or("-".into(), |e| format!("{:.2}", e.p99_ratio)),
            r.missed_ticks,
            r.watchdog_trips,
        ));
    }
    md
}

/// Percentile distribution plot (x: percentile on a "nines" scale, y: µs, log) of one
/// case's histograms.
pub fn plot(result: &CaseResult, path: &Path) -> Result<(), ToolError> {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (900, 540)).into_drawing_area();
    root.fill(&WHITE)?;
    let nines = |q: f64| -(1.0 - q).log10();
    let quantiles: Vec<f64> = (0..=400).map(|k| 1.0 - 10f64.powf(-(k as f64) / 100.0)).filter(|q| *q < 1.0).collect();
    let top = result.histograms.values().map(|h| h.max()).max().unwrap_or(1).max(1) as f64 / 1e3;
    let bottom = result
        .histograms
        .values()
        .filter(|h| !h.is_empty())
        .map(|h| h.value_at_quantile(0.0).max(100) as f64 / 1e3)
        .fold(f64::MAX, f64::min)
        .min(top / 10.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Latency distribution: {} Hz, N = {}, {} wake-up",
                result.case.rate_hz, result.case.joints, result.case.wakeup
            ),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..4.0, (bottom..top * 1.5).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc("µs")
        .x_labels(5)
        .x_label_formatter(&|x| format!("{:.3}", 100.0 * (1.0 - 10f64.powf(-x))))
        .draw()?;
    for (i, (name, h)) in result.histograms.iter().enumerate() {
        if h.is_empty() {
            continue;
        }
        let color = Palette99::pick(i).to_rgba();
        let points: Vec<(f64, f64)> =
            quantiles.iter().map(|&q| (nines(q), (h.value_at_quantile(q).max(1) as f64 / 1e3).max(bottom))).collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    Ok(root.present()?)
}

/// Cases of the cross product, in the order given.
pub fn cases(
    rates: &[u32],
    joints: &[usize],
    wakeups: &[&'static str],
    hals: &[&'static str],
    seconds: f64,
) -> Vec<Case> {
    let mut out = Vec::new();
    for &rate_hz in rates {
        for &n in joints {
            for &wakeup in wakeups {
                for &hal in hals {
                    out.push(Case { rate_hz, joints: n, wakeup, seconds, hal });
                }
            }
        }
    }
    out
}

/// MAX_CABLES bounds the joints a case may ask for.
pub fn check_joints(n: usize) -> Result<(), ToolError> {
    if n == 0 || 3 * n > MAX_CABLES {
        return Err(failed(format!("--joints = {n}: must be 1..={}", MAX_CABLES / 3)));
    }
    Ok(())
}
