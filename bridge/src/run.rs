//! The bridge process: its loop sends this host's samples to the peer, a second thread
//! publishes the peer's here, and the link's state goes out as LinkStatus.

use crate::link::zenoh_config;
use crate::wire::{self, Refusal, Stamp};
use cdhrm_shared::clock::monotonic_ns;
use cdhrm_shared::dataflow::{self, Party, Wake};
use cdhrm_shared::hosts::{Host, LinkArgs, Place, Split};
use cdhrm_shared::services::Topic;
use cdhrm_shared::transport::{keep_running, node, Error, Inbox, Outbox, ProcessWatch};
use cdhrm_shared::{
    ActuatorCommand, CableSetpoint, Config, Exit, Health, LinkStatus, Payload, PlainData, PoseEstimate, ProcessKind,
    SensorFeedback, ServoStatus, SimTruth, SupervisionNote, TaskSetpoint, TipMeasurement,
};
use iceoryx2::prelude::{ipc, Node, ZeroCopySend};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::{error, info, warn};
use zenoh::handlers::FifoChannel;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// What the bridge is told.
#[derive(Debug, Clone, clap::Args)]
pub struct BridgeArgs {
    /// This host's iceoryx2 domain (its part of the run).
    #[arg(long)]
    pub domain: String,
    /// Which side of the link this is.
    #[arg(long, value_enum)]
    pub host: Host,
    /// The run's config TOML; both hosts must give the same (its hash is compared).
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// The processes on this host, comma-separated (default: hal-sim,servo,kinematics on
    /// the base, planner,recorder,viewer on the operator station).
    #[arg(long, value_name = "NAMES")]
    pub local: Option<String>,
    /// The link's name: the Zenoh key prefix `cdhrm/<LINK>/`. Both sides give the same.
    #[arg(long, default_value = "cdhrm")]
    pub link: String,
    #[command(flatten)]
    pub endpoints: LinkArgs,
}

/// How often the link's state is published (and the local processes' lives looked at).
const STATUS_EVERY: Duration = Duration::from_millis(50);
/// The longest the loop waits for a local sample before it looks at the link again.
const WAIT: Duration = Duration::from_millis(2);
/// How often a local process of the split that is not running is looked for by a walk of
/// the node directory: about 1 ms the forwarding loop spends on nothing else (every 50 ms,
/// it put the bridges' p99 round trip at 2.6-3.3 times raw Zenoh's; with no walk at all,
/// 0.8-1.3 times). A process is found by its Health instead (it names its pid, and every
/// process publishes one as it starts); the walk is the fallback. A death is told at once
/// either way (a pidfd).
const LOCAL_WALK_EVERY: Duration = Duration::from_secs(5);
/// Samples from the peer queued for this host's domain at most (a second of the arm's
/// topics at 1 kHz): beyond it Zenoh holds the link back.
const INBOUND_QUEUE: usize = 8192;

/// Counters the inbound thread keeps and the loop publishes.
#[derive(Default)]
struct Counters {
    received: AtomicU64,
    refused: AtomicU64,
    last_received_ns: AtomicU64,
}

/// The bridge, run until stopped; its exit code.
pub fn run(args: &BridgeArgs) -> Exit {
    match Bridge::start(args).and_then(|mut bridge| bridge.serve()) {
        Ok(code) => code,
        Err(Failure(code, why)) => {
            error!("{why}");
            code
        }
    }
}

/// The bridge's options checked (nothing opened yet): the run's config, this host's
/// split, the Zenoh session's config.
fn checked(args: &BridgeArgs) -> Result<(Config, Split, zenoh::Config), Failure> {
    let bad = |e: String| Failure(Exit::BadConfig, e);
    let config = match &args.config {
        Some(path) => Config::load(path).map_err(|e| bad(e.to_string()))?,
        None => Config::default(),
    };
    let split = match &args.local {
        Some(names) => Split::parse(args.host, names).map_err(|e| bad(e.to_string()))?,
        None => Split::default_for(args.host),
    };
    if args.link.is_empty() || args.link.contains(['/', '*', '$', '?', '#']) {
        return Err(bad(format!("--link = '{}': a name without / * $ ? #", args.link)));
    }
    let zenoh_config = zenoh_config(&args.endpoints).map_err(|e| bad(e.to_string()))?;
    Ok((config, split, zenoh_config))
}

