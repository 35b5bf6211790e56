//! The iceoryx2 ports every process uses: a publish-subscribe service per topic plus an
//! event service that wakes its consumers, both named under the run's domain.

use crate::dataflow::{self, Party, Wake};
use crate::messages::Payload;
use crate::services::{event_name, service_name, sparse_event_name, Topic, SPARSE_EVERY};
use iceoryx2::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub use iceoryx2::prelude::{ipc, CallbackProgression, Node, NodeBuilder, WaitSetBuilder};

/// Buffer of every subscriber: deep enough for the planner's look-ahead stream and for
/// the recorder to fall behind by a few hundred milliseconds without losing a sample.
pub const SUBSCRIBER_BUFFER: usize = 4096;
const MAX_PORTS: usize = 16;
/// Samples replayed to a new subscriber: far more than a recorder has queued between two
/// wake-ups (it is woken every SPARSE_EVERY samples and flushes each time), and more than
/// the planner's lead (200 ticks), so that a restarted servo finds the setpoint of the
/// tick it starts at among the cable setpoints streamed ahead.
pub const HISTORY: usize = 256;

/// What the processes' run functions return: any error, boxed (transport failures are
/// [`TransportError`]s, with their iceoryx2 source kept).
pub type Error = Box<dyn std::error::Error + Send + Sync>;

/// A shared-memory operation that failed: what was being done, and iceoryx2's error.
#[derive(Debug, thiserror::Error)]
#[error("{context}: {source}")]
pub struct TransportError {
    pub context: String,
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

/// A port the data flow's table does not declare.
#[derive(Debug, thiserror::Error)]
#[error("{taker} takes {topic}, which the data flow's table (shared/src/dataflow.rs) does not give it")]
pub struct NotInTheDataflow {
    pub taker: &'static str,
    pub topic: &'static str,
}

fn err(context: &str, e: impl std::error::Error + Send + Sync + 'static) -> Error {
    Box::new(TransportError { context: context.to_string(), source: Box::new(e) })
}

/// Set by SIGINT/SIGTERM. The process owns this flag rather than iceoryx2's signal
/// state, which is cleared by whichever call reads it first (a listener's wait, say).
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// Route SIGINT and SIGTERM to the stop flag (no SA_RESTART: blocking waits return).
///
/// iceoryx2's own signal handler is created first, so that it cannot replace this one
/// later: it installs itself for every fetchable signal on first use and keeps only the
/// last signal seen, so the launcher's SIGCONT arriving with its SIGTERM (both pending,
/// SIGTERM delivered first) overwrote the stop, and hal-sim ran on for the launcher's
/// whole 10 s stop timeout before it was killed.
pub fn install_stop_handler() {
    let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_stop_signal as extern "C" fn(libc::c_int) as usize;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGINT, &action, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &action, std::ptr::null_mut());
    }
}

/// Ask this process's loops to stop, as a signal would.
pub fn request_stop() {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// Where iceoryx2 keeps its node and service records when no iceoryx2 config file says
/// otherwise: in memory, beside the shared memory itself.
const RAM_ROOT: &[u8] = b"/dev/shm/iceoryx2/";

/// The iceoryx2 config of every cdhrm process: the global one (an `iceoryx2.toml` a user
/// set up is honoured), with its records moved from the default `/tmp/iceoryx2/` to
/// RAM_ROOT. On a disk `/tmp` each node's creation and each service's opening write and
/// fsync small files: a restarted solver took 110-140 ms from exec to ready (more than
/// the stream's 100 ms lead, so the servo held), 60-70 ms with the records in memory.
pub fn iceoryx2_config() -> &'static Config {
    static CONFIG: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    CONFIG.get_or_init(|| {
        let mut config = Config::global_config().clone();
        let in_ram = std::path::Path::new("/dev/shm").is_dir();
        if in_ram && config.global.root_path() == Config::default().global.root_path() {
            if let Ok(root) = Path::new(RAM_ROOT) {
                config.global.set_root_path(&root);
            }
        }
        config
    })
}

