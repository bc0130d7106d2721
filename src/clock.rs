//! Injectable clocks, so that timing logic (the audit, the replay's step times, the
//! simulator's time figures) is tested with fake durations. Library code reads time only
//! through the [`Clock`] trait; [`MonotonicClock`] is the one place that reads the system.
//!
//! A clock gives wall time ([`Clock::now`]) and, where the system provides them, the
//! calling thread's CPU time and its count of involuntary context switches
//! ([`Clock::start`], [`Clock::stop`]). Wall time is what a real-time system sees; CPU time
//! is what the code cost; the difference is the machine (the thread was switched out, or
//! waited). [`Span::preempted`] says when a measured span was disturbed.
//!
//! On Linux, [`MonotonicClock`] reads `CLOCK_THREAD_CPUTIME_ID` (nanosecond resolution,
//! the scheduler's own accounting of the thread) and `getrusage(RUSAGE_THREAD)`'s
//! `ru_nivcsw`. Elsewhere it gives wall time only, and the CPU columns of every output are
//! empty.
//!
//! Reading order: [`Clock::start`] reads wall time first, then CPU time; [`Clock::stop`]
//! reads CPU time first, then wall time. The CPU interval is nested inside the wall one, so
//! a span's CPU time never exceeds its wall time (a thread cannot run longer than the time
//! that passes), and the cost of reading the CPU clock (a system call, about a
//! microsecond) falls into the wall time of the span, not its CPU time.
//!
//! **Work handed to other threads.** The one place vpslam computes on two threads — the
//! EKF's symmetric downdate at large maps, run from a thread outside any rayon pool (the
//! replay) — hands both halves to rayon's pool and waits. The helpers measure their own CPU
//! time and context switches ([`measure_here`]) and credit them to the waiting thread
//! ([`credit_handed_off`]); [`MonotonicClock`]'s readings include what the thread has been
//! credited. A span's CPU time is then the cost of the work done for it on any thread, and
//! may exceed its wall time by what ran concurrently (at most twice it, for two halves).

use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

thread_local! {
    /// CPU time and involuntary context switches that helper threads spent on work this
    /// thread handed them and waited for (see the module docs).
    static HANDED_OFF: Cell<(Duration, u64)> = const { Cell::new((Duration::ZERO, 0)) };
}

/// Runs `f` and returns its result with the CPU time and involuntary context switches it
/// took on the calling thread (`None` where the system does not measure them). For a helper
/// thread doing work handed to it: the caller credits the figures to itself with
/// [`credit_handed_off`].
pub fn measure_here<T>(f: impl FnOnce() -> T) -> (T, Option<Duration>, Option<u64>) {
    let (c0, s0) = sys::thread_usage();
    let out = f();
    let (c1, s1) = sys::thread_usage();
    let cpu = c0.zip(c1).map(|(a, b)| b.saturating_sub(a));
    let switches = s0.zip(s1).map(|(a, b)| b.saturating_sub(a));
    (out, cpu, switches)
}

/// Credits the calling thread with CPU time and involuntary context switches that another
/// thread spent on its behalf while it waited: later [`MonotonicClock`] readings on this
/// thread include them, so the spans around the hand-off count the work.
pub fn credit_handed_off(cpu: Duration, switches: u64) {
    HANDED_OFF.with(|h| {
        let (c, s) = h.get();
        h.set((c + cpu, s + switches));
    });
}

/// What the calling thread has been credited so far.
pub(crate) fn handed_off() -> (Duration, u64) {
    HANDED_OFF.with(|h| h.get())
}

/// A span whose wall time exceeds its CPU time by more than this was disturbed (switched
/// out, or waiting) even when no involuntary context switch was counted: 50 µs is fifty
/// times the cost of reading the clocks and a hundredth of the scheduler's 4–10 ms tick.
pub const PREEMPTION_MARGIN: Duration = Duration::from_micros(50);

/// A short span is disturbed, too, when the thread ran for less than half of it and the
/// gap is at least this (five microseconds: over ten times the cost of reading the clocks,
/// so not their resolution). It catches what the margin misses on short spans: a 36 µs
/// association that got 12 µs of CPU was stalled (interrupt, or the hypervisor taking the
/// virtual CPU) without a context switch.
pub const PREEMPTION_FLOOR: Duration = Duration::from_micros(5);

