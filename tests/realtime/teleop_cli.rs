//! Driving by hand, as an operator does: `ridgeline run --sim --by-hand`
//! (real time), and `ridgeline teleop --keyboard --sim` in tmux with keys
//! sent by `tmux send-keys` (`h` every 300 ms is the hand on the
//! dead-man). Five ↑ presses drive the robot at 0.5 m/s; `r` records;
//! the hand off the keys releases the dead-man and the robot stops
//! (`teleop_lost`); Ctrl-C (SIGINT) ends the run with exit 0 and its
//! run.json; a firmware killed mid-recording leaves the set readable.

use crate::common::cli;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A tmux server of this test's own (its socket name), killed at the end.
struct Tmux(String);

impl Tmux {
    fn run(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.0])
            .args(args)
            .output()
            .expect("tmux is installed (bash .ci/run installs it)");
        assert!(
            out.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.0, "kill-server"])
            .stderr(Stdio::null())
            .status();
    }
}

/// The firmware's status (`None`: no firmware answered).
fn try_status(config: &Path) -> Option<serde_json::Value> {
    let out = cli::ridgeline(&[
        "--config",
        config.to_str().unwrap(),
        "status",
        "--sim",
        "--json",
    ]);
    if !out.status.success() {
        eprintln!("status: {}", String::from_utf8_lossy(&out.stderr));
    }
    out.status
        .success()
        .then(|| serde_json::from_slice(&out.stdout).unwrap())
}

fn status(config: &Path) -> serde_json::Value {
    try_status(config).expect("the firmware answers")
}

