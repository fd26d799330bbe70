//! Recording a lockstep run: every message the live stack would publish goes into
//! `<METHOD>.mcap` (same keys, schemas and Foxglove twins as `recorder record`) and through the
//! same Rerun mapping into `<METHOD>.rrd`. Log times are the simulated clock.

use crate::world::Watch;
use controller::online::node::RobotController;
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::RobotId;
use recorder::rerun_sink::{RerunError, RerunSink};
use recorder::sink::{Counts, McapSink, SinkError};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error(transparent)]
    Rerun(#[from] RerunError),
}

/// A [`Watch`] that records; the first write error stops further writes and is kept.
pub struct Recording<P: FnMut(u64)> {
    keys: Keys,
    mcap: Option<McapSink>,
    rerun: Option<RerunSink>,
    progress: P,
    error: Option<RecordError>,
}

impl<P: FnMut(u64)> std::fmt::Debug for Recording<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("mcap", &self.mcap)
            .field("rerun", &self.rerun)
            .finish_non_exhaustive()
    }
}

/// What a recorded run wrote.
#[derive(Debug, Clone, Default)]
pub struct Written {
    pub counts: Counts,
    pub rerun_entries: u64,
}

impl<P: FnMut(u64)> Recording<P> {
    pub fn new(keys: Keys, mcap: McapSink, rerun: Option<RerunSink>, progress: P) -> Recording<P> {
        Recording {
            keys,
            mcap: Some(mcap),
            rerun,
            progress,
            error: None,
        }
    }

    /// Opens `<dir>/<name>.mcap` and, when `rrd`, `<dir>/<name>.rrd`.
    pub fn create(
        dir: &std::path::Path,
        name: &str,
        metadata: std::collections::BTreeMap<String, String>,
        scenario: &Scenario,
        rrd: bool,
        progress: P,
    ) -> Result<Recording<P>, RecordError> {
        let keys = Keys::default();
        let mcap = McapSink::create(&dir.join(format!("{name}.mcap")), keys.clone(), metadata)?
            .with_scene(recorder::scene::Scene::new(
                keys.clone(),
                Some(scenario.clone()),
            ));
        let rerun = if rrd {
            Some(RerunSink::file(
                &dir.join(format!("{name}.rrd")),
                name,
                Some(scenario.clone()),
            )?)
        } else {
            None
        };
        Ok(Recording::new(keys, mcap, rerun, progress))
    }

    /// Closes the files.
    pub fn finish(mut self) -> Result<Written, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        let mut w = Written::default();
        if let Some(m) = self.mcap.take() {
            w.counts = m.finish()?;
        }
        if let Some(r) = self.rerun.take() {
            w.rerun_entries = r.finish()?;
        }
        Ok(w)
    }

    fn write(
        &mut self,
        robot: RobotId,
        stream: Stream,
        payload: &[u8],
        t: u64,
    ) -> Result<(), RecordError> {
        if let Some(m) = self.mcap.as_mut() {
            m.record(&self.keys.robot(robot, stream), payload, t)?;
        }
        if let Some(r) = self.rerun.as_mut() {
            r.ingest(robot, stream, payload)?;
        }
        Ok(())
    }
}

impl<P: FnMut(u64)> Watch for Recording<P> {
    fn step(&mut self, k: u64, _ctrls: &[RobotController]) {
        (self.progress)(k);
    }

    fn wants_messages(&self) -> bool {
        true
    }

    fn message(&mut self, robot: RobotId, stream: Stream, payload: &[u8], time_ns: u64) {
        if self.error.is_some() {
            return;
        }
        if let Err(e) = self.write(robot, stream, payload, time_ns) {
            self.error = Some(e);
        }
    }
}
