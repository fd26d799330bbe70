//! Outside input never panics the contract's decoders: seeded mutations of valid messages into
//! every message type, and of the paper's scenario file into the scenario parser. Each failure
//! names its seed and iteration (`interfaces::fuzz`).

use interfaces::codec::{decode, encode};
use interfaces::config::Scenario;
use interfaces::fuzz::{mutate, Rng};
use interfaces::msg::*;
use interfaces::telemetry::*;
use interfaces::{Component, Header, RobotId, Sender, Stamp};
use std::collections::BTreeMap;

fn header() -> Header {
    Header {
        stamp: Stamp(1_797_331_028_924_773_737),
        seq: 7,
        sender: Sender {
            system: 2,
            component: Component::Controller,
        },
    }
}

fn seeds() -> Vec<Vec<u8>> {
    let h = header();
    vec![
        encode(&Pose {
            header: h,
            robot: RobotId(2),
            frame: 12,
            x: -0.11,
            y: 2.16,
            theta: -2.6,
            quality: 1.0,
        })
        .unwrap(),
        encode(&Command {
            header: h,
            robot: RobotId(2),
            step: 12,
            v: 0.5,
            w: -0.25,
            valid_until: Stamp(1_797_331_029_024_773_737),
        })
        .unwrap(),
        encode(&Odom {
            header: h,
            robot: RobotId(2),
            x: 0.1,
            y: 0.2,
            theta: 0.3,
            v: 0.4,
            w: 0.5,
            battery: 16.7,
            bumpers: 1,
            wheel_drops: 0,
            cliffs: 4,
        })
        .unwrap(),
        encode(&BridgeEvent {
            header: h,
            robot: RobotId(2),
            kind: BridgeEventKind::WatchdogStop,
            detail: "no valid command".into(),
        })
        .unwrap(),
        encode(&Heartbeat {
            header: h,
            state: ComponentState::Critical,
            reason: "no pose".into(),
            armed: true,
            uptime: 12.5,
            version: "0.1.0".into(),
        })
        .unwrap(),
        encode(&Status {
            header: h,
            counters: BTreeMap::from([("steps".to_owned(), 12.0)]),
            links: vec![LinkStat {
                system: 0,
                component: "camera-localizer".into(),
                stream: "pose".into(),
                received: 12,
                lost: 1,
                reordered: 0,
                duplicates: 0,
                resyncs: 0,
            }],
        })
        .unwrap(),
        encode(&StateChange {
            header: h,
            from: ComponentState::Active,
            to: ComponentState::Emergency,
            reason: "e-stop".into(),
        })
        .unwrap(),
        encode(&ArmCommand {
            header: h,
            robot: Some(RobotId(2)),
            armed: true,
        })
        .unwrap(),
        encode(&Estop {
            header: h,
            engaged: true,
        })
        .unwrap(),
    ]
}

/// Decodes `bytes` as every message type; true if any accepted it.
fn decode_all(bytes: &[u8]) -> bool {
    [
        decode::<Pose>(bytes).is_ok(),
        decode::<Command>(bytes).is_ok_and(|c| {
            // What the bridge would be handed: a decoded command's numbers are finite or the
            // bridge refuses them (it checks again); JSON has no NaN or infinity to give.
            assert!(c.v.is_finite() && c.w.is_finite(), "{c:?}");
            true
        }),
        decode::<Plan>(bytes).is_ok(),
        decode::<ControllerState>(bytes).is_ok(),
        decode::<Odom>(bytes).is_ok(),
        decode::<BridgeEvent>(bytes).is_ok(),
        decode::<StepTrace>(bytes).is_ok(),
        decode::<ControllerEvent>(bytes).is_ok(),
        decode::<Heartbeat>(bytes).is_ok(),
        decode::<Status>(bytes).is_ok(),
        decode::<StateChange>(bytes).is_ok(),
        decode::<ArmCommand>(bytes).is_ok(),
        decode::<Estop>(bytes).is_ok(),
    ]
    .into_iter()
    .any(|ok| ok)
}

#[test]
fn mutated_and_random_messages_never_panic_a_decoder() {
    let seeds = seeds();
    for s in &seeds {
        assert!(
            decode_all(s),
            "a seed must decode: {}",
            String::from_utf8_lossy(s)
        );
    }
    let mut rng = Rng::new(11);
    let mut accepted = 0;
    for i in 0..60_000 {
        let input = if i % 10 == 0 {
            rng.bytes(200)
        } else {
            mutate(&mut rng, &seeds[i % seeds.len()])
        };
        if decode_all(&input) {
            accepted += 1;
        }
    }
    // Some mutations keep a message valid (a digit changed): the inputs reach the decoders'
    // accepting paths, not only their first error.
    assert!(accepted > 1_000, "{accepted} mutated inputs accepted");
}

#[test]
fn mutated_scenario_files_never_panic_the_parser() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper.toml");
    let text = std::fs::read(path).unwrap();
    assert!(Scenario::from_toml_str(&String::from_utf8_lossy(&text), path).is_ok());
    let mut rng = Rng::new(12);
    let (mut ok, mut refused) = (0, 0);
    for _ in 0..3_000 {
        let m = mutate(&mut rng, &text);
        match Scenario::from_toml_str(&String::from_utf8_lossy(&m), path) {
            Ok(_) => ok += 1,
            Err(e) => {
                // A refusal names the file.
                assert!(e.to_string().contains("paper.toml"), "{e}");
                refused += 1;
            }
        }
    }
    assert!(ok > 0 && refused > 0, "{ok} accepted, {refused} refused");
}

/// Every message type's decoder and the scenario parser as fuzz targets: no panic, no broken
/// invariant (a decoded command or pose with a non-finite number, a refusal that does not name
/// the file), and both accepting and refusing paths reached.
#[test]
fn every_contract_target_survives_random_and_mutated_input() {
    for (i, mut t) in interfaces::fuzz::contract_targets().into_iter().enumerate() {
        let n = if t.name.starts_with("scenario") {
            2_000
        } else {
            20_000
        };
        let d = interfaces::fuzz::drive(&mut t, n, 100 + i as u64);
        assert_eq!(
            (d.panics, d.violations),
            (0, 0),
            "{}: {:?}",
            t.name,
            d.first_failure
        );
        assert!(d.accepted > 0 && d.refused > 0, "{}: {d:?}", t.name);
    }
}
