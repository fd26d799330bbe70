//! Recordings of the stack's messages: an MCAP sink (one channel per key, JSON messages, the
//! JSON Schema of each message type, Foxglove `PoseInFrame` twins of the poses, zstd chunks
//! closed often for crash safety), the pure message-to-Rerun mapping and its sinks (file, live
//! viewer), the Zenoh `record` loop, reading back, conversion to `.rrd` and to the `ros2`
//! profile (`ros2_face`, through the `ros2` crate's face), replay, the throughput benchmark, and
//! the live browser views (`views`) with Foxglove's scene and log of a run (`scene`, recorded in
//! the MCAP file too).

pub mod bench;
pub mod convert;
pub mod gate;
pub mod info;
pub mod page;
pub mod read;
pub mod record;
pub mod replay;
pub mod rerun_sink;
pub mod ros2_face;
pub mod scene;
pub mod sink;
pub mod views;
pub mod visual;