/// A node named after the process, in the run's domain. Installs the stop handler.
pub fn node(domain: &str, process: &str) -> Result<Node<ipc::Service>, Error> {
    let name = NodeName::new(&format!("{domain}/{process}")).map_err(|e| err("node name", e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(iceoryx2_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("create node", e))?;
    install_stop_handler();
    Ok(node)
}

fn open_pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    domain: &str,
    topic: Topic,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, Error> {
    let name: ServiceName = service_name(domain, topic).as_str().try_into().map_err(|e| err("service name", e))?;
    node.service_builder(&name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        // A subscriber that (re)connects gets the last HISTORY samples: a restarted
        // recorder recovers what its dead predecessor had not yet written, and every
        // consumer already discards samples whose tick has passed.
        .history_size(HISTORY)
        .max_publishers(MAX_PORTS)
        .max_subscribers(MAX_PORTS)
        .max_nodes(MAX_PORTS * 2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| err(&format!("open service {}", topic.as_str()), e))
}

fn open_event(
    node: &Node<ipc::Service>,
    domain: &str,
    topic: Topic,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, Error> {
    open_event_named(node, &event_name(domain, topic), topic)
}

fn open_event_named(
    node: &Node<ipc::Service>,
    name: &str,
    topic: Topic,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, Error> {
    let name: ServiceName = name.try_into().map_err(|e| err("event name", e))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(MAX_PORTS)
        .max_listeners(MAX_PORTS)
        .max_nodes(MAX_PORTS * 2)
        .open_or_create()
        .map_err(|e| err(&format!("open event {}", topic.as_str()), e))
}

/// Longest a spin wake-up polls before it blocks on the event.
pub const SPIN_WINDOW: Duration = Duration::from_micros(300);
/// Polling step of a deadline-keeping wait ([`Inbox::await_until`]).
pub const POLL_STEP: Duration = Duration::from_micros(20);
/// How long before a sample is due a spinning process wakes from its sleep to poll.
pub const SPIN_LEAD: Duration = Duration::from_micros(60);

/// How a control process waits for its next sample: blocking on the topic's iceoryx2
/// event (a futex wake-up, the default), or polling the subscriber (the lowest latency,
/// a core's worth of CPU).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Wakeup {
    #[default]
    Event,
    Spin,
}

impl Wakeup {
    pub fn as_str(self) -> &'static str {
        match self {
            Wakeup::Event => "event",
            Wakeup::Spin => "spin",
        }
    }
}

/// Sends samples of one topic and wakes its listeners: those of every sample, and those
/// of every SPARSE_EVERY-th (batch consumers, which then drain what is queued).
pub struct Outbox<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    /// None for a quiet outbox, whose samples wait for the consumer's next wake-up.
    notifier: Option<iceoryx2::port::notifier::Notifier<ipc::Service>>,
    sparse: iceoryx2::port::notifier::Notifier<ipc::Service>,
    sent: std::cell::Cell<u64>,
}

fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    domain: &str,
    topic: Topic,
) -> Result<iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>, Error> {
    open_pubsub::<T>(node, domain, topic)?.publisher_builder().create().map_err(|e| err("create publisher", e))
}

fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    domain: &str,
    topic: Topic,
) -> Result<iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>, Error> {
    open_pubsub::<T>(node, domain, topic)?.subscriber_builder().create().map_err(|e| err("create subscriber", e))
}

impl<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> Outbox<T> {
    pub fn new(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        let publisher = publisher::<T>(node, domain, topic)?;
        let notifier =
            open_event(node, domain, topic)?.notifier_builder().create().map_err(|e| err("create notifier", e))?;
        Ok(Self { publisher, notifier: Some(notifier), sparse: sparse_notifier(node, domain, topic)?, sent: 0.into() })
    }

    /// An outbox that publishes without waking anyone: for topics only the recorder
    /// reads, which it drains whenever another topic of the same tick wakes it. Each
    /// notification is a system call per listener on the control path.
    pub fn quiet(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        let publisher = publisher::<T>(node, domain, topic)?;
        open_event(node, domain, topic)?;
        Ok(Self { publisher, notifier: None, sparse: sparse_notifier(node, domain, topic)?, sent: 0.into() })
    }

