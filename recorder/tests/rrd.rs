//! A recording converted to `.rrd` and decoded again with Rerun's own decoder: the blueprint,
//! the world, the plots and the events are all there, on the expected entities.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{BridgeEvent, BridgeEventKind, Command, Pose};
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use recorder::sink::{metadata, McapSink};
use rerun::log::{Chunk, LogMsg};
use std::collections::BTreeMap;
use std::io::BufReader;

const STEPS: u64 = 20;

/// A header of step k from `c` of `system` (the sender the message's key names: the viewer
/// shows a message only on its sender's own key).
fn header(k: u64, system: u16, c: Component) -> Header {
    Header {
        stamp: Stamp(k * 50_000_000),
        seq: k,
        sender: Sender {
            system,
            component: c,
        },
    }
}

/// Entity path -> rows of the recording store, and the entity paths of the blueprint store.
fn decode(path: &std::path::Path) -> (BTreeMap<String, u64>, Vec<String>) {
    let file = std::fs::File::open(path).unwrap();
    let mut rows = BTreeMap::new();
    let mut blueprint = Vec::new();
    for msg in re_log_encoding::DecoderApp::decode_lazy(BufReader::new(file)) {
        let msg = msg.unwrap();
        let LogMsg::ArrowMsg(store, arrow) = &msg else {
            continue;
        };
        let chunk = Chunk::from_arrow_msg(arrow).unwrap();
        let path = chunk.entity_path().to_string();
        if store.kind() == rerun::StoreKind::Blueprint {
            blueprint.push(path);
        } else {
            *rows.entry(path).or_insert(0) += chunk.num_rows() as u64;
        }
    }
    (rows, blueprint)
}

#[test]
fn converted_recording_decodes_with_rerun() {
    let dir = std::env::temp_dir().join(format!("rrd{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (mcap, rrd) = (dir.join("run.mcap"), dir.join("run.rrd"));
    let scenario_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let text = std::fs::read_to_string(scenario_path).unwrap();
    let keys = Keys::default();
    let mut sink = McapSink::create(
        &mcap,
        keys.clone(),
        metadata(keys.namespace(), Some(("paper.toml", &text)), None, None),
    )
    .unwrap();
    for k in 0..STEPS {
        for r in 1..=4u16 {
            let id = RobotId(r);
            let pose = Pose {
                header: header(k, 0, Component::CameraLocalizer),
                robot: id,
                frame: k,
                x: f64::from(r) + 0.01 * k as f64,
                y: 0.0,
                theta: 0.1 * f64::from(r),
                quality: 1.0,
            };
            let t = k * 50_000_000;
            sink.record(
                &keys.robot(id, Stream::Pose),
                &codec::encode(&pose).unwrap(),
                t,
            )
            .unwrap();
            let cmd = Command {
                header: header(k, r, Component::Controller),
                robot: id,
                step: k,
                v: 0.3,
                w: 0.0,
                valid_until: Stamp(t + 50_000_000),
                session: 1,
            };
            sink.record(
                &keys.robot(id, Stream::Cmd),
                &codec::encode(&cmd).unwrap(),
                t,
            )
            .unwrap();
        }
    }
    let ev = BridgeEvent {
        header: header(3, 2, Component::RobotBridge),
        robot: RobotId(2),
        kind: BridgeEventKind::WatchdogStop,
        detail: "no command for 0.5 s".into(),
    };
    sink.record(
        &keys.robot(RobotId(2), Stream::Event),
        &codec::encode(&ev).unwrap(),
        1,
    )
    .unwrap();
    // Not a pose: converted into a warning, not lost.
    sink.record(
        &keys.robot(RobotId(3), Stream::Pose),
        b"{\"garbage\":true}",
        2,
    )
    .unwrap();
    sink.finish().unwrap();

    let rec = recorder::read::load(&mcap).unwrap();
    assert!(rec.truncated.is_none());
    let report = recorder::convert::to_rrd(&rec, &rrd, None).unwrap();
    assert_eq!(report.messages, STEPS * 8 + 2);
    assert_eq!(report.unmapped, 0);

    let (rows, blueprint) = decode(&rrd);
    assert!(
        blueprint.iter().any(|p| p.ends_with("/ViewContents")),
        "the blueprint is in the file: {blueprint:?}"
    );
    // A file's plots show the whole run: no visible time range is set (a served stream's
    // are the last minute, `late_viewer`).
    assert!(
        !blueprint.iter().any(|p| p.ends_with("/VisibleTimeRanges")),
        "{blueprint:?}"
    );
    for r in 1..=4 {
        assert_eq!(
            rows.get(&format!("/world/robots/{r}")),
            Some(&STEPS),
            "{rows:?}"
        );
        assert_eq!(
            rows.get(&format!("/world/robots/{r}/heading")),
            Some(&STEPS)
        );
        // One value per step plus the static series style (name and colour, from the scenario).
        assert_eq!(
            rows.get(&format!("/plots/input/{r}/v_a")),
            Some(&(STEPS + 1))
        );
        // The limits come from the scenario in the metadata.
        assert_eq!(
            rows.get(&format!("/plots/input/{r}/w_max")),
            Some(&(STEPS + 1))
        );
    }
    // One E_f per step (robot 3's garbage pose does not complete a step), plus its style.
    assert_eq!(rows.get("/plots/formation/E_f"), Some(&(STEPS + 1)));
    assert_eq!(rows.get("/world/formation"), Some(&STEPS));
    // The watchdog stop and the undecodable pose.
    assert_eq!(rows.get("/events/2"), Some(&1));
    assert_eq!(rows.get("/events/3"), Some(&1));
}

#[test]
fn a_rate_limited_sink_logs_each_entity_at_most_that_often_and_every_event() {
    let dir = std::env::temp_dir().join(format!("rrd-hz{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("hz.rrd");
    let keys = Keys::default();
    let mut sink = recorder::rerun_sink::RerunSink::file(&rrd, "hz", None)
        .unwrap()
        .at_most_hz(5.0);
    // 100 poses of robot 1, 20 a second (5 s), and an event with each.
    let frames = 100u64;
    for k in 0..frames {
        let pose = Pose {
            header: header(k, 0, Component::CameraLocalizer),
            robot: RobotId(1),
            frame: k,
            x: 0.01 * k as f64,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
        };
        let t = k * 50_000_000;
        sink.ingest_key(
            &keys,
            &keys.robot(RobotId(1), Stream::Pose),
            &codec::encode(&pose).unwrap(),
            t,
        )
        .unwrap();
        let ev = BridgeEvent {
            header: header(k, 1, Component::RobotBridge),
            robot: RobotId(1),
            kind: BridgeEventKind::WatchdogStop,
            detail: format!("stop {k}"),
        };
        sink.ingest_key(
            &keys,
            &keys.robot(RobotId(1), Stream::Event),
            &codec::encode(&ev).unwrap(),
            t,
        )
        .unwrap();
    }
    sink.finish().unwrap();
    let (rows, _) = decode(&rrd);
    // 5 s at 5 Hz: the poses at 0, 0.2, ..., 4.8 s (one every 4th of 20 Hz).
    assert_eq!(rows.get("/world/robots/1"), Some(&(frames / 4)), "{rows:?}");
    assert_eq!(rows.get("/events/1"), Some(&frames), "{rows:?}");
    std::fs::remove_dir_all(&dir).ok();
}
