//! A viewer that joins the web view's stream late, read with Rerun's own gRPC client (what the
//! page runs, here natively on the server behind the gate): it gets the blueprint with the
//! plots' window of the last minute, the arena and the newest state of every entity, even one
//! logged once at the start, while the stream's history stays within its memory limit (the
//! oldest poses are gone). The floor's entities come static: each replaces the last.

use interfaces::codec;
use interfaces::config::Scenario;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::Pose;
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use recorder::views::{Views, WebSettings};
use rerun::blueprint::components::VisibleTimeRange;
use rerun::datatypes::{TimeInt, TimeRangeBoundary};
use rerun::external::re_sdk_types::blueprint::archetypes::VisibleTimeRanges;
use rerun::log::{Chunk, LogMsg};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn scenario() -> Scenario {
    Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap()
}

/// Robot `id`'s pose of camera frame `k` (20 frames a second).
fn pose(id: u16, k: u64) -> Vec<u8> {
    codec::encode(&Pose {
        header: Header {
            stamp: Stamp(1_000_000_000 + k * 50_000_000),
            seq: k,
            sender: Sender {
                system: 0,
                component: Component::CameraLocalizer,
            },
        },
        robot: RobotId(id),
        frame: k,
        x: f64::from(id) + 0.001 * k as f64,
        y: 0.0,
        theta: 0.0,
        quality: 1.0,
    })
    .unwrap()
}

/// Robot 1's true pose (from its simulated base).
fn truth() -> Vec<u8> {
    codec::encode(&Pose {
        header: Header {
            stamp: Stamp(1_000_000_000),
            seq: 0,
            sender: Sender {
                system: 1,
                component: Component::RobotBridge,
            },
        },
        robot: RobotId(1),
        frame: 0,
        x: 0.5,
        y: 0.5,
        theta: 0.0,
        quality: 1.0,
    })
    .unwrap()
}