    /// The outbox of `topic` for its producer: notifying at every sample when some taker
    /// waits for each (the data flow's table), else quiet.
    pub fn producing(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        if dataflow::flow(topic).notifies_each() {
            Self::new(node, domain, topic)
        } else {
            Self::quiet(node, domain, topic)
        }
    }

    /// Deliver the history to subscribers that connected since the last send (sending
    /// does it too): a publisher that waits on a clock standing still must, or a
    /// restarted consumer gets nothing until the clock moves.
    pub fn update_connections(&self) -> Result<(), Error> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher.update_connections().map_err(|e| err("update connections", e))
    }

    /// Publish `value` and notify (unless quiet); every SPARSE_EVERY-th also wakes the
    /// batch consumers.
    pub fn send(&self, value: &T) -> Result<(), Error> {
        let mut sample = self.publisher.loan_uninit().map_err(|e| err("loan", e))?;
        // SAFETY: the chunk is valid for a T; the bytes `write_active` leaves (the unused
        // tails of the counted arrays) are initialised: iceoryx2's data segment is
        // shared memory the OS zeroed when it was created, and this publisher writes
        // only samples' active parts over it (any bytes are a T: Payload's contract).
        // With the arm's counts fixed for a run the tails stay zero; receivers read
        // the active part only anyway.
        let sample = unsafe {
            value.write_active(sample.payload_mut().as_mut_ptr());
            sample.assume_init()
        };
        sample.send().map_err(|e| err("send", e))?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(|e| err("notify", e))?;
        }
        let sent = self.sent.get() + 1;
        self.sent.set(sent);
        if sent.is_multiple_of(SPARSE_EVERY) {
            self.sparse.notify().map_err(|e| err("notify", e))?;
        }
        Ok(())
    }
}

fn sparse_notifier(
    node: &Node<ipc::Service>,
    domain: &str,
    topic: Topic,
) -> Result<iceoryx2::port::notifier::Notifier<ipc::Service>, Error> {
    open_event_named(node, &sparse_event_name(domain, topic), topic)?
        .notifier_builder()
        .create()
        .map_err(|e| err("create notifier", e))
}

