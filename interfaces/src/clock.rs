//! The two clocks that drive the live stack.

use std::fmt;
use std::str::FromStr;

/// The real-time clock of the stack: nanoseconds since the UNIX epoch. For drivers only (cores
/// take time as a value).
pub fn system_stamp() -> crate::ids::Stamp {
    crate::ids::Stamp(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
    )
}

/// How time advances in a live run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Simulated time over the network: every stamp is `Stamp::of_step(k, Ts)`, the simulated
    /// bases integrate exactly one Ts per command, the camera publishes frame k once every
    /// truth of k is in, and nothing waits on a deadline. The same scenario gives the same
    /// series as the lockstep world, bit for bit.
    Stepped,
    /// The system clock: stamps are nanoseconds since the UNIX epoch, the bases integrate
    /// continuously, and each step has a deadline.
    Realtime,
}

impl Clock {
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Stepped => "stepped",
            Clock::Realtime => "realtime",
        }
    }
}

impl fmt::Display for Clock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Clock, String> {
        match s {
            "stepped" => Ok(Clock::Stepped),
            "realtime" => Ok(Clock::Realtime),
            other => Err(format!(
                "unknown clock `{other}` (known: stepped, realtime)"
            )),
        }
    }
}
