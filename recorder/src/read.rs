//! Loading a recording: its `adrfc` metadata and its messages in file order. A file cut short
//! (a killed recorder) is read up to its last complete chunk, and says where it stopped.

use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("reading {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file")]
    NotMcap {
        path: String,
        #[source]
        source: mcap::McapError,
    },
}

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub topic: String,
    pub schema: Option<String>,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// A recording loaded into memory.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The `adrfc` metadata record (software version, namespace, scenario, design, method).
    pub metadata: BTreeMap<String, String>,
    pub messages: Vec<Recorded>,
    /// Why reading stopped before the end of the file, if it did.
    pub truncated: Option<String>,
}

impl Recording {
    /// The messages of one topic, in file order.
    pub fn topic<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a Recorded> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }
}

/// The longest record (or decompressed chunk) believed: a hundred times the file, between 16 MiB
/// and 1 GiB. A damaged length field can claim exabytes, and the reader reserves what a record
/// claims before it reads it.
fn record_limit(file_len: usize) -> usize {
    file_len.saturating_mul(100).clamp(16 << 20, 1 << 30)
}

/// Every record of a file in order, chunks unpacked, lengths bounded by [`record_limit`] and each
/// chunk's CRC checked before its records are believed. `mcap::MessageStream` sets no length
/// limit, so a damaged file could make it reserve any amount of memory and abort the process.
pub struct Records<'a> {
    buf: &'a [u8],
    reader: mcap::sans_io::LinearReader,
}

impl std::fmt::Debug for Records<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Records")
            .field("unread", &self.buf.len())
            .finish_non_exhaustive()
    }
}

pub fn records(bytes: &[u8]) -> Records<'_> {
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(record_limit(bytes.len()))
        .with_validate_chunk_crcs(true)
        .with_prevalidate_chunk_crcs(true);
    Records {
        buf: bytes,
        reader: mcap::sans_io::LinearReader::new_with_options(options),
    }
}

impl Iterator for Records<'_> {
    type Item = Result<mcap::records::Record<'static>, mcap::McapError>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    let len = need.min(self.buf.len());
                    self.reader.insert(len).copy_from_slice(&self.buf[..len]);
                    self.reader.notify_read(len);
                    self.buf = &self.buf[len..];
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(|r| r.into_owned()));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

/// Reads `bytes` record by record: `on_message` for each message, `on_metadata` for each
/// metadata record. Returns why it stopped early, if it did.
pub fn scan(
    bytes: &[u8],
    mut on_metadata: impl FnMut(mcap::records::Metadata),
    mut on_message: impl FnMut(Recorded),
) -> Option<String> {
    use mcap::records::Record;
    let mut schemas: std::collections::HashMap<u16, String> = Default::default();
    let mut channels: std::collections::HashMap<u16, (String, u16)> = Default::default();
    for r in records(bytes) {
        match r {
            Ok(Record::Schema { header, .. }) => {
                schemas.insert(header.id, header.name);
            }
            Ok(Record::Channel(c)) => {
                channels.insert(c.id, (c.topic, c.schema_id));
            }
            Ok(Record::Message { header, data }) => match channels.get(&header.channel_id) {
                Some((topic, schema_id)) => on_message(Recorded {
                    topic: topic.clone(),
                    schema: schemas.get(schema_id).cloned(),
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }),
                None => {
                    return Some(format!(
                        "a message on channel {} that was never declared",
                        header.channel_id
                    ))
                }
            },
            Ok(Record::Metadata(m)) => on_metadata(m),
            Ok(_) => {}
            Err(e) => return Some(e.to_string()),
        }
    }
    None
}

/// Parses a recording held in memory.
pub fn parse(bytes: &[u8]) -> Result<Recording, mcap::McapError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(mcap::McapError::BadMagic);
    }
    let mut rec = Recording::default();
    let mut messages = Vec::new();
    let mut metadata = None;
    rec.truncated = scan(
        bytes,
        |m| {
            if m.name == "adrfc" {
                metadata = Some(m.metadata);
            }
        },
        |m| messages.push(m),
    );
    rec.messages = messages;
    if let Some(m) = metadata {
        rec.metadata = m;
    }
    Ok(rec)
}

/// Loads the recording at `path`.
pub fn load(path: &Path) -> Result<Recording, ReadError> {
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse(&bytes).map_err(|source| ReadError::NotMcap {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_that_is_not_mcap_is_refused_and_named() {
        let dir = std::env::temp_dir().join(format!("read{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("junk.mcap");
        std::fs::write(&f, b"junk\n").unwrap();
        let e = load(&f).unwrap_err();
        assert!(matches!(e, ReadError::NotMcap { .. }));
        assert!(e.to_string().contains("junk.mcap"), "{e}");
        let e = load(&dir.join("missing.mcap")).unwrap_err();
        assert!(e.to_string().contains("missing.mcap"), "{e}");
    }
}
