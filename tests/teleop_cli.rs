//! Driving by hand, as an operator does: `ridgeline run --sim --by-hand`
//! (real time), and `ridgeline teleop --keyboard --sim` in tmux with keys
//! sent by `tmux send-keys`. Five ↑ presses drive the robot at 0.5 m/s;
//! `q` releases the dead-man and the robot stops (`teleop_lost`); Ctrl-C
//! (SIGINT) ends the run with exit 0 and its run.json.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[path = "common/cli.rs"]
mod cli;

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

fn status(config: &Path) -> serde_json::Value {
    let text = cli::ok(&[
        "--config",
        config.to_str().unwrap(),
        "status",
        "--sim",
        "--json",
    ]);
    serde_json::from_str(&text).unwrap()
}

/// Poll the status until `done` accepts it, within `limit`.
fn wait_status(
    config: &Path,
    limit: Duration,
    mut done: impl FnMut(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let until = Instant::now() + limit;
    loop {
        let s = status(config);
        if done(&s) {
            return s;
        }
        assert!(Instant::now() < until, "waited {limit:?}; last status {s}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn the_keyboard_drives_the_simulated_robot_and_q_stops_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "tele");
    let summary = dir.path().join("run.json");
    let firmware = Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args(["--config", config.to_str().unwrap(), "run", "--sim"])
        .args(["--by-hand", "--geometric", "--scenario", "A"])
        .args(["--summary", summary.to_str().unwrap(), "--timeout", "120"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Up, in standby, with its sensors.
    wait_status(&config, Duration::from_secs(60), |s| {
        s["mode"] == "standby" && s["lidar_age_ms"].as_f64().is_some_and(|a| a < 300.0)
    });
    let tmux = Tmux(format!("ridgeline-test-{}", std::process::id()));
    let teleop = format!(
        "{} --config {} teleop --keyboard --sim",
        env!("CARGO_BIN_EXE_ridgeline"),
        config.display()
    );
    tmux.run(&[
        "new-session",
        "-d",
        "-s",
        "op",
        "-x",
        "120",
        "-y",
        "20",
        &teleop,
    ]);
    let s = wait_status(&config, Duration::from_secs(10), |s| s["mode"] == "teleop");
    println!("teleop: {s}");
    for _ in 0..5 {
        tmux.run(&["send-keys", "-t", "op", "Up"]);
    }
    // As commanded: 0.5 m/s straight on, for three seconds.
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
    // The screen shows it.
    let screen = tmux.run(&["capture-pane", "-p", "-t", "op"]);
    assert!(screen.contains("command   +0.50 m/s"), "{screen}");
    assert!(screen.contains("mode      teleop"), "{screen}");
    // q: the dead-man released, the robot stops.
    tmux.run(&["send-keys", "-t", "op", "q"]);
    let stopped = wait_status(&config, Duration::from_secs(3), |s| {
        s["mode"] == "standby" && s["command"][0] == 0.0
    });
    assert_eq!(stopped["reason"], "teleop_lost", "{stopped}");
    // Ctrl-C ends the run: exit 0, run.json.
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(firmware.id() as i32, libc::SIGINT) };
    let out = firmware.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(out.status.success(), "run --by-hand: {}", out.status);
    assert!(stdout.contains("drove by hand: ended by the operator"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert!(s["tl_m"].as_f64().unwrap() > 1.0, "{s}");
}
