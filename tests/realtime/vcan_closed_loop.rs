//! The closed loop on a real CAN bus: `ridgeline run --sim --lockstep
//! --can vcan0` — the firmware's stages in their fixed order, paced to the
//! wall clock — drives scenario C to its goal while `candump`, a separate
//! process, records the bus. Twice: with the chassis twin a separate
//! process (`ridgeline chassis-twin --can vcan0`, the robot's true base
//! published to the firmware's simulated INS and LiDAR over iceoryx2, its
//! rounds following the firmware's clock), and with it on a socket of its
//! own in the firmware's process; the two drive the same route. Where the
//! kernel has no CAN (these machines) the test boots user-mode Linux and
//! runs itself inside (docs/testing.md). There it proves what user-mode
//! Linux can prove: the bytes and ids on the bus, the protocol's CAN mode
//! and its 500 ms command timeout, the closed loop reaching its goal by
//! the same route either way, and a coarse rate; and the run with the
//! twin in the firmware's process is recorded (`--record`) and replayed
//! outside user-mode Linux, every stage bit for bit. Not timing: its one CPU goes through ptrace, wake-ups come
//! late by up to seconds (p99 2 s measured), and bounds on single gaps
//! failed there on some hosts every time; the loop's timing is judged
//! natively, against cyclictest, in tests/realtime/run_cli.rs. Lock-step rather
//! than threads: the threaded simulation (a thread per twin and per
//! stage) does not keep its deadlines inside user-mode Linux (measured:
//! tick p99 50 ms, 260 deadline misses, a safe stop after 0.4 m).

use crate::common::cli;
use crate::common::uml;

use std::process::Command;
use std::time::Duration;

use ridgeline_hal::can::parse_candump;

const IFACE: &str = "vcan0";

/// The recording of the closed loop with the twin in the firmware's
/// process: a path both this process and the one inside user-mode Linux
/// see (the host's file system).
fn recording() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("vcan-closed-loop.mcap")
}

