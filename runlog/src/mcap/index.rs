//! After the run: the recorder's unchunked MCAP rewritten chunked and indexed, and the
//! readers of an MCAP (every message, every record, the whole run as a log).

use super::{record_of, McapError, TOPICS};
use crate::log::Header;

/// Bytes of a chunk in an indexed MCAP: a viewer reads (and a torn file loses) a chunk
/// at a time.
const INDEXED_CHUNK_BYTES: u64 = 1 << 20;

/// What [`index`] did with a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Indexed {
    pub messages: u64,
    /// Why reading stopped early (a SIGKILLed recorder's file ends mid-record): every
    /// complete record before it is kept.
    pub torn: Option<String>,
}

/// Rewrite `path` (an MCAP as the recorder writes it, unchunked, finished or torn) as a
/// chunked MCAP with message and chunk indexes and a summary, through a temporary file
/// renamed over it: the file is the old one or the new one, never half of either.
/// Streams (memory bounded by the chunk and the index); an error leaves the file as it
/// was.
pub fn index(path: &std::path::Path) -> Result<Indexed, McapError> {
    use mcap::records::Record as R;
    use std::collections::HashMap;
    let temporary = path.with_extension("mcap.indexing");
    let rewrite = || -> Result<Indexed, McapError> {
        let mut input = std::fs::File::open(path)?;
        let output = std::io::BufWriter::new(std::fs::File::create(&temporary)?);
        let mut output = Some(output);
        let mut writer: Option<mcap::Writer<std::io::BufWriter<std::fs::File>>> = None;
        let (mut schemas, mut channels) = (HashMap::new(), HashMap::new());
        let mut messages = 0;
        let torn = for_each_record(&mut input, |record| {
            if let R::Header(h) = &record {
                writer = Some(
                    mcap::WriteOptions::new()
                        .compression(None)
                        .profile(h.profile.clone())
                        .library(h.library.clone())
                        .chunk_size(Some(INDEXED_CHUNK_BYTES))
                        .create(output.take().expect("one header"))?,
                );
                return Ok(());
            }
            let w = writer.as_mut().ok_or(McapError::UnexpectedEof)?;
            match record {
                R::Schema { header, data } if !schemas.contains_key(&header.id) => {
                    schemas.insert(header.id, w.add_schema(&header.name, &header.encoding, &data)?);
                }
                R::Channel(c) if !channels.contains_key(&c.id) => {
                    let schema = schemas.get(&c.schema_id).copied().unwrap_or(0);
                    channels.insert(c.id, w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?);
                }
                R::Message { header, data } => {
                    let channel_id = *channels
                        .get(&header.channel_id)
                        .ok_or(McapError::UnknownChannel(header.sequence, header.channel_id))?;
                    w.write_to_known_channel(&mcap::records::MessageHeader { channel_id, ..header }, &data)?;
                    messages += 1;
                }
                R::Metadata(m) => w.write_metadata(&m)?,
                R::Attachment { header, data, .. } => w.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })?,
                // The summary (repeated schemas and channels, statistics, indexes) is the
                // new writer's to make.
                _ => {}
            }
            Ok(())
        })?;
        let mut writer = writer.ok_or(McapError::UnexpectedEof)?;
        writer.finish()?;
        writer.into_inner().into_inner().map_err(|e| McapError::Io(e.into_error()))?.sync_all()?;
        std::fs::rename(&temporary, path)?;
        Ok(Indexed { messages, torn: torn.map(|e| e.to_string()) })
    };
    let result = rewrite();
    if result.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    result
}

/// Every record of the MCAP `input` up to its data's end (the summary after it is left
/// unread), streamed in bounded memory, each given to `f`. A file that ends early or
/// holds a record that does not parse stops there: that error is returned as `Ok(Some)`,
/// what came before it stands. An error of `f` or of reading the file is `Err`.
fn for_each_record(
    input: &mut impl std::io::Read,
    mut f: impl FnMut(mcap::records::Record) -> Result<(), McapError>,
) -> Result<Option<McapError>, McapError> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(LinearReaderOptions::default().with_skip_end_magic(true));
    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = input.read(reader.insert(need))?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => mcap::parse_record(opcode, data),
            Err(e) => Err(e),
        };
        match record {
            Ok(mcap::records::Record::DataEnd(_)) => break,
            Ok(r) => f(r)?,
            Err(e) => return Ok(Some(e)),
        }
    }
    Ok(None)
}

/// Every message of the MCAP at `path`, in file order, streamed (a file of any length
/// in bounded memory): `f(topic, log time ns, data)`. A file that ends early is read to
/// its last complete record; how many messages were read.
pub fn for_each_message(path: &std::path::Path, mut f: impl FnMut(&str, u64, &[u8])) -> Result<u64, McapError> {
    use mcap::records::Record as R;
    let mut topics = std::collections::HashMap::new();
    let mut messages = 0;
    let torn = for_each_record(&mut std::fs::File::open(path)?, |record| {
        match record {
            R::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            R::Message { header, data } => {
                if let Some(topic) = topics.get(&header.channel_id) {
                    f(topic, header.log_time, &data);
                    messages += 1;
                }
            }
            _ => {}
        }
        Ok(())
    })?;
    // Torn before anything of it was read: not an MCAP file.
    match torn {
        Some(e) if topics.is_empty() => Err(e),
        _ => Ok(messages),
    }
}

/// A run's MCAP read back as a run log: the header from the `config` metadata, the
/// records from the per-topic channels, in the order written (the ones [`shown`]). A file that ends early
/// (a SIGKILLed recorder's, a truncated copy) is read to its last complete chunk, and
/// `torn` says where it stopped.
pub fn read(path: &std::path::Path) -> Result<crate::log::Log, crate::log::LogError> {
    use crate::log::{Log, LogError};
    let io = |source| LogError::Io { path: path.into(), source };
    let bytes = std::fs::read(path).map_err(io)?;
    let ignore_end = || mcap::read::Options::IgnoreEndMagic.into();
    let not_mcap = |e: mcap::McapError| io(std::io::Error::other(format!("not an MCAP file: {e}")));
    let mut header = None;
    for record in mcap::read::LinearReader::new_with_options(&bytes, ignore_end()).map_err(not_mcap)? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "config" => {
                let field = |k: &str| m.metadata.get(k).cloned().unwrap_or_default();
                // Written since format 3; the MCAPs before it were all format 2.
                let format_version = field("format_version").parse().unwrap_or(2);
                if format_version != crate::log::FORMAT_VERSION {
                    return Err(LogError::Version { found: format_version });
                }
                header = Some(Header {
                    software_version: field("software_version"),
                    format_version,
                    domain: field("domain"),
                    lockstep: field("lockstep") == "true",
                    started_unix_s: 0.0,
                    config_toml: field("config_toml"),
                });
                break;
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let header = header.ok_or(LogError::NoHeader)?;
    let (mut records, mut torn) = (Vec::new(), None);
    for message in mcap::MessageStream::new_with_options(&bytes, ignore_end()).map_err(not_mcap)? {
        match message {
            Ok(m) => {
                let kind = TOPICS.iter().find(|(_, t)| *t == m.channel.topic).map(|(k, _)| *k);
                if let Some(r) = kind.and_then(|k| record_of(k, &m.data)) {
                    records.push(r);
                }
            }
            Err(e) => {
                torn = Some(format!("the MCAP stops after {} records: {e}", records.len()));
                break;
            }
        }
    }
    Ok(Log { header, records, torn, skipped_parts: Vec::new() })
}
