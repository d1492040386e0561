//! The control loop's clock: ticks on absolute deadlines of
//! CLOCK_MONOTONIC (`clock_nanosleep` with TIMER_ABSTIME: no drift, unlike a
//! relative sleep), the thread's timer slack at 1 ns, and the lateness of
//! every wake-up in an HDR histogram (nothing allocated after creation).

use std::time::Duration;

/// What the histograms hold: durations from 1 ns to 100 s (a longer one
/// counts as 100 s), each within 0.1 % (3 significant digits). About
/// 230 KB each, allocated when the histogram is made; recording allocates
/// nothing.
const LOWEST_NS: u64 = 1;
const HIGHEST_NS: u64 = 100_000_000_000;
const SIGNIFICANT_DIGITS: u8 = 3;

/// A histogram of durations (µs): real quantiles to 0.1 % (an HDR
/// histogram, the `hdrhistogram` crate), and the exact maximum.
#[derive(Clone, PartialEq)]
pub struct Histogram {
    ns: hdrhistogram::Histogram<u64>,
    max_us: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            ns: hdrhistogram::Histogram::new_with_bounds(LOWEST_NS, HIGHEST_NS, SIGNIFICANT_DIGITS)
                .expect("constant, valid bounds"),
            max_us: 0.0,
        }
    }
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.count())
            .field("p50_us", &self.quantile_us(0.5))
            .field("p99_us", &self.quantile_us(0.99))
            .field("max_us", &self.max_us)
            .finish()
    }
}

impl Histogram {
    /// Record a duration (µs); a NaN or an infinity counts as the longest.
    pub fn record(&mut self, us: f64) {
        let us = if us.is_finite() {
            us.max(0.0)
        } else {
            f64::MAX
        };
        // `as` saturates: a huge value is HIGHEST_NS, recorded as such.
        let ns = ((us * 1e3) as u64).clamp(LOWEST_NS, HIGHEST_NS);
        self.ns.saturating_record(ns);
        self.max_us = self.max_us.max(us);
    }

    pub fn count(&self) -> u64 {
        self.ns.len()
    }

    pub fn max_us(&self) -> f64 {
        self.max_us
    }

    /// The `q` quantile (µs), to within 0.1 % (never above the maximum);
    /// 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.ns.is_empty() {
            return 0.0;
        }
        let ns = self.ns.value_at_quantile(q.clamp(0.0, 1.0));
        (ns as f64 * 1e-3).min(self.max_us)
    }
}

/// Now on CLOCK_MONOTONIC (ns): hal's, where device records are stamped too.
pub use ridgeline_hal::clock::monotonic_ns;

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
    fn quantiles_are_real_to_a_tenth_of_a_percent_and_the_max_is_exact() {
        let mut h = Histogram::default();
        assert_eq!(h.quantile_us(0.5), 0.0);
        for us in [0.5, 3.0, 3.0, 7.0, 15.0, 15.0, 15.0, 40.0, 900.0, 1234.5] {
            h.record(us);
        }
        assert_eq!(h.count(), 10);
        let near = |got: f64, want: f64| (got - want).abs() <= 1e-3 * want;
        assert!(near(h.quantile_us(0.5), 15.0), "{h:?}");
        assert!(near(h.quantile_us(0.1), 0.5), "{h:?}");
        assert!(near(h.quantile_us(0.8), 40.0), "{h:?}");
        assert_eq!(h.quantile_us(0.99), 1234.5);
        assert_eq!(h.max_us(), 1234.5);
        // 1000 wake-ups, 1 to 1000 µs: the p99 is 990 µs, not a bucket's 1000.
        let mut w = Histogram::default();
        for us in 1..=1000 {
            w.record(f64::from(us));
        }
        assert!(near(w.quantile_us(0.99), 990.0), "{w:?}");
        // Nonsense and the huge count as the longest; nothing panics.
        h.record(f64::NAN);
        h.record(1e300);
        h.record(-5.0);
        assert_eq!(h.count(), 13);
        assert_eq!(h.max_us(), f64::MAX);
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
