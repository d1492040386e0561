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
    // A floor past 5 ms at p99 leaves nothing to judge: this shared VM is
    // too noisy at that moment, and the run is measured again (at most
    // three times), never judged on a whole period's allowance.
    const NOISY_US: f64 = 5000.0;
    let mut attempt = 0;
    let (stderr, out, s, floor) = loop {
        attempt += 1;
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
        let floor = floor.finish(20_000);
        let s: serde_json::Value = match std::fs::read_to_string(&summary) {
            Ok(text) => serde_json::from_str(&text).unwrap(),
            Err(e) => panic!("no run.json ({e}):\n{out}\n{stderr}"),
        };
        if floor.p99_us <= NOISY_US || attempt == 3 {
            break (stderr, out, s, floor);
        }
        println!(
            "attempt {attempt}: the floor's p99 is {} µs, past {NOISY_US} µs: the machine is too noisy to judge; measuring again",
            floor.p99_us
        );
        // (This attempt's own files: the next writes them anew.)
        for f in [&summary, &png, &commands] {
            let _ = std::fs::remove_file(f);
        }
    };
    println!("{stderr}");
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
    let p99 = s["wake_late_us"]["p99"].as_f64().unwrap();
    let misses = s["deadline_misses"].as_u64().unwrap();
    println!(
        "priority {priority}: wake-up lateness p99 {p99} µs, {:.2}× the floor's, {misses} deadlines missed (the floor in the same run: \
         p50 {} µs, p99 {} µs, max {} µs, {} a period late, over {} wake-ups), tick p99 {} µs, cost map p99 {} ms",
        p99 / floor.p99_us.max(1.0),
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
    // rounded up alike (four times is at most ten).
    assert!(
        floor.p99_us <= NOISY_US,
        "the machine is too noisy to judge the control loop's timing: the floor's p99 is {} µs \
         (priority {priority}) in each of {attempt} runs; rerun on a quieter machine",
        floor.p99_us
    );
    let allowed_us = if priority > 0 {
        4.0 * floor.p99_us.max(250.0)
    } else {
        2.0 * floor.p99_us.max(1000.0)
    };
    assert!(
        p99 <= allowed_us,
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
        Self::spawn(&[
            "--config",
            config.to_str().unwrap(),
            "run",
            "--sim",
            "--geometric",
            "--timeout",
            "120",
        ])
    }

    /// `ridgeline args` in the background.
    fn spawn(args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ridgeline"))
            .args(args)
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
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not of the form x,y,yaw"));
    let out = ridgeline(&["run"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("give --config FILE"));
    remove_shm(&format!("rlsim_tnone{}_", std::process::id()));
}

// ---------------------------------------------------------------------------
// SIGINT and SIGTERM (issue 18 §2).

/// Send `signal` to the process `pid`.
fn send(pid: u32, signal: i32) {
    // SAFETY: kill(2) with a child's pid.
    assert_eq!(unsafe { libc::kill(pid as i32, signal) }, 0);
}

/// Wait for the process to end (at most `within`): its exit code and the
/// rest of its stderr.
fn finish(mut fw: Firmware, within: Duration) -> (Option<i32>, Vec<String>) {
    let deadline = Instant::now() + within;
    let mut lines = Vec::new();
    loop {
        while let Ok(line) = fw.stderr.try_recv() {
            lines.push(line);
        }
        if let Some(status) = fw.child.try_wait().unwrap() {
            std::thread::sleep(Duration::from_millis(50));
            lines.extend(fw.stderr.try_iter());
            return (status.code(), lines);
        }
        assert!(
            Instant::now() < deadline,
            "still running after {within:?}: {lines:#?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The names under `dir` (recursively) that contain `what`.
fn files_with(dir: &Path, what: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.contains(what) {
                found.push(e.path().display().to_string());
            }
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                todo.push(e.path());
            }
        }
    }
    found
}

/// What a lock-step run of process `pid` keeps in shared memory and in
/// iceoryx2's default root: nothing, once it has ended.
fn lockstep_files(pid: u32) -> Vec<String> {
    let tag = format!("rlls_{pid}x");
    let mut v = files_with(Path::new("/dev/shm"), &tag);
    v.extend(files_with(Path::new("/tmp/iceoryx2"), &tag));
    v
}

/// A configuration whose MCE IRL runs for ever (1e6 iterations towards a
/// step of 1e-300): a training under way when the signal comes.
fn endless_training(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("slow.toml");
    std::fs::write(
        &path,
        "[irl]\nconvergence = 1e-300\nmax_iterations = 1000000\n",
    )
    .unwrap();
    path
}

/// The run's files after a signal: the summary marked interrupted by
/// `signal`, the robot stopped safely (the last command zero), the
/// picture; no temporary beside them.
fn check_interrupted_run(dir: &Path, signal: &str) {
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(s["interrupted"], signal, "{s}");
    assert_eq!(s["reached"], false);
    let end = s["end"].as_str().unwrap();
    assert!(
        end.starts_with(signal) && end.ends_with("the robot stopped safely"),
        "{end}"
    );
    let log = std::fs::read_to_string(dir.join("commands.csv")).unwrap();
    let last: Vec<&str> = log.lines().last().unwrap().split(',').collect();
    assert_eq!((last[2], last[3], last[4]), ("0", "0", "SafeStop"), "{log}");
    assert!(log.lines().count() > 50, "{log}");
    assert_eq!(
        &std::fs::read(dir.join("run.png")).unwrap()[..4],
        b"\x89PNG"
    );
    let hidden = files_with(dir, ".tmp");
    assert!(hidden.is_empty(), "temporaries left: {hidden:?}");
}

/// `--summary run.json --png run.png --commands commands.csv` in `dir`.
fn outputs(dir: &Path) -> Vec<String> {
    [
        ("--summary", "run.json"),
        ("--png", "run.png"),
        ("--commands", "commands.csv"),
    ]
    .iter()
    .flat_map(|(flag, name)| [flag.to_string(), dir.join(name).display().to_string()])
    .collect()
}

#[test]
fn a_lockstep_run_stops_safely_on_sigint_and_sigterm_and_leaves_no_shared_memory() {
    let _one = one_at_a_time();
    // SIGINT while driving, SIGTERM before the robot moved.
    for (signal, name, code, wait_for) in [
        (libc::SIGINT, "SIGINT", 130, "Autonomous"),
        (libc::SIGTERM, "SIGTERM", 143, "t =    1.0 s"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let out = outputs(dir.path());
        let mut args = vec![
            "run",
            "--sim",
            "--lockstep",
            "--geometric",
            "--scenario",
            "A",
        ];
        args.extend(out.iter().map(String::as_str));
        let fw = Firmware::spawn(&args);
        let pid = fw.child.id();
        fw.wait_for(wait_for, Duration::from_secs(60));
        assert!(
            !lockstep_files(pid).is_empty(),
            "the run's bus is in /dev/shm"
        );
        send(pid, signal);
        let (exit, lines) = finish(fw, Duration::from_secs(30));
        assert_eq!(exit, Some(code), "{name}: {lines:#?}");
        assert!(
            lines.iter().any(|l| l.contains("stopping safely")),
            "{lines:#?}"
        );
        assert!(
            lines
                .iter()
                .any(|l| l.starts_with(&format!("interrupted by {name}: the run until then"))),
            "{lines:#?}"
        );
        check_interrupted_run(dir.path(), name);
        assert_eq!(lockstep_files(pid), Vec::<String>::new(), "{name}");
    }
}

#[test]
fn a_real_time_run_stops_safely_on_sigint_and_sigterm_and_leaves_no_shared_memory() {
    let _one = one_at_a_time();
    for (signal, name, code) in [
        (libc::SIGINT, "SIGINT", 130),
        (libc::SIGTERM, "SIGTERM", 143),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let tag = format!("sig{code}");
        let config = cli::isolated_config(dir.path(), &tag);
        let out = outputs(dir.path());
        let mut args = vec![
            "--config",
            config.to_str().unwrap(),
            "run",
            "--sim",
            "--geometric",
            "--scenario",
            "C",
        ];
        args.extend(out.iter().map(String::as_str));
        let fw = Firmware::spawn(&args);
        fw.wait_for("autonomous  at", Duration::from_secs(60));
        std::thread::sleep(Duration::from_secs(2));
        send(fw.child.id(), signal);
        let (exit, lines) = finish(fw, Duration::from_secs(30));
        assert_eq!(exit, Some(code), "{name}: {lines:#?}");
        check_interrupted_run(dir.path(), name);
        let prefix = format!("rlsim_t{tag}{}_", std::process::id());
        assert_eq!(
            files_with(Path::new("/dev/shm"), &prefix),
            Vec::<String>::new()
        );
        assert_eq!(
            files_with(&dir.path().join("iceoryx2"), &prefix),
            Vec::<String>::new()
        );
    }
}

/// A signal while the default reward is trained (nothing runs yet):
/// the process ends at once, 130/143, with no file begun and no bus made.
#[test]
fn a_signal_during_training_ends_at_once_with_nothing_written() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let slow = endless_training(dir.path());
    let out = outputs(dir.path());
    let mut args = vec![
        "--config",
        slow.to_str().unwrap(),
        "run",
        "--sim",
        "--lockstep",
    ];
    args.extend(out.iter().map(String::as_str));
    let fw = Firmware::spawn(&args);
    let pid = fw.child.id();
    fw.wait_for("training a reward", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(500));
    send(pid, libc::SIGINT);
    let (exit, lines) = finish(fw, Duration::from_secs(5));
    assert_eq!(exit, Some(130), "{lines:#?}");
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("interrupted by SIGINT: ended at once")),
        "{lines:#?}"
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "only the configuration"
    );
    assert_eq!(lockstep_files(pid), Vec::<String>::new());

    // `train` alike, on SIGTERM: no reward, no temporary.
    let set = cli::scenario_set(dir.path(), "C");
    let reward = dir.path().join("reward.json");
    let fw = Firmware::spawn(&[
        "--config",
        slow.to_str().unwrap(),
        "train",
        "--demos",
        set.to_str().unwrap(),
        "--out",
        reward.to_str().unwrap(),
    ]);
    std::thread::sleep(Duration::from_secs(2));
    send(fw.child.id(), libc::SIGTERM);
    let (exit, lines) = finish(fw, Duration::from_secs(5));
    assert_eq!(exit, Some(143), "{lines:#?}");
    assert!(!reward.exists());
    assert_eq!(files_with(dir.path(), ".tmp"), Vec::<String>::new());
}

