//! Outside input never panics the contract's decoders: seeded mutations of valid messages into
//! every message type (the targets of `interfaces::fuzz::contract_targets`, with their
//! invariants), and of the paper's scenario file into the scenario parser. Each failure names its
//! seed and iteration (`interfaces::fuzz`).

use interfaces::config::Scenario;
use interfaces::fuzz::{mutate, Rng};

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