#[test]
fn the_firmware_reaches_the_goal_over_vcan() {
    let _one = crate::common::cli::one_at_a_time();
    let _ = std::fs::remove_file(recording());
    uml::on_vcan(
        module_path!(),
        "the_firmware_reaches_the_goal_over_vcan",
        IFACE,
        true,
        Duration::from_secs(420),
        closed_loop,
    );
    // The recording made on the real CAN bus (inside user-mode Linux on
    // these machines) replays here, outside it, stage by stage, bit for
    // bit: the control loop from its tick records and the chassis's
    // frames as vcan carried them. (Inside, the test ends with its run.)
    if std::env::var_os("RIDGELINE_IN_UML").is_some() {
        return;
    }
    let file = recording();
    assert!(file.exists(), "the closed loop left no recording");
    let ridgeline = env!("CARGO_BIN_EXE_ridgeline");
    for stage in ["lidar", "ins", "costmap", "planner", "control"] {
        let out = Command::new(ridgeline)
            .args(["--json", "replay", "--stage", stage])
            .arg(&file)
            .output()
            .unwrap();
        let replay: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
            panic!(
                "{stage}: no summary ({e}): {}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
        println!("replayed outside: {replay}");
        assert!(
            replay["outputs"].as_u64().unwrap() > 100,
            "{stage}: {replay}"
        );
        assert_eq!(replay["identical"], replay["outputs"], "{stage}: {replay}");
        assert!(out.status.success(), "{stage}: {replay}");
    }
}

fn closed_loop() {
    // The twin process follows the lock-step firmware's clock, so however
    // late user-mode Linux runs either process the robot moves by the
    // simulated clock: it drives the route the twin in the firmware's
    // process drives (measured: 15.8 m against 15.2, the twin's noise
    // drawn over rounds of its own; within 10 %). Before it followed, a
    // loaded host's stalls made the robot drive blind: 3 runs in 5 struck
    // a curb, 12–22 m driven.
    let separate = closed_loop_with(true);
    let here = closed_loop_with(false);
    assert!(
        (separate - here).abs() <= 0.1 * here,
        "driven {separate:.2} m with the twin a process, {here:.2} m with it in the firmware's"
    );
}

/// The closed loop on scenario C; `separate`: the chassis twin a process
/// of its own. Returns the distance driven (m).
fn closed_loop_with(separate: bool) -> f64 {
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
        .args(
            (!separate)
                .then(|| ["--record".into(), recording().into_os_string()])
                .into_iter()
                .flatten(),
        )
        .args(["--timeout", "120", "--summary", summary.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    if separate {
        // The twin hears the commands stop: past the protocol's 500 ms
        // command timeout it stops the chassis by itself.
        std::thread::sleep(Duration::from_millis(1500));
    }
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
        // The firmware ended, its commands stopped, and the twin counted
        // the silence as the protocol's 500 ms command timeout. (At least
        // one: a stall of user-mode Linux mid-run may add one. The last
        // command is zero, so this shows the timeout is kept on the real
        // bus, not that it stopped a moving robot: hal/src/agilex_twin.rs
        // tests that.)
        let timeouts: u64 = said
            .split(" m driven, ")
            .nth(1)
            .and_then(|rest| rest.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("chassis-twin said {said:?}"));
        assert!(timeouts >= 1, "the twin saw no command timeout: {said}");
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
    // The bus as candump saw it. Inside user-mode Linux it proves bytes,
    // ids, the protocol's modes and the closed loop, not timing (one
    // ptrace'd CPU: wake-ups late by up to seconds, caught up after);
    // tests/realtime/run_cli.rs judges the loop's timing natively, against
    // cyclictest.
    let text = std::fs::read_to_string(&dump_path).unwrap();
    let frames: Vec<(f64, ridgeline_hal::can::CanFrame)> = text
        .lines()
        .filter_map(|l| parse_candump(l).ok())
        .map(|(t, _, f)| (t, f))
        .collect();
    let of = |id: u32| frames.iter().filter(move |(_, f)| f.id() == id);
    let commands: Vec<&(f64, ridgeline_hal::can::CanFrame)> = of(0x111).collect();
    assert!(
        commands.len() > 500,
        "{} motion commands recorded",
        commands.len()
    );
    // The firmware asked for CAN command mode (0x421, byte 0 = 1) before
    // its first motion command, and the chassis reported that mode (0x211
    // byte 1) while it drove.
    let first_command = commands[0].0;
    assert!(
        of(0x421).any(|(t, f)| *t <= first_command && f.data()[0] == 1),
        "no 0x421 CAN-mode request before the first 0x111"
    );
    // From the first command on: before it the chassis reports standby,
    // for as long as the firmware takes to start.
    let states: Vec<u8> = of(0x211)
        .filter(|(t, _)| *t >= first_command)
        .map(|(_, f)| f.data()[1])
        .collect();
    assert!(states.len() > 50, "{} system-state frames", states.len());
    assert!(
        states.iter().filter(|m| **m == 1).count() * 10 >= states.len() * 9,
        "the chassis was in CAN mode in fewer than nine 0x211 frames in ten: {:?}",
        &states[..states.len().min(40)]
    );
    assert!(of(0x221).count() > 50, "the twin's motion-state frames");
    // Every command is a well-formed 0x111: eight bytes, the speed and turn
    // rate within the configured limits, the lateral bytes zero; the last
    // one, at the goal, is zero. Some commands drive.
    let limits = ridgeline::config::Config::default().mpc;
    let mut driving = 0;
    for (t, f) in &commands {
        let d = f.data();
        assert_eq!(d.len(), 8, "0x111 at {t}: {d:?}");
        assert_eq!(&d[4..], &[0, 0, 0, 0], "0x111 at {t}: {d:?}");
        let v = i16::from_be_bytes([d[0], d[1]]) as f64 * 1e-3;
        let w = i16::from_be_bytes([d[2], d[3]]) as f64 * 1e-3;
        assert!(
            v.abs() <= limits.v_max_m_s + 1e-3 && w.abs() <= limits.omega_max_rad_s + 1e-3,
            "0x111 at {t}: v {v} m/s, ω {w} rad/s beyond the limits"
        );
        driving += usize::from(v.abs() > 0.1);
    }
    assert!(
        driving > 200,
        "{driving} commands drove faster than 0.1 m/s"
    );
    let last = commands[commands.len() - 1].1.data();
    assert_eq!(&last[..4], &[0, 0, 0, 0], "the last command: {last:?}");
    // A coarse rate: the paced ticks catch up what they fall behind, so the
    // commands average 50 Hz over the run even where single gaps do not.
    let times: Vec<f64> = commands.iter().map(|(t, _)| *t).collect();
    let span = times[times.len() - 1] - times[0];
    let rate = (times.len() - 1) as f64 / span;
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    println!(
        "{} commands over {span:.1} s: {rate:.2} Hz; gaps (not judged here) median {:.1} ms, \
         p90 {:.1} ms, longest {:.0} ms",
        times.len(),
        gaps[gaps.len() / 2] * 1e3,
        gaps[gaps.len() * 9 / 10] * 1e3,
        gaps[gaps.len() - 1] * 1e3
    );
    // Paced: never faster than 50 Hz on average, and not held back by a
    // slow hand-over to the twin process (each tick waits for its base;
    // inside a guest starved by a loaded host it fell to 38 Hz, a wait
    // that timed out every tick would give 25).
    assert!((30.0..=55.0).contains(&rate), "{rate} Hz");
    s["tl_m"].as_f64().expect("the summary's tl_m")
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
