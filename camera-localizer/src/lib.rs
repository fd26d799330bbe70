//! Camera localiser: robot poses for the controllers, one message per robot and camera frame k.
//! The simulated camera (`sim`) and the AprilTag pipeline (`frame` sources, `detect`, `model`,
//! `calibrate`, `locate`) publish the same messages; `render` draws synthetic frames through the
//! same camera model.

pub mod calibrate;
pub mod config;
pub mod detect;
pub mod frame;
pub mod guard;
pub mod locate;
pub mod model;
pub mod pipeline;
pub mod refine;
pub mod render;
pub mod rendered;
pub mod schedule;
pub mod sim;
pub mod tag;
pub mod tag36h11;
#[cfg(feature = "v4l2")]
pub mod v4l2;