/// One reading of a clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reading {
    /// Wall time since the clock's origin.
    pub wall: Duration,
    /// CPU time of the calling thread (`None`: not available on this system or clock).
    pub cpu: Option<Duration>,
    /// Involuntary context switches of the calling thread so far (`None`: not available).
    pub switches: Option<u64>,
}

impl Reading {
    /// The span from `self` (a [`Clock::start`]) to `end` (a [`Clock::stop`]).
    pub fn to(&self, end: &Reading) -> Span {
        Span {
            wall: end.wall.saturating_sub(self.wall),
            cpu: match (self.cpu, end.cpu) {
                (Some(a), Some(b)) => Some(b.saturating_sub(a)),
                _ => None,
            },
            switches: match (self.switches, end.switches) {
                (Some(a), Some(b)) => Some(b.saturating_sub(a)),
                _ => None,
            },
        }
    }
}

/// What a measured stretch of code took.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Span {
    pub wall: Duration,
    pub cpu: Option<Duration>,
    /// Involuntary context switches during the span.
    pub switches: Option<u64>,
}

impl Span {
    /// Whether the span was disturbed: the thread was switched out involuntarily during
    /// it, or its wall time exceeds its CPU time by more than [`PREEMPTION_MARGIN`], or by
    /// more than half the span and at least [`PREEMPTION_FLOOR`]. `false` when neither is
    /// known.
    pub fn preempted(&self) -> bool {
        self.switches.is_some_and(|s| s > 0)
            || self.cpu.is_some_and(|cpu| {
                let gap = self.wall.saturating_sub(cpu);
                gap > PREEMPTION_MARGIN || (gap >= PREEMPTION_FLOOR && gap * 2 > self.wall)
            })
    }

    /// Wall time in milliseconds.
    pub fn wall_ms(&self) -> f64 {
        self.wall.as_secs_f64() * 1e3
    }

    /// CPU time in milliseconds, when measured.
    pub fn cpu_ms(&self) -> Option<f64> {
        self.cpu.map(|c| c.as_secs_f64() * 1e3)
    }

    /// The sum of two spans (CPU and switches known only when known in both).
    pub fn plus(&self, o: &Span) -> Span {
        Span {
            wall: self.wall + o.wall,
            cpu: self.cpu.zip(o.cpu).map(|(a, b)| a + b),
            switches: self.switches.zip(o.switches).map(|(a, b)| a + b),
        }
    }
}

/// A source of elapsed time since a fixed, arbitrary origin; never decreases.
pub trait Clock: Sync {
    /// Wall time.
    fn now(&self) -> Duration;

    /// A reading at the start of a span: wall time, then (where available) the thread's
    /// CPU time and context switches.
    fn start(&self) -> Reading {
        Reading {
            wall: self.now(),
            cpu: None,
            switches: None,
        }
    }

    /// A reading at the end of a span: the thread's CPU time and context switches, then
    /// wall time.
    fn stop(&self) -> Reading {
        self.start()
    }

    /// Whether [`Clock::start`] and [`Clock::stop`] give CPU times.
    fn measures_cpu(&self) -> bool {
        false
    }

    /// Runs `f` and returns its result with the span it took.
    fn time<T>(&self, f: impl FnOnce() -> T) -> (T, Span)
    where
        Self: Sized,
    {
        let a = self.start();
        let out = f();
        let b = self.stop();
        (out, a.to(&b))
    }
}

/// Runs `f` timed by `clock` (for `dyn Clock`).
pub fn timed<T>(clock: &dyn Clock, f: impl FnOnce() -> T) -> (T, Span) {
    let a = clock.start();
    let out = f();
    let b = clock.stop();
    (out, a.to(&b))
}

/// The real clock: [`Instant`] (monotonic wall time) and, on Linux, the thread's CPU
/// time and involuntary context switches.
#[derive(Clone, Copy, Debug)]
pub struct MonotonicClock {
    origin: Instant,
    /// Whether the CPU readings are taken (they cost two system calls per reading).
    cpu: bool,
}

impl MonotonicClock {
    /// Wall time, and CPU time where the system has it.
    pub fn new() -> Self {
        MonotonicClock {
            origin: Instant::now(),
            cpu: sys::available(),
        }
    }

