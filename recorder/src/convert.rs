//! `recorder convert`: an MCAP recording into a Rerun `.rrd` file through the same mapping the
//! live sink uses.

use crate::read::Recording;
use crate::rerun_sink::{RerunError, RerunSink};
use crate::sink::meta;
use interfaces::config::{ConfigError, Scenario};
use interfaces::keys::{Keys, DEFAULT_NAMESPACE};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    #[error(transparent)]
    Rerun(#[from] RerunError),
    #[error("the scenario in the recording's metadata: {0}")]
    Scenario(#[from] ConfigError),
}

/// What a conversion did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ConvertReport {
    /// Messages read from the recording (Foxglove twins excluded).
    pub messages: u64,
    /// Messages on keys outside the namespace's robot streams and liveliness tokens (not shown
    /// in Rerun).
    pub unmapped: u64,
    /// Entries logged to Rerun.
    pub entries: u64,
}

/// The scenario stored in a recording's metadata, if any.
pub fn scenario_of(rec: &Recording) -> Result<Option<Scenario>, ConfigError> {
    match rec.metadata.get(meta::SCENARIO) {
        None => Ok(None),
        Some(text) => {
            let file = rec
                .metadata
                .get(meta::SCENARIO_FILE)
                .map_or("scenario", String::as_str);
            Scenario::from_toml_str(text, format!("{file} (recording metadata)")).map(Some)
        }
    }
}

/// The key namespace a recording was made under.
pub fn keys_of(rec: &Recording) -> Keys {
    Keys::new(
        rec.metadata
            .get(meta::NAMESPACE)
            .map_or(DEFAULT_NAMESPACE, String::as_str),
    )
}

/// Converts `rec` into `out`; `scenario` overrides the one in the metadata.
pub fn to_rrd(
    rec: &Recording,
    out: &Path,
    scenario: Option<Scenario>,
) -> Result<ConvertReport, ConvertError> {
    let scenario = match scenario {
        Some(s) => Some(s),
        None => scenario_of(rec)?,
    };
    let keys = keys_of(rec);
    let name = out
        .file_stem()
        .map_or_else(|| "recording".into(), |s| s.to_string_lossy().into_owned());
    let mut sink = RerunSink::file(out, &name, scenario)?;
    let mut report = ConvertReport::default();
    for m in &rec.messages {
        if crate::scene::is_derived(&m.topic) {
            continue;
        }
        report.messages += 1;
        if !sink.ingest_key(&keys, &m.topic, &m.data, m.log_time)? {
            report.unmapped += 1;
        }
    }
    report.entries = sink.finish()?;
    Ok(report)
}
