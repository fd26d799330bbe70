//! Seeded inputs for robustness tests and the `fleet fuzz-bench` command: the stack's PRNG,
//! mutations of valid messages (bytes flipped, inserted, deleted, duplicated,
//! cut), decoders of outside input as [`Target`]s and [`drive`], which pushes inputs through one
//! and counts what happened. A failure is reproducible from its seed and iteration.

/// The fuzzer's generator: the stack's one PRNG ([`crate::rng::SplitMix64`]), with byte
/// strings on top.
#[derive(Debug, Clone)]
pub struct Rng(crate::rng::SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(crate::rng::SplitMix64::new(seed))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// A number in 0..n (0 for n = 0).
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below(n)
    }

    pub fn bytes(&mut self, max_len: usize) -> Vec<u8> {
        let n = self.below(max_len + 1);
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
}

/// Bytes that parsers are sensitive to (JSON and TOML punctuation, digits, NaN-ish words).
const INTERESTING: &[&[u8]] = &[
    b"{",
    b"}",
    b"[",
    b"]",
    b"\"",
    b",",
    b":",
    b"=",
    b"\n",
    b"-",
    b".",
    b"e",
    b"1e400",
    b"-1e400",
    b"NaN",
    b"nan",
    b"inf",
    b"null",
    b"true",
    b"18446744073709551616",
    b"-0",
    b"\\u0000",
    b"\xff",
    b"#",
];

/// One to four mutations of `valid`.
pub fn mutate(rng: &mut Rng, valid: &[u8]) -> Vec<u8> {
    let mut d = valid.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(d.len() + 1);
        match rng.below(6) {
            0 if !d.is_empty() => {
                let i = rng.below(d.len());
                d[i] = rng.next_u64() as u8;
            }
            1 => {
                let piece = INTERESTING[rng.below(INTERESTING.len())];
                d.splice(at..at, piece.iter().copied());
            }
            2 if at < d.len() => {
                let end = (at + 1 + rng.below(8)).min(d.len());
                d.drain(at..end);
            }
            3 => d.truncate(at),
            4 if !d.is_empty() => {
                // A copy of a run of the input elsewhere (repeated fields, nested garbage).
                let from = rng.below(d.len());
                let len = (1 + rng.below(16)).min(d.len() - from);
                let run: Vec<u8> = d[from..from + len].to_vec();
                d.splice(at..at, run);
            }
            _ => {
                let extra = rng.bytes(8);
                d.splice(at..at, extra);
            }
        }
    }
    d
}

/// What one decoder made of one input: accepted or refused (`Err`: an invariant broke, for
/// example a decoded command with a non-finite number).
pub type Outcome = Result<bool, String>;

/// A decoder as a target runs it (it may keep state between inputs).
pub type Decoder = Box<dyn FnMut(&[u8]) -> Outcome>;

/// A decoder of outside input, with valid inputs to mutate.
pub struct Target {
    pub name: String,
    pub seeds: Vec<Vec<u8>>,
    pub run: Decoder,
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Target")
            .field("name", &self.name)
            .field("seeds", &self.seeds.len())
            .finish()
    }
}

impl Target {
    pub fn new(
        name: impl Into<String>,
        seeds: Vec<Vec<u8>>,
        run: impl FnMut(&[u8]) -> Outcome + 'static,
    ) -> Target {
        Target {
            name: name.into(),
            seeds,
            run: Box::new(run),
        }
    }
}

/// What [`drive`] saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Drive {
    pub inputs: u64,
    pub accepted: u64,
    pub refused: u64,
    pub panics: u64,
    /// Broken invariants (an accepted input that must have been refused).
    pub violations: u64,
    /// The first panic or violation: iteration and message (rebuild the input from the seed).
    pub first_failure: Option<(u64, String)>,
}

/// Pushes `n` inputs through `t`: every eighth random bytes (up to twice the longest seed), the
/// others one to four mutations of a seed. A panic is caught and counted (and must never
/// happen); the iteration of the first failure reproduces it with the same `seed`. The caller
/// times it, if it wants to.
pub fn drive(t: &mut Target, n: u64, seed: u64) -> Drive {
    let mut rng = Rng::new(seed);
    let longest = t.seeds.iter().map(Vec::len).max().unwrap_or(64).max(16);
    let mut d = Drive::default();
    for i in 0..n {
        let input = if i % 8 == 0 || t.seeds.is_empty() {
            rng.bytes(2 * longest)
        } else {
            let s = &t.seeds[(i as usize / 8) % t.seeds.len()];
            mutate(&mut rng, s)
        };
        let run = &mut t.run;
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&input)));
        d.inputs += 1;
        match r {
            Ok(Ok(true)) => d.accepted += 1,
            Ok(Ok(false)) => d.refused += 1,
            Ok(Err(why)) => {
                d.violations += 1;
                d.first_failure.get_or_insert((i, why));
            }
            Err(p) => {
                d.panics += 1;
                let why = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                    .unwrap_or_else(|| "a panic".into());
                d.first_failure.get_or_insert((i, format!("panic: {why}")));
            }
        }
    }
    d
}

