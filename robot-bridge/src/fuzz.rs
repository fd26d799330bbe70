//! The bridge's decoders of outside input as fuzz targets (`interfaces::fuzz`): the Kobuki byte
//! stream (frames, then their sub-payloads), sub-payloads alone, and `cmd` payloads through the
//! command checks. Used by the property tests and by `fleet fuzz-bench`.

use crate::bridge::{BridgeConfig, BridgeCore};
use crate::kobuki::feedback::decode_feedback;
use crate::kobuki::frame::FrameDecoder;
use crate::sim::{SimConfig, SimKobuki};
use interfaces::fuzz::Target;
use interfaces::msg::Command;
use interfaces::{Component, Header, RobotId, Sender, Stamp};

/// Bytes of a frame: header (2), length (1), payload, checksum (1).
const MAX_FRAME: usize = 2 + 1 + 255 + 1;

/// Two cycles of the simulated firmware's 50 Hz stream (with its version replies): real frames.
fn stream_seed() -> Vec<u8> {
    let mut k = SimKobuki::new(SimConfig::default());
    let mut bytes = k.tick(0.0);
    bytes.extend(k.tick(0.02));
    bytes
}

/// The Kobuki byte stream through one long-lived frame decoder; every frame's payload through
/// the sub-payload decoder. Invariant: the decoder never holds more than one partial frame.
pub fn stream_target() -> Target {
    let mut d = FrameDecoder::new();
    Target::new("kobuki stream", vec![stream_seed()], move |b| {
        let mut frames = 0;
        d.push(b, |payload| {
            let f = decode_feedback(payload);
            frames += f.items.len();
        });
        if d.buffered() > MAX_FRAME {
            return Err(format!("the decoder holds {} bytes", d.buffered()));
        }
        Ok(frames > 0)
    })
}

/// Sub-payloads alone (what a frame with a good checksum may still carry).
pub fn feedback_target() -> Target {
    let payloads = FrameDecoder::new().push_collect(&stream_seed());
    Target::new("kobuki sub-payloads", payloads, |b| {
        let f = decode_feedback(b);
        if f.items.len() > b.len() {
            return Err(format!("{} items from {} bytes", f.items.len(), b.len()));
        }
        Ok(f.malformed == 0 && !f.items.is_empty())
    })
}

/// `cmd` payloads through the bridge's checks, armed: whatever arrives, the velocity it then
/// applies is finite and within the limits (a NaN, an infinity or a number beyond them is
/// refused, and counted).
pub fn command_target() -> Target {
    let cfg = BridgeConfig {
        robot: RobotId(1),
        v_max: 0.7,
        w_max: 3.0,
        command_timeout: 0.5,
        start_armed: true,
        max_ahead: crate::bridge::DEFAULT_MAX_AHEAD,
    };
    let now = Stamp(1_000_000_000_000);
    let seed = interfaces::codec::encode(&Command {
        header: Header {
            stamp: now,
            seq: 1,
            sender: Sender {
                system: 1,
                component: Component::Controller,
            },
        },
        robot: RobotId(1),
        step: 3,
        v: 0.5,
        w: -0.25,
        valid_until: Stamp(now.0 + 100_000_000),
        session: 1,
    })
    .unwrap_or_default();
    Target::new("bridge cmd", vec![seed], move |b| {
        // Each input to a bridge that has taken none yet: the seed's numbers would be a replay
        // for one that took the seed.
        let mut core = BridgeCore::new(cfg);
        let before = core.counters();
        let _ = core.on_command(now, b);
        let after = core.counters();
        let ((v, w), _) = core.tick(now);
        if !(v.is_finite() && w.is_finite() && v.abs() <= cfg.v_max && w.abs() <= cfg.w_max) {
            return Err(format!("applies v = {v}, w = {w}"));
        }
        let counted = after.applied + after.refused > before.applied + before.refused;
        if !counted {
            return Err("a command neither applied nor refused".into());
        }
        Ok(after.applied > before.applied)
    })
}

/// Every decoder of the bridge.
pub fn targets() -> Vec<Target> {
    vec![stream_target(), feedback_target(), command_target()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::fuzz::drive;

    /// Random and mutated input never panics a decoder of the bridge, never leaves the frame
    /// decoder holding more than a frame, and never makes the bridge apply an invalid command;
    /// and the inputs reach the accepting paths too.
    #[test]
    fn the_bridge_decoders_survive_random_and_mutated_input() {
        for (i, mut t) in targets().into_iter().enumerate() {
            let d = drive(&mut t, 30_000, 21 + i as u64);
            assert_eq!(
                (d.panics, d.violations),
                (0, 0),
                "{}: {:?}",
                t.name,
                d.first_failure
            );
            assert!(d.accepted > 100 && d.refused > 100, "{}: {d:?}", t.name);
        }
    }
}
