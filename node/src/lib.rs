//! The runtime every service of the stack shares, so that each does these things one way:
//! - [`open`]: a Zenoh session from [`NetSettings`] (mode, endpoints, TLS, access control);
//! - [`stop_flag`]: a flag that SIGINT and SIGTERM raise, which every loop polls;
//! - [`token`], [`liveliness_into`], [`subscribe_into`]: liveliness tokens, and liveliness and data
//!   subscriptions delivered into a [`Queue`] the service's single loop drains: a channel, or a
//!   [`Bounded`] queue that drops the newest when full and counts the drops
//!   ([`subscribe_bounded`]);
//! - [`put_json`]: a message put with the contract's JSON encoding; [`Telemetry`] output:
//!   [`publish_telemetry`] puts what `interfaces::telemetry` returns on each stream's key;
//! - [`log`]: the log, through `tracing`.

pub mod log;
#[cfg(feature = "net")]
mod net;
#[cfg(feature = "net")]
pub use net::*;