/// Receives samples of one topic; can block until its publisher notifies.
pub struct Inbox<T: std::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    /// None for a polled inbox, which nobody wakes.
    listener: Option<iceoryx2::port::listener::Listener<ipc::Service>>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> Inbox<T> {
    pub fn new(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        let subscriber = subscriber::<T>(node, domain, topic)?;
        let listener =
            open_event(node, domain, topic)?.listener_builder().create().map_err(|e| err("create listener", e))?;
        Ok(Self { subscriber, listener: Some(listener) })
    }

    /// An inbox woken only every SPARSE_EVERY-th sample: for consumers that drain in
    /// batches and need not run every tick.
    pub fn sparse(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        let subscriber = subscriber::<T>(node, domain, topic)?;
        let listener = open_event_named(node, &sparse_event_name(domain, topic), topic)?
            .listener_builder()
            .create()
            .map_err(|e| err("create listener", e))?;
        Ok(Self { subscriber, listener: Some(listener) })
    }

    /// An inbox nobody wakes: for a consumer that drains on its own schedule (the
    /// recorder). Each listener costs its publishers a system call per notification.
    pub fn polled(node: &Node<ipc::Service>, domain: &str, topic: Topic) -> Result<Self, Error> {
        Ok(Self { subscriber: subscriber::<T>(node, domain, topic)?, listener: None })
    }

    /// An inbox woken as `wake` says.
    pub fn woken(node: &Node<ipc::Service>, domain: &str, topic: Topic, wake: Wake) -> Result<Self, Error> {
        match wake {
            Wake::Each => Self::new(node, domain, topic),
            Wake::Sparse => Self::sparse(node, domain, topic),
            Wake::Polled => Self::polled(node, domain, topic),
        }
    }

    /// `by`'s inbox of `topic`, woken as the data flow's table says; refused, naming
    /// both, if the table does not give `by` that topic.
    pub fn taking(node: &Node<ipc::Service>, domain: &str, topic: Topic, by: Party) -> Result<Self, Error> {
        let take =
            dataflow::flow(topic).taken_by(by).ok_or(NotInTheDataflow { taker: by.name(), topic: topic.as_str() })?;
        Self::woken(node, domain, topic, take.wake)
    }

    /// The next sample, copied out of shared memory (so it can be validated and kept):
    /// its active part ([`Payload::active_copy`]).
    pub fn try_recv(&self) -> Result<Option<T>, Error> {
        self.try_recv_with(Payload::active_copy)
    }

    /// The next sample, read where it lies in shared memory by `read` (no copy of the
    /// sample): for a consumer that takes only parts of it (the recorder, the active
    /// part of each array). `read` must treat the sample as untrusted bytes: clamp its
    /// counts, validate its values.
    pub fn try_recv_with<R>(&self, read: impl FnOnce(&T) -> R) -> Result<Option<R>, Error> {
        Ok(self.subscriber.receive().map_err(|e| err("receive", e))?.map(|s| read(s.payload())))
    }

    /// Block until notified or `timeout` passes; true when notified. A signal ends the
    /// wait early (false); the caller's `keep_running` check then sees it.
    /// A polled inbox sleeps out the timeout and says whether a sample is pending.
    pub fn wait(&self, timeout: Duration) -> Result<bool, Error> {
        let Some(listener) = &self.listener else {
            std::thread::sleep(timeout);
            return self.subscriber.has_samples().map_err(|e| err("has_samples", e));
        };
        match listener.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n > 0),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(err("wait", e)),
        }
    }

    /// Poll for a sample for up to `spin`, calling `pause` between polls; true when one
    /// is pending (false also once a stop is requested).
    fn poll_for(&self, spin: Duration, pause: fn()) -> Result<bool, Error> {
        let until = std::time::Instant::now() + spin;
        loop {
            if self.subscriber.has_samples().map_err(|e| err("has_samples", e))? {
                return Ok(true);
            }
            if std::time::Instant::now() >= until || STOP_REQUESTED.load(Ordering::Relaxed) {
                return Ok(false);
            }
            pause();
        }
    }

    /// Like [`Inbox::wait`], but first polls for a sample for up to `spin` (a blocking
    /// wake-up costs tens of µs on a VM; a poll costs nanoseconds while a core is free),
    /// yielding between polls: lockstep's hal-sim and servo hand every tick to each
    /// other, often on one core, and a bare spin held that core from the partner it
    /// waited for (lockstep ran at half the speed). True when a sample is pending.
    pub fn spin_wait(&self, spin: Duration, timeout: Duration) -> Result<bool, Error> {
        if !spin.is_zero() && self.poll_for(spin, std::thread::yield_now)? {
            return Ok(true);
        }
        self.wait(timeout)
    }

    /// Wait for a sample the way `wakeup` says, at most `timeout`; true when one is
    /// pending (event: when notified).
    pub fn await_sample(&self, wakeup: Wakeup, timeout: Duration) -> Result<bool, Error> {
        match wakeup {
            Wakeup::Event => self.wait(timeout),
            Wakeup::Spin => {
                // Poll for at most SPIN_WINDOW, then block: a real-time process that
                // never sleeps would be throttled by the kernel (95% RT budget: a 50 ms
                // stall every second), so callers sleep until just before a sample is due.
                // Yielding between polls lets a process of the same real-time priority on
                // this core run (hal-sim and the servo share CPU 1).
                let start = std::time::Instant::now();
                if self.poll_for(timeout.min(SPIN_WINDOW), std::thread::yield_now)? {
                    return Ok(true);
                }
                self.wait(timeout.saturating_sub(start.elapsed()))
            }
        }
    }

    /// Wait for a sample until `deadline_ns` (CLOCK_MONOTONIC), keeping the deadline to
    /// the microsecond: true when one is pending. iceoryx2's listener timeout rides on a
    /// socket receive timeout (jiffy-grained: it overshoots by up to milliseconds), so a
    /// process with a hard deadline polls instead: every POLL_STEP on the high-resolution
    /// clock (event), or busily for SPIN_WINDOW first (spin).
    pub fn await_until(&self, wakeup: Wakeup, deadline_ns: u64) -> Result<bool, Error> {
        if wakeup == Wakeup::Spin {
            let left = Duration::from_nanos(deadline_ns.saturating_sub(crate::clock::monotonic_ns()));
            if self.poll_for(left.min(SPIN_WINDOW), std::thread::yield_now)? {
                return Ok(true);
            }
        }
        loop {
            if self.subscriber.has_samples().map_err(|e| err("has_samples", e))? {
                return Ok(true);
            }
            let now = crate::clock::monotonic_ns();
            if now >= deadline_ns || STOP_REQUESTED.load(Ordering::Relaxed) {
                return Ok(false);
            }
            crate::clock::sleep_until((now + POLL_STEP.as_nanos() as u64).min(deadline_ns));
        }
    }

    /// Drain pending notifications without blocking.
    pub fn clear_notifications(&self) -> Result<(), Error> {
        if let Some(listener) = &self.listener {
            listener.try_wait(|_| {}).map_err(|e| err("try_wait", e))?;
        }
        Ok(())
    }
}

