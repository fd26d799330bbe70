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

/// Parses a recording held in memory.
pub fn parse(bytes: &[u8]) -> Result<Recording, mcap::McapError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(mcap::McapError::BadMagic);
    }
    let mut rec = Recording::default();
    for r in mcap::read::LinearReader::new(bytes)? {
        match r {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "adrfc" => {
                rec.metadata = m.metadata;
            }
            Ok(_) => {}
            // Reported below by the message stream, which stops at the same place.
            Err(_) => break,
        }
    }
    for m in mcap::MessageStream::new(bytes)? {
        match m {
            Ok(m) => rec.messages.push(Recorded {
                topic: m.channel.topic.clone(),
                schema: m.channel.schema.as_ref().map(|s| s.name.clone()),
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            }),
            Err(e) => {
                rec.truncated = Some(e.to_string());
                break;
            }
        }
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
