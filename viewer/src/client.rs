//! A small Foxglove WebSocket client (subprotocol `foxglove.sdk.v1`), speaking to the
//! live view as the Foxglove app does: server info, channel advertisements, subscribe,
//! binary message data. What the live view's test and the latency benchmark's viewer
//! connect with.

use std::collections::HashMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::WebSocket;

/// The subprotocol the SDK's server negotiates with inline schemas.
pub const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// A channel the server advertised.
#[derive(Debug, Clone)]
pub struct Advertised {
    pub id: u64,
    pub topic: String,
    pub schema_name: String,
    pub encoding: String,
}

/// One message of a subscribed channel.
#[derive(Debug, Clone)]
pub struct Message {
    pub topic: String,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// What a read brought.
#[derive(Debug)]
pub enum Next {
    Message(Message),
    /// Nothing within the read timeout (the server is up, no message was due).
    Idle,
    /// The server closed the connection (the viewer stopped).
    Closed,
}

/// Why the client could not connect, subscribe or read.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("{url}: {source}")]
    Url { url: String, source: tungstenite::Error },
    #[error("cannot connect to {url}: {source}")]
    Connect { url: String, source: tungstenite::Error },
    #[error("read timeout: {0}")]
    Timeout(std::io::Error),
    #[error("{url}: no channels advertised within {timeout:?}")]
    NoChannels { url: String, timeout: Duration },
    #[error("{url}: closed before advertising its channels")]
    ClosedEarly { url: String },
    #[error("subscribe: {0}")]
    Subscribe(tungstenite::Error),
    #[error("read: {0}")]
    Read(tungstenite::Error),
    #[error("{source}: {text}")]
    NotJson { text: String, source: serde_json::Error },
}

pub struct FoxgloveClient {
    socket: WebSocket<MaybeTlsStream<TcpStream>>,
    pub server_name: String,
    pub channels: Vec<Advertised>,
    /// Topic per subscription id.
    subscriptions: HashMap<u32, String>,
}

/// Each read waits at most this long (so a caller can watch something else too).
const READ_TIMEOUT: Duration = Duration::from_millis(200);

impl FoxgloveClient {
    /// Connect to `url` (e.g. `ws://127.0.0.1:8765`), retrying while nothing listens
    /// there yet, for at most `timeout`; then read the server info and the channel
    /// advertisements.
    pub fn connect(url: &str, timeout: Duration) -> Result<Self, ClientError> {
        let mut request = url.into_client_request().map_err(|source| ClientError::Url { url: url.into(), source })?;
        request.headers_mut().insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().expect("a header value"));
        let deadline = Instant::now() + timeout;
        let (socket, _) = loop {
            match tungstenite::connect(request.clone()) {
                Ok(connected) => break connected,
                // Refused: the server is not listening yet (its process starting).
                Err(tungstenite::Error::Url(tungstenite::error::UrlError::UnableToConnect(_)))
                    if Instant::now() < deadline =>
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(source) => return Err(ClientError::Connect { url: url.into(), source }),
            }
        };
        if let MaybeTlsStream::Plain(stream) = socket.get_ref() {
            stream.set_read_timeout(Some(READ_TIMEOUT)).map_err(ClientError::Timeout)?;
        }
        let mut client =
            Self { socket, server_name: String::new(), channels: Vec::new(), subscriptions: HashMap::new() };
        // The server sends its info, then advertises the channels it has.
        let deadline = Instant::now() + timeout;
        while client.channels.is_empty() {
            if Instant::now() > deadline {
                return Err(ClientError::NoChannels { url: url.into(), timeout });
            }
            if let Next::Closed = client.receive()? {
                return Err(ClientError::ClosedEarly { url: url.into() });
            }
        }
        Ok(client)
    }

    /// Subscribe to every advertised channel whose topic `wanted` accepts.
    pub fn subscribe(&mut self, wanted: impl Fn(&str) -> bool) -> Result<usize, ClientError> {
        let mut subscriptions = Vec::new();
        for c in self.channels.iter().filter(|c| wanted(&c.topic)) {
            let id = self.subscriptions.len() as u32 + 1;
            self.subscriptions.insert(id, c.topic.clone());
            subscriptions.push(serde_json::json!({ "id": id, "channelId": c.id }));
        }
        let n = subscriptions.len();
        let request = serde_json::json!({ "op": "subscribe", "subscriptions": subscriptions });
        self.socket.send(tungstenite::Message::text(request.to_string())).map_err(ClientError::Subscribe)?;
        Ok(n)
    }

    /// The next message of a subscribed channel, or Idle (nothing within the read
    /// timeout, or a server info or advertisement taken in), or Closed.
    pub fn receive(&mut self) -> Result<Next, ClientError> {
        let message = match self.socket.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                return Ok(Next::Idle);
            }
            Err(
                tungstenite::Error::ConnectionClosed
                | tungstenite::Error::AlreadyClosed
                | tungstenite::Error::Protocol(tungstenite::error::ProtocolError::ResetWithoutClosingHandshake),
            ) => return Ok(Next::Closed),
            Err(e) => return Err(ClientError::Read(e)),
        };
        match message {
            tungstenite::Message::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(text.as_str())
                    .map_err(|source| ClientError::NotJson { text: text.to_string(), source })?;
                match v["op"].as_str() {
                    Some("serverInfo") => self.server_name = v["name"].as_str().unwrap_or_default().to_string(),
                    Some("advertise") => {
                        for c in v["channels"].as_array().into_iter().flatten() {
                            self.channels.push(Advertised {
                                id: c["id"].as_u64().unwrap_or(u64::MAX),
                                topic: c["topic"].as_str().unwrap_or_default().to_string(),
                                schema_name: c["schemaName"].as_str().unwrap_or_default().to_string(),
                                encoding: c["encoding"].as_str().unwrap_or_default().to_string(),
                            });
                        }
                    }
                    _ => {}
                }
                Ok(Next::Idle)
            }
            tungstenite::Message::Binary(bytes) => {
                // messageData: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
                if bytes.len() < 13 || bytes[0] != 1 {
                    return Ok(Next::Idle);
                }
                let id = u32::from_le_bytes(bytes[1..5].try_into().expect("4 bytes"));
                let log_time_ns = u64::from_le_bytes(bytes[5..13].try_into().expect("8 bytes"));
                let topic = self.subscriptions.get(&id).cloned().unwrap_or_default();
                Ok(Next::Message(Message { topic, log_time_ns, data: bytes[13..].to_vec() }))
            }
            tungstenite::Message::Close(_) => Ok(Next::Closed),
            _ => Ok(Next::Idle),
        }
    }
}
