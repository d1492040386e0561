//! Time as an injected resource: the real monotonic clock, and a manual one
//! that tests advance by hand.

use std::cell::Cell;
use std::time::{Duration, Instant};

/// A monotonic clock. Time never goes backwards.
pub trait Clock {
    /// Time since the clock's own epoch.
    fn now(&self) -> Duration;
}

/// The operating system's monotonic clock; its epoch is its creation.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        Self {
            epoch: Instant::now(),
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
        self.epoch.elapsed()
    }
}

/// A clock that moves only when told to.
#[derive(Debug, Default)]
pub struct ManualClock {
    now: Cell<Duration>,
}

impl ManualClock {
    pub fn new(start: Duration) -> Self {
        Self {
            now: Cell::new(start),
        }
    }

    /// Move time forward by `step`.
    pub fn advance(&self, step: Duration) {
        self.now.set(self.now.get() + step);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        self.now.get()
    }
}

/// The firmware's one time type: monotonic nanoseconds, given to every
/// stage by its runner. [`Monotonic`] on the robot and in real-time
/// simulation; [`SimClock`] in lock-step and replay, where the runner sets
/// it.
pub trait Now {
    fn now_ns(&self) -> u64;
}

/// CLOCK_MONOTONIC ([`monotonic_ns`]): the robot's.
#[derive(Debug, Clone, Copy, Default)]
pub struct Monotonic;

impl Now for Monotonic {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// A clock that moves only when its runner sets it (lock-step simulation,
/// replay); its clones read the same time, from any thread.
#[derive(Debug, Clone, Default)]
pub struct SimClock(std::sync::Arc<std::sync::atomic::AtomicU64>);

impl SimClock {
    pub fn set(&self, ns: u64) {
        self.0.store(ns, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Now for SimClock {
    fn now_ns(&self) -> u64 {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Now on CLOCK_MONOTONIC (ns): the firmware's clock, on which every
/// stamp on its bus and in its recordings is.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; CLOCK_MONOTONIC exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn elapsed(clock: &impl Clock, since: Duration) -> Duration {
        clock.now() - since
    }

    #[test]
    fn manual_clock_moves_only_when_advanced() {
        let c = ManualClock::new(Duration::from_secs(5));
        let t0 = c.now();
        assert_eq!(elapsed(&c, t0), Duration::ZERO);
        c.advance(Duration::from_millis(20));
        assert_eq!(elapsed(&c, t0), Duration::from_millis(20));
    }

    #[test]
    fn monotonic_clock_starts_at_its_creation_and_follows_real_time() {
        let c = MonotonicClock::new();
        let t0 = c.now();
        assert!(t0 < Duration::from_millis(100), "epoch is creation: {t0:?}");
        std::thread::sleep(Duration::from_millis(5));
        assert!(elapsed(&c, t0) >= Duration::from_millis(5));
    }
}