/// The peer's echoes of this host's timed stream, each timed as it arrives (on Zenoh's
/// thread) into the round-trip histogram; and this host's echo of the peer's, back as
/// soon as each of its timed samples is delivered here.
#[allow(clippy::type_complexity)]
fn round_trips(
    session: &zenoh::Session,
    me: &str,
    peer: &str,
) -> Result<
    (
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Publisher<'static>,
        Arc<std::sync::Mutex<hdrhistogram::Histogram<u64>>>,
    ),
    Failure,
> {
    let round_trip = Arc::new(std::sync::Mutex::new(hdrhistogram::Histogram::new(3).map_err(failed)?));
    let timed = round_trip.clone();
    let echoes = session
        .declare_subscriber(format!("{peer}/echo"))
        .callback(move |echo| {
            let now = monotonic_ns();
            if let Ok(sent) = <[u8; 8]>::try_from(echo.payload().to_bytes().as_ref()) {
                let trip = now.saturating_sub(u64::from_le_bytes(sent)).max(1);
                let _ = timed.lock().map(|mut h| h.record(trip));
            }
        })
        .wait()
        .map_err(failed)?;
    let echo = session
        .declare_publisher(format!("{me}/echo"))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .wait()
        .map_err(failed)?;
    Ok((echoes, echo, round_trip))
}

/// A failure and the exit code it means.
struct Failure(Exit, String);

fn failed(e: impl std::fmt::Display) -> Failure {
    Failure(Exit::ProcessFailed, e.to_string())
}

struct Bridge {
    split: Split,
    stamp: Stamp,
    session: zenoh::Session,
    node: Node<ipc::Service>,
    forwards: Vec<Box<dyn Forward>>,
    peers: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    /// The peer's echoes of this host's timed stream, each timed as it arrives (on
    /// Zenoh's thread: the loop waits on local samples) against the send time it carries.
    _echoes: zenoh::pubsub::Subscriber<()>,
    round_trip: Arc<std::sync::Mutex<hdrhistogram::Histogram<u64>>>,
    prefix: String,
    /// This host's processes, followed; found through their Health.
    local_processes: ProcessWatch,
    local_health: Inbox<Health>,
    /// This host's live processes, each with its token.
    tokens: Vec<(Place, zenoh::liveliness::LivelinessToken)>,
    _bridge_token: zenoh::liveliness::LivelinessToken,
    /// The peer's bridge's token is seen (the link is up once it also subscribes).
    peer_bridge: bool,
    status: LinkStatus,
    status_out: Outbox<LinkStatus>,
    counters: Arc<Counters>,
    inbound: Option<std::thread::JoinHandle<Result<(), InboundError>>>,
    stop_inbound: Arc<AtomicBool>,
}

impl Bridge {
    fn start(args: &BridgeArgs) -> Result<Self, Failure> {
        let (config, split, zenoh_config) = checked(args)?;
        let local_names: Vec<&'static str> = split
            .local()
            .iter()
            .filter_map(|p| match p {
                Place::Process(kind) => Some(kind.name()),
                _ => None,
            })
            .collect();
        let stamp = Stamp { layout: wire::layout_hash(), config: wire::config_hash(&config) };
        let node = node(&args.domain, "bridge").map_err(failed)?;
        let session =
            zenoh::open(zenoh_config).wait().map_err(|e| failed(format!("cannot open the Zenoh session: {e}")))?;
        let prefix = format!("cdhrm/{}", args.link);
        let me = format!("{prefix}/{}", args.host.name());
        let forwards = forwards(&node, &args.domain, &session, &me, &split, stamp).map_err(failed)?;
        let peer = format!("{prefix}/{}", args.host.peer().name());
        let peers = session
            .liveliness()
            .declare_subscriber(format!("{peer}/**"))
            .history(true)
            .with(FifoChannel::new(256))
            .wait()
            .map_err(failed)?;
        let samples = session
            .declare_subscriber(format!("{peer}/data/*"))
            .with(FifoChannel::new(INBOUND_QUEUE))
            .wait()
            .map_err(failed)?;
        let (echoes, echo, round_trip) = round_trips(&session, &me, &peer)?;
        let counters = Arc::new(Counters::default());
        let stop_inbound = Arc::new(AtomicBool::new(false));
        let inbound = {
            let (domain, topics, counters, stop) =
                (args.domain.clone(), split.incoming(), counters.clone(), stop_inbound.clone());
            std::thread::Builder::new()
                .name("inbound".into())
                .spawn(move || deliver_all(&domain, &topics, stamp, (&samples, &echo), &counters, &stop))
                .map_err(failed)?
        };
        // Declared last: a peer that sees this token finds this side's subscribers in
        // place (Zenoh keeps one session's declarations in order).
        let bridge_key = format!("{me}/bridge/{:016x}/{:016x}", stamp.layout, stamp.config);
        let bridge_token = session.liveliness().declare_token(bridge_key).wait().map_err(failed)?;
        let status_out = Outbox::quiet(&node, &args.domain, Topic::Link).map_err(failed)?;
        let local_health = Inbox::polled(&node, &args.domain, Topic::Health).map_err(failed)?;
        info!(
            host = args.host.name(),
            domain = %args.domain,
            local = ?split.local().iter().map(|p| p.name()).collect::<Vec<_>>(),
            sending = ?split.outgoing().iter().map(|t| t.as_str()).collect::<Vec<_>>(),
            receiving = ?split.incoming().iter().map(|t| t.as_str()).collect::<Vec<_>>(),
            layout = format!("{:016x}", stamp.layout),
            config = format!("{:016x}", stamp.config),
            "bridge ready"
        );
        Ok(Self {
            split,
            stamp,
            session,
            node,
            forwards,
            peers,
            _echoes: echoes,
            round_trip,
            prefix: me,
            local_processes: ProcessWatch::new(&args.domain, &local_names, LOCAL_WALK_EVERY),
            local_health,
            tokens: Vec::new(),
            _bridge_token: bridge_token,
            peer_bridge: false,
            status: LinkStatus::zeroed(),
            status_out,
            counters,
            inbound: Some(inbound),
            stop_inbound,
        })
    }

