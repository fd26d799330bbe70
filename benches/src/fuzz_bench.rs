//! `fleet fuzz-bench`: millions of random and mutated inputs through every decoder of outside
//! input (the JSON codec of each message type, the scenario and design readers, MCAP reading,
//! the Kobuki stream and sub-payloads, the bridge's command checks, the MAVLink gateway), with
//! throughput, and panics and broken invariants counted (there must be none).

use interfaces::config::Scenario;
use interfaces::fuzz::{drive, Target};
use serde::Serialize;
use std::fmt::Write;

/// Every target, built from the scenario (its design for the design reader) and a scratch
/// folder (for the sample recording).
pub fn targets(s: &Scenario, scratch: &std::path::Path) -> anyhow::Result<Vec<Target>> {
    let mut v = interfaces::fuzz::contract_targets();
    let full = design::run(s)?;
    let json = serde_json::to_string(&full.to_json(s, 0.0))?;
    v.push(controller::certified::design_target(s.clone(), json));
    std::fs::create_dir_all(scratch)?;
    let rec = recorder::read::sample_recording(&scratch.join("sample.mcap"))?;
    v.push(recorder::read::fuzz_target(rec));
    v.extend(robot_bridge::fuzz::targets());
    v.push(mavlink_gateway::fuzz_target());
    v.push(mavlink_gateway::command_target());
    Ok(v)
}

/// One target's totals.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub name: String,
    pub inputs: u64,
    pub accepted: u64,
    pub refused: u64,
    pub panics: u64,
    pub violations: u64,
    pub first_failure: Option<String>,
    pub seconds: f64,
    pub inputs_per_second: f64,
}

/// Runs `inputs` through target `t` in chunks of a million (each chunk seeded by `seed` and its
/// index, so a failure names the chunk and iteration that reproduce it); `progress` after each.
pub fn run_target(t: &mut Target, inputs: u64, seed: u64, mut progress: impl FnMut(u64)) -> Row {
    const CHUNK: u64 = 1_000_000;
    let mut row = Row {
        name: t.name.clone(),
        inputs: 0,
        accepted: 0,
        refused: 0,
        panics: 0,
        violations: 0,
        first_failure: None,
        seconds: 0.0,
        inputs_per_second: 0.0,
    };
    let mut chunk = 0u64;
    while row.inputs < inputs {
        let n = CHUNK.min(inputs - row.inputs);
        let t0 = std::time::Instant::now();
        let d = drive(t, n, seed ^ (chunk << 32));
        row.seconds += t0.elapsed().as_secs_f64();
        if row.first_failure.is_none() {
            row.first_failure = d
                .first_failure
                .map(|(i, why)| format!("seed {seed}, chunk {chunk}, input {i}: {why}"));
        }
        row.inputs += d.inputs;
        row.accepted += d.accepted;
        row.refused += d.refused;
        row.panics += d.panics;
        row.violations += d.violations;
        chunk += 1;
        progress(row.inputs);
    }
    row.inputs_per_second = row.inputs as f64 / row.seconds.max(1e-9);
    row
}

/// The table of rows.
pub fn table(rows: &[Row]) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "| decoder | inputs | accepted | refused | panics | invariants broken | inputs/s | s |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {:.0} | {:.1} |",
            r.name,
            r.inputs,
            r.accepted,
            r.refused,
            r.panics,
            r.violations,
            r.inputs_per_second,
            r.seconds
        );
    }
    o
}

/// Peak resident memory of this process (kB), from /proc (None elsewhere).
pub fn peak_rss_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// The campaign of `fleet fuzz-bench`: the decoders named in `names`, `inputs` each, shared out
/// over `threads` workers of one pool (each worker builds its own decoders, which hold state
/// and are not `Send`, in `scratch/<worker>`), with progress lines in the log.
pub fn campaign(
    s: &interfaces::config::Scenario,
    names: &[String],
    inputs: u64,
    seed: u64,
    threads: usize,
    scratch: &std::path::Path,
) -> Result<Vec<Row>, String> {
    let workers: Vec<usize> = (0..threads).collect();
    let per_worker = lab::study::parallel(
        &workers,
        threads,
        |&w| -> Result<Vec<Row>, String> {
            let mut mine = Vec::new();
            let all = targets(s, &scratch.join(w.to_string())).map_err(|e| e.to_string())?;
            for (i, mut t) in all
                .into_iter()
                .filter(|t| names.contains(&t.name))
                .enumerate()
            {
                if i % threads != w {
                    continue;
                }
                let started = std::time::Instant::now();
                let name = t.name.clone();
                let row = run_target(&mut t, inputs, seed, |done| {
                    if done % 5_000_000 == 0 && done < inputs {
                        tracing::info!(
                            "  {name:<22} {done}/{inputs} ({:.0} s)",
                            started.elapsed().as_secs_f64()
                        );
                    }
                });
                tracing::info!(
                    "  {:<22} {} inputs, {} panics, {} broken, {:.0} inputs/s",
                    row.name,
                    row.inputs,
                    row.panics,
                    row.violations,
                    row.inputs_per_second
                );
                mine.push(row);
            }
            Ok(mine)
        },
        |_, _, _| {},
    );
    let mut rows = Vec::new();
    for r in per_worker {
        rows.extend(r?);
    }
    Ok(rows)
}
