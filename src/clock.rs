//! Injectable monotonic clock, so that timing logic (the audit, the replay's step times,
//! the simulator's CPU figures) is tested with fake durations. Library code reads time
//! only through this trait; [`MonotonicClock`] is the one place that reads the system
//! clock.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A source of elapsed time since a fixed, arbitrary origin; never decreases.
pub trait Clock: Sync {
    fn now(&self) -> Duration;
}

/// The real clock: [`Instant`] (monotonic wall time).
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

/// A fake clock for tests: reading `k` (from 1) returns `k · tick`.
#[derive(Debug)]
pub struct FakeClock {
    tick_ns: u64,
    readings: AtomicU64,
}

impl FakeClock {
    pub fn new(tick: Duration) -> Self {
        FakeClock {
            tick_ns: u64::try_from(tick.as_nanos()).unwrap_or(u64::MAX),
            readings: AtomicU64::new(0),
        }
    }
}

impl Clock for FakeClock {
    fn now(&self) -> Duration {
        let k = self.readings.fetch_add(1, Ordering::Relaxed) + 1;
        Duration::from_nanos(k.saturating_mul(self.tick_ns))
    }
}

/// A scripted fake clock: reading `k` advances time by `steps[(k − 1) mod len]`, so a test
/// can give particular calls particular durations.
#[derive(Debug)]
pub struct ScriptedClock {
    steps_ns: Vec<u64>,
    readings: AtomicU64,
    t_ns: AtomicU64,
}

impl ScriptedClock {
    pub fn new(steps: &[Duration]) -> Self {
        ScriptedClock {
            steps_ns: steps
                .iter()
                .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
                .collect(),
            readings: AtomicU64::new(0),
            t_ns: AtomicU64::new(0),
        }
    }
}

impl Clock for ScriptedClock {
    fn now(&self) -> Duration {
        let k = self.readings.fetch_add(1, Ordering::Relaxed) as usize;
        let step = if self.steps_ns.is_empty() {
            0
        } else {
            self.steps_ns[k % self.steps_ns.len()]
        };
        Duration::from_nanos(self.t_ns.fetch_add(step, Ordering::Relaxed) + step)
    }
}
