//! The control loop's clock: ticks on absolute deadlines of
//! CLOCK_MONOTONIC (`clock_nanosleep` with TIMER_ABSTIME: no drift, unlike a
//! relative sleep), the thread's timer slack at 1 ns, and the lateness of
//! every wake-up in a fixed histogram (nothing allocated after creation).

use std::time::Duration;

/// Bucket upper bounds (µs) of the histograms: 1, 2, 5, 10, 20, 50, … 1 s.
const BOUNDS_US: [f64; 19] = [
    1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1e3, 2e3, 5e3, 1e4, 2e4, 5e4, 1e5, 2e5,
    5e5, 1e6,
];

/// A histogram of durations (µs) in fixed buckets, with the exact maximum.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Histogram {
    counts: [u64; BOUNDS_US.len() + 1],
    n: u64,
    max_us: f64,
}

impl Histogram {
    pub fn record(&mut self, us: f64) {
        let us = if us.is_finite() {
            us.max(0.0)
        } else {
            f64::MAX
        };
        let k = BOUNDS_US.partition_point(|&b| b < us);
        self.counts[k] += 1;
        self.n += 1;
        self.max_us = self.max_us.max(us);
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    pub fn max_us(&self) -> f64 {
        self.max_us
    }

    /// An upper bound of the `q` quantile (µs): the bound of the bucket it
    /// falls in (the maximum for the last); 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (k, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return BOUNDS_US
                    .get(k)
                    .copied()
                    .unwrap_or(self.max_us)
                    .min(self.max_us);
            }
        }
        self.max_us
    }

    /// The bound `quantile_us` reports for a true quantile of `us`: the
    /// upper bound of the bucket `us` falls in (infinite past the last).
    pub fn bucket_bound_us(us: f64) -> f64 {
        BOUNDS_US
            .get(BOUNDS_US.partition_point(|&b| b < us))
            .copied()
            .unwrap_or(f64::INFINITY)
    }
}

/// Now on CLOCK_MONOTONIC (ns).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write; CLOCK_MONOTONIC exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleep until `deadline_ns` on CLOCK_MONOTONIC (through signals).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            break;
        }
    }
}

/// Set this thread's timer slack to 1 ns (the default 50 µs shows as
/// wake-up lateness); false if the kernel refused.
pub fn set_timer_slack_1ns() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes one unsigned long and touches nothing else.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

/// Make the calling thread a real-time one as `[runtime]` asks: its CPU
/// (`control_cpu`), SCHED_FIFO at `rt_priority`, the process's memory
/// locked (`lock_memory`); timer slack 1 ns always. Returns what was set;
/// an error names the setting and the limit that refused it.
pub fn make_realtime(c: &crate::config::RuntimeConfig) -> anyhow::Result<Vec<String>> {
    use anyhow::bail;
    let mut done = Vec::new();
    if set_timer_slack_1ns() {
        done.push("timer slack 1 ns".to_string());
    }
    if c.control_cpu >= 0 {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes
        // within it for a CPU below CPU_SETSIZE (validated < 1024).
        let r = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(c.control_cpu as usize, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if r != 0 {
            bail!(
                "runtime.control_cpu = {}: cannot pin the control thread there: {} (does the machine have that CPU?)",
                c.control_cpu,
                std::io::Error::last_os_error()
            );
        }
        done.push(format!("pinned to CPU {}", c.control_cpu));
    }
    if c.rt_priority > 0 {
        let param = libc::sched_param {
            sched_priority: c.rt_priority as i32,
        };
        // SAFETY: plain system call on the calling thread.
        let r =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if r != 0 {
            bail!(
                "runtime.rt_priority = {}: SCHED_FIFO refused: {} (the service needs LimitRTPRIO={} or CAP_SYS_NICE)",
                c.rt_priority,
                std::io::Error::from_raw_os_error(r),
                c.rt_priority
            );
        }
        done.push(format!("SCHED_FIFO priority {}", c.rt_priority));
    }
    if c.lock_memory {
        // SAFETY: plain system call.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            bail!(
                "runtime.lock_memory = true: mlockall refused: {} (the service needs LimitMEMLOCK=infinity or CAP_IPC_LOCK)",
                std::io::Error::last_os_error()
            );
        }
        done.push("memory locked".to_string());
    }
    Ok(done)
}

