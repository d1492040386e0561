//! The machine's timing floor beside a test: the wake-up lateness this
//! machine gives a thread that does nothing but sleep on absolute
//! deadlines, measured in the same run as the firmware, so that a timing
//! is judged as a ratio to the machine's own floor rather than against a
//! constant (this shared VM's noise reaches several ms at p99).
//!
//! Where the test may use real-time scheduling (as CI, root, does) the
//! floor is `cyclictest` (Debian's rt-tests) at SCHED_FIFO, the priority
//! the firmware's control thread is given beside it. cyclictest refuses to
//! run without that permission, so elsewhere the floor is a thread of this
//! test process sleeping the same way at the normal priority.

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The SCHED_FIFO priority of the control loop and the floor alike.
pub const RT_PRIORITY: u32 = 50;

/// What the floor measured (µs).
#[derive(Debug, Clone, Copy)]
pub struct Lateness {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Wake-ups a whole interval late or more.
    pub missed: u64,
}

/// A running floor measurement.
pub enum Floor {
    Cyclictest(Child),
    Thread {
        stop: Arc<AtomicBool>,
        handle: std::thread::JoinHandle<Vec<u64>>,
    },
}

/// Whether a thread of this process may take SCHED_FIFO at `priority`
/// (root with CAP_SYS_NICE, or an RLIMIT_RTPRIO that allows it): tried on
/// a probe thread, not guessed from the user id.
pub fn realtime_permitted(priority: u32) -> bool {
    std::thread::spawn(move || {
        let param = libc::sched_param {
            sched_priority: priority as i32,
        };
        // SAFETY: this probe thread's own handle and a valid parameter.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

impl Floor {
    /// Start measuring at `interval_us`, at SCHED_FIFO `priority` (1–99,
    /// cyclictest; fails the test if it is missing, saying how to install
    /// it) or the normal scheduler (0, a thread of this process).
    pub fn start(interval_us: u32, priority: u32) -> Self {
        if priority == 0 {
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            let handle = std::thread::spawn(move || sleep_on_deadlines(interval_us, &flag));
            return Floor::Thread { stop, handle };
        }
        let child = Command::new("cyclictest")
            .args(["-q", "-t1", "-D", "600", "-h", "100000", "--policy=fifo"])
            .arg(format!("-p{priority}"))
            .arg(format!("-i{interval_us}"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cyclictest: {e}: the timing test measures this machine's floor with it; \
                     install Debian's rt-tests (apt-get install rt-tests; .ci/run does)"
                )
            });
        Floor::Cyclictest(child)
    }

    /// Stop and read the figures; `interval_us` as started.
    pub fn finish(self, interval_us: u32) -> Lateness {
        match self {
            Floor::Thread { stop, handle } => {
                stop.store(true, Ordering::Relaxed);
                let mut late = handle.join().expect("the floor thread");
                late.sort_unstable();
                of_sorted(&late, interval_us)
            }
            Floor::Cyclictest(child) => {
                // SAFETY: kill(2) on our own child's pid; SIGINT makes it
                // print its histogram.
                unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
                let out = child.wait_with_output().expect("cyclictest's output");
                parse_histogram(&String::from_utf8_lossy(&out.stdout), interval_us).unwrap_or_else(
                    || {
                        panic!(
                            "cyclictest printed no histogram ({}): {}",
                            out.status,
                            String::from_utf8_lossy(&out.stderr)
                        )
                    },
                )
            }
        }
    }
}

/// Sleep on absolute deadlines `interval_us` apart until `stop`, recording
/// each wake-up's lateness (µs).
fn sleep_on_deadlines(interval_us: u32, stop: &AtomicBool) -> Vec<u64> {
    let period = u64::from(interval_us) * 1000;
    let mut late = Vec::with_capacity(1 << 16);
    let mut next = ridgeline::runtime::clock::monotonic_ns() + period;
    while !stop.load(Ordering::Relaxed) && late.len() < late.capacity() {
        ridgeline::runtime::clock::sleep_until_ns(next);
        let now = ridgeline::runtime::clock::monotonic_ns();
        late.push(now.saturating_sub(next) / 1000);
        next += period;
        while next <= now {
            next += period;
        }
    }
    late
}

fn of_sorted(late: &[u64], interval_us: u32) -> Lateness {
    let q = |p: f64| late[((late.len() - 1) as f64 * p).ceil() as usize] as f64;
    Lateness {
        samples: late.len() as u64,
        p50_us: q(0.5),
        p99_us: q(0.99),
        max_us: q(1.0),
        missed: late
            .iter()
            .filter(|&&l| l >= u64::from(interval_us))
            .count() as u64,
    }
}

/// cyclictest's `-h` output: `usec count` lines, then `# Max Latencies`
/// and `# Histogram Overflows` (wake-ups beyond the histogram's range).
pub fn parse_histogram(text: &str, interval_us: u32) -> Option<Lateness> {
    let mut bins: Vec<(u64, u64)> = Vec::new();
    let (mut max_us, mut overflows) = (None, 0);
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest.trim().parse::<f64>().ok();
            continue;
        }
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest.trim().parse::<u64>().unwrap_or(0);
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
    let samples: u64 = bins.iter().map(|b| b.1).sum::<u64>() + overflows;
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
        f64::INFINITY // among the overflows
    };
    let max_us = max_us.unwrap_or(f64::INFINITY);
    Some(Lateness {
        samples,
        p50_us: quantile(0.5),
        p99_us: quantile(0.99),
        max_us,
        missed: bins
            .iter()
            .filter(|(us, _)| *us >= u64::from(interval_us))
            .map(|b| b.1)
            .sum::<u64>()
            + overflows,
    })
}