/// Poll the status until `done` accepts it, within `limit`.
fn wait_status(
    config: &Path,
    limit: Duration,
    mut done: impl FnMut(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let until = Instant::now() + limit;
    loop {
        let s = try_status(config);
        if let Some(s) = &s
            && done(s)
        {
            return s.clone();
        }
        assert!(
            Instant::now() < until,
            "waited {limit:?}; last status {s:?}; the firmware said: {}",
            std::fs::read_to_string(config.with_file_name("demos.err")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// `run --sim --by-hand` on this test's bus, its sets under `demos`.
fn firmware(config: &Path, demos: &Path, summary: &Path) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args(["--config", config.to_str().unwrap(), "run", "--sim"])
        .args(["--by-hand", "--geometric", "--scenario", "A"])
        .args(["--demos", demos.to_str().unwrap()])
        .args(["--summary", summary.to_str().unwrap(), "--timeout", "240"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(demos.with_extension("err")).unwrap())
        .spawn()
        .unwrap()
}

/// The firmware up, in standby, with its sensors; the keyboard UI started
/// in tmux session `op` and the firmware in teleop.
fn teleop(config: &Path, tmux: &Tmux) {
    wait_status(config, Duration::from_secs(60), |s| {
        s["mode"] == "standby" && s["lidar_age_ms"].as_f64().is_some_and(|a| a < 300.0)
    });
    let ui = format!(
        "{} --config {} teleop --keyboard --sim --set field",
        env!("CARGO_BIN_EXE_ridgeline"),
        config.display()
    );
    tmux.run(&[
        "new-session",
        "-d",
        "-s",
        "op",
        "-x",
        "140",
        "-y",
        "20",
        &ui,
    ]);
}

/// The operator's hand on the dead-man: `h` (which changes nothing) sent
/// every 300 ms until dropped, as a held key repeats.
struct Hold(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl Hold {
    fn new(tmux: &Tmux) -> Self {
        let on = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let (flag, socket) = (on.clone(), tmux.0.clone());
        std::thread::spawn(move || {
            while flag.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = Command::new("tmux")
                    .args(["-L", &socket, "send-keys", "-t", "op", "h"])
                    .stderr(Stdio::null())
                    .status();
                std::thread::sleep(Duration::from_millis(300));
            }
        });
        Self(on)
    }
}

impl Drop for Hold {
    fn drop(&mut self) {
        self.0.store(false, std::sync::atomic::Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(400));
    }
}

fn keys(tmux: &Tmux, keys: &[&str]) {
    for k in keys {
        tmux.run(&["send-keys", "-t", "op", k]);
    }
}

#[test]
fn the_keyboard_drives_records_and_stops_the_simulated_robot() {
    let _one = crate::common::cli::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "tele");
    // This VM holds threads back for 50–150 ms at times, and a 100 ms pose
    // watchdog then stops the robot mid-test (then teleop waits for a zero
    // command): 400 ms here. The stops themselves are tested in lock-step
    // (tests/teleop.rs).
    let mut toml = std::fs::read_to_string(&config).unwrap();
    toml.push_str("[supervisor]\npose_timeout_ms = 400.0\nlidar_timeout_ms = 600.0\n");
    std::fs::write(&config, toml).unwrap();
    let (demos, summary) = (dir.path().join("demos"), dir.path().join("run.json"));
    let set = demos.join("field");
    let tmux = Tmux(format!("ridgeline-test-{}", std::process::id()));
    let run = firmware(&config, &demos, &summary);
    teleop(&config, &tmux);
    // Nothing moves until the dead-man is held.
    std::thread::sleep(Duration::from_secs(1));
    let s = status(&config);
    assert_eq!(s["mode"], "standby", "{s}");
    let hold = Hold::new(&tmux);
    wait_status(&config, Duration::from_secs(10), |s| s["mode"] == "teleop");
    // Five ↑: 0.5 m/s straight on, for three seconds.
    keys(&tmux, &["Up", "Up", "Up", "Up", "Up"]);
    let s = wait_status(&config, Duration::from_secs(10), |s| {
        s["command"][0]
            .as_f64()
            .is_some_and(|v| (v - 0.5).abs() < 1e-6)
    });
    std::thread::sleep(Duration::from_secs(3));
    let moving = status(&config);
    let moved = |a: &serde_json::Value, b: &serde_json::Value| {
        let d = |i: usize| b["pose"][i].as_f64().unwrap() - a["pose"][i].as_f64().unwrap();
        d(0).hypot(d(1))
    };
    assert_eq!(moving["mode"], "teleop", "{moving}");
    let measured = moving["measured"][0].as_f64().unwrap();
    assert!((measured - 0.5).abs() < 0.1, "measured {measured} m/s");
    let metres = moved(&s, &moving);
    assert!((1.0..2.5).contains(&metres), "{metres} m in 3 s at 0.5 m/s");
    let screen = tmux.run(&["capture-pane", "-p", "-t", "op"]);
    assert!(screen.contains("command   +0.50 m/s"), "{screen}");
    assert!(screen.contains("dead-man held"), "{screen}");
    assert!(screen.contains("mode      teleop"), "{screen}");
    // Three recordings on a circle (0.3 m/s, 0.5 rad/s: 0.6 m across),
    // away from the hill where the simulated robot would tip over.
    keys(
        &tmux,
        &["Down", "Down", "Left", "Left", "Left", "Left", "Left"],
    );
    for i in 0..3 {
        keys(&tmux, &["r"]);
        wait_status(&config, Duration::from_secs(5), |s| s["recording"] == true);
        std::thread::sleep(Duration::from_secs(2));
        keys(&tmux, &["r"]);
        let s = wait_status(&config, Duration::from_secs(5), |s| {
            s["recording"] == false && s["demos"] == i as u64 + 1
        });
        assert!(s["record_error"].is_null(), "{s}");
    }
    let screen = tmux.run(&["capture-pane", "-p", "-t", "op"]);
    assert!(screen.contains("3 demonstrations in the set"), "{screen}");
    // The hand off the keys: the dead-man released within a second, the
    // robot stopped, the command back to zero.
    drop(hold);
    let stopped = wait_status(&config, Duration::from_secs(5), |s| {
        s["mode"] == "standby" && s["command"][0] == 0.0
    });
    assert_eq!(stopped["reason"], "teleop_lost", "{stopped}");
    let screen = tmux.run(&["capture-pane", "-p", "-t", "op"]);
    assert!(screen.contains("dead-man released"), "{screen}");
    assert!(screen.contains("command   +0.00 m/s"), "{screen}");
    // Held again, then q: the dead-man released at once.
    let hold = Hold::new(&tmux);
    wait_status(&config, Duration::from_secs(10), |s| s["mode"] == "teleop");
    drop(hold);
    keys(&tmux, &["q"]);
    let stopped = wait_status(&config, Duration::from_secs(3), |s| {
        s["mode"] == "standby" && s["command"][0] == 0.0
    });
    assert_eq!(stopped["reason"], "teleop_lost", "{stopped}");
    // Ctrl-C ends the run: exit 0, run.json.
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(run.id() as i32, libc::SIGINT) };
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "run --by-hand: {}", out.status);
    assert!(
        stdout.contains("drove by hand: ended by the operator"),
        "{stdout}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert!(s["tl_m"].as_f64().unwrap() > 2.0, "{s}");

    // Again, and the firmware killed in the middle of a recording.
    // (q ended the UI, and with it the tmux session.)
    let mut run = firmware(&config, &demos, &summary);
    teleop(&config, &tmux);
    let _hold = Hold::new(&tmux);
    wait_status(&config, Duration::from_secs(10), |s| s["mode"] == "teleop");
    keys(
        &tmux,
        &[
            "Up", "Up", "Up", "Left", "Left", "Left", "Left", "Left", "r",
        ],
    );
    wait_status(&config, Duration::from_secs(5), |s| {
        s["recording"] == true && s["recorded_poses"].as_u64().is_some_and(|n| n > 20)
    });
    run.kill().unwrap();
    run.wait().unwrap();
    // The set reads: three complete, the fourth marked incomplete with
    // its poses kept aside; train learns from the three.
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(set.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["demos"].as_array().unwrap().len(), 3, "{meta}");
    assert_eq!(meta["incomplete"][0], "demo-003.csv", "{meta}");
    let part = std::fs::read_to_string(set.join("demo-003.csv.part")).unwrap();
    assert!(part.lines().count() > 10, "{part}");
    let reward = dir.path().join("reward.json");
    let said = cli::ok(&[
        "--config",
        config.to_str().unwrap(),
        "train",
        "--demos",
        set.to_str().unwrap(),
        "--out",
        reward.to_str().unwrap(),
    ]);
    println!("{said}");
    assert!(reward.exists());
}
