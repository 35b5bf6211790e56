//! The recorder process: it subscribes to every topic of a run and appends each sample
//! to the run log, woken every few feedback samples (it drains everything queued;
//! subscriber buffers hold seconds). It is its own process, so the crash of a control
//! process loses nothing that was already published; it flushes after every wake-up,
//! drains everything when it stops, and a restarted recorder starts a new log part with
//! the topics' replayed history.

use crate::log::{Header, Record, Writer};
use cdhrm_runtime::{Flow, Process, Runtime};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{Error, Inbox};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Health, PoseEstimate, SensorFeedback, ServoStatus, SimTruth, TaskSetpoint,
};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};
use tracing::info;

/// A SIGKILLed recorder loses what it had not flushed; its restarted successor gets the
/// last HISTORY samples of every topic replayed, which must cover this plus its restart.
/// Without feedback (the clock stopped) the other topics are drained this often too.
const FLUSH_EVERY: Duration = Duration::from_millis(20);

/// One inbox per topic.
struct Inboxes {
    feedback: Inbox<SensorFeedback>,
    truth: Inbox<SimTruth>,
    command: Inbox<ActuatorCommand>,
    status: Inbox<ServoStatus>,
    task: Inbox<TaskSetpoint>,
    cable: Inbox<CableSetpoint>,
    pose: Inbox<PoseEstimate>,
    health: Inbox<Health>,
}

pub struct RecorderProcess {
    inboxes: Inboxes,
    writer: Writer<BufWriter<File>>,
    last_flush: Instant,
}

impl RecorderProcess {
    /// Subscribe to every topic and start the log at `out` with the run's header.
    pub fn new(rt: &mut Runtime, out: &Path) -> Result<Self, Error> {
        let (node, domain) = (&rt.node, &rt.domain);
        // Every topic is woken sparsely; this process waits on the clock's (feedback)
        // alone: a wake-up per topic came every tick or two and took a core from the
        // lockstep loop.
        let inboxes = Inboxes {
            feedback: Inbox::sparse(node, domain, Topic::SensorFeedback)?,
            truth: Inbox::sparse(node, domain, Topic::SimTruth)?,
            command: Inbox::sparse(node, domain, Topic::ActuatorCommand)?,
            status: Inbox::sparse(node, domain, Topic::ServoStatus)?,
            task: Inbox::sparse(node, domain, Topic::TaskSetpoint)?,
            cable: Inbox::sparse(node, domain, Topic::CableSetpoint)?,
            pose: Inbox::sparse(node, domain, Topic::PoseEstimate)?,
            health: Inbox::sparse(node, domain, Topic::Health)?,
        };
        let file = File::create(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
        let header = Header {
            software_version: env!("CARGO_PKG_VERSION").into(),
            format_version: 2,
            domain: domain.clone(),
            lockstep: rt.pacing.is_lockstep(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            config_toml: rt.config.to_toml_string(),
        };
        let writer = Writer::new(BufWriter::with_capacity(1 << 20, file), &header)?;
        info!(out = %out.display(), "recorder ready");
        Ok(Self { inboxes, writer, last_flush: Instant::now() })
    }

    /// Write every queued sample of every topic; how many.
    fn drain(&mut self) -> Result<u64, Error> {
        let Inboxes { feedback, truth, command, status, task, cable, pose, health } = &self.inboxes;
        let w = &mut self.writer;
        Ok(drain_into(feedback, w)?
            + drain_into(truth, w)?
            + drain_into(command, w)?
            + drain_into(status, w)?
            + drain_into(task, w)?
            + drain_into(cable, w)?
            + drain_into(pose, w)?
            + drain_into(health, w)?)
    }
}

fn drain_into<T>(inbox: &Inbox<T>, writer: &mut Writer<BufWriter<File>>) -> Result<u64, Error>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static,
    for<'a> Record: From<&'a T>,
{
    let mut n = 0;
    while let Some(s) = inbox.try_recv()? {
        writer.record(&Record::from(&s))?;
        n += 1;
    }
    Ok(n)
}

impl Process for RecorderProcess {
    fn step(&mut self, _rt: &mut Runtime) -> Result<Flow, Error> {
        self.inboxes.feedback.wait(FLUSH_EVERY)?;
        let written = self.drain()?;
        // Flush what a wake-up brought (a SIGKILL then loses at most the samples still
        // queued, which the topics' history replays to a restarted recorder), and at
        // least every FLUSH_EVERY.
        if written > 0 || self.last_flush.elapsed() >= FLUSH_EVERY {
            self.writer.flush()?;
            self.last_flush = Instant::now();
        }
        Ok(Flow::Continue)
    }

    fn tick(&self) -> u64 {
        0
    }

    /// Take what is still queued, then flush.
    fn stop(&mut self, _rt: &mut Runtime) -> Result<(), Error> {
        self.drain()?;
        self.writer.flush()?;
        info!(frames = self.writer.frames, "recorder stopped");
        Ok(())
    }
}
