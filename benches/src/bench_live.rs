//! `fleet bench-live`: the live stack measured from its recording (receive times at the
//! recorder, one clock for every message): pose-to-command latency, Nash round latency, rounds
//! per step, late plans and late steps of a real-time run; and the wall time of a stepped run
//! against the lockstep world's.

use interfaces::codec;
use interfaces::keys::{Keys, Stream};
use interfaces::msg::{Command, ControllerEvent, ControllerEventKind, ControllerState, Plan, Pose};
use serde::Serialize;
use std::collections::BTreeMap;

/// Quantiles of a sample, in milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Quantiles {
    pub samples: usize,
    /// None for an empty sample (never NaN).
    pub p50_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
}

fn quantiles(mut v: Vec<f64>) -> Quantiles {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let at = |q: f64| crate::bench::quantile(&v, q);
    Quantiles {
        samples: n,
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: v.last().copied(),
    }
}

/// What a real-time recording shows of the controllers' timing.
#[derive(Debug, Clone, Serialize)]
pub struct LiveStats {
    /// From a robot's pose of frame k reaching the recorder to its command of step k reaching it.
    pub pose_to_command: Quantiles,
    /// Between a robot's consecutive Nash-round plans of a step (round q - 1 to round q).
    pub nash_round: Quantiles,
    /// None when no step was seen.
    pub mean_rounds_per_step: Option<f64>,
    /// Neighbour plans replaced after the deadline, summed over robots.
    pub late_plans: u64,
    /// Steps whose command went out after the deadline, summed over robots.
    pub late_steps: u64,
    pub steps: u64,
}

/// Analyses a recording's messages `(topic, log_time, payload)`.
pub fn analyse<'a>(
    keys: &Keys,
    messages: impl IntoIterator<Item = (&'a str, u64, &'a [u8])>,
) -> LiveStats {
    let mut poses: BTreeMap<(u16, u64), u64> = BTreeMap::new();
    let mut cmds: BTreeMap<(u16, u64), u64> = BTreeMap::new();
    let mut plans: BTreeMap<(u16, u64), Vec<(u32, u64)>> = BTreeMap::new();
    let mut late_plans: BTreeMap<u16, u64> = BTreeMap::new();
    let mut rounds: Vec<u32> = Vec::new();
    let mut late_steps = 0;
    for (topic, t, data) in messages {
        let Some((id, stream)) = keys.parse_robot(topic) else {
            continue;
        };
        match stream {
            Stream::Pose => {
                if let Ok(p) = codec::decode::<Pose>(data) {
                    poses.entry((id.0, p.frame)).or_insert(t);
                }
            }
            Stream::Cmd => {
                if let Ok(c) = codec::decode::<Command>(data) {
                    cmds.entry((id.0, c.step)).or_insert(t);
                }
            }
            Stream::Plan => {
                if let Ok(p) = codec::decode::<Plan>(data) {
                    if !p.done {
                        plans.entry((id.0, p.step)).or_default().push((p.round, t));
                    }
                }
            }
            Stream::State => {
                if let Ok(st) = codec::decode::<ControllerState>(data) {
                    late_plans.insert(id.0, st.late_plans);
                    rounds.push(st.nash_rounds);
                }
            }
            Stream::ControllerEvent
                if codec::decode::<ControllerEvent>(data)
                    .is_ok_and(|e| e.kind == ControllerEventKind::LateStep) =>
            {
                late_steps += 1;
            }
            _ => {}
        }
    }
    let p2c: Vec<f64> = cmds
        .iter()
        .filter_map(|(key, tc)| poses.get(key).map(|tp| (*tc as f64 - *tp as f64) * 1e-6))
        .collect();
    let mut round_ms = Vec::new();
    for list in plans.values_mut() {
        list.sort();
        for w in list.windows(2) {
            if w[1].0 == w[0].0.saturating_add(1) {
                round_ms.push((w[1].1 as f64 - w[0].1 as f64) * 1e-6);
            }
        }
    }
    LiveStats {
        pose_to_command: quantiles(p2c),
        nash_round: quantiles(round_ms),
        mean_rounds_per_step: (!rounds.is_empty())
            .then(|| rounds.iter().map(|r| f64::from(*r)).sum::<f64>() / rounds.len() as f64),
        late_plans: late_plans.values().sum(),
        late_steps,
        steps: cmds.len() as u64,
    }
}
