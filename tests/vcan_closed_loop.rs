//! The closed loop on a real CAN bus: `ridgeline run --sim --lockstep
//! --can vcan0` — the firmware's stages in their fixed order, paced to the
//! wall clock — drives scenario C to its goal while `candump`, a separate
//! process, records the bus; the 0x111 motion commands come at 50 Hz ±
//! 10 %, nine gaps in ten within 30 ms. Twice: with the chassis twin a separate process
//! (`ridgeline chassis-twin --can vcan0`, the robot's true base published
//! to the firmware's simulated INS and LiDAR over iceoryx2), and with it on
//! a socket of its own in the firmware's process. Where the kernel has no
//! CAN (these machines) the test boots user-mode Linux and runs itself
//! inside (docs/testing.md, CAN in user-mode Linux). Lock-step rather than threads: user-mode Linux
//! has one CPU and its system calls go through ptrace, and the threaded
//! simulation (a thread per twin and per stage) does not keep its
//! deadlines there (measured: tick p99 50 ms, 260 deadline misses, a safe
//! stop after 0.4 m).

use std::process::Command;
use std::time::Duration;

use ridgeline_hal::can::parse_candump;

#[path = "../hal/tests/common/uml.rs"]
mod uml;

#[path = "common/cli.rs"]
mod cli;

const IFACE: &str = "vcan0";
const TEST: &str = "the_firmware_reaches_the_goal_over_vcan_at_50_hz";
const INSIDE: &str = "RIDGELINE_IN_UML";

#[test]
fn the_firmware_reaches_the_goal_over_vcan_at_50_hz() {
    if std::env::var_os(INSIDE).is_some() || uml::can_up(IFACE) || uml::try_host_vcan(IFACE) {
        closed_loop();
    } else {
        uml::run_in_uml(TEST, INSIDE, IFACE, true, Duration::from_secs(420));
    }
}

fn closed_loop() {
    closed_loop_with(true);
    closed_loop_with(false);
}

/// The closed loop on scenario C; `separate`: the chassis twin a process
/// of its own.
fn closed_loop_with(separate: bool) {
    println!(
        "the chassis twin {}",
        if separate {
            "as a separate process"
        } else {
            "in the firmware's process"
        }
    );
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "vcan");
    if separate {
        // The twin process drives the robot in real time, and inside
        // user-mode Linux's one CPU the firmware's ticks fall behind the
        // wall clock at times (wake-up lateness p99 0.2–1.4 s measured):
        // it then steers on poses that old. At half the cruise speed that
        // costs half the distance (at 1 m/s one such run struck a curb).
        let mut toml = std::fs::read_to_string(&config).unwrap();
        toml.push_str("[tracker]\ncruise_speed_m_s = 0.5\n");
        std::fs::write(&config, toml).unwrap();
    }
    let dump_path = dir.path().join("candump.log");
    let mut dump = Command::new("candump")
        .args(["-L", IFACE])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .spawn()
        .expect("candump (can-utils) is installed");
    std::thread::sleep(Duration::from_millis(200));
    let ridgeline = env!("CARGO_BIN_EXE_ridgeline");
    let twin_out = dir.path().join("chassis-twin.out");
    let mut twin = Reap(separate.then(|| {
        Command::new(ridgeline)
            .args(["--config", config.to_str().unwrap()])
            .args(["chassis-twin", "--can", IFACE, "--scenario", "C"])
            .env("RUST_LOG", "warn")
            .stdout(std::fs::File::create(&twin_out).unwrap())
            .spawn()
            .unwrap()
    }));
    let summary = dir.path().join("run.json");
    let out = Command::new(ridgeline)
        .args(["--config", config.to_str().unwrap(), "run", "--sim"])
        .args([
            "--lockstep",
            "--geometric",
            "--scenario",
            "C",
            "--can",
            IFACE,
        ])
        .args(separate.then_some("--chassis-process"))
        .args(["--timeout", "120", "--summary", summary.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let _ = dump.kill();
    let _ = dump.wait();
    if let Some(mut twin) = twin.0.take() {
        // SIGTERM ends the twin, which says what it did.
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(twin.id() as i32, libc::SIGTERM) };
        let status = twin.wait().unwrap();
        let said = std::fs::read_to_string(&twin_out).unwrap();
        println!("{said}");
        assert!(status.success(), "chassis-twin: {status}: {said}");
        let taken: u64 = said
            .split(": ")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("chassis-twin said {said:?}"));
        assert!(taken > 500, "the twin process took {taken} commands");
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "run --sim --can {IFACE}: {stderr}\n{stdout}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    println!("modes: {}", s["modes"]);
    assert_eq!(s["reached"], true);
    // The bus as candump saw it: the firmware's 0x111 commands.
    let text = std::fs::read_to_string(&dump_path).unwrap();
    let times: Vec<f64> = text
        .lines()
        .filter_map(|l| parse_candump(l).ok())
        .filter(|(_, _, f)| f.id() == 0x111)
        .map(|(t, _, _)| t)
        .collect();
    assert!(
        times.len() > 500,
        "{} motion commands recorded",
        times.len()
    );
    let span = times[times.len() - 1] - times[0];
    let rate = (times.len() - 1) as f64 / span;
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    let longest = gaps[gaps.len() - 1];
    println!(
        "{} commands over {span:.1} s: {rate:.2} Hz, median gap {:.2} ms, p99 gap {:.2} ms, longest {:.0} ms",
        times.len(),
        median * 1e3,
        gaps[gaps.len() * 99 / 100] * 1e3,
        longest * 1e3
    );
    assert!((rate - 50.0).abs() <= 5.0, "{rate} Hz");
    // Spread, not in bursts: nine gaps in ten within 30 ms. Not the
    // median's or the longest's bounds: in user-mode Linux's one CPU a
    // tick held up (up to 0.48 s seen) is caught up at once, and a late
    // wake-up shortens the gaps after it (medians of 16–19 ms seen).
    let p90 = gaps[gaps.len() * 9 / 10];
    assert!(p90 <= 0.03, "90th percentile gap {p90} s");
    // The twin's state frames came too: the chassis was in the loop.
    assert!(text.lines().any(|l| l.contains(" 221#")));
}

/// A child process killed if the test ends early.
struct Reap(Option<std::process::Child>);

impl Drop for Reap {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
