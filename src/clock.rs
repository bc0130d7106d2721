//! Injectable monotonic clock, so that timing logic (the audit) is tested with fake
//! durations. Library code measures time only through this trait.

use std::cell::Cell;
use std::time::{Duration, Instant};

/// A monotonic clock: the time elapsed since some fixed origin.
pub trait Clock {
    fn now(&self) -> Duration;
}

/// The real monotonic clock (`std::time::Instant`).
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        MonotonicClock {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
}

/// A fake clock that advances by a scripted sequence of steps, one per call to `now`
/// (cycling), for tests.
#[derive(Debug)]
pub struct FakeClock {
    steps: Vec<Duration>,
    calls: Cell<usize>,
    t: Cell<Duration>,
}

impl FakeClock {
    pub fn new(steps: Vec<Duration>) -> Self {
        FakeClock {
            steps,
            calls: Cell::new(0),
            t: Cell::new(Duration::ZERO),
        }
    }
}

impl Clock for FakeClock {
    fn now(&self) -> Duration {
        let k = self.calls.get();
        self.calls.set(k + 1);
        if !self.steps.is_empty() {
            self.t.set(self.t.get() + self.steps[k % self.steps.len()]);
        }
        self.t.get()
    }
}