    /// Wall time only (no system calls per reading): for measuring the cost of the CPU
    /// readings themselves.
    pub fn wall_only() -> Self {
        MonotonicClock {
            origin: Instant::now(),
            cpu: false,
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

    fn start(&self) -> Reading {
        let wall = self.now();
        if !self.cpu {
            return Reading {
                wall,
                cpu: None,
                switches: None,
            };
        }
        let (cpu, switches) = usage_with_handed_off();
        Reading { wall, cpu, switches }
    }

    fn stop(&self) -> Reading {
        if !self.cpu {
            return Reading {
                wall: self.now(),
                cpu: None,
                switches: None,
            };
        }
        let (cpu, switches) = usage_with_handed_off();
        Reading {
            wall: self.now(),
            cpu,
            switches,
        }
    }

    fn measures_cpu(&self) -> bool {
        self.cpu
    }
}

/// The calling thread's CPU time and switches, with what helper threads were credited to it.
fn usage_with_handed_off() -> (Option<Duration>, Option<u64>) {
    let (cpu, switches) = sys::thread_usage();
    let (hc, hs) = handed_off();
    (cpu.map(|c| c + hc), switches.map(|s| s + hs))
}

#[cfg(target_os = "linux")]
mod sys {
    use std::time::Duration;

    /// Whether the thread CPU clock answers.
    pub fn available() -> bool {
        thread_usage().0.is_some()
    }

    /// The calling thread's CPU time and involuntary context switches.
    pub fn thread_usage() -> (Option<Duration>, Option<u64>) {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
        let cpu = if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            Some(Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32))
        } else {
            None
        };
        // SAFETY: `usage` is a valid, writable rusage, zero-initialised (all-integer
        // struct, zero is a valid value); the call only writes it.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let switches = if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) } == 0 {
            Some(usage.ru_nivcsw as u64)
        } else {
            None
        };
        (cpu, switches)
    }
}

#[cfg(not(target_os = "linux"))]
mod sys {
    use std::time::Duration;

    pub fn available() -> bool {
        false
    }

    pub fn thread_usage() -> (Option<Duration>, Option<u64>) {
        (None, None)
    }
}

/// A fake clock for tests: reading `k` (from 1) returns `k · tick`; no CPU time.
#[derive(Debug)]
pub struct FakeClock {
    tick_ns: u64,
    readings: AtomicU64,
}

