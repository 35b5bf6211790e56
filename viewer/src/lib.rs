//! The live view: a run's topics served over the Foxglove WebSocket protocol while it
//! runs, the same channels as the run's MCAP (`cdhrm_runlog::mcap`: per-topic JSON,
//! `/tf`, `/scene`, `/log`), built by the same [`View`] from the same records.
//!
//! A non-real-time subscriber like the recorder: it polls its inboxes every
//! DRAIN_EVERY (nobody wakes it, so it costs the control loop no notification), builds
//! only what a connected client subscribed to (nothing at all with no client), and the
//! view's own decimation keeps 3D at 50 Hz and the per-topic channels at 100 Hz on the
//! 1 kHz clock. The server is Foxglove's SDK (`foxglove::WebSocketServer`), bound to
//! 127.0.0.1 unless told otherwise: the base controller's network is not the world's.

pub mod client;

use cdhrm_runlog::inboxes::{DrainError, TopicInboxes};
use cdhrm_runlog::mcap::{Sink, View, ViewError};
use cdhrm_shared::dataflow::Party;
use cdhrm_shared::transport;
use cdhrm_shared::Config;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tracing::{info, warn};

/// How often the viewer drains its inboxes: 200 Hz, above the view's 50 Hz 3D and
/// 100 Hz topics, and at lockstep's tens of times real time still well inside the
/// subscribers' buffers.
pub const DRAIN_EVERY: Duration = Duration::from_millis(5);

/// The Foxglove app's default connection.
pub const DEFAULT_PORT: u16 = 8765;

/// Why the viewer stopped.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error("{0}")]
    Transport(#[from] transport::Error),
    #[error("cannot serve on {address}: {source}")]
    Bind { address: String, source: foxglove::FoxgloveError },
    #[error("{0}")]
    View(#[from] ViewError),
}

/// Notes a client's subscription to the scene, whose static part went out before it
/// came (tubes, plates, board): the view sends it again.
#[derive(Default)]
struct SceneSubscriptions(AtomicBool);

impl ServerListener for SceneSubscriptions {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == "/scene" {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// The view into Foxglove SDK channels (which the server serves to its clients).
pub struct LiveSink {
    channels: Vec<Arc<RawChannel>>,
    scene_subscribed: Arc<SceneSubscriptions>,
}

impl Sink for LiveSink {
    fn channel(&mut self, topic: &str, schema_name: &str, schema: &serde_json::Value) -> Result<u16, ViewError> {
        let channel = ChannelBuilder::new(topic)
            .message_encoding("json")
            .schema(Schema::new(schema_name, "jsonschema", schema.to_string().into_bytes()))
            .build_raw()
            .map_err(|e| ViewError::Live(format!("channel {topic}: {e}")))?;
        self.channels.push(channel);
        Ok((self.channels.len() - 1) as u16)
    }

    fn wanted(&self, channel: u16) -> bool {
        self.channels.get(usize::from(channel)).is_some_and(|c| c.has_sinks())
    }

    fn scene_wanted_again(&self) -> bool {
        self.scene_subscribed.0.swap(false, Ordering::Relaxed)
    }

    fn write(&mut self, channel: u16, time_ns: u64, data: &[u8]) -> Result<(), ViewError> {
        if let Some(c) = self.channels.get(usize::from(channel)) {
            c.log_with_meta(data, PartialMetadata { log_time: Some(time_ns) });
        }
        Ok(())
    }
}

/// Where to serve, and the run to show.
pub struct Options {
    pub domain: String,
    pub config: Config,
    pub host: String,
    pub port: u16,
}

/// Serve `options.domain` until a stop is requested (SIGTERM, SIGINT, the launcher's
/// death).
pub fn run(options: &Options) -> Result<(), ViewerError> {
    let node = transport::node(&options.domain, "viewer")?;
    let domain = &options.domain;
    // Every topic the data flow gives the viewer, polled.
    let inboxes = TopicInboxes::open(&node, domain, Party::Viewer)?;
    let scene_subscribed = Arc::new(SceneSubscriptions::default());
    let sink = LiveSink { channels: Vec::new(), scene_subscribed: scene_subscribed.clone() };
    let mut view = View::with_sink(sink, &options.config)?;
    let address = format!("{}:{}", options.host, options.port);
    let server = foxglove::WebSocketServer::new()
        .name(format!("cdhrm {domain}"))
        .bind(options.host.clone(), options.port)
        .listener(scene_subscribed)
        .start_blocking()
        .map_err(|source| ViewerError::Bind { address: address.clone(), source })?;
    // The port actually bound (port 0 asks the system for a free one).
    info!(
        url = %format!("ws://{}:{}", options.host, server.port()),
        "viewer serving domain {domain}: in Foxglove, Open connection → Foxglove WebSocket → this URL"
    );
    let (mut watched, mut arm_mismatch_warned) = (false, false);
    while transport::keep_running(&node) {
        // Nobody connected: nothing is taken (the topics overwrite their oldest samples
        // for this subscriber, which costs their publishers nothing more). When the
        // first client comes, what queued meanwhile is dropped unshown: it is the past.
        let was_watched = std::mem::replace(&mut watched, server.client_count() > 0);
        if watched {
            drain(&inboxes, &mut view, was_watched)?;
        }
        if !arm_mismatch_warned && view.arm_mismatch() {
            arm_mismatch_warned = true;
            warn!("the run's arm is not the config's (pass the run's --config): no 3D frames");
        }
        std::thread::sleep(DRAIN_EVERY);
    }
    drop(server.stop());
    info!(messages = view.messages, "viewer stopped");
    Ok(())
}

/// Take every queued sample; with `show`, build the view's messages of those a client
/// wants. Shown from where the sample lies, as the recorder writes it: a sample nobody
/// wants is only released, one wanted becomes a message without a copy of its arrays.
fn drain(inboxes: &TopicInboxes, view: &mut View<LiveSink>, show: bool) -> Result<(), ViewerError> {
    let shown = inboxes.drain(|record| if show && view.needs_record(record) { view.record(record) } else { Ok(()) });
    match shown {
        Ok(_) => Ok(()),
        Err(DrainError::Receive(e)) => Err(e.into()),
        Err(DrainError::Taker(e)) => Err(e.into()),
    }
}
