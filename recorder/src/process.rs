//! The recorder process: it subscribes to every topic of a run and appends each sample
//! to the run log, woken every few feedback samples (it drains everything queued;
//! subscriber buffers hold seconds). It is its own process, so the crash of a control
//! process loses nothing that was already published; it flushes after every wake-up,
//! drains everything when it stops, and a restarted recorder starts a new log part with
//! the topics' replayed history.
//!
//! A write error (disk full, permission lost, I/O error, or the log file removed with
//! its directory) is a named stop, not a panic: the recorder logs the path and the OS
//! error, reports `Fault::LogWrite` with the error number in its Health (the launcher
//! holds and stops the arm, and can say why even when this process's own log file cannot
//! be written either), and exits with `Exit::LogLost`. A log file removed under it (its
//! directory deleted) is not lost: the open file still holds every byte, and the
//! recorder writes it back at its path and goes on.

use cdhrm_runlog::inboxes::TopicInboxes;
use cdhrm_runlog::log::{Header, Writer};
use cdhrm_runlog::mcap::{McapLog, ViewError};
use cdhrm_runtime::{Flow, Process, Runtime};
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::transport::{self, Error};
use cdhrm_shared::{Exit, Fault, FaultDetail, ProcessKind, ProcessState};
use std::fs::File;
use std::io::BufWriter;
use std::os::fd::AsRawFd;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// A SIGKILLed recorder loses what it had not flushed; its restarted successor gets the
/// last HISTORY samples of every topic replayed, which must cover this plus its restart.
/// What a drain brings is flushed at once; with nothing new, the log still every this.
const FLUSH_EVERY: Duration = Duration::from_millis(20);

/// How often the recorder drains every topic: at 50x real time 100 ticks, well inside
/// the subscribers' buffers (SUBSCRIBER_BUFFER samples).
const DRAIN_EVERY: Duration = Duration::from_millis(2);

/// How often the recorder checks that its log file is still where the run's report will
/// look for it (writes to a removed file succeed, and would be lost when it closes).
const CHECK_PATH_EVERY: Duration = Duration::from_millis(500);
/// The recorder's heap and private memory are logged this often (a soak reads them).
const MEMORY_EVERY: Duration = Duration::from_secs(60);

/// How long a stopping recorder waits for the clock and the servo to stop.
const LAST_WORDS: Duration = Duration::from_millis(500);

/// Why a drain stopped short: a receive, or the log's write.
type DrainError = cdhrm_runlog::inboxes::DrainError<std::io::Error>;

pub struct RecorderProcess {
    /// Every topic the table gives the recorder.
    inboxes: TopicInboxes,
    writer: Writer<BufWriter<File>>,
    /// The run as MCAP beside the log (see [`cdhrm_runlog::mcap`]); dropped, with a warning,
    /// at its first write error (the log is the record).
    view: Option<McapLog<BufWriter<File>>>,
    last_flush: Instant,
    path: PathBuf,
    /// The log file's inode, to tell it from a file of the same name (or none).
    inode: u64,
    last_path_check: Instant,
    last_memory_report: Instant,
    /// Set once a write failed: nothing more is written, and the exit says why.
    lost: bool,
}