impl FakeClock {
    pub fn new(tick: Duration) -> Self {
        FakeClock {
            tick_ns: nanos(tick),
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

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// A scripted fake clock: reading `k` advances time by `steps[(k − 1) mod len]`, so a test
/// can give particular calls particular durations. No CPU time.
#[derive(Debug)]
pub struct ScriptedClock {
    steps_ns: Vec<u64>,
    readings: AtomicU64,
    t_ns: AtomicU64,
}

impl ScriptedClock {
    pub fn new(steps: &[Duration]) -> Self {
        ScriptedClock {
            steps_ns: steps.iter().map(|d| nanos(*d)).collect(),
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

/// One scripted advance of a [`FakeCpuClock`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    pub wall: Duration,
    pub cpu: Duration,
    pub switches: u64,
}

/// A fake clock with CPU time for tests: every reading (through `now`, `start` or `stop`)
/// advances wall time, CPU time and the switch count by the next [`Tick`] of the script
/// (cyclically), so a test can make a span CPU-bound, preempted or slow.
#[derive(Debug)]
pub struct FakeCpuClock {
    ticks: Vec<Tick>,
    state: std::sync::Mutex<(usize, Reading)>,
}

impl FakeCpuClock {
    pub fn new(ticks: &[Tick]) -> Self {
        FakeCpuClock {
            ticks: ticks.to_vec(),
            state: std::sync::Mutex::new((
                0,
                Reading {
                    wall: Duration::ZERO,
                    cpu: Some(Duration::ZERO),
                    switches: Some(0),
                },
            )),
        }
    }

    fn advance(&self) -> Reading {
        let mut g = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let (k, r) = &mut *g;
        if let Some(t) = (!self.ticks.is_empty()).then(|| self.ticks[*k % self.ticks.len()]) {
            r.wall += t.wall;
            r.cpu = r.cpu.map(|c| c + t.cpu);
            r.switches = r.switches.map(|s| s + t.switches);
        }
        *k += 1;
        *r
    }
}

impl Clock for FakeCpuClock {
    fn now(&self) -> Duration {
        self.advance().wall
    }
    fn start(&self) -> Reading {
        self.advance()
    }
    fn stop(&self) -> Reading {
        self.advance()
    }
    fn measures_cpu(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {

    /// A span around work handed to another thread counts that thread's CPU time.
    #[test]
    fn work_handed_to_another_thread_counts_in_the_callers_span() {
        let clock = MonotonicClock::new();
        if !clock.measures_cpu() {
            return;
        }
        let a = clock.start();
        let spent = std::thread::scope(|s| {
            s.spawn(|| {
                let ((), cpu, switches) = measure_here(|| {
                    let t = Instant::now();
                    let mut x = 0u64;
                    while t.elapsed() < Duration::from_millis(3) {
                        x = std::hint::black_box(x.wrapping_add(1));
                    }
                });
                (cpu.expect("measured"), switches.expect("measured"))
            })
            .join()
            .expect("helper")
        });
        assert!(spent.0 > Duration::ZERO);
        credit_handed_off(spent.0, spent.1);
        let span = a.to(&clock.stop());
        assert!(span.cpu.expect("measured") >= spent.0, "{span:?} vs {spent:?}");
        assert!(span.switches.expect("measured") >= spent.1);
        // Another thread's readings are not affected.
        let other = std::thread::spawn(handed_off).join().expect("thread");
        assert_eq!(other, (Duration::ZERO, 0));
    }
    use super::*;

    fn us(v: u64) -> Duration {
        Duration::from_micros(v)
    }

    #[test]
    fn spans_and_preemption() {
        let busy = Span {
            wall: us(100),
            cpu: Some(us(99)),
            switches: Some(0),
        };
        assert!(!busy.preempted());
        let switched = Span {
            switches: Some(1),
            ..busy
        };
        assert!(switched.preempted());
        let waited = Span {
            wall: us(200),
            cpu: Some(us(100)),
            switches: Some(0),
        };
        assert!(waited.preempted(), "wall − cpu = 100 µs > margin");
        // Short spans: stalled for most of the span (and ≥ 5 µs) is disturbed; a gap of
        // the clocks' own size, or a small share of a longer span, is not.
        let stalled = |wall: u64, cpu: u64| {
            Span {
                wall: us(wall),
                cpu: Some(us(cpu)),
                switches: Some(0),
            }
            .preempted()
        };
        assert!(stalled(36, 12), "24 µs of 36 without the CPU");
        assert!(!stalled(4, 1), "3 µs: the clocks' resolution");
        assert!(!stalled(100, 60), "40 µs of 100: under the margin, under half");
        assert!(!stalled(10, 5), "exactly half is not more than half");
        let unknown = Span {
            wall: us(10_000),
            cpu: None,
            switches: None,
        };
        assert!(!unknown.preempted());
        assert_eq!(busy.plus(&waited).wall, us(300));
        assert_eq!(busy.plus(&unknown).cpu, None);
    }

    #[test]
    fn fake_cpu_clock_scripts_spans() {
        let c = FakeCpuClock::new(&[
            Tick {
                wall: us(10),
                cpu: us(10),
                switches: 0,
            },
            Tick {
                wall: us(500),
                cpu: us(20),
                switches: 1,
            },
        ]);
        let (_, s) = timed(&c, || ());
        assert_eq!(s.wall, us(500));
        assert_eq!(s.cpu, Some(us(20)));
        assert_eq!(s.switches, Some(1));
        assert!(s.preempted());
        assert!(c.measures_cpu());
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn real_clock_nests_cpu_inside_wall() {
        let c = MonotonicClock::new();
        assert!(c.measures_cpu(), "Linux has a thread CPU clock");
        for _ in 0..100 {
            let (v, s) = timed(&c, || (0..20_000u64).map(|i| i.wrapping_mul(i)).sum::<u64>());
            std::hint::black_box(v);
            let cpu = s.cpu.expect("measured");
            // Two clock sources (the scheduler's and CLOCK_MONOTONIC): equal to well
            // under a microsecond.
            assert!(cpu <= s.wall + us(1), "cpu {cpu:?} > wall {:?}", s.wall);
        }
        assert!(MonotonicClock::wall_only().start().cpu.is_none());
    }
}