/// A message type's decoder through the codec, with its seeds.
fn message<T>(name: &str, seeds: Vec<T>, check: fn(&T) -> Result<(), String>) -> Target
where
    T: serde::Serialize + serde::de::DeserializeOwned + 'static,
{
    let seeds = seeds
        .iter()
        .filter_map(|m| crate::codec::encode(m).ok())
        .collect();
    Target::new(name, seeds, move |b| match crate::codec::decode::<T>(b) {
        Ok(m) => check(&m).map(|()| true),
        Err(_) => Ok(false),
    })
}

fn no_check<T>(_: &T) -> Result<(), String> {
    Ok(())
}

/// Every message type of the contract as a target (the JSON codec of each), and the scenario
/// parser with the paper's scenario file.
// A straight list: one valid sample of each message type, then one target per type.
pub fn contract_targets() -> Vec<Target> {
    use crate::msg::*;
    use crate::telemetry::*;
    use crate::{Component, Header, RobotId, Sender, Stamp};
    use std::collections::BTreeMap;
    let h = Header {
        stamp: Stamp(1_797_331_028_924_773_737),
        seq: 7,
        sender: Sender {
            system: 2,
            component: Component::Controller,
        },
    };
    let r = RobotId(2);
    let plan = Plan {
        header: h,
        robot: r,
        step: 12,
        round: 2,
        y_e: [0.1, -0.2, 0.3],
        y_hat: [0.1, -0.2, 0.25],
        phi_hat: vec![[0.1, -0.2, 0.3], [0.09, -0.19, 0.28]],
        u_e: vec![[0.2, -0.1], [0.1, 0.0]],
        change: 0.004,
        done: false,
    };
    let state = ControllerState {
        header: h,
        robot: r,
        step: 12,
        phi_e: [0.1, -0.2, 0.3],
        phi_hat: [0.1, -0.2, 0.25],
        f_hat: 0.2,
        u_e: [0.2, -0.1],
        v: 0.5,
        w: -0.25,
        mode: ControlMode::Mpc,
        solver_status: SolveStatus::Solved,
        solve_time: 0.003,
        saturated: false,
        nash_rounds: 2,
        safety: Default::default(),
        fallbacks: 1,
        late_plans: 0,
    };
    let pose = Pose {
        header: h,
        robot: r,
        frame: 12,
        x: -0.11,
        y: 2.16,
        theta: -2.6,
        quality: 1.0,
    };
    vec![
        message("msg Pose", vec![pose.clone()], |p: &Pose| {
            check_finite(&[p.x, p.y, p.theta, p.quality])
        }),
        message(
            "msg PoseFrame",
            vec![crate::msg::PoseFrame::of(
                h,
                12,
                std::slice::from_ref(&pose),
            )],
            |f: &crate::msg::PoseFrame| {
                let xs: Vec<f64> = f.poses.iter().flat_map(|p| [p.x, p.y, p.theta]).collect();
                check_finite(&xs)
            },
        ),
        message(
            "msg Command",
            vec![Command {
                header: h,
                robot: r,
                step: 12,
                v: 0.5,
                w: -0.25,
                valid_until: Stamp(1_797_331_029_024_773_737),
                session: 1_797_331_000_000_000_000,
            }],
            |c: &Command| check_finite(&[c.v, c.w]),
        ),
        message("msg Plan", vec![plan.clone()], |p: &Plan| {
            let mut xs: Vec<f64> = p.phi_hat.iter().flatten().copied().collect();
            xs.extend(p.u_e.iter().flatten());
            xs.extend(p.y_e.iter().chain(&p.y_hat));
            xs.push(p.change);
            check_finite(&xs)
        }),
        message("msg ControllerState", vec![state.clone()], no_check),
        message(
            "msg Odom",
            vec![Odom {
                header: h,
                robot: r,
                x: 0.1,
                y: 0.2,
                theta: 0.3,
                v: 0.4,
                w: 0.5,
                battery: 16.7,
                bumpers: 1,
                wheel_drops: 0,
                cliffs: 4,
            }],
            no_check,
        ),
        message(
            "msg BridgeEvent",
            vec![BridgeEvent {
                header: h,
                robot: r,
                kind: BridgeEventKind::WatchdogStop,
                detail: "no valid command".into(),
            }],
            no_check,
        ),
        message(
            "msg StepTrace",
            vec![StepTrace {
                header: h,
                robot: r,
                step: 12,
                stamp: h.stamp,
                y_e: [0.1, -0.2, 0.3],
                lead: [0.01, 0.0, -0.02],
                latency: 0.03,
                pose: [0.0, 1.0, 2.0],
                reference: [0.1, 1.1, 2.1],
                warm_start: plan.clone(),
                rounds: vec![TraceRound {
                    q: 1,
                    neighbours: vec![plan.clone()],
                    plan: plan.clone(),
                    change: 0.01,
                }],
                done: Plan {
                    done: true,
                    ..plan.clone()
                },
                late: vec![RobotId(3)],
                v: 0.5,
                w: -0.25,
                u_e: [0.2, -0.1],
                state: state.clone(),
                around: vec![crate::msg::FramePose {
                    robot: RobotId(2),
                    x: 0.5,
                    y: 1.5,
                    theta: -1.0,
                }],
            }],
            no_check,
        ),
        message(
            "msg ControllerEvent",
            vec![ControllerEvent {
                header: h,
                robot: r,
                kind: ControllerEventKind::LatePlan,
                step: 12,
                neighbour: Some(RobotId(3)),
                detail: "late".into(),
            }],
            no_check,
        ),
        message(
            "msg FaultEvent",
            vec![FaultEvent {
                header: h,
                robot: r,
                kind: FaultKind::Lost,
                step: 12,
                stream: Some("plan".into()),
                from: Some(RobotId(3)),
                count: 2,
                detail: "2 plan messages lost".into(),
            }],
            no_check,
        ),
        message(
            "msg Heartbeat",
            vec![Heartbeat {
                header: h,
                state: ComponentState::Critical,
                reason: "no pose".into(),
                armed: true,
                uptime: 12.5,
                version: "0.1.0".into(),
                sent: None,
                latched_by: vec![crate::orders::LatchRef {
                    issuer: "fleet-robot1".into(),
                    seq: 1_797_331_029_024_773,
                }],
            }],
            no_check,
        ),
        message(
            "msg Status",
            vec![Status {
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
            }],
            no_check,
        ),
        message(
            "msg StateChange",
            vec![StateChange {
                header: h,
                from: ComponentState::Active,
                to: ComponentState::Emergency,
                reason: "e-stop".into(),
            }],
            no_check,
        ),
        message(
            "msg ArmCommand",
            vec![ArmCommand {
                header: h,
                robot: Some(r),
                armed: true,
            }],
            no_check,
        ),
        message(
            "msg Estop",
            vec![Estop {
                header: h,
                engaged: false,
                releases: vec![crate::orders::LatchRef {
                    issuer: "fleet-ground".into(),
                    seq: 7,
                }],
            }],
            no_check,
        ),
        scenario_target(),
    ]
}

fn check_finite(xs: &[f64]) -> Result<(), String> {
    match xs.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(format!("accepted a non-finite number {x}")),
        None => Ok(()),
    }
}

/// The paper's scenario file, for the scenario parser.
pub const PAPER_SCENARIO: &str = include_str!("../../scenarios/paper.toml");

/// The scenario parser (TOML, then every field check) on mutations of the paper's file.
pub fn scenario_target() -> Target {
    Target::new(
        "scenario TOML",
        vec![PAPER_SCENARIO.as_bytes().to_vec()],
        |b| {
            let text = String::from_utf8_lossy(b);
            match crate::config::Scenario::from_toml_str(&text, "fuzz.toml") {
                Ok(s) => check_finite(&[s.sampling_period.get()]).map(|()| true),
                Err(e) if e.to_string().contains("fuzz.toml") => Ok(false),
                Err(e) => Err(format!("a refusal that does not name the file: {e}")),
            }
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_inputs() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        let v = b"{\"a\":1}";
        for _ in 0..100 {
            assert_eq!(mutate(&mut a, v), mutate(&mut b, v));
        }
        assert_ne!(Rng::new(7).next_u64(), Rng::new(8).next_u64());
    }
}