    /// Until stopped (a signal) or refused by the peer.
    fn serve(&mut self) -> Result<Exit, Failure> {
        let mut next_status = Instant::now();
        let outcome = loop {
            if !keep_running(&self.node) {
                // What this host's processes said last still crosses.
                for f in &mut self.forwards {
                    self.status.sent += f.forward().map_err(failed)?;
                }
                break Ok(Exit::Done);
            }
            if let Some(first) = self.forwards.first() {
                first.wait(WAIT).map_err(failed)?;
            } else {
                std::thread::sleep(WAIT);
            }
            let mut sent = 0;
            for f in &mut self.forwards {
                sent += f.forward().map_err(failed)?;
            }
            self.status.sent += sent;
            let mut changed = match self.watch_peer() {
                Ok(changed) => changed,
                Err(refusal) => break Err(refusal),
            };
            if self.peer_bridge && self.status.link_up == 0 && self.peer_subscribes() {
                info!("the link is up: the peer's bridge subscribes to what this one sends");
                self.status.link_up = 1;
                changed = true;
            }
            if changed || Instant::now() >= next_status {
                next_status = Instant::now() + STATUS_EVERY;
                self.keep_tokens().map_err(failed)?;
                self.publish_status().map_err(failed)?;
            }
            if self.inbound.as_ref().is_some_and(|t| t.is_finished()) {
                let result = self.inbound.take().map(|t| t.join());
                break match result {
                    Some(Ok(Err(e))) => Err(failed(format!("inbound: {e}"))),
                    _ => Err(failed("the inbound thread ended")),
                };
            }
        };
        self.stop_inbound.store(true, Ordering::SeqCst);
        if let Some(t) = self.inbound.take() {
            let _ = t.join();
        }
        self.status.link_up = 0;
        let _ = self.publish_status();
        let _ = self.session.close().wait();
        info!(
            sent = self.status.sent,
            received = self.status.received,
            refused = self.status.refused,
            "bridge stopped"
        );
        outcome
    }

    /// The peer's tokens that came or went; true when the link's state changed. A peer
    /// bridge of another build or config is refused.
    fn watch_peer(&mut self) -> Result<bool, Failure> {
        let mut changed = false;
        while let Some(sample) = self.peers.try_recv().map_err(failed)? {
            let key = sample.key_expr().as_str();
            let alive = sample.kind() == SampleKind::Put;
            let rest = key.rsplit_once("/bridge/").map(|(_, r)| r);
            if let Some(stamp) = rest {
                if alive {
                    self.check_peer_stamp(stamp)?;
                }
                info!(peer = key, "the peer's bridge {}", if alive { "is up" } else { "is gone: the link is down" });
                self.peer_bridge = alive;
                if !alive {
                    self.status.link_up = 0;
                    self.status.remote_alive = 0;
                }
            } else if let Some(kind) = key.rsplit_once("/process/").and_then(|(_, n)| ProcessKind::from_name(n)) {
                info!(peer = key, "the peer's {} {}", kind.name(), if alive { "is alive" } else { "died" });
                let bit = 1 << kind as u32;
                self.status.remote_alive =
                    if alive { self.status.remote_alive | bit } else { self.status.remote_alive & !bit };
            }
            changed = true;
        }
        Ok(changed)
    }

