//! `cdhrm-bench sweep`: other arms and tasks, lockstep (see `cdhrm_tools::sweep`).
//! `cdhrm-bench soak`: one long real-time run (see `cdhrm_tools::soak`).
//! `cdhrm-bench latency`: the pipeline's latencies and jitter in real time, against a raw
//! iceoryx2 ping-pong, a bare timer and the in-process cost of the same work, measured in
//! the same run (see `cdhrm_tools::bench`). Writes JSON, a markdown table and SVG plots.

use cdhrm_shared::transport::Wakeup;
use cdhrm_tools::bench::{self, HelperOutput};
use cdhrm_tools::error::{context, failed, ToolError};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "cdhrm-bench",
    version,
    about = "Benchmarks of the cdhrm pipeline: latency (real time), sweep (other arms and tasks, lockstep)"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Measure every case of RATE x JOINTS x WAKEUP (each a comma-separated list).
    Latency {
        /// Seconds of each measurement (timer, ping-pong, pipeline).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Clock rates, Hz.
        #[arg(long, value_delimiter = ',', default_value = "1000")]
        rate: Vec<u32>,
        /// Joint counts.
        #[arg(long, value_delimiter = ',', default_value = "5")]
        joints: Vec<usize>,
        /// Wake-up mechanisms of the servo and hal-sim (and the ping-pong).
        #[arg(long, value_delimiter = ',', value_enum, default_value = "event")]
        wakeup: Vec<Wakeup>,
        /// Hardware backends: `sim`, `ethercat` (the simulated arm behind emulated
        /// EPOS4 drives on a veth pair: root).
        #[arg(long, value_delimiter = ',', default_value = "sim", value_parser = ["sim", "ethercat"])]
        hal: Vec<String>,
        /// Extra cold IK solves per task point in the loaded run.
        #[arg(long, default_value_t = 50)]
        planning_load: u32,
        /// The results as JSON; the markdown table and the plots go beside it.
        #[arg(long)]
        json: PathBuf,
    },
    /// The EtherCAT master against the emulated drives of each arm on a veth pair (root):
    /// its frame round trips and missed cycles at the clock's rate, against a bare
    /// raw-socket ping-pong on the same wire in the same run.
    Ethercat {
        /// Seconds of each measurement (ping-pong, master).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Joint counts (3 drives each).
        #[arg(long, value_delimiter = ',', default_value = "5,16")]
        joints: Vec<usize>,
        /// Clock rate, Hz.
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// The results as JSON; the markdown table beside it.
        #[arg(long)]
        json: PathBuf,
    },
    /// One long real-time run at 1 kHz, N = 5, event wake-up, after a bare timer baseline
    /// (up to 5 min): missed ticks, watchdog trips, holds, memory of every process, the log
    /// and the report.
    Soak {
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// The result as JSON; the markdown paragraph goes beside it.
        #[arg(long, default_value = "runs/bench/soak.json")]
        json: PathBuf,
    },
    /// Lockstep runs of other arms (N = JOINTS, plus an 8-joint arm of other geometry)
    /// and tasks (two texts, a circle, a line set, the paper's sets on the prototype).
    Sweep {
        #[arg(long, value_delimiter = ',', default_value = "3,4,5,6,8,10,12,16")]
        joints: Vec<usize>,
        /// Long arms of the prototype's geometry, writing "Z" with cables stiff enough
        /// not to buckle (`--long-joints` alone: none).
        #[arg(long, value_delimiter = ',', num_args = 0.., default_value = "24,32,48,64")]
        long_joints: Vec<usize>,
        /// Only these tasks (default: each arm's every task).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<cdhrm_tools::sweep::Task>,
        /// The results as JSON; the markdown table goes beside it, the runs into
        /// JSON's stem + `.runs/` (each with its report, summary and plots; the run log and
        /// channels.csv are removed once read).
        #[arg(long, default_value = "runs/bench/sweep.json")]
        json: PathBuf,
    },
    /// Follow-the-leader through generated clutter (bent pipes, plate openings, post
    /// slaloms), PATHS scenes per N from SEED, each in lockstep on the insertion stage and
    /// on a fixed base: success, shape deviation, least clearance, solve time per tick.
    Clutter {
        #[arg(long, value_delimiter = ',', default_value = "5,10,16")]
        joints: Vec<usize>,
        /// Scenes per N (the kinds in turn).
        #[arg(long, default_value_t = 40)]
        paths: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The results as JSON; the markdown table beside it, the runs into JSON's stem +
        /// `.runs/`.
        #[arg(long, default_value = "runs/bench/clutter.json")]
        json: PathBuf,
    },
    /// The task's setpoints across two hosts (two network namespaces and a veth pair: as
    /// root) through both bridges, against a raw Zenoh ping-pong of the same bytes over
    /// the same link, in the same run.
    Link {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Setpoints a second (the clock's rate).
        #[arg(long, default_value_t = 1000)]
        rate: u32,
        /// The result as JSON; the markdown table goes beside it.
        #[arg(long, default_value = "runs/bench/link.json")]
        json: PathBuf,
        /// Instead of the ping-pong: run a task in real time on one host and then across
        /// the two, and compare (cable RMSE, watchdog trips, holds). The launcher's task
        /// options follow `--`, e.g. `-- --config arm.toml --text OK` (none: "ZJU").
        #[arg(long)]
        task: bool,
        #[arg(last = true)]
        task_options: Vec<String>,
    },
    /// (helper) The ping side of the raw Zenoh baseline.
    #[command(hide = true)]
    ZenohPing {
        #[arg(long)]
        listen: String,
        #[arg(long)]
        key: String,
        #[arg(long)]
        rate: u32,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        bytes: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// (helper) The pong side of the raw Zenoh baseline.
    #[command(hide = true)]
    ZenohPong {
        #[arg(long)]
        connect: String,
        #[arg(long)]
        key: String,
    },
    /// (helper) A bare timer loop.
    #[command(hide = true)]
    Timer {
        #[arg(long)]
        rate: u32,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        rt: Realtime,
    },
    /// (helper) The ping side of the IPC baseline.
    #[command(hide = true)]
    Ping {
        #[arg(long)]
        domain: String,
        #[arg(long)]
        cables: usize,
        #[arg(long, value_enum)]
        wakeup: Wakeup,
        #[arg(long)]
        rate: u32,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        rt: Realtime,
    },
    /// (helper) The pong side of the IPC baseline.
    #[command(hide = true)]
    Pong {
        #[arg(long)]
        domain: String,
        #[arg(long)]
        cables: usize,
        #[arg(long, value_enum)]
        wakeup: Wakeup,
        /// The ping's rate, Hz (a spinning pong sleeps until just before each is due).
        #[arg(long)]
        rate: u32,
        #[command(flatten)]
        rt: Realtime,
    },
}

#[derive(clap::Args)]
struct Realtime {
    #[arg(long)]
    rt_priority: Option<i32>,
    #[arg(long)]
    cpu: Option<usize>,
}

fn main() -> ExitCode {
    cdhrm_runtime::init_logging();
    match run(Cli::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cdhrm-bench: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(command: Cmd) -> Result<(), ToolError> {
    match command {
        Cmd::Latency { seconds, rate, joints, wakeup, hal, planning_load, json } => {
            latency(seconds, &rate, &joints, &wakeup, &hal, planning_load, &json)
        }
        Cmd::Ethercat { seconds, joints, rate, json } => ethercat(seconds, &joints, rate, &json),
        Cmd::Soak { minutes, json } => {
            if !(minutes.is_finite() && minutes * 60.0 >= 30.0) {
                return Err(failed(format!("--minutes = {minutes}: must be at least 0.5")));
            }
            let work = json.with_extension("runs");
            eprintln!("soaking {minutes} min at 1 kHz (after a bare timer baseline)");
            let soak = cdhrm_tools::soak::soak(minutes * 60.0, &work)?;
            write_results(&json, serde_json::to_string_pretty(&soak), cdhrm_tools::soak::markdown(&soak), "")
        }
        Cmd::Clutter { joints, paths, seed, json } => {
            for &n in &joints {
                bench::check_joints(n)?;
            }
            create_parent(&json)?;
            let results = cdhrm_tools::clutter::clutter(&bin_dir(), &joints, paths, seed, &json)?;
            let failed_follow = results.iter().filter(|r| r.base == "follow" && !r.succeeded()).count();
            eprintln!("wrote {} ({failed_follow} follow-the-leader cases did not succeed)", json.display());
            if failed_follow > 0 {
                return Err(failed(format!("{failed_follow} follow-the-leader cases did not succeed")));
            }
            Ok(())
        }
        Cmd::Sweep { joints, long_joints, tasks, json } => {
            for &n in joints.iter().chain(&long_joints) {
                bench::check_joints(n)?;
            }
            create_parent(&json)?;
            let results = cdhrm_tools::sweep::sweep(&bin_dir(), &joints, &long_joints, &tasks, &json)?;
            let unfinished = results.iter().filter(|r| r.exit_code != Some(0)).count();
            eprintln!("wrote {} ({unfinished} of {} cases did not finish with exit 0)", json.display(), results.len());
            if unfinished > 0 {
                return Err(failed(format!("{unfinished} sweep cases did not finish with exit 0")));
            }
            Ok(())
        }
        Cmd::Link { seconds, rate, json, task, task_options } => {
            if !(seconds.is_finite() && seconds > 0.0) || rate == 0 {
                return Err(failed(format!("--seconds = {seconds}, --rate = {rate}: both must be positive")));
            }
            create_parent(&json)?;
            let work = json.with_extension("runs");
            let (md, json_text) = if task {
                let result = cdhrm_tools::link::task_across(&bin_dir(), &work, &task_options)?;
                (cdhrm_tools::link::task_markdown(&result), serde_json::to_string_pretty(&result))
            } else {
                let result = cdhrm_tools::link::bench(&bin_dir(), seconds, rate, &work)?;
                (cdhrm_tools::link::markdown(&result), serde_json::to_string_pretty(&result))
            };
            write_results(&json, json_text, md, "")
        }
        Cmd::ZenohPing { listen, key, rate, seconds, bytes, out } => {
            let samples_ns = cdhrm_tools::link::zenoh_ping(&listen, &key, rate, seconds, bytes)?;
            HelperOutput { samples_ns, overruns: 0 }.write(&out)
        }
        Cmd::ZenohPong { connect, key } => cdhrm_tools::link::zenoh_pong(&connect, &key),
        Cmd::Timer { rate, seconds, out, rt } => {
            cdhrm_runtime::apply_realtime("bench-timer", rt.rt_priority, rt.cpu);
            let (samples_ns, overruns) = bench::timer_loop(rate, seconds);
            HelperOutput { samples_ns, overruns }.write(&out)
        }
        Cmd::Ping { domain, cables, wakeup, rate, seconds, out, rt } => {
            cdhrm_runtime::apply_realtime("bench-ping", rt.rt_priority, rt.cpu);
            let samples_ns = bench::ping(&domain, rate, seconds, cables, wakeup)?;
            HelperOutput { samples_ns, overruns: 0 }.write(&out)
        }
        Cmd::Pong { domain, cables, wakeup, rate, rt } => {
            cdhrm_runtime::apply_realtime("bench-pong", rt.rt_priority, rt.cpu);
            bench::pong(&domain, cables, wakeup, rate)
        }
    }
}

/// The directory this binary is in (the helpers and the pipeline's binaries beside it).
fn bin_dir() -> PathBuf {
    std::env::current_exe().ok().and_then(|p| p.parent().map(PathBuf::from)).unwrap_or_default()
}

fn create_parent(json: &Path) -> Result<(), ToolError> {
    match json.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => std::fs::create_dir_all(dir).map_err(context(dir.display())),
        None => Ok(()),
    }
}

/// The results as `json` (`json_text`) and beside it as markdown (`md`, also printed);
/// `also` names further files written.
fn write_results(json: &Path, json_text: serde_json::Result<String>, md: String, also: &str) -> Result<(), ToolError> {
    print!("{md}");
    std::fs::write(json, json_text?).map_err(context(json.display()))?;
    std::fs::write(json.with_extension("md"), md)?;
    eprintln!("wrote {} (and .md{also})", json.display());
    Ok(())
}

fn check_seconds(seconds: f64) -> Result<(), ToolError> {
    match seconds.is_finite() && seconds >= 1.0 {
        true => Ok(()),
        false => Err(failed(format!("--seconds = {seconds}: must be at least 1"))),
    }
}

/// `latency`: every case of rates × arms × wake-ups × hardware, as JSON, markdown and a
/// plot per case.
fn latency(
    seconds: f64,
    rate: &[u32],
    joints: &[usize],
    wakeup: &[Wakeup],
    hal: &[String],
    planning_load: u32,
    json: &Path,
) -> Result<(), ToolError> {
    check_seconds(seconds)?;
    if let Some(r) = rate.iter().find(|r| !(100..=10_000).contains(*r)) {
        return Err(failed(format!("--rate = {r}: must be 100..=10000 Hz")));
    }
    for &n in joints {
        bench::check_joints(n)?;
    }
    let wakeups: Vec<&'static str> = wakeup.iter().map(|w| w.as_str()).collect();
    let work = json.with_extension("runs");
    let mut results = Vec::new();
    let hals: Vec<&'static str> = hal.iter().map(|h| if h == "ethercat" { "ethercat" } else { "sim" }).collect();
    let cases = bench::cases(rate, joints, &wakeups, &hals, seconds);
    let mut steps = cdhrm_launcher::progress::Steps::new("latency case", cases.len());
    for case in cases {
        steps.begin(&format!(
            "{} Hz, N = {}, {} wake-up, {} ({} s each of 5 parts)",
            case.rate_hz, case.joints, case.wakeup, case.hal, seconds
        ));
        results.push(bench::measure(&case, &work, planning_load)?);
        steps.end("");
    }
    steps.finish();
    for r in &results {
        let svg = json.with_file_name(format!(
            "{}-{}hz-n{}-{}-{}.svg",
            json.file_stem().and_then(|s| s.to_str()).unwrap_or("latency"),
            r.case.rate_hz,
            r.case.joints,
            r.case.wakeup,
            r.case.hal
        ));
        bench::plot(r, &svg)?;
    }
    let machine = serde_json::json!({
        "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "kernel": std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default().trim(),
    });
    let doc = serde_json::json!({ "machine": machine, "configurations": results });
    write_results(json, serde_json::to_string_pretty(&doc), bench::markdown(&results), ", .svg plots")
}

/// `ethercat`: the master's frames over the veth pair for each arm, as JSON and markdown.
fn ethercat(seconds: f64, joints: &[usize], rate: f64, json: &Path) -> Result<(), ToolError> {
    check_seconds(seconds)?;
    if !(rate.is_finite() && (100.0..=10_000.0).contains(&rate)) {
        return Err(failed(format!("--rate = {rate}: must be 100..=10000 Hz")));
    }
    for &n in joints {
        bench::check_joints(n)?;
    }
    let work = json.with_extension("runs");
    let mut cases = Vec::new();
    for &n in joints {
        eprintln!("EtherCAT, N = {n} ({} drives), {rate} Hz, {seconds} s each part", 3 * n);
        cases.push(cdhrm_tools::ecat_bench::measure(&bin_dir(), &work, n, rate, seconds)?);
    }
    write_results(json, serde_json::to_string_pretty(&cases), cdhrm_tools::ecat_bench::markdown(&cases), "")
}
