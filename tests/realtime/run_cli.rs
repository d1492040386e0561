//! `ridgeline run --sim` as a user runs it, in real time: the firmware's
//! threads on the twins over a pty, loopback UDP and an in-memory CAN bus,
//! to the goal; `status`, `stop` and `goal` as separate processes over the
//! same services; a firmware killed with SIGKILL and started again starts
//! clean.

use crate::common::cli;
use crate::common::cli::one_at_a_time;
use crate::common::cyclictest;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cli::{ok, ridgeline};

fn remove_shm(prefix_start: &str) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix_start) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

#[test]
fn run_sim_reaches_the_goal_in_real_time_and_writes_its_files() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "rt");
    let (summary, png, commands) = (
        dir.path().join("run.json"),
        dir.path().join("run.png"),
        dir.path().join("commands.csv"),
    );
    // The machine's own floor, measured in the same run: a thread that
    // only sleeps on absolute 20 ms deadlines, as the control loop does,
    // at the control thread's priority (SCHED_FIFO with the memory locked
    // where permitted, as on the robot).
    let priority = if cyclictest::realtime_permitted(cyclictest::RT_PRIORITY) {
        cyclictest::RT_PRIORITY
    } else {
        0
    };
    let mut toml = std::fs::read_to_string(&config).unwrap();
    // (isolated_config ends in its [runtime] table.)
    toml.push_str(&format!(
        "rt_priority = {priority}\nlock_memory = {}\n",
        priority > 0
    ));
    std::fs::write(&config, toml).unwrap();
    let floor = cyclictest::Floor::start(20_000, priority);
    let out = ridgeline(&[
        "--config",
        config.to_str().unwrap(),
        "run",
        "--sim",
        "--scenario",
        "C",
        "--summary",
        summary.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--commands",
        commands.to_str().unwrap(),
        "--timeout",
        "60",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let out = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{stderr}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    println!("{out}\nmodes {}\nplans {}", s["modes"], s["plan_events"]);
    assert!(out.starts_with("reached the goal"), "{out}");
    for key in [
        "reached",
        "time_s",
        "tl_m",
        "csr",
        "ticks",
        "deadline_misses",
        "wake_late_us",
        "tick_us",
        "costmap_latency_ms",
        "plans",
        "plan_ms",
        "faults",
    ] {
        assert!(s.get(key).is_some(), "run.json lacks {key}: {s}");
    }
    assert_eq!(s["reached"], true);
    assert_eq!(s["lockstep"], false);
    assert!(s["entered_lethal"].is_null());
    // The control loop ran at its 50 Hz for the run's time (±10 %).
    let (ticks, time) = (s["ticks"].as_f64().unwrap(), s["time_s"].as_f64().unwrap());
    assert!(
        (ticks / time - 50.0).abs() < 5.0,
        "{ticks} ticks in {time} s"
    );
    let floor = floor.finish(20_000);
    let p99 = s["wake_late_us"]["p99"].as_f64().unwrap();
    let misses = s["deadline_misses"].as_u64().unwrap();
    println!(
        "priority {priority}: wake-up lateness p99 {p99} µs, {misses} deadlines missed (the floor in the same run: \
         p50 {} µs, p99 {} µs, max {} µs, {} a period late, over {} wake-ups), tick p99 {} µs, cost map p99 {} ms",
        floor.p50_us,
        floor.p99_us,
        floor.max_us,
        floor.missed,
        floor.samples,
        s["tick_us"]["p99"],
        s["costmap_latency_ms"]["p99"]
    );
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[..8], b"\x89PNG\r\n\x1a\n");
    let log = std::fs::read_to_string(&commands).unwrap();
    assert!(log.starts_with("tick,t_s,v_m_s,omega_rad_s,mode\n"));
    assert_eq!(log.lines().count() as f64 - 1.0, ticks);
    let times: Vec<f64> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let mut gaps: Vec<f64> = times.windows(2).map(|w| (w[1] - w[0]) * 1e3).collect();
    gaps.sort_by(f64::total_cmp);
    let gap = |q: f64| gaps[((gaps.len() - 1) as f64 * q) as usize];
    println!(
        "command gaps: p10 {:.2} ms, median {:.2} ms, p90 {:.2} ms, p99 {:.2} ms",
        gap(0.1),
        gap(0.5),
        gap(0.9),
        gap(0.99)
    );
    // The timing, judged natively against the floor measured beside it:
    // at SCHED_FIFO with its memory locked, as on the robot, the control
    // thread wakes, at p99, within four times the lateness of a thread
    // that does nothing else (250 µs at least; measured here: 50–100 µs
    // against cyclictest's 28–73 µs; unlocked, page faults made it 2–5
    // ms). At the normal priority it shares the cores with the firmware's
    // other threads: twice the floor, 1 ms at least. Its histogram reports
    // the bound of the 1-2-5 bucket the p99 falls in, so the allowance is
    // rounded up alike (four times is at most ten). A floor whose p99 is
    // past 5 ms leaves nothing to judge: the machine is too noisy, and
    // the test says so rather than pass on a whole period's allowance.
    assert!(
        floor.p99_us <= 5000.0,
        "the machine is too noisy to judge the control loop's timing: the floor's p99 is {} µs \
         (priority {priority}); rerun on a quieter machine",
        floor.p99_us
    );
    let allowed_us = if priority > 0 {
        4.0 * floor.p99_us.max(250.0)
    } else {
        2.0 * floor.p99_us.max(1000.0)
    };
    assert!(
        p99 <= ridgeline::runtime::clock::Histogram::bucket_bound_us(allowed_us),
        "the control loop's wake-up lateness p99 {p99} µs against the floor's {} µs in the same run",
        floor.p99_us
    );
    // A gap is 20 ms plus this wake-up's lateness minus the last one's.
    assert!(
        (gap(0.99) - 20.0).abs() <= 2.0 * allowed_us * 1e-3
            && (20.0 - gap(0.01)) <= 2.0 * allowed_us * 1e-3,
        "command gaps p1 {} ms, p99 {} ms against the floor's p99 {} µs",
        gap(0.01),
        gap(0.99),
        floor.p99_us
    );
    // Whole periods missed: no more than the floor missed, per wake-up,
    // and two.
    let allowed_misses = (floor.missed as f64 * ticks / floor.samples as f64).ceil() as u64 + 2;
    assert!(
        misses <= allowed_misses,
        "{misses} deadlines missed; the floor missed {} of {} wake-ups",
        floor.missed,
        floor.samples
    );
    assert!(
        (ticks / time - 50.0).abs() < 1.0,
        "{ticks} ticks in {time} s natively"
    );
    remove_shm(&format!("rlsim_trt{}_", std::process::id()));
}