impl RecorderProcess {
    /// Subscribe to every topic and start the log at `out` with the run's header.
    pub fn new(rt: &mut Runtime, out: &Path) -> Result<Self, Error> {
        let (node, domain) = (&rt.node, &rt.domain);
        // Nobody wakes this process: it drains every DRAIN_EVERY. Woken by the feedback
        // every tenth sample, it took 2-3x the wake-ups and each of its eight listeners
        // cost a publisher a system call per notification, on the control path.
        let inboxes = TopicInboxes::open(node, domain, Party::RECORDER)?;
        let file = File::create(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
        let inode = file.metadata().map_err(|e| format!("{}: {e}", out.display()))?.ino();
        let header = Header {
            software_version: env!("CARGO_PKG_VERSION").into(),
            format_version: cdhrm_runlog::log::FORMAT_VERSION,
            domain: domain.clone(),
            lockstep: rt.pacing.is_lockstep(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            config_toml: rt.config.to_toml_string(),
        };
        let writer = Writer::new(BufWriter::with_capacity(1 << 20, file), &header)
            .map_err(|e| format!("cannot write {}: {e}", out.display()))?;
        let view_path = mcap_path(out);
        let view = File::create(&view_path)
            .map_err(|e| ViewError::Mcap(::mcap::McapError::Io(e)))
            .and_then(|f| McapLog::new(BufWriter::with_capacity(1 << 20, f), &header, &rt.config))
            .map_err(|e| warn!("cannot write {}: {e}; recording without it", view_path.display()))
            .ok();
        info!(out = %out.display(), mcap = %view_path.display(), "recorder ready");
        Ok(Self {
            inboxes,
            writer,
            view,
            last_flush: Instant::now(),
            path: out.to_path_buf(),
            inode,
            last_path_check: Instant::now(),
            last_memory_report: Instant::now(),
            lost: false,
        })
    }

    /// Write every queued sample of every topic; how many. Each record is written from
    /// the sample where it lies, borrowing its active part (counts clamped): copying every
    /// sample out first moved a quarter of the recorder's time, and a record owning copies
    /// of its arrays was several allocations per sample.
    fn drain(&mut self) -> Result<u64, DrainError> {
        let (log, view) = (&mut self.writer, &mut self.view);
        self.inboxes.drain(|record| {
            log.record(record)?;
            view_result(view, |v| v.record(record));
            Ok(())
        })
    }

    /// Flush the log and the MCAP (both readable to here after a SIGKILL).
    fn flush_all(&mut self) -> Result<(), std::io::Error> {
        self.writer.flush()?;
        view_result(&mut self.view, |v| v.flush());
        Ok(())
    }

    /// Flush what a wake-up brought (a SIGKILL then loses at most the samples still
    /// queued, which the topics' history replays to a restarted recorder), and at least
    /// every FLUSH_EVERY.
    fn flush(&mut self, written: u64) -> Result<(), std::io::Error> {
        if written > 0 || self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush_all()?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// Now and then: is the file at the log's path still this log? A removed one (its
    /// directory lost, say) is restored from the open file, which still holds every
    /// byte, and recording goes on; another file in its place is a write error.
    fn keep_path(&mut self, rt: &mut Runtime) -> Result<(), std::io::Error> {
        if self.last_path_check.elapsed() < CHECK_PATH_EVERY {
            return Ok(());
        }
        self.last_path_check = Instant::now();
        match std::fs::metadata(&self.path) {
            Ok(m) if m.ino() == self.inode => Ok(()),
            Ok(_) => Err(std::io::Error::other("another file took its place")),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let bytes = self.restore()?;
                warn!(
                    "the run log {} was removed (its directory lost?): restored it from the open file ({bytes} bytes); recording goes on",
                    self.path.display()
                );
                rt.health.sample.set_fault(Fault::LogRestored);
                rt.health.publish(ProcessState::Degraded, 0).map_err(|e| std::io::Error::other(e.to_string()))
            }
            Err(e) => Err(e),
        }
    }

    /// Write the whole log again at its path, from the open (removed) file, and go on
    /// writing there; how many bytes.
    fn restore(&mut self) -> Result<u64, std::io::Error> {
        self.writer.flush()?;
        let file = self.writer.get_mut().get_mut();
        // The removed file stays readable through this process's descriptor.
        let mut removed = File::open(format!("/proc/self/fd/{}", file.as_raw_fd()))?;
        if let Some(dir) = self.path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut restored = File::create(&self.path)?;
        let bytes = std::io::copy(&mut removed, &mut restored)?;
        self.inode = restored.metadata()?.ino();
        *file = restored;
        Ok(bytes)
    }

    /// Drain until the clock and the servo have stopped (at most LAST_WORDS), then
    /// flush. The launcher stops them before the recorder; when it dies instead, every
    /// process is told at once, and their last samples must still reach the log.
    fn drain_last_words(&mut self, rt: &Runtime) -> Result<(), DrainError> {
        let until = Instant::now() + LAST_WORDS;
        loop {
            // Looked at before draining: what they sent before stopping is queued by then.
            let running = [ProcessKind::HalSim, ProcessKind::Servo]
                .iter()
                .any(|k| transport::process_alive(&rt.domain, k.name()));
            self.drain()?;
            if !running || Instant::now() >= until {
                self.writer.flush().map_err(DrainError::Taker)?;
                view_result(&mut self.view, |v| v.finish());
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// A write failed: say so with the path and the OS error, report it, stop writing.
    fn lose(&mut self, rt: &mut Runtime, e: &std::io::Error) -> Result<(), Error> {
        error!("cannot write the run log {}: {e}; stopping the recorder", self.path.display());
        self.lost = true;
        let detail = e.raw_os_error().map_or(FaultDetail::None, FaultDetail::OsError);
        rt.health.sample.set_fault_about(Fault::LogWrite, detail);
        rt.health.publish(ProcessState::Fault, 0)
    }
}

/// Where each sample goes: the log, and its MCAP view.
/// `op` on the MCAP view; its first error drops it, with a warning.
fn view_result(
    view: &mut Option<McapLog<BufWriter<File>>>,
    op: impl FnOnce(&mut McapLog<BufWriter<File>>) -> Result<(), ViewError>,
) {
    if let Some(e) = view.as_mut().and_then(|v| op(v).err()) {
        warn!("cannot write the run's MCAP: {e}; recording the log without it");
        *view = None;
    }
}

/// `log.N.bin` → `run.N.mcap`, `log.bin` → `run.mcap`, beside it.
/// The heap the recorder holds (its allocator's count) beside its private memory
/// (RssAnon): the second growing while the first stays flat is the allocator's keeping,
/// not the recorder's; the allocations made meanwhile are what churns its pages.
fn report_memory(frames: u64) {
    let cdhrm_runtime::heap::Heap { live_bytes, live_blocks, allocations } = cdhrm_runtime::heap::now();
    let private_kib = cdhrm_runtime::heap::private_kib();
    info!(heap_kib = live_bytes / 1024, heap_blocks = live_blocks, allocations, ?private_kib, frames, "memory");
}

fn mcap_path(log: &Path) -> PathBuf {
    let name = log.file_name().and_then(|n| n.to_str()).unwrap_or("log.bin");
    let part = name.strip_prefix("log").and_then(|r| r.strip_suffix(".bin")).unwrap_or("");
    log.with_file_name(format!("run{part}.mcap"))
}

impl Process for RecorderProcess {
    fn step(&mut self, rt: &mut Runtime) -> Result<Flow, Error> {
        std::thread::sleep(DRAIN_EVERY);
        if self.last_memory_report.elapsed() >= MEMORY_EVERY {
            self.last_memory_report = Instant::now();
            report_memory(self.writer.frames);
        }
        let kept = self
            .drain()
            .and_then(|written| self.flush(written).and_then(|()| self.keep_path(rt)).map_err(DrainError::Taker));
        match kept {
            Ok(()) => Ok(Flow::Continue),
            Err(DrainError::Receive(e)) => Err(e),
            Err(DrainError::Taker(e)) => {
                self.lose(rt, &e)?;
                Ok(Flow::Finish)
            }
        }
    }

    fn tick(&self) -> u64 {
        0
    }

    /// Take what is still queued, then flush (unless the log is lost already).
    fn stop(&mut self, rt: &mut Runtime) -> Result<(), Error> {
        if !self.lost {
            match self.drain_last_words(rt) {
                Ok(()) => {}
                Err(DrainError::Receive(e)) => return Err(e),
                Err(DrainError::Taker(e)) => self.lose(rt, &e)?,
            }
        }
        let mcap_messages = self.view.as_ref().map(|v| v.messages);
        report_memory(self.writer.frames);
        info!(frames = self.writer.frames, ?mcap_messages, lost = self.lost, "recorder stopped");
        Ok(())
    }

    fn exit_code(&self) -> ExitCode {
        if self.lost {
            Exit::LogLost.into()
        } else {
            ExitCode::SUCCESS
        }
    }
}