#[test]
fn a_late_viewer_gets_the_blueprint_the_arena_and_the_newest_state() {
    let grpc = free_port();
    let web = WebSettings {
        addr: format!("127.0.0.1:{}", free_port()).parse().unwrap(),
        grpc_port: grpc,
        // Far less than what is logged (the history counts encoded bytes: the trails, which
        // repeat themselves, compress well; 4 MiB kept all of it): the oldest must go.
        memory_limit: 256 << 10,
        viewer_memory_limit: 256 << 20,
        snapshot_every: 1000,
        // Every message: the test counts on the newest pose of each robot.
        max_hz: 0.0,
    };
    let keys = Keys::default();
    let mut views = Views::start(Some(web), None, &keys, "late", Some(scenario())).unwrap();
    let frames = 1500u64;
    let robots = [1u16, 2, 3, 4];
    // Robot 1's simulated base reports its true pose once, at the start.
    views.offer(&keys, &keys.robot(RobotId(1), Stream::Truth), &truth(), 0);
    for k in 0..frames {
        for id in robots {
            views.offer(
                &keys,
                &keys.robot(RobotId(id), Stream::Pose),
                &pose(id, k),
                0,
            );
        }
        if k % 100 == 0 {
            // At a pace the queue keeps up with, and over several of the stream's chunk
            // periods (LIVE_FLUSH_S): the history drops whole chunks, oldest first.
            std::thread::sleep(Duration::from_millis(400));
        }
    }
    // Robot `id`'s x at frame `k`, as `pose` puts it.
    let x = |id: u16, k: u64| (f64::from(id) + 0.001 * k as f64) as f32;

    // Joins now, after everything was logged.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let handle = re_async::AsyncRuntimeHandle::new_native(runtime.handle().clone());
    let upstream = views.web_upstream().unwrap();
    let uri: re_uri::ProxyUri = format!("rerun+http://{upstream}/proxy").parse().unwrap();
    let rx = re_grpc_client::stream(&handle, uri);
    let (mut blueprint, mut arena) = (false, false);
    // The plots' visible time ranges, by blueprint path.
    let mut ranges: BTreeMap<String, Vec<VisibleTimeRange>> = BTreeMap::new();
    // Per robot (and robot 1's truth): the least and greatest x of its position seen.
    let mut seen: BTreeMap<String, (f32, f32)> = BTreeMap::new();
    let newest = |seen: &BTreeMap<String, (f32, f32)>| {
        robots.iter().all(|&id| {
            seen.get(&format!("/world/robots/{id}"))
                .is_some_and(|r| (r.1 - x(id, frames - 1)).abs() < 1e-5)
        })
    };
    let until = Instant::now() + Duration::from_secs(120);
    let truth_seen = |seen: &BTreeMap<String, (f32, f32)>| seen.contains_key("/world/truth/1");
    while !(blueprint && arena && newest(&seen) && truth_seen(&seen) && ranges.len() == 5) {
        assert!(
            Instant::now() < until,
            "blueprint {blueprint}, arena {arena}, ranges {ranges:?}, entities {seen:?}"
        );
        let Ok(msg) = rx.recv_timeout(Duration::from_millis(500)) else {
            continue;
        };
        let Some(re_log_channel::DataSourceMessage::LogMsg(msg)) = msg.data() else {
            continue;
        };
        match msg {
            LogMsg::SetStoreInfo(info) => {
                blueprint |= info.info.store_id.is_blueprint();
            }
            LogMsg::ArrowMsg(store, arrow) if store.is_blueprint() => {
                let chunk = Chunk::from_arrow_msg(arrow).unwrap();
                let path = chunk.entity_path().to_string();
                if path.ends_with("/VisibleTimeRanges") {
                    let id = VisibleTimeRanges::descriptor_ranges().component;
                    for row in chunk.iter_component::<VisibleTimeRange>(id) {
                        ranges.insert(path.clone(), row.to_vec());
                    }
                }
            }
            LogMsg::ArrowMsg(_, arrow) => {
                let chunk = Chunk::from_arrow_msg(arrow).unwrap();
                let path = chunk.entity_path().to_string();
                if path == "/world/arena" {
                    arena = true;
                }
                if path.starts_with("/world/") {
                    // The present of the floor, not a history.
                    assert!(
                        chunk.is_static(),
                        "{path} on {:?}",
                        chunk.timelines().keys().collect::<Vec<_>>()
                    );
                }
                let id = rerun::Points2D::descriptor_positions().component;
                if path.starts_with("/world/robots/") && !path.contains("/heading")
                    || path == "/world/truth/1"
                {
                    for row in chunk.iter_component::<rerun::components::Position2D>(id) {
                        for p in row.iter() {
                            let e = seen.entry(path.clone()).or_insert((f32::MAX, f32::MIN));
                            e.0 = e.0.min(p.x());
                            e.1 = e.1.max(p.x());
                        }
                    }
                }
            }
            _ => {}
        }
    }
    // The oldest poses were dropped from the history that a late viewer is sent; the truth
    // logged once is there again (its snapshot).
    assert_eq!(seen["/world/truth/1"], (0.5, 0.5));
    for id in robots {
        let (least, _) = seen[&format!("/world/robots/{id}")];
        assert!(
            least > x(id, 0),
            "robot {id}: first pose still in the history: {seen:?}"
        );
    }
    // Each of the five plots shows the last minute before the cursor: 1200 steps of 50 ms,
    // 60 s on the time timeline (ns).
    for (path, r) in &ranges {
        let back: BTreeMap<String, (TimeRangeBoundary, TimeRangeBoundary)> = r
            .iter()
            .map(|v| (v.0.timeline.to_string(), (v.0.range.start, v.0.range.end)))
            .collect();
        let last = |n: i64| {
            (
                TimeRangeBoundary::CursorRelative(TimeInt(-n)),
                TimeRangeBoundary::AT_CURSOR,
            )
        };
        assert_eq!(back["step"], last(1200), "{path}");
        assert_eq!(back["time"], last(60_000_000_000), "{path}");
    }
    views.finish();
}
