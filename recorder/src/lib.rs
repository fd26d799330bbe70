//! Recordings of the stack's messages: an MCAP sink (one channel per key, JSON messages, the
//! JSON Schema of each message type, Foxglove `PoseInFrame` twins of the poses, zstd chunks
//! closed often for crash safety), a reader for `recorder info`, and the Zenoh `record` loop.
//! Rerun output, replay and re-simulation are not written yet.

pub mod info;
pub mod record;
pub mod sink;
