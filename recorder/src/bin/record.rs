//! `cdhrm-record`: subscribes to every topic of a run and appends each sample to the run
//! log, woken every few samples (it drains everything queued; subscriber buffers hold
//! seconds). It is its own process, so the crash of a control process loses nothing that was
//! already published; it flushes after every wake-up, drains everything on SIGTERM, and a
//! restarted recorder starts a new log part with the topics' replayed history.

use cdhrm_recorder::log::{Header, Record, Writer};
use cdhrm_runtime::{init_logging, HealthReporter, RunArgs};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, CallbackProgression, Error, Inbox};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Health, PoseEstimate, ProcessKind, ProcessState, SensorFeedback, ServoStatus,
    SimTruth, TaskSetpoint,
};
use clap::Parser;
use std::io::BufWriter;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

#[derive(Parser)]
#[command(name = "cdhrm-record", version, about = "Records every topic of a run into a checksummed log")]
struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Log file to write.
    #[arg(long)]
    out: PathBuf,
}

/// A SIGKILLed recorder loses what it had not flushed; its restarted successor gets the
/// last HISTORY samples of every topic replayed, which must cover this plus its restart.
const FLUSH_EVERY: Duration = Duration::from_millis(20);

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("recorder failed: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(args: &Args) -> Result<(), Error> {
    let config = args.run.load_config()?;
    let domain = &args.run.domain;
    let node = node(domain, ProcessKind::Recorder.name())?;
    let feedback = Inbox::<SensorFeedback>::sparse(&node, domain, Topic::SensorFeedback)?;
    let truth = Inbox::<SimTruth>::sparse(&node, domain, Topic::SimTruth)?;
    let command = Inbox::<ActuatorCommand>::sparse(&node, domain, Topic::ActuatorCommand)?;
    let status = Inbox::<ServoStatus>::sparse(&node, domain, Topic::ServoStatus)?;
    let task = Inbox::<TaskSetpoint>::sparse(&node, domain, Topic::TaskSetpoint)?;
    let cable = Inbox::<CableSetpoint>::sparse(&node, domain, Topic::CableSetpoint)?;
    let pose = Inbox::<PoseEstimate>::sparse(&node, domain, Topic::PoseEstimate)?;
    let health_in = Inbox::<Health>::sparse(&node, domain, Topic::Health)?;
    let mut health = HealthReporter::new(&node, domain, ProcessKind::Recorder)?;

    let file = std::fs::File::create(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    let header = Header {
        software_version: env!("CARGO_PKG_VERSION").into(),
        format_version: 2,
        domain: domain.clone(),
        lockstep: args.run.lockstep,
        started_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()),
        config_toml: config.to_toml_string(),
    };
    let mut writer = Writer::new(BufWriter::with_capacity(1 << 20, file), &header)?;

    // Woken by the clock (every few feedback samples) and by health (rare, and what a
    // fault is told by); every other topic is drained on those wake-ups or at least every
    // FLUSH_EVERY. A wake-up per topic came every tick or two and took a core from the
    // lockstep loop.
    let waitset = cdhrm_shared::transport::waitset()?;
    let _guards =
        [waitset.attach_notification(feedback.listener())?, waitset.attach_notification(health_in.listener())?];

    macro_rules! drain {
        ($($inbox:ident),*) => {{
            let mut n = 0u64;
            $(
                $inbox.clear_notifications()?;
                while let Some(s) = $inbox.try_recv()? {
                    writer.record(&Record::from(&s))?;
                    n += 1;
                }
            )*
            n
        }};
    }

    let mut neighbours = cdhrm_shared::transport::NeighbourWatch::new(
        domain,
        &[
            ProcessKind::HalSim.name(),
            ProcessKind::Servo.name(),
            ProcessKind::Kinematics.name(),
            ProcessKind::Planner.name(),
        ],
    );
    health.publish(ProcessState::Ready, 0)?;
    info!(out = %args.out.display(), "recorder ready");
    let mut last_flush = Instant::now();
    while keep_running(&node) {
        waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, FLUSH_EVERY)?;
        let written = drain!(feedback, truth, command, status, task, cable, pose, health_in);
        // Flush what a wake-up brought (a SIGKILL then loses at most the samples still
        // queued, which the topics' history replays to a restarted recorder), and at
        // least every FLUSH_EVERY.
        if written > 0 || last_flush.elapsed() >= FLUSH_EVERY {
            writer.flush()?;
            last_flush = Instant::now();
        }
        for dead in neighbours.newly_dead() {
            // The log then shows where that process's samples end, and why.
            warn!("{dead} is dead (its node is gone)");
            health.sample.set_fault(cdhrm_shared::Fault::NeighbourDead);
            health.publish(ProcessState::Degraded, 0)?;
        }
    }
    // Stopping: take what is still queued, then flush.
    drain!(feedback, truth, command, status, task, cable, pose, health_in);
    writer.flush()?;
    health.publish(ProcessState::Stopping, 0)?;
    info!(frames = writer.frames, "recorder stopped");
    Ok(())
}