    /// Whether the peer's subscription to this host's samples has reached this side: a
    /// peer's token can come before its subscriber's declaration (after a reconnect,
    /// say), and what is sent meanwhile matches no one and is dropped.
    fn peer_subscribes(&self) -> bool {
        self.forwards.iter().all(|f| f.matched())
    }

    fn check_peer_stamp(&self, stamp: &str) -> Result<(), Failure> {
        let (layout, config) = stamp.split_once('/').unwrap_or((stamp, ""));
        let (layout, config) = (u64::from_str_radix(layout, 16), u64::from_str_radix(config, 16));
        let refusal = match (layout, config) {
            (Ok(l), _) if l != self.stamp.layout => Refusal::Layout { theirs: l, ours: self.stamp.layout },
            (_, Ok(c)) if c != self.stamp.config => Refusal::Config { theirs: c, ours: self.stamp.config },
            (Ok(_), Ok(_)) => return Ok(()),
            _ => {
                return Err(Failure(
                    Exit::BadConfig,
                    format!("the peer's bridge token '{stamp}' is not a layout/config pair"),
                ))
            }
        };
        Err(Failure(Exit::BadConfig, format!("the peer's bridge was refused: {refusal}")))
    }

    /// A token for each of this host's live processes, none for the others.
    fn keep_tokens(&mut self) -> Result<(), Error> {
        self.local_processes.survey();
        while let Some(health) = self.local_health.try_recv()? {
            let kind = ProcessKind::try_from(health.kind).ok().filter(|k| self.split.is_local(Place::Process(*k)));
            if let Some(kind) = kind {
                self.local_processes.adopt(kind.name(), health.pid as i32);
            }
        }
        for &place in self.split.local() {
            let Place::Process(kind) = place else { continue };
            let alive = self.local_processes.alive(kind.name());
            let held = self.tokens.iter().position(|(p, _)| *p == place);
            match (alive, held) {
                (true, None) => {
                    let key = format!("{}/process/{}", self.prefix, kind.name());
                    let token = self.session.liveliness().declare_token(key).wait()?;
                    self.tokens.push((place, token));
                }
                (false, Some(i)) => {
                    let (_, token) = self.tokens.swap_remove(i);
                    token.undeclare().wait()?;
                }
                _ => {}
            }
        }
        Ok(())
    }

    fn publish_status(&mut self) -> Result<(), Error> {
        if let Ok(h) = self.round_trip.lock() {
            self.status.round_trips = h.len();
            self.status.round_trip_p50_ns = h.value_at_quantile(0.5);
            self.status.round_trip_p99_ns = h.value_at_quantile(0.99);
            self.status.round_trip_max_ns = h.max();
        }
        let c = &self.counters;
        self.status.received = c.received.load(Ordering::Relaxed);
        self.status.refused = c.refused.load(Ordering::Relaxed);
        self.status.last_received_ns = c.last_received_ns.load(Ordering::Relaxed);
        self.status.sequence += 1;
        self.status.published_ns = monotonic_ns();
        self.status_out.send(&self.status)
    }
}

/// Which samples of a topic are this host's to send (None: all).
type Keep<T> = Option<Box<dyn Fn(&T) -> bool>>;

/// One topic this host sends: its inbox here, its publisher on the link.
trait Forward {
    /// Send every queued sample; how many.
    fn forward(&mut self) -> Result<u64, Error>;
    /// Wait for a sample for up to `timeout`.
    fn wait(&self, timeout: Duration) -> Result<bool, Error>;
    /// Whether a subscriber across the link is known to Zenoh.
    fn matched(&self) -> bool;
}

