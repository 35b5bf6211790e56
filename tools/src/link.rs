//! `cdhrm-bench link`: the task's setpoints across two hosts, against a raw Zenoh
//! ping-pong of the same bytes over the same link in the same run. The two hosts are two
//! network namespaces joined by a veth pair (root and `ip`); a bridge runs in each, and
//! this process, which shares the machine's shared memory with both, publishes
//! TaskSetpoints in the operator's domain at the clock's rate and receives them in the
//! base's. Figures: the round trip as the operator's bridge measures it (each setpoint
//! carries its send time, the base's bridge echoes it as it delivers the setpoint: one
//! clock), the one-way latency planner → base domain (one machine: one clock here too),
//! and the raw Zenoh round trip of a payload of the same size, same QoS, same config.

use crate::bench::{histogram_of, percentiles, Percentiles};
use crate::error::{context, failed, ToolError};
use crate::netns::TwoHosts;
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::hosts::LinkArgs;
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{node, Inbox, Outbox};
use cdhrm_shared::{LinkStatus, TaskSetpoint};
use serde::Serialize;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The bridges' port and the raw ping-pong's, on the operator's address.
const BRIDGE_PORT: u16 = 7447;
const RAW_PORT: u16 = 7448;
/// The link must come up within this.
const LINK_DEADLINE: Duration = Duration::from_secs(30);

