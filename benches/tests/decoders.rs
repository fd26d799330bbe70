//! Every decoder of outside input that `fleet fuzz-bench` drives, a few thousand inputs each in
//! CI: the design reader (mutated design.json), MCAP reading, the Kobuki stream and
//! sub-payloads, the bridge's command checks, the MAVLink gateway and the contract's codecs. No
//! panic, no broken invariant, and the accepting paths reached.

use benches::fuzz_bench::{run_target, targets};
use interfaces::config::Scenario;

#[test]
fn every_decoder_survives_random_and_mutated_input() {
    let s = Scenario::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap();
    let scratch = std::env::temp_dir().join(format!("adrfc-decoders-{}", std::process::id()));
    let all = targets(&s, &scratch).unwrap();
    let names: Vec<String> = all.iter().map(|t| t.name.clone()).collect();
    for want in [
        "design JSON",
        "MCAP recording",
        "kobuki stream",
        "kobuki sub-payloads",
        "bridge cmd",
        "MAVLink",
        "MAVLink commands",
        "msg Command",
        "scenario TOML",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    for mut t in all {
        let n = match t.name.as_str() {
            "design JSON" | "scenario TOML" | "MCAP recording" => 1_500,
            _ => 5_000,
        };
        let r = run_target(&mut t, n, 7, |_| {});
        assert_eq!(
            (r.panics, r.violations),
            (0, 0),
            "{}: {:?}",
            r.name,
            r.first_failure
        );
        assert!(
            r.accepted > 0,
            "{}: nothing accepted ({} refused)",
            r.name,
            r.refused
        );
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