struct Forwarding<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> {
    inbox: Inbox<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    stamp: Stamp,
    /// Whether a sample is this host's to send (Health: its own processes'); None: all.
    keep: Keep<T>,
    /// Whether each sample carries its send time for the peer to echo (the stream a
    /// control process across the link waits for).
    timed: bool,
    buffer: Vec<u8>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> Forward for Forwarding<T> {
    fn forward(&mut self) -> Result<u64, Error> {
        let mut sent = 0;
        loop {
            let (buffer, keep, stamp) = (&mut self.buffer, &self.keep, self.stamp);
            let taken = self.inbox.try_recv_with(|sample| {
                buffer.clear();
                let kept = keep.as_ref().is_none_or(|keep| keep(sample));
                if kept {
                    wire::encode(stamp, sample, buffer);
                }
                kept
            })?;
            match taken {
                None => return Ok(sent),
                Some(false) => {}
                Some(true) => {
                    let put = self.publisher.put(&self.buffer[..]);
                    if self.timed {
                        put.attachment(monotonic_ns().to_le_bytes()).wait()?;
                    } else {
                        put.wait()?;
                    }
                    sent += 1;
                }
            }
        }
    }

    fn wait(&self, timeout: Duration) -> Result<bool, Error> {
        self.inbox.wait(timeout)
    }

    fn matched(&self) -> bool {
        self.publisher.matching_status().wait().is_ok_and(|m| m.matching())
    }
}

/// The topics this host sends, the one that wakes the bridge first: the task's stream
/// toward the arm at every sample (a listener per sample of the arm's topics would cost
/// hal-sim a system call a tick), else the clock ten samples at a time.
fn forwards(
    node: &Node<ipc::Service>,
    domain: &str,
    session: &zenoh::Session,
    me: &str,
    split: &Split,
    stamp: Stamp,
) -> Result<Vec<Box<dyn Forward>>, Error> {
    let remote = |party: Party| party.place().is_some_and(|place| !split.is_local(place));
    let mut topics: Vec<(Topic, Wake)> = split
        .outgoing()
        .into_iter()
        .map(|topic| {
            let wake = dataflow::flow(topic).bridge_wake(remote);
            // The clock wakes the bridge at least every tenth sample whoever takes it
            // across: the topics nobody waits for are drained then.
            let wake = if topic == Topic::SensorFeedback { wake.min(Wake::Sparse) } else { wake };
            (topic, wake)
        })
        .collect();
    topics.sort_by_key(|(_, wake)| *wake);
    topics.into_iter().map(|(topic, wake)| forward(node, domain, session, me, topic, wake, split, stamp)).collect()
}

#[allow(clippy::too_many_arguments)]
fn forward(
    node: &Node<ipc::Service>,
    domain: &str,
    session: &zenoh::Session,
    me: &str,
    topic: Topic,
    wake: Wake,
    split: &Split,
    stamp: Stamp,
) -> Result<Box<dyn Forward>, Error> {
    use zenoh::qos::{CongestionControl, Priority};
    // The stream a control process waits for goes at once (express) and first. Nothing
    // is dropped when the link is congested: the bridge waits (what it has not sent
    // waits in its inboxes, 4096 samples a topic), for the record must be whole (with
    // Drop, a lockstep run lost a dozen ticks of ServoStatus on loopback).
    let urgent = wake == Wake::Each;
    let publisher = session
        .declare_publisher(format!("{me}/data/{}", topic.as_str()))
        .congestion_control(CongestionControl::Block)
        .priority(if urgent { Priority::RealTime } else { Priority::Data })
        .express(urgent)
        .wait()?;
    fn boxed<T: std::fmt::Debug + ZeroCopySend + Payload + 'static>(
        inbox: Inbox<T>,
        publisher: zenoh::pubsub::Publisher<'static>,
        stamp: Stamp,
        keep: Keep<T>,
        timed: bool,
    ) -> Box<dyn Forward> {
        Box::new(Forwarding { inbox, publisher, stamp, keep, timed, buffer: Vec::with_capacity(16 << 10) })
    }
    Ok(match topic {
        Topic::TaskSetpoint => {
            boxed::<TaskSetpoint>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::CableSetpoint => {
            boxed::<CableSetpoint>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::ActuatorCommand => {
            boxed::<ActuatorCommand>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::SensorFeedback => {
            boxed::<SensorFeedback>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::ServoStatus => {
            boxed::<ServoStatus>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::PoseEstimate => {
            boxed::<PoseEstimate>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::SimTruth => boxed::<SimTruth>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent),
        Topic::Supervision => {
            boxed::<SupervisionNote>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::Health => {
            let split = split.clone();
            let own: Box<dyn Fn(&Health) -> bool> = Box::new(move |h| split.is_local_kind(h.kind));
            boxed::<Health>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, Some(own), urgent)
        }
        Topic::Tracker => {
            boxed::<TipMeasurement>(Inbox::woken(node, domain, topic, wake)?, publisher, stamp, None, urgent)
        }
        Topic::Link => return Err(format!("the topic {} does not cross", topic.as_str()).into()),
    })
}

/// One topic the peer sends: published here as its producer would.
trait Deliver {
    fn deliver(&self, data: &[u8]) -> Result<Result<(), Refusal>, Error>;
}

struct Delivery<T: std::fmt::Debug + ZeroCopySend + Payload + 'static> {
    outbox: Outbox<T>,
    stamp: Stamp,
}

impl<T: std::fmt::Debug + ZeroCopySend + Payload + PlainData + 'static> Deliver for Delivery<T> {
    fn deliver(&self, data: &[u8]) -> Result<Result<(), Refusal>, Error> {
        match wire::decode::<T>(self.stamp, data) {
            Ok(sample) => self.outbox.send(&sample).map(Ok),
            Err(refusal) => Ok(Err(refusal)),
        }
    }
}

/// Why the inbound thread stopped.
#[derive(Debug, thiserror::Error)]
pub enum InboundError {
    #[error(transparent)]
    Ipc(#[from] Error),
    #[error("zenoh: {0}")]
    Zenoh(zenoh::Error),
}

/// The inbound thread: every sample of the peer's into this host's domain, through a
/// node of its own (iceoryx2's ports stay on the thread that made them).
fn deliver_all(
    domain: &str,
    topics: &[Topic],
    stamp: Stamp,
    (samples, echo): (
        &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
        &zenoh::pubsub::Publisher<'static>,
    ),
    counters: &Counters,
    stop: &AtomicBool,
) -> Result<(), InboundError> {
    let node = node(domain, "bridge-in")?;
    let mut deliveries: Vec<(&'static str, Box<dyn Deliver>)> = Vec::new();
    for &topic in topics {
        fn boxed<T: std::fmt::Debug + ZeroCopySend + Payload + PlainData + 'static>(
            node: &Node<ipc::Service>,
            domain: &str,
            topic: Topic,
            stamp: Stamp,
        ) -> Result<Box<dyn Deliver>, Error> {
            Ok(Box::new(Delivery::<T> { outbox: Outbox::new(node, domain, topic)?, stamp }))
        }
        let delivery = match topic {
            Topic::TaskSetpoint => boxed::<TaskSetpoint>(&node, domain, topic, stamp),
            Topic::CableSetpoint => boxed::<CableSetpoint>(&node, domain, topic, stamp),
            Topic::ActuatorCommand => boxed::<ActuatorCommand>(&node, domain, topic, stamp),
            Topic::SensorFeedback => boxed::<SensorFeedback>(&node, domain, topic, stamp),
            Topic::ServoStatus => boxed::<ServoStatus>(&node, domain, topic, stamp),
            Topic::PoseEstimate => boxed::<PoseEstimate>(&node, domain, topic, stamp),
            Topic::SimTruth => boxed::<SimTruth>(&node, domain, topic, stamp),
            Topic::Health => boxed::<Health>(&node, domain, topic, stamp),
            Topic::Supervision => boxed::<SupervisionNote>(&node, domain, topic, stamp),
            Topic::Tracker => boxed::<TipMeasurement>(&node, domain, topic, stamp),
            Topic::Link => continue,
        }?;
        deliveries.push((topic.as_str(), delivery));
    }
    let mut last_warning: Option<Instant> = None;
    while !stop.load(Ordering::SeqCst) {
        let Some(sample) = samples.recv_timeout(Duration::from_millis(50)).map_err(InboundError::Zenoh)? else {
            continue;
        };
        let key = sample.key_expr().as_str();
        let topic = key.rsplit_once('/').map_or(key, |(_, t)| t);
        let Some((_, delivery)) = deliveries.iter().find(|(t, _)| *t == topic) else {
            counters.refused.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let data = sample.payload().to_bytes();
        match delivery.deliver(&data)? {
            Ok(()) => {
                counters.received.fetch_add(1, Ordering::Relaxed);
                counters.last_received_ns.store(monotonic_ns(), Ordering::Relaxed);
                // Published here: its send time goes back (a lost echo is a lost figure).
                if let Some(sent) = sample.attachment() {
                    echo.put(sent.clone()).wait().map_err(InboundError::Zenoh)?;
                }
            }
            Err(refusal) => {
                counters.refused.fetch_add(1, Ordering::Relaxed);
                if last_warning.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                    last_warning = Some(Instant::now());
                    warn!(key, "refused a sample from the peer: {refusal}");
                }
            }
        }
    }
    Ok(())
}