#[derive(Debug, Clone, Serialize)]
pub struct LinkBench {
    pub seconds: f64,
    pub rate_hz: u32,
    /// Bytes on the wire per setpoint: the bridge's header and the sample (plus the 8
    /// bytes of its send time, which the raw ping carries too).
    pub payload_bytes: usize,
    /// Task setpoints sent, and received in the base's domain.
    pub sent: u64,
    pub received: u64,
    /// Round trip through both bridges, as the operator's bridge measured it, ns.
    pub bridge_round_trip_ns: RoundTrip,
    /// One way, this process's publish in the operator's domain to its receive in the
    /// base's (one machine, one clock), ns.
    pub one_way_ns: Percentiles,
    /// Raw Zenoh ping-pong of as many bytes over the same link, ns.
    pub raw_round_trip_ns: Percentiles,
    /// bridge p99 / raw p99 (the target: <= 1.5).
    pub p99_ratio: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct RoundTrip {
    pub p50: u64,
    pub p99: u64,
    pub max: u64,
    pub count: u64,
}

pub fn bench(bin_dir: &Path, seconds: f64, rate_hz: u32, work: &Path) -> Result<LinkBench, ToolError> {
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    let hosts = TwoHosts::create("bench").map_err(context("two hosts need network namespaces (root and ip)"))?;
    let link = format!("bench-link-{}", std::process::id());
    let (count, one_way, last) = bridged_stream(bin_dir, &hosts, &link, work, seconds, rate_hz)?;
    let payload_bytes = payload_bytes();
    let raw = raw_ping_pong(bin_dir, &hosts, &link, work, (seconds, rate_hz, payload_bytes))?;
    let raw_round_trip_ns = percentiles(&histogram_of(raw));
    let bridge_round_trip_ns = RoundTrip {
        p50: last.round_trip_p50_ns,
        p99: last.round_trip_p99_ns,
        max: last.round_trip_max_ns,
        count: last.round_trips,
    };
    Ok(LinkBench {
        seconds,
        rate_hz,
        payload_bytes,
        sent: count,
        received: one_way.len() as u64,
        p99_ratio: bridge_round_trip_ns.p99 as f64 / raw_round_trip_ns.p99.max(1) as f64,
        bridge_round_trip_ns,
        one_way_ns: percentiles(&histogram_of(one_way)),
        raw_round_trip_ns,
    })
}

/// The two bridges between the hosts, and through them a stream of task setpoints at
/// `rate_hz` for `seconds`, each timed from its publish on the operator's side to its
/// receive on the base's: how many were sent, the one-way times, ns, and the operator's
/// bridge's last status (its round trips).
fn bridged_stream(
    bin_dir: &Path,
    hosts: &TwoHosts,
    link: &str,
    work: &Path,
    seconds: f64,
    rate_hz: u32,
) -> Result<(u64, Vec<u64>, LinkStatus), ToolError> {
    let (operator_domain, base_domain) = (format!("{link}-operator"), format!("{link}-base"));
    let bridge = bin_dir.join("cdhrm-bridge");
    let endpoint = |port: u16| format!("tcp/{}:{port}", hosts.operator_ip);
    let bridge_args = |domain: &str, host: &str, option: &str, port: u16| -> Vec<String> {
        ["--domain", domain, "--host", host, "--link", link, option, &endpoint(port)].map(String::from).to_vec()
    };
    let operator_bridge = TwoHosts::spawn(
        &hosts.operator,
        &bridge,
        &bridge_args(&operator_domain, "operator", "--listen", BRIDGE_PORT),
        &work.join("bridge-operator.log"),
    )?;
    let base_bridge = TwoHosts::spawn(
        &hosts.base,
        &bridge,
        &bridge_args(&base_domain, "base", "--connect", BRIDGE_PORT),
        &work.join("bridge-base.log"),
    )?;

    let operator = node(&operator_domain, "bench-planner")?;
    let base = node(&base_domain, "bench-kinematics")?;
    let status = Inbox::<LinkStatus>::polled(&operator, &operator_domain, Topic::Link)?;
    let task_out = Outbox::<TaskSetpoint>::new(&operator, &operator_domain, Topic::TaskSetpoint)?;
    let task_in = Inbox::<TaskSetpoint>::polled(&base, &base_domain, Topic::TaskSetpoint)?;
    let newest = |status: &Inbox<LinkStatus>| -> Result<Option<LinkStatus>, ToolError> {
        let mut newest = None;
        while let Some(s) = status.try_recv()? {
            newest = Some(s);
        }
        Ok(newest)
    };
    let deadline = Instant::now() + LINK_DEADLINE;
    let mut up = false;
    while !up {
        up = newest(&status)?.map_or(up, |s| s.link_up == 1);
        if Instant::now() > deadline {
            return Err(failed(format!(
                "the bridges' link did not come up within {LINK_DEADLINE:?} (see {})",
                work.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (count, one_way) = stream_setpoints(&task_out, &task_in, seconds, rate_hz)?;
    // The operator's bridge publishes its figures every 50 ms.
    std::thread::sleep(Duration::from_millis(120));
    let last = newest(&status)?.ok_or_else(|| failed("no link status at the end"))?;
    base_bridge.stop()?;
    operator_bridge.stop()?;
    Ok((count, one_way, last))
}

/// The stream, paced by the clock's period; each setpoint received on the base's side
/// timed against its publish time: how many were sent, and the one-way times, ns.
fn stream_setpoints(
    task_out: &Outbox<TaskSetpoint>,
    task_in: &Inbox<TaskSetpoint>,
    seconds: f64,
    rate_hz: u32,
) -> Result<(u64, Vec<u64>), ToolError> {
    let period = Duration::from_secs_f64(1.0 / rate_hz as f64);
    let count = (seconds * rate_hz as f64).round() as u64;
    let mut one_way = Vec::with_capacity(count as usize);
    let start = Instant::now();
    let receive = |one_way: &mut Vec<u64>| -> Result<(), ToolError> {
        while let Some(s) = task_in.try_recv()? {
            one_way.push(monotonic_ns().saturating_sub(s.planner_published_ns));
        }
        Ok(())
    };
    for k in 0..count {
        let due = start + period * k as u32;
        while Instant::now() < due {
            receive(&mut one_way)?;
            std::thread::sleep(Duration::from_micros(50));
        }
        let point = TaskSetpoint {
            tick: k,
            planner_published_ns: monotonic_ns(),
            position: [0.8, 0.0, 0.0],
            ..TaskSetpoint::zeroed()
        };
        task_out.send(&point)?;
    }
    let drain_until = Instant::now() + Duration::from_secs(2);
    while (one_way.len() as u64) < count && Instant::now() < drain_until {
        receive(&mut one_way)?;
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok((count, one_way))
}

/// The raw Zenoh ping-pong over the same link, of as many bytes at the same rate: its
/// round trips, ns.
fn raw_ping_pong(
    bin_dir: &Path,
    hosts: &TwoHosts,
    link: &str,
    work: &Path,
    (seconds, rate_hz, payload_bytes): (f64, u32, usize),
) -> Result<Vec<u64>, ToolError> {
    let endpoint = |port: u16| format!("tcp/{}:{port}", hosts.operator_ip);
    let raw_out = work.join("raw.json");
    let pong = TwoHosts::spawn(
        &hosts.base,
        &bin_dir.join("cdhrm-bench"),
        &["zenoh-pong".into(), "--connect".into(), endpoint(RAW_PORT), "--key".into(), link.to_string()],
        &work.join("pong.log"),
    )?;
    let ping_args: Vec<String> = vec![
        "zenoh-ping".into(),
        "--listen".into(),
        endpoint(RAW_PORT),
        "--key".into(),
        link.to_string(),
        "--rate".into(),
        rate_hz.to_string(),
        "--seconds".into(),
        seconds.to_string(),
        "--bytes".into(),
        payload_bytes.to_string(),
        "--out".into(),
        raw_out.display().to_string(),
    ];
    let ping = TwoHosts::spawn(&hosts.operator, &bin_dir.join("cdhrm-bench"), &ping_args, &work.join("ping.log"))?;
    let status_code = ping.wait()?;
    pong.stop().ok();
    if !status_code.success() {
        return Err(failed(format!("the raw ping exited {status_code} (see {})", work.join("ping.log").display())));
    }
    Ok(crate::bench::HelperOutput::read(&raw_out)?.samples_ns)
}

/// A TaskSetpoint on the wire: the bridge's header and the sample, plus its send time.
pub fn payload_bytes() -> usize {
    cdhrm_bridge::wire::HEADER_BYTES + std::mem::size_of::<TaskSetpoint>() + 8
}

/// The raw Zenoh session of the ping-pong: the bridge's own config (peer mode, no
/// scouting, this endpoint only).
fn session(listen: Option<String>, connect: Option<String>) -> Result<zenoh::Session, ToolError> {
    let args = LinkArgs::tcp(listen, connect);
    let config = cdhrm_bridge::link::zenoh_config(&args)?;
    Ok(zenoh::open(config).wait()?)
}

/// A publisher of the bridge's timed stream's QoS.
fn publisher(session: &zenoh::Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>, ToolError> {
    use zenoh::qos::{CongestionControl, Priority};
    Ok(session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .priority(Priority::RealTime)
        .express(true)
        .wait()?)
}

/// The ping: `bytes`-long payloads at `rate_hz` for `seconds` (after the first pong),
/// each with its send time in its first 8 bytes; round trips in ns.
pub fn zenoh_ping(listen: &str, key: &str, rate_hz: u32, seconds: f64, bytes: usize) -> Result<Vec<u64>, ToolError> {
    let session = session(Some(listen.into()), None)?;
    let out = publisher(&session, format!("bench/{key}/ping"))?;
    let trips = Arc::new(Mutex::new(Vec::new()));
    let _pongs = {
        let trips = trips.clone();
        session
            .declare_subscriber(format!("bench/{key}/pong"))
            .callback(move |pong| {
                let now = monotonic_ns();
                let bytes = pong.payload().to_bytes();
                if let Some(sent) = bytes.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()) {
                    let _ = trips.lock().map(|mut t| t.push(now.saturating_sub(u64::from_le_bytes(sent))));
                }
            })
            .wait()?
    };
    let mut payload = vec![0u8; bytes.max(8)];
    let deadline = Instant::now() + LINK_DEADLINE;
    // Until the pong answers (its session and subscriber are up).
    while trips.lock().map_err(|_| failed("the ping's receiver panicked"))?.is_empty() {
        if Instant::now() > deadline {
            return Err(failed(format!("no pong within {LINK_DEADLINE:?}")));
        }
        payload[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
        out.put(payload.clone()).wait()?;
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    trips.lock().map_err(|_| failed("the ping's receiver panicked"))?.clear();
    let period = Duration::from_secs_f64(1.0 / rate_hz as f64);
    let count = (seconds * rate_hz as f64).round() as u64;
    let start = Instant::now();
    for k in 0..count {
        let due = start + period * k as u32;
        while Instant::now() < due {
            std::thread::sleep(Duration::from_micros(50));
        }
        payload[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
        out.put(payload.clone()).wait()?;
    }
    std::thread::sleep(Duration::from_millis(500));
    let trips = trips.lock().map_err(|_| failed("the ping's receiver panicked"))?.clone();
    Ok(trips)
}

/// The pong: every ping back as it came, until killed (SIGTERM).
pub fn zenoh_pong(connect: &str, key: &str) -> Result<(), ToolError> {
    let session = session(None, Some(connect.into()))?;
    let back = publisher(&session, format!("bench/{key}/pong"))?;
    let pings = session.declare_subscriber(format!("bench/{key}/ping")).wait()?;
    while let Ok(ping) = pings.recv() {
        back.put(ping.payload().clone()).wait()?;
    }
    Err(failed("the ping subscription ended"))
}

pub fn markdown(b: &LinkBench) -> String {
    let ms = |ns: u64| ns as f64 * 1e-6;
    format!(
        "| path ({} B a setpoint, {} Hz, {} s) | p50 | p99 | max | count |\n|---|---|---|---|---|\n\
         | task setpoints' round trip through both bridges | {:.3} ms | {:.3} ms | {:.3} ms | {} |\n\
         | raw Zenoh ping-pong, same bytes, same link | {:.3} ms | {:.3} ms | {:.3} ms | {} |\n\
         | one way, planner's domain → base's domain | {:.3} ms | {:.3} ms | {:.3} ms | {} |\n\n\
         p99 ratio, bridges / raw Zenoh: **{:.2}** (target <= 1.5); setpoints received {} of {}.\n",
        b.payload_bytes,
        b.rate_hz,
        b.seconds,
        ms(b.bridge_round_trip_ns.p50),
        ms(b.bridge_round_trip_ns.p99),
        ms(b.bridge_round_trip_ns.max),
        b.bridge_round_trip_ns.count,
        ms(b.raw_round_trip_ns.p50),
        ms(b.raw_round_trip_ns.p99),
        ms(b.raw_round_trip_ns.max),
        b.raw_round_trip_ns.count,
        ms(b.one_way_ns.p50),
        ms(b.one_way_ns.p99),
        ms(b.one_way_ns.max),
        b.one_way_ns.count,
        b.p99_ratio,
        b.received,
        b.sent
    )
}

/// `cdhrm-bench link --task`: the same task in real time on one host and split across
/// the two, each part in its own namespace, only the link between them.
#[derive(Debug, Clone, Serialize)]
pub struct TaskAcross {
    /// The task's options as given to both runs (none: the prototype writing "ZJU").
    pub task: Vec<String>,
    pub one_host: TaskFigures,
    pub two_hosts: TaskFigures,
    /// Two hosts' largest cable RMSE / one host's (the target: within 10 %).
    pub rmse_ratio: f64,
    /// The task setpoints' round trip across the link, as the operator's bridge timed it.
    pub round_trip_p50_ms: f64,
    pub round_trip_p99_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TaskFigures {
    pub exit_code: Option<i32>,
    pub max_cable_rmse_m: f64,
    pub ee_error_truth_rms_m: f64,
    pub watchdog_trips: u64,
    pub missed_ticks: u64,
    pub hold_ticks_in_task: u64,
    pub task_ticks: u64,
}

impl TaskFigures {
    fn of(exit_code: Option<i32>, s: &cdhrm_report::Summary) -> Self {
        Self {
            exit_code,
            max_cable_rmse_m: s.max_cable_rmse_m,
            ee_error_truth_rms_m: s.ee_error_truth_rms_m,
            watchdog_trips: s.watchdog_trips,
            missed_ticks: s.missed_ticks,
            hold_ticks_in_task: s.hold_ticks_in_task,
            task_ticks: s.task_ticks,
        }
    }
}

/// Run `task` (launcher options) in real time on one host, then across two, under `work`.
pub fn task_across(bin_dir: &Path, work: &Path, task: &[String]) -> Result<TaskAcross, ToolError> {
    std::fs::create_dir_all(work).map_err(context(work.display()))?;
    for dir in ["one", "two", "two-base"] {
        let _ = std::fs::remove_dir_all(work.join(dir));
    }
    let id = std::process::id();
    let one = std::process::Command::new(bin_dir.join("cdhrm-launch"))
        .args(["--bin-dir", &bin_dir.display().to_string(), "--runs-dir", &work.display().to_string()])
        .args(["--run-id", "one", "--domain", &format!("bench-task-one-{id}")])
        .args(task)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(work.join("one.launch.log"))?)
        .status()
        .map_err(context("cdhrm-launch"))?;

    let hosts = TwoHosts::create("task").map_err(context("two hosts need network namespaces (root and ip)"))?;
    let link = format!("bench-task-{id}");
    let mut operator = hosts.launch_part("operator", bin_dir, work, "two", &link, task)?;
    let mut base = hosts.launch_part("base", bin_dir, work, "two", &link, task)?;
    let deadline = Instant::now() + Duration::from_secs(600);
    let (operator_exit, base_exit) = (operator.wait_until(deadline), base.wait_until(deadline));
    drop(hosts);
    let summary = |dir: &str| {
        cdhrm_report::read_summary(&work.join(dir))
            .map_err(context(format!("{dir}'s report (see {})", work.join(format!("{dir}.launch.log")).display())))
    };
    let (one_summary, two_summary) = (summary("one")?, summary("two")?);
    let link_figures = two_summary.link.as_ref();
    let mut two_hosts = TaskFigures::of(operator_exit, &two_summary);
    // The base's part ends on its own code (a restart there shows only in it).
    two_hosts.exit_code = match (operator_exit, base_exit) {
        (Some(o), Some(b)) => Some(o.max(b)),
        _ => None,
    };
    Ok(TaskAcross {
        task: task.to_vec(),
        rmse_ratio: two_summary.max_cable_rmse_m / one_summary.max_cable_rmse_m.max(f64::MIN_POSITIVE),
        round_trip_p50_ms: link_figures.map_or(f64::NAN, |l| l.round_trip_p50_ms),
        round_trip_p99_ms: link_figures.map_or(f64::NAN, |l| l.round_trip_p99_ms),
        one_host: TaskFigures::of(one.code(), &one_summary),
        two_hosts,
    })
}

pub fn task_markdown(t: &TaskAcross) -> String {
    let row = |name: &str, f: &TaskFigures| {
        format!(
            "| {name} | {} | {:.2} µm | {:.2} mm | {} | {} | {} | {} |\n",
            f.exit_code.map_or("killed".to_string(), |c| c.to_string()),
            f.max_cable_rmse_m * 1e6,
            f.ee_error_truth_rms_m * 1e3,
            f.watchdog_trips,
            f.missed_ticks,
            f.hold_ticks_in_task,
            f.task_ticks
        )
    };
    let task = if t.task.is_empty() { "the prototype writing \"ZJU\"".to_string() } else { t.task.join(" ") };
    format!(
        "Real time, {task}:\n\n| run | exit | max cable RMSE | tip error (truth, RMS) | watchdog trips | missed \
         ticks | hold ticks in the task | task ticks |\n|---|---|---|---|---|---|---|---|\n{}{}\n\
         Cable RMSE two hosts / one: **{:.3}** (target within 10 %); task setpoints' round trip across the link \
         p50 {:.2} ms, p99 {:.2} ms.\n",
        row("one host", &t.one_host),
        row("two hosts (veth link)", &t.two_hosts),
        t.rmse_ratio,
        t.round_trip_p50_ms,
        t.round_trip_p99_ms
    )
}
