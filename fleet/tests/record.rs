//! Recording a lockstep experiment and re-simulating it: the MCAP file read back holds every
//! published message on a channel with a schema, stamps never go backwards, the `.rrd` decodes,
//! and a fresh controller fed the recorded inputs gives the recorded outputs bit for bit, while
//! a changed gain is caught at the first step it changes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const STEPS: &str = "60";

fn scenario() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper.toml")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adrfc-fleet-rec-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fleet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn record(out: &Path) {
    record_of(&scenario(), out, &[]);
}

/// `fleet experiment SCENARIO --record` of ADRFC into `out`, with `extra` options.
fn record_of(scenario: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "experiment",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--methods",
        "ADRFC",
        "--steps",
        STEPS,
        "--quiet",
        "--record",
    ];
    args.extend_from_slice(extra);
    let o = fleet(&args);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn recorded_experiment_reads_back_complete_and_resimulates_exactly() {
    let out = tmp("exact");
    record(&out);
    let mcap = out.join("ADRFC.mcap");
    let bytes = std::fs::read(&mcap).unwrap();

    // Read back with the mcap crate: every channel has a schema, stamps are monotonic.
    let mut per_topic: std::collections::BTreeMap<String, (u64, u64)> = Default::default();
    let mut plans_expected = 0u64;
    let mut traces = 0u64;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert!(!schema.data.is_empty());
        let e = per_topic.entry(m.channel.topic.clone()).or_insert((0, 0));
        assert!(m.publish_time >= e.1, "{} went backwards", m.channel.topic);
        *e = (e.0 + 1, m.publish_time);
        if m.channel.topic.ends_with("/trace") {
            traces += 1;
            let t: interfaces::msg::StepTrace = interfaces::codec::decode(&m.data).unwrap();
            // The warm start, every round, and the final plan.
            plans_expected += 2 + t.rounds.len() as u64;
        }
    }
    let steps: u64 = STEPS.parse().unwrap();
    assert_eq!(traces, 4 * steps);
    for r in 1..=4 {
        for s in [
            "pose",
            "pose/foxglove",
            "truth",
            "truth/foxglove",
            "cmd",
            "state",
            "trace",
        ] {
            let key = format!("adrfc/robot/{r}/{s}");
            assert_eq!(per_topic.get(&key).map(|c| c.0), Some(steps), "{key}");
        }
    }
    let plans: u64 = (1..=4)
        .map(|r| per_topic[&format!("adrfc/robot/{r}/plan")].0)
        .sum();
    assert_eq!(plans, plans_expected, "every Nash round's plan is recorded");

    // The metadata carries the scenario, the design and the method.
    let rec = recorder::read::parse(&bytes).unwrap();
    assert_eq!(
        rec.metadata.get("method").map(String::as_str),
        Some("ADRFC")
    );
    assert!(rec.metadata["scenario"].contains("[design]"));
    assert!(rec.metadata["design"].contains("certificates"));

    // The .rrd is a Rerun file with the recording's entities.
    let rrd = std::fs::read(out.join("ADRFC.rrd")).unwrap();
    let n = re_log_encoding::DecoderApp::decode_lazy(std::io::BufReader::new(&rrd[..]))
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
        .len();
    assert!(n > 10, "{n} Rerun messages");

    // Re-simulation with the recorded scenario: no difference.
    let o = fleet(&["resim", mcap.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("no differences"), "{}", text(&o));

    // What if R were doubled: the outputs differ, and the first differing step is named.
    let changed = std::fs::read_to_string(scenario())
        .unwrap()
        .replace("r = [20.0, 20.0]", "r = [40.0, 40.0]");
    assert!(changed.contains("r = [40.0, 40.0]"));
    let what_if = out.join("what-if.toml");
    std::fs::write(&what_if, changed).unwrap();
    let json = out.join("resim.json");
    let o = fleet(&[
        "resim",
        mcap.to_str().unwrap(),
        "--scenario",
        what_if.to_str().unwrap(),
        "--out",
        json.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert!(text(&o).contains("first difference: robot"), "{}", text(&o));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let robots = r["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 4);
    assert!(robots
        .iter()
        .any(|x| x["differing_steps"].as_u64().unwrap() > 0));
    assert!(robots.iter().all(|x| x["steps"].as_u64() == Some(steps)));
}

#[test]
fn resim_refuses_a_recording_without_traces() {
    let out = tmp("none");
    let f = out.join("empty.mcap");
    let keys = interfaces::keys::Keys::default();
    let meta = recorder::sink::metadata(keys.namespace(), None, None, Some("ADRFC"));
    recorder::sink::McapSink::create(&f, keys, meta)
        .unwrap()
        .finish()
        .unwrap();
    let o = fleet(&[
        "resim",
        f.to_str().unwrap(),
        "--scenario",
        scenario().to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("no step traces"), "{}", text(&o));
}

#[test]
fn a_recording_with_late_plans_resimulates_exactly() {
    // Plans lost and delayed: the late neighbours are an input of the recording, and the
    // re-simulation counts them as the run did.
    let out = tmp("late");
    let mut toml = std::fs::read_to_string(scenario()).unwrap();
    assert!(!toml.contains("[faults]"));
    toml.push_str(
        "\n[faults]\nseed = 3\n[[faults.links]]\nstream = \"plan\"\nloss = 0.3\ndelay = 0.05\n",
    );
    let lossy = out.join("lossy.toml");
    std::fs::write(&lossy, toml).unwrap();
    record_of(&lossy, &out, &["--no-rrd"]);
    let mcap = out.join("ADRFC.mcap");
    let rec = recorder::read::parse(&std::fs::read(&mcap).unwrap()).unwrap();
    let late: usize = rec
        .messages
        .iter()
        .filter(|m| m.topic.ends_with("/trace"))
        .map(|m| {
            let t: interfaces::msg::StepTrace = interfaces::codec::decode(&m.data).unwrap();
            t.late.len()
        })
        .sum();
    assert!(late > 0, "the faults made plans late");
    let o = fleet(&["resim", mcap.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("no differences"), "{}", text(&o));
}
