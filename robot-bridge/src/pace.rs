//! A fixed-rate loop timer for the drivers: sleeps until the next period, and after an overrun
//! restarts from now instead of bursting to catch up.

use std::time::{Duration, Instant};

#[derive(Debug)]
pub struct Pacer {
    period: Duration,
    next: Instant,
}

impl Pacer {
    pub fn new(period: Duration) -> Pacer {
        Pacer {
            period,
            next: Instant::now(),
        }
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    /// Time left until the end of the current period.
    pub fn remaining(&self) -> Duration {
        (self.next + self.period).saturating_duration_since(Instant::now())
    }

    /// Sleeps until the end of the current period.
    pub fn wait(&mut self) {
        self.next += self.period;
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        } else {
            self.next = now;
        }
    }
}
