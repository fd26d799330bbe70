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
    /// The end of the bytes was signalled (a zero-length read).
    eof: bool,
    /// The records of the chunk being read: its decompressed bytes and the read position.
    chunk: Option<(Vec<u8>, usize)>,
    limit: usize,
}

impl std::fmt::Debug for Records<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Records")
            .field("unread", &self.buf.len())
            .finish_non_exhaustive()
    }
}

pub fn records(bytes: &[u8]) -> Records<'_> {
    // Chunks come out whole and are decompressed here: mcap's own decompression loop can spin
    // forever on a damaged zstd stream whose chunk has no CRC (a fuzzed file hung it).
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(record_limit(bytes.len()))
        .with_emit_chunks(true);
    Records {
        buf: bytes,
        reader: mcap::sans_io::LinearReader::new_with_options(options),
        eof: false,
        chunk: None,
        limit: record_limit(bytes.len()),
    }
}

/// Why a chunk could not be read.
fn chunk_error(why: String) -> mcap::McapError {
    mcap::McapError::Io(std::io::Error::new(std::io::ErrorKind::InvalidData, why))
}

/// A chunk's records, decompressed (at most `limit` bytes) and checked against its CRC.
fn unchunk(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
    limit: usize,
) -> Result<Vec<u8>, mcap::McapError> {
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|n| *n <= limit)
        .ok_or_else(|| chunk_error(format!("a chunk of {} bytes", header.uncompressed_size)))?;
    let out = match header.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size)
            .map_err(|e| chunk_error(format!("a damaged zstd chunk: {e}")))?,
        other => {
            return Err(chunk_error(format!(
                "chunk compression `{other}` is not supported"
            )))
        }
    };
    if out.len() != size {
        return Err(chunk_error(format!(
            "a chunk of {} bytes that says {size}",
            out.len()
        )));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&out) != header.uncompressed_crc {
        return Err(chunk_error("a chunk whose CRC does not match".into()));
    }
    Ok(out)
}

impl Iterator for Records<'_> {
    type Item = Result<mcap::records::Record<'static>, mcap::McapError>;

    fn next(&mut self) -> Option<Self::Item> {
        // A loop, not recursion: a file of many empty chunks must not grow the stack.
        loop {
            if let Some(r) = self.step() {
                return r;
            }
        }
    }
}

impl Records<'_> {
    /// One step: Some(the next item, or None at the end), or None to go on (a chunk was
    /// unpacked).
    fn step(&mut self) -> Option<Option<<Self as Iterator>::Item>> {
        // The records of a chunk: opcode (1 byte), length (8, little-endian), body.
        if let Some((bytes, at)) = &mut self.chunk {
            if *at < bytes.len() {
                let rest = &bytes[*at..];
                let Some(len) = rest
                    .get(1..9)
                    .and_then(|b| <[u8; 8]>::try_from(b).ok())
                    .map(u64::from_le_bytes)
                    .and_then(|n| usize::try_from(n).ok())
                    .filter(|n| *n <= rest.len() - 9)
                else {
                    self.chunk = None;
                    return Some(Some(Err(chunk_error(
                        "a record cut short in a chunk".into(),
                    ))));
                };
                let (opcode, body) = (rest[0], &rest[9..9 + len]);
                *at += 9 + len;
                return Some(Some(
                    mcap::parse_record(opcode, body).map(|r| r.into_owned()),
                ));
            }
            self.chunk = None;
        }
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    // More wanted after the end was signalled: some damaged files make the
                    // reader ask forever (a fuzzed input hung it), so the end is an error.
                    if self.buf.is_empty() && self.eof {
                        return Some(Some(Err(mcap::McapError::UnexpectedEof)));
                    }
                    self.eof |= self.buf.is_empty();
                    let len = need.min(self.buf.len());
                    self.reader.insert(len).copy_from_slice(&self.buf[..len]);
                    self.reader.notify_read(len);
                    self.buf = &self.buf[len..];
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { data, opcode })
                    if opcode == mcap::records::op::CHUNK =>
                {
                    let chunk = match mcap::parse_record(opcode, data) {
                        Ok(mcap::records::Record::Chunk { header, data }) => {
                            unchunk(&header, &data, self.limit)
                        }
                        Ok(_) => Err(chunk_error("a chunk that is not one".into())),
                        Err(e) => Err(e),
                    };
                    match chunk {
                        Ok(bytes) => {
                            self.chunk = Some((bytes, 0));
                            return None;
                        }
                        Err(e) => return Some(Some(Err(e))),
                    }
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { data, opcode }) => {
                    return Some(Some(
                        mcap::parse_record(opcode, data).map(|r| r.into_owned()),
                    ));
                }
                Err(e) => return Some(Some(Err(e))),
            }
        }
        Some(None)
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

/// The recording readers as a fuzz target (`interfaces::fuzz`) on mutations of `valid` (a
/// small MCAP file): [`parse`] and the summary of `recorder info`. Invariant: no reader
/// returns more messages than the file has bytes.
pub fn fuzz_target(valid: Vec<u8>) -> interfaces::fuzz::Target {
    interfaces::fuzz::Target::new("MCAP recording", vec![valid], |b| {
        let info = crate::info::read(b);
        let n: u64 = info.channels.values().map(|c| c.messages).sum();
        if n as usize > b.len() {
            return Err(format!("{n} messages in {} bytes", b.len()));
        }
        match parse(b) {
            Ok(r) if r.messages.len() > b.len() => Err(format!(
                "{} messages in {} bytes",
                r.messages.len(),
                b.len()
            )),
            Ok(r) => Ok(r.truncated.is_none()),
            Err(_) => Ok(false),
        }
    })
}

/// A small valid recording (20 poses of robot 1 under namespace `t`), written to `path`.
pub fn sample_recording(path: &Path) -> Result<Vec<u8>, crate::sink::SinkError> {
    use interfaces::keys::{Keys, Stream};
    use interfaces::msg::Pose;
    use interfaces::{Component, Header, RobotId, Sender, Stamp};
    let keys = Keys::new("t");
    let key = keys.robot(RobotId(1), Stream::Pose);
    let mut sink = crate::sink::McapSink::create(path, keys, Default::default())?;
    for k in 0..20u64 {
        let p = Pose {
            header: Header {
                stamp: Stamp(k * 50_000_000),
                seq: k,
                sender: Sender {
                    system: 0,
                    component: Component::CameraLocalizer,
                },
            },
            robot: RobotId(1),
            frame: k,
            x: k as f64,
            y: 0.0,
            theta: 0.1,
            quality: 1.0,
        };
        let bytes = interfaces::codec::encode(&p).unwrap_or_default();
        sink.record(&key, &bytes, 1_000 + k)?;
    }
    sink.finish()?;
    Ok(std::fs::read(path).unwrap_or_default())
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
