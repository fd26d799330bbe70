//! Sustained recording throughput: the MCAP sink (stamp extraction, channel lookup, Foxglove
//! twins of the poses, zstd chunks) against the raw `mcap` writer given the same messages on the
//! same channels with the same compression and chunk size.

use crate::sink::{metadata, McapSink, SinkError};
use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, ControlMode, ControllerState, Plan, Pose, SolveStatus};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::Path;
use std::time::Instant;

/// The message mix of a running 4-robot formation at one step: per robot one pose, two plans
/// (warm start and one Nash round, horizon 10), a state and a command.
pub fn workload(keys: &Keys, steps: u64) -> Result<Vec<(String, Vec<u8>, u64)>, codec::CodecError> {
    let mut out = Vec::new();
    for k in 0..steps {
        let stamp = Stamp(k * 50_000_000);
        for r in 1..=4u16 {
            let id = RobotId(r);
            let header = |c| Header {
                stamp,
                seq: k,
                sender: Sender {
                    system: r,
                    component: c,
                },
            };
            let t = stamp.0;
            let x = k as f64 * 0.01 + f64::from(r);
            out.push((
                keys.robot(id, Stream::Pose),
                codec::encode(&Pose {
                    header: header(Component::CameraLocalizer),
                    robot: id,
                    frame: k,
                    x,
                    y: x.sin(),
                    theta: x.cos(),
                    quality: 0.97,
                })?,
                t,
            ));
            for round in 0..2 {
                out.push((
                    keys.robot(id, Stream::Plan),
                    codec::encode(&Plan {
                        header: header(Component::Controller),
                        robot: id,
                        step: k,
                        round,
                        y_e: [x * 0.1, -x * 0.01, 0.3],
                        y_hat: [x * 0.11, -x * 0.012, 0.29],
                        phi_hat: (0..11)
                            .map(|l| [0.1 / f64::from(l + 1), 0.02, -0.3])
                            .collect(),
                        u_e: (0..10).map(|l| [0.01 * f64::from(l), -0.2]).collect(),
                        change: 0.004,
                        done: round == 1,
                    })?,
                    t,
                ));
            }
            out.push((
                keys.robot(id, Stream::State),
                codec::encode(&ControllerState {
                    header: header(Component::Controller),
                    robot: id,
                    step: k,
                    phi_e: [x * 0.1, -x * 0.01, 0.3],
                    phi_hat: [x * 0.11, -x * 0.012, 0.29],
                    f_hat: 0.12,
                    u_e: [0.01, -0.2],
                    v: 0.31,
                    w: -0.12,
                    mode: ControlMode::Mpc,
                    solver_status: SolveStatus::Solved,
                    solve_time: 0.0007,
                    saturated: true,
                    nash_rounds: 2,
                    safety: Default::default(),
                    fallbacks: 0,
                    late_plans: 0,
                })?,
                t,
            ));
            out.push((
                keys.robot(id, Stream::Cmd),
                codec::encode(&Command {
                    header: header(Component::Controller),
                    robot: id,
                    step: k,
                    v: 0.31,
                    w: -0.12,
                    valid_until: Stamp(t + 50_000_000),
                    session: 1,
                })?,
                t,
            ));
        }
    }
    Ok(out)
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub messages: usize,
    pub payload_bytes: usize,
    pub sink_msgs_per_s: f64,
    pub raw_msgs_per_s: f64,
    /// sink / raw.
    pub ratio: f64,
    pub sink_file_bytes: u64,
    pub raw_file_bytes: u64,
}

/// Writes the workload through the sink and through the raw writer into `dir`; best of `runs`.
pub fn run(dir: &Path, steps: u64, runs: usize) -> Result<BenchReport, SinkError> {
    let keys = Keys::default();
    let msgs = workload(&keys, steps).map_err(|e| SinkError::Io {
        path: "(workload)".into(),
        source: std::io::Error::other(e.to_string()),
    })?;
    let io = |path: &Path| {
        let p = path.display().to_string();
        move |source| SinkError::Io { path: p, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let sink_path = dir.join("bench-sink.mcap");
    let raw_path = dir.join("bench-raw.mcap");
    let (mut best_sink, mut best_raw) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..runs.max(1) {
        let t0 = Instant::now();
        let mut sink = McapSink::create(
            &sink_path,
            keys.clone(),
            metadata(keys.namespace(), None, None, None),
        )?;
        for (key, data, t) in &msgs {
            sink.record(key, data, *t)?;
        }
        sink.finish()?;
        best_sink = best_sink.min(t0.elapsed().as_secs_f64());

        let t0 = Instant::now();
        let file = std::fs::File::create(&raw_path).map_err(io(&raw_path))?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            .profile("")
            .create(BufWriter::new(file))?;
        let mut channels: HashMap<&str, u16> = HashMap::new();
        for (i, (key, data, t)) in msgs.iter().enumerate() {
            let id = match channels.get(key.as_str()) {
                Some(&id) => id,
                None => {
                    let id = w.add_channel(0, key, "json", &BTreeMap::new())?;
                    channels.insert(key, id);
                    id
                }
            };
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: i as u32,
                    log_time: *t,
                    publish_time: *t,
                },
                data,
            )?;
        }
        w.finish()?;
        best_raw = best_raw.min(t0.elapsed().as_secs_f64());
    }
    let n = msgs.len();
    let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
    Ok(BenchReport {
        messages: n,
        payload_bytes: msgs.iter().map(|m| m.1.len()).sum(),
        sink_msgs_per_s: n as f64 / best_sink,
        raw_msgs_per_s: n as f64 / best_raw,
        ratio: best_raw / best_sink,
        sink_file_bytes: size(&sink_path),
        raw_file_bytes: size(&raw_path),
    })
}