/// One tick's timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    pub index: u64,
    /// The deadline it woke for (ns, monotonic).
    pub deadline_ns: u64,
    /// How late it woke (µs).
    pub late_us: f64,
    /// Deadlines skipped because the loop was a whole period or more late.
    pub missed: u64,
}

/// Ticks at a fixed period on absolute deadlines.
#[derive(Debug, Clone)]
pub struct Ticker {
    period_ns: u64,
    next_ns: u64,
    index: u64,
    misses: u64,
    lateness: Histogram,
}

impl Ticker {
    /// The first tick one period from now.
    pub fn new(period: Duration) -> Self {
        let period_ns = period.as_nanos().clamp(1, u64::MAX as u128) as u64;
        Self {
            period_ns,
            next_ns: monotonic_ns() + period_ns,
            index: 0,
            misses: 0,
            lateness: Histogram::default(),
        }
    }

    /// Sleep until the next deadline. A loop a whole period (or more) late
    /// skips the deadlines it missed, counting them, rather than running
    /// a burst of ticks to catch up.
    pub fn wait(&mut self) -> Tick {
        sleep_until_ns(self.next_ns);
        let now = monotonic_ns();
        let deadline = self.next_ns;
        let late_ns = now.saturating_sub(deadline);
        self.lateness.record(late_ns as f64 * 1e-3);
        let missed = late_ns / self.period_ns;
        self.misses += missed;
        self.next_ns = deadline + (missed + 1) * self.period_ns;
        let tick = Tick {
            index: self.index,
            deadline_ns: deadline,
            late_us: late_ns as f64 * 1e-3,
            missed,
        };
        self.index += 1;
        tick
    }

    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// Wake-up lateness of every tick so far.
    pub fn lateness(&self) -> &Histogram {
        &self.lateness
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_bucket_bounds_and_the_max_is_exact() {
        let mut h = Histogram::default();
        assert_eq!(h.quantile_us(0.5), 0.0);
        for us in [0.5, 3.0, 3.0, 7.0, 15.0, 15.0, 15.0, 40.0, 900.0, 1234.5] {
            h.record(us);
        }
        assert_eq!(h.count(), 10);
        assert_eq!(h.quantile_us(0.5), 20.0);
        assert_eq!(h.quantile_us(0.1), 1.0);
        assert_eq!(h.quantile_us(0.99), 1234.5);
        assert_eq!(h.max_us(), 1234.5);
        h.record(f64::NAN);
        assert_eq!(h.count(), 11);
    }

    #[test]
    fn ticks_keep_to_absolute_deadlines_and_skip_what_they_miss() {
        set_timer_slack_1ns();
        let period = Duration::from_millis(5);
        let mut t = Ticker::new(period);
        let start = monotonic_ns();
        let first = t.wait();
        for k in 1..60 {
            let tick = t.wait();
            // Deadlines are exact multiples of the period from the first
            // (a tick woken a period late skips, and counts, the ones missed).
            assert_eq!(
                tick.deadline_ns - first.deadline_ns,
                (k + t.misses() - tick.missed) * 5_000_000
            );
            // Work of 1 ms does not push the next deadline.
            std::thread::sleep(Duration::from_millis(1));
        }
        let elapsed_ms = (monotonic_ns() - start) as f64 * 1e-6;
        let expected = (60 + t.misses()) as f64 * 5.0;
        assert!(
            (expected - 5.0..expected + 30.0).contains(&elapsed_ms),
            "{elapsed_ms} ms for 60 ticks and {} misses",
            t.misses()
        );
        println!(
            "lateness p50 ≤ {} µs, p99 ≤ {} µs, max {:.0} µs",
            t.lateness().quantile_us(0.5),
            t.lateness().quantile_us(0.99),
            t.lateness().max_us()
        );
        assert_eq!(t.lateness().count(), 60);
        // A stall of 3.5 periods (the tick then wakes about 13.5 ms late):
        // the deadlines already past are skipped, not run in a burst.
        std::thread::sleep(Duration::from_micros(17_500));
        let tick = t.wait();
        assert!(tick.missed >= 2, "{tick:?}");
        assert_eq!(tick.missed, (tick.late_us / 5e3) as u64, "{tick:?}");
        let next = t.wait();
        assert_eq!(
            next.deadline_ns - tick.deadline_ns,
            5_000_000 * (tick.missed + 1)
        );
        assert!(t.misses() >= tick.missed + next.missed);
    }
}
