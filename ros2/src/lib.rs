//! The stack's ROS 2 face, sans-IO: what a Zenoh program publishes so that ROS 2 tools on
//! rmw_zenoh see it as a ROS 2 node.
//! - [`cdr`]: CDR, little endian, with its encapsulation header;
//! - [`types`]: the message types' descriptions and their RIHS01 hashes (REP-2016);
//! - [`msg`]: the messages, each written as CDR;
//! - [`wire`]: rmw_zenoh's data keys, liveliness tokens, QoS chunk and attachments;
//! - [`face`]: the stack's messages as the samples of a ROS 2 node.

pub mod cdr;
pub mod face;
pub mod msg;
pub mod types;
pub mod wire;