/// A WaitSet that leaves signals to this process's stop handler.
pub fn waitset() -> Result<iceoryx2::waitset::WaitSet<ipc::Service>, Error> {
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| err("create waitset", e))?;
    install_stop_handler();
    Ok(ws)
}

/// True until SIGINT/SIGTERM arrives (or `request_stop`). iceoryx2 re-registers its own
/// SIGINT handler when it sets up interruptible calls, so its record of a termination
/// request counts too; either one latches the stop.
pub fn keep_running(_node: &Node<ipc::Service>) -> bool {
    if STOP_REQUESTED.load(Ordering::SeqCst) {
        return false;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        STOP_REQUESTED.store(true, Ordering::SeqCst);
        return false;
    }
    true
}

/// The nodes of one domain, found through iceoryx2's node registry.
#[derive(Debug, Default)]
pub struct DomainSurvey {
    /// Live nodes: name and process id.
    pub alive: Vec<(String, i32)>,
    /// Dead nodes (their process died without cleaning up); their resources were removed
    /// when the survey was asked to clean.
    pub dead: Vec<String>,
}

/// Every node named under `domain/`: the live ones, and the dead ones (a crashed or
/// SIGKILLed process; iceoryx2 sees them through its node liveness), whose stale shared
/// memory is removed when `clean` so that the domain starts clean.
pub fn survey_domain(domain: &str, clean: bool) -> Result<DomainSurvey, Error> {
    use iceoryx2::node::{NodeState, NodeView};
    let prefix = format!("{domain}/");
    let mut survey = DomainSurvey::default();
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(iceoryx2_config(), |state| {
        match state {
            NodeState::Alive(view) => {
                if let Some(d) = view.details().as_ref().filter(|d| d.name().as_str().starts_with(&prefix)) {
                    survey.alive.push((d.name().as_str().to_string(), d.process_id().value()));
                }
            }
            NodeState::Dead(view) => {
                if let Some(d) = view.details().as_ref().filter(|d| d.name().as_str().starts_with(&prefix)) {
                    dead.push((d.name().as_str().to_string(), view.clone()));
                }
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("list nodes", e))?;
    for (name, view) in dead {
        if clean {
            match view.try_remove_stale_resources() {
                // Someone else (an opening service, say) is already removing it.
                Ok(()) | Err(iceoryx2::node::NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode) => {}
                Err(e) => return Err(err(&format!("clean up dead node {name}"), e)),
            }
        }
        survey.dead.push(name);
    }
    Ok(survey)
}

/// Whether the node of `process` in `domain` is alive (false when dead or gone).
pub fn process_alive(domain: &str, process: &str) -> bool {
    process_pid(domain, process).is_some()
}

/// The process id of the live node of `process` in `domain`, if there is one.
pub fn process_pid(domain: &str, process: &str) -> Option<i32> {
    live_pids(domain, &[process])[0]
}

/// The process id of each of `processes`' live nodes in `domain`, from one walk of the
/// node directory (each walk reads every node's record: a process that watches several
/// neighbours a few times a second allocates and frees for each, and the allocator's
/// pages churn with it).
pub fn live_pids(domain: &str, processes: &[&str]) -> Vec<Option<i32>> {
    use iceoryx2::node::{NodeState, NodeView};
    let prefix = format!("{domain}/");
    let mut pids = vec![None; processes.len()];
    let mut found = 0;
    let _ = Node::<ipc::Service>::list(iceoryx2_config(), |state| {
        if let NodeState::Alive(view) = state {
            let name = view.details().as_ref().and_then(|d| {
                let process = d.name().as_str().strip_prefix(&prefix)?;
                Some((processes.iter().position(|p| *p == process)?, d.process_id().value()))
            });
            if let Some((i, pid)) = name.filter(|(i, _)| pids[*i].is_none()) {
                pids[i] = Some(pid);
                found += 1;
                if found == processes.len() {
                    return CallbackProgression::Stop;
                }
            }
        }
        CallbackProgression::Continue
    });
    pids
}

/// Which of some named processes of a domain are alive, followed cheaply: a process is
/// found once by a walk of iceoryx2's node directory, then followed through a pidfd of
/// its process id, which tells its exit (even before it is reaped) without walking
/// again. A walk reads every node's record and allocates for each (iceoryx2 escapes
/// their strings a boxed byte at a time: thousands of allocations per walk); a process
/// that surveys its neighbours a few times a second all run long churned its allocator's
/// pages with it. So the directory is walked only while some process is not found.
/// Where pidfds are not to be had (a kernel older than 5.3), every survey walks. So what
/// is followed is the process, not only its node: a process that dropped its node and
/// lives on is alive here until it exits (each of ours drops its node as it exits).
/// While someone is missing, a walk is made at most every `walk_every`: a walk takes
/// about a millisecond, time a loop that also forwards samples (the bridge) spends doing
/// nothing else.
pub struct ProcessWatch {
    domain: String,
    watched: Vec<Watched>,
    walk_every: Duration,
    last_walk: Option<std::time::Instant>,
}

struct Watched {
    name: &'static str,
    /// The process id it was last seen alive with, and its pidfd.
    seen: Option<(i32, Option<std::os::fd::OwnedFd>)>,
    /// The process id of its last death: a node directory walked just after can still
    /// list that node as alive, and one death is told once.
    died: Option<i32>,
}

impl ProcessWatch {
    /// Watch `names` in `domain`, walking the node directory for the missing ones at most
    /// every `walk_every` (zero: at every survey).
    pub fn new(domain: &str, names: &[&'static str], walk_every: Duration) -> Self {
        let watched = names.iter().map(|name| Watched { name, seen: None, died: None }).collect();
        Self { domain: domain.to_string(), watched, walk_every, last_walk: None }
    }

    /// Look now; the processes that died since the last survey (a death and a restart
    /// in between show as a death: the process id differs).
    pub fn survey(&mut self) -> Vec<&'static str> {
        let mut dead = Vec::new();
        for w in &mut self.watched {
            if let Some((_, Some(pidfd))) = &w.seen {
                if has_exited(pidfd) {
                    dead.push(w.name);
                    w.died = w.seen.take().map(|(pid, _)| pid);
                }
            }
        }
        // Walk for those not found yet and those without a pidfd (nothing allocated when
        // there is no walk to make).
        let is_unsure = |w: &Watched| !matches!(w.seen, Some((_, Some(_))));
        let walked_lately = self.last_walk.is_some_and(|t| t.elapsed() < self.walk_every);
        if walked_lately || !self.watched.iter().any(is_unsure) {
            return dead;
        }
        let unsure: Vec<&str> = self.watched.iter().filter(|w| is_unsure(w)).map(|w| w.name).collect();
        self.last_walk = Some(std::time::Instant::now());
        let pids = live_pids(&self.domain, &unsure);
        for (name, now) in unsure.iter().zip(pids) {
            let w = self.watched.iter_mut().find(|w| w.name == *name).expect("watched");
            match (&w.seen, now) {
                (Some((pid, _)), now) if now != Some(*pid) => {
                    dead.push(w.name);
                    w.died = Some(*pid);
                }
                (Some(_), _) => continue,
                (None, _) => {}
            }
            w.seen = now.filter(|pid| w.died != Some(*pid)).map(|pid| (pid, pidfd_open(pid)));
        }
        dead
    }

    /// Whether `name` was alive at the last survey.
    pub fn alive(&self, name: &str) -> bool {
        self.watched.iter().any(|w| w.name == name && w.seen.is_some())
    }

    /// Follow `name` as process `pid`, learnt otherwise than by a walk (the process's own
    /// Health names its pid): no walk is needed to find it. Ignored while `name` is
    /// followed already, for the process whose death was told last, and for a pid
    /// without a pidfd (exited and reaped, or a kernel without them: then walks find it).
    pub fn adopt(&mut self, name: &str, pid: i32) {
        let Some(w) = self.watched.iter_mut().find(|w| w.name == name) else { return };
        if w.seen.is_some() || w.died == Some(pid) {
            return;
        }
        if let Some(pidfd) = pidfd_open(pid) {
            w.seen = Some((pid, Some(pidfd)));
        }
    }

    /// Whether every watched process was alive at the last survey.
    pub fn all_found(&self) -> bool {
        self.watched.iter().all(|w| w.seen.is_some())
    }
}

/// A pidfd of `pid` (Linux 5.3), or none: then the process is followed by walks.
fn pidfd_open(pid: i32) -> Option<std::os::fd::OwnedFd> {
    use std::os::fd::FromRawFd;
    // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or -1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid, 0) };
    // SAFETY: a non-negative return is a descriptor this process now owns alone.
    (fd >= 0).then(|| unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as i32) })
}

/// A pidfd polls readable once its process has exited (zombie or reaped).
fn has_exited(pidfd: &std::os::fd::OwnedFd) -> bool {
    use std::os::fd::AsRawFd;
    let mut poll = libc::pollfd { fd: pidfd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    // SAFETY: one valid pollfd, no wait.
    unsafe { libc::poll(&mut poll, 1, 0) == 1 }
}

/// Watches neighbour processes in a domain and tells when one dies (iceoryx2 node
/// liveness and the process's exit, not silence). A neighbour counts once it has been
/// seen alive; a restarted one is watched again. A death and restart between two surveys
/// shows as another process id under the same name: a death too (a restart takes tens
/// of ms, the survey comes every 250 ms).
pub struct NeighbourWatch {
    watch: ProcessWatch,
    last_check: Option<std::time::Instant>,
}

/// How often the neighbours are surveyed.
const NEIGHBOUR_CHECK_EVERY: Duration = Duration::from_millis(250);

impl NeighbourWatch {
    pub fn new(domain: &str, neighbours: &[&'static str]) -> Self {
        // Its own cadence throttles the walks too.
        Self { watch: ProcessWatch::new(domain, neighbours, Duration::ZERO), last_check: None }
    }

    /// Neighbours that died since the last call (surveyed at most every 250 ms).
    pub fn newly_dead(&mut self) -> Vec<&'static str> {
        // Nobody to watch (the servo, hal-sim): not even a clock read on their tick.
        if self.watch.watched.is_empty() || self.last_check.is_some_and(|t| t.elapsed() < NEIGHBOUR_CHECK_EVERY) {
            return Vec::new();
        }
        self.last_check = Some(std::time::Instant::now());
        self.watch.survey()
    }
}
