//! `cyclictest` (Debian's rt-tests) beside a test: the wake-up lateness
//! this machine gives a thread that does nothing but sleep on absolute
//! deadlines, measured in the same run as the firmware, so that a timing
//! is judged as a ratio to the machine's own floor rather than against a
//! constant (this shared VM's noise reaches several ms at p99).

use std::process::{Child, Command, Stdio};

/// A running cyclictest: one thread waking every `interval_us` on
/// absolute deadlines, its lateness in a histogram of 1 µs bins; at
/// SCHED_FIFO `priority` (1–99), or the normal scheduler for 0 — the
/// priority the firmware's control thread is given beside it.
pub struct Cyclictest {
    child: Child,
}

/// What cyclictest measured (µs).
#[derive(Debug, Clone, Copy)]
pub struct Lateness {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl Cyclictest {
    /// Start it; fails the test if cyclictest is missing, saying how to
    /// install it (`.ci/run` does).
    pub fn start(interval_us: u32, priority: u32) -> Self {
        let policy = if priority > 0 { "fifo" } else { "other" };
        let child = Command::new("cyclictest")
            .args(["-q", "-t1", "-D", "600", "-h", "100000"])
            .arg(format!("--policy={policy}"))
            .arg(format!("-p{priority}"))
            .arg(format!("-i{interval_us}"))
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cyclictest: {e}: the timing test measures this machine's floor with it; \
                     install Debian's rt-tests (apt-get install rt-tests; .ci/run does)"
                )
            });
        Cyclictest { child }
    }

    /// Stop it (SIGINT: it prints its histogram) and read the figures.
    pub fn finish(mut self) -> Lateness {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        let out = std::mem::replace(&mut self.child, Command::new("true").spawn().expect("true"))
            .wait_with_output()
            .expect("cyclictest's output");
        parse_histogram(&String::from_utf8_lossy(&out.stdout))
            .unwrap_or_else(|| panic!("cyclictest printed no histogram: {out:?}"))
    }
}

impl Drop for Cyclictest {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// cyclictest's `-h` output: `usec count` lines, then `# Max Latencies`.
pub fn parse_histogram(text: &str) -> Option<Lateness> {
    let mut bins: Vec<(u64, u64)> = Vec::new();
    let mut max_us = None;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest.trim().parse::<f64>().ok();
            continue;
        }
        let mut f = line.split_whitespace();
        if let (Some(us), Some(n), None) = (f.next(), f.next(), f.next())
            && let (Ok(us), Ok(n)) = (us.parse::<u64>(), n.parse::<u64>())
            && n > 0
        {
            bins.push((us, n));
        }
    }
    let samples: u64 = bins.iter().map(|b| b.1).sum();
    if samples == 0 {
        return None;
    }
    let quantile = |q: f64| {
        let want = (q * samples as f64).ceil() as u64;
        let mut seen = 0;
        for (us, n) in &bins {
            seen += n;
            if seen >= want {
                return *us as f64;
            }
        }
        bins[bins.len() - 1].0 as f64
    };
    Some(Lateness {
        samples,
        p50_us: quantile(0.5),
        p99_us: quantile(0.99),
        max_us: max_us.unwrap_or(bins[bins.len() - 1].0 as f64),
    })
}

/// The SCHED_FIFO priority a timing test gives the control loop and
/// cyclictest alike: 50 where this process may use real-time scheduling
/// (root, or an RLIMIT_RTPRIO that allows it: CI runs as root), else 0.
pub fn test_priority() -> u32 {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut limit) } == 0;
    // SAFETY: geteuid has no failure modes.
    let root = unsafe { libc::geteuid() } == 0;
    if root || (ok && limit.rlim_cur >= 50) {
        50
    } else {
        0
    }
}
