//! One module per command group; each parses its arguments and calls the crate that does the
//! work.

#[cfg(feature = "ground")]
pub mod bench;
#[cfg(feature = "ground")]
pub mod lab;
#[cfg(feature = "live")]
pub mod live;
pub mod mavlink;
pub mod ops;

/// The prefix of the log lines of a command (`fleet up: ...`).
pub fn log_name(c: &crate::Command) -> String {
    use crate::Command as C;
    let sub = match c {
        #[cfg(feature = "live")]
        C::Live(_) => "up",
        C::Ops(c) => c.name(),
        C::Mavlink(_) => "mavlink",
        #[cfg(feature = "ground")]
        C::Lab(c) => c.name(),
        #[cfg(feature = "ground")]
        C::Bench(c) => c.name(),
    };
    format!("fleet {sub}")
}