/// A lock-step run killed with SIGKILL leaves its bus behind; the next
/// lock-step run removes it.
#[test]
fn the_next_lockstep_run_removes_what_a_killed_one_left() {
    let _one = one_at_a_time();
    let fw = Firmware::spawn(&["run", "--sim", "--lockstep", "--geometric"]);
    let pid = fw.child.id();
    fw.wait_for("t =    0.0 s", Duration::from_secs(60));
    send(pid, libc::SIGKILL);
    let (exit, _) = finish(fw, Duration::from_secs(10));
    assert_eq!(exit, None, "killed by the signal");
    let left = lockstep_files(pid);
    assert!(left.len() > 10, "{left:?}");
    let next = Firmware::spawn(&[
        "run",
        "--sim",
        "--lockstep",
        "--geometric",
        "--timeout",
        "0.5",
    ]);
    let (_, lines) = finish(next, Duration::from_secs(60));
    let err = lines.join("\n");
    assert!(
        err.contains(&format!("rlls_{pid}x")) && err.contains("its process gone"),
        "{err}"
    );
    assert_eq!(lockstep_files(pid), Vec::<String>::new(), "{err}");
}

/// A goal on lethal ground: the planner's reason at once, a failing exit
/// (not "Standby" until the timeout; issue 18 §4).
#[test]
fn a_goal_on_lethal_ground_ends_the_run_at_once_with_the_planners_reason() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("run.json");
    let started = Instant::now();
    // On scenario C's curb (seed 1).
    let out = ridgeline(&[
        "run",
        "--sim",
        "--lockstep",
        "--geometric",
        "--scenario",
        "C",
        "--goal",
        "12.05,9.35,0",
        "--timeout",
        "60",
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("error: the goal was not reached: the planner refused the goal: the goal (12.05, 9.35) is in a lethal cell"),
        "{e}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "{:?}",
        started.elapsed()
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert!(s["time_s"].as_f64().unwrap() < 1.0, "{s}");
    assert_eq!(s["plan_events"][0]["goal_refused"], true, "{s}");
}
