//! `recorder replay`: the recorded messages republished on Zenoh with their original spacing
//! (log times), optionally faster or slower and in a loop.
//!
//! Named choice: the Foxglove `PoseInFrame` twins are not republished; they are derived from the
//! poses by the recorder and are not part of the stack's traffic.

use crate::read::Recording;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("--speed must be a positive number, got {0}")]
    Speed(f64),
    #[error("Zenoh put on {key}: {message}")]
    Put { key: String, message: String },
}

/// When each message goes out, relative to the start of a pass: (offset, index into messages).
pub fn schedule(rec: &Recording, speed: f64) -> Result<Vec<(Duration, usize)>, ReplayError> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(ReplayError::Speed(speed));
    }
    let first = rec.messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let mut out: Vec<(Duration, usize)> = rec
        .messages
        .iter()
        .enumerate()
        .filter(|(_, m)| !crate::scene::is_derived(&m.topic))
        .map(|(i, m)| {
            let dt = (m.log_time - first) as f64 * 1e-9 / speed;
            (Duration::from_secs_f64(dt), i)
        })
        .collect();
    // Stable: messages with one log time keep their file order.
    out.sort_by_key(|(t, _)| *t);
    Ok(out)
}

/// Publishes the schedule once, or until `stop` when `looped`; returns the messages sent.
pub fn replay(
    rec: &Recording,
    session: &zenoh::Session,
    speed: f64,
    looped: bool,
    stop: &Arc<AtomicBool>,
    mut progress: impl FnMut(u64, &crate::read::Recorded),
) -> Result<u64, ReplayError> {
    let plan = schedule(rec, speed)?;
    let mut sent = 0u64;
    loop {
        let start = Instant::now();
        for &(at, i) in &plan {
            // Sleep in short slices so that a signal stops a slow replay promptly.
            while let Some(left) = at.checked_sub(start.elapsed()) {
                if stop.load(Ordering::Relaxed) {
                    return Ok(sent);
                }
                std::thread::sleep(left.min(Duration::from_millis(50)));
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(sent);
            }
            let m = &rec.messages[i];
            node::put_json(session, m.topic.as_str(), m.data.clone()).map_err(|e| {
                ReplayError::Put {
                    key: m.topic.clone(),
                    message: e.to_string(),
                }
            })?;
            sent += 1;
            progress(sent, m);
        }
        if !looped || plan.is_empty() {
            return Ok(sent);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::read::Recorded;

    fn msg(topic: &str, t: u64) -> Recorded {
        Recorded {
            topic: topic.into(),
            schema: None,
            log_time: t,
            publish_time: t,
            data: vec![],
        }
    }

    #[test]
    fn schedule_keeps_spacing_scaled_by_speed_and_skips_twins() {
        let rec = Recording {
            messages: vec![
                msg("a/robot/1/pose", 1_000_000_000),
                msg("a/robot/1/pose/foxglove", 1_000_000_000),
                msg("a/robot/1/cmd", 3_000_000_000),
                msg("a/robot/1/state", 2_000_000_000),
            ],
            ..Recording::default()
        };
        let s = schedule(&rec, 2.0).unwrap();
        assert_eq!(
            s,
            vec![
                (Duration::ZERO, 0),
                (Duration::from_millis(500), 3),
                (Duration::from_secs(1), 2)
            ]
        );
        assert!(schedule(&rec, 0.0).is_err());
        assert!(schedule(&rec, f64::NAN).is_err());
    }
}