/// `ridgeline run --sim` in the background, its stderr read line by line.
struct Firmware {
    child: Child,
    stderr: std::sync::mpsc::Receiver<String>,
}

impl Firmware {
    fn start(config: &Path) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ridgeline"))
            .args([
                "--config",
                config.to_str().unwrap(),
                "run",
                "--sim",
                "--geometric",
                "--timeout",
                "120",
            ])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self { child, stderr: rx }
    }

    /// Wait for a stderr line containing `text` (all lines seen returned).
    fn wait_for(&self, text: &str, within: Duration) -> Vec<String> {
        let deadline = Instant::now() + within;
        let mut seen = Vec::new();
        while Instant::now() < deadline {
            if let Ok(line) = self.stderr.recv_timeout(Duration::from_millis(100)) {
                let found = line.contains(text);
                seen.push(line);
                if found {
                    return seen;
                }
            }
        }
        panic!("no line with {text:?} within {within:?}: {seen:#?}");
    }
}

impl Drop for Firmware {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn status_stop_and_goal_talk_to_the_firmware_and_a_killed_one_restarts_clean() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "ops");
    let c = config.to_str().unwrap();
    let first = Firmware::start(&config);
    first.wait_for("autonomous", Duration::from_secs(30));
    // Status as JSON, from another process: live rates and ages.
    let status: serde_json::Value =
        serde_json::from_str(&ok(&["--config", c, "status", "--sim", "--json"])).unwrap();
    println!("{status}");
    assert_eq!(status["mode"], "autonomous");
    let hz = |k: &str| status[k].as_f64().unwrap();
    assert!((hz("control_hz") - 50.0).abs() < 10.0, "{status}");
    assert!((hz("lidar_hz") - 10.0).abs() < 3.0, "{status}");
    assert!(hz("pose_hz") > 50.0, "{status}");
    assert!(status["pose_age_ms"].as_f64().unwrap() < 100.0);
    // Text status.
    let text = ok(&["--config", c, "status", "--sim"]);
    assert!(text.starts_with("mode      autonomous"), "{text}");
    // Stop: a safe stop, then standby.
    let out = ok(&["--config", c, "stop", "--sim"]);
    assert!(out.starts_with("stopping"), "{out}");
    first.wait_for("mode standby (operator_stop)", Duration::from_secs(10));
    // A new goal restarts autonomy.
    let out = ok(&["--config", c, "goal", "--sim", "17.5,10,0"]);
    assert!(out.starts_with("goal (17.5, 10, 0) taken"), "{out}");
    // Killed without a chance to clean up…
    let pid = first.child.id();
    drop(first);
    println!("killed firmware {pid}");
    // …the next one removes what it left and runs.
    let second = Firmware::start(&config);
    let lines = second.wait_for("autonomous", Duration::from_secs(30));
    assert!(
        lines.iter().any(|l| l.contains("dead nodes")),
        "the restart did not report the dead nodes: {lines:#?}"
    );
    let status: serde_json::Value =
        serde_json::from_str(&ok(&["--config", c, "status", "--sim", "--json"])).unwrap();
    assert_eq!(status["mode"], "autonomous");
    // A second firmware on the same bus is refused.
    let refused = ridgeline(&["--config", c, "run", "--sim", "--geometric"]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("another firmware is running"), "{err}");
    drop(second);
    remove_shm(&format!("rlsim_tops{}_", std::process::id()));
}

#[test]
fn the_operator_commands_say_when_no_firmware_runs() {
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "none");
    let c = config.to_str().unwrap();
    for args in [
        vec!["status", "--sim"],
        vec!["stop", "--sim"],
        vec!["goal", "--sim", "1,2,0"],
    ] {
        let mut all = vec!["--config", c];
        all.extend(args);
        let out = ridgeline(&all);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("no firmware answered"), "{err}");
    }
    let out = ridgeline(&["--config", c, "goal", "1,2"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not X,Y,YAW"));
    let out = ridgeline(&["run"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("give --config FILE"));
    remove_shm(&format!("rlsim_tnone{}_", std::process::id()));
}
