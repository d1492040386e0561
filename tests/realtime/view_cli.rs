//! `ridgeline view --sim` during `ridgeline run --sim`, watched by an
//! independent client of Foxglove's WebSocket protocol (Python's
//! `websockets`, tests/data/foxglove_client.py): every channel advertised
//! is subscribed; the cost map's grid is the configuration's, the pose
//! moves toward the goal, the mode goes standby → autonomous, the LiDAR
//! clouds have points, and the viewer takes no commands.

use crate::common::cli;
use crate::common::cli::one_at_a_time;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The binary, as a command to build on.
fn ridgeline() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ridgeline"))
}

/// The channels and message paths a Foxglove layout names: its panels'
/// `topics` keys and their `value` / `topicPath` strings ("/status.mode").
fn layout_topics(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                if k == "topics" {
                    out.extend(x.as_object().unwrap().keys().cloned());
                } else if (k == "value" || k == "topicPath") && x.is_string() {
                    out.push(x.as_str().unwrap().to_string());
                } else {
                    layout_topics(x, out);
                }
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| layout_topics(x, out)),
        _ => {}
    }
}

/// The CPU time (s) process `pid` has used.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // After the command's name in parentheses: utime and stime are the
    // 12th and 13th fields.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// The peak resident memory (MB) of process `pid`.
fn peak_rss_mb(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap();
    kb / 1024.0
}

/// Where a viewer serves, from the line of its stderr that says so after
/// `before` (read in a thread: a viewer that hangs silently fails the test
/// in 20 s rather than hanging it).
fn listening(view: &mut std::process::Child, before: &str) -> String {
    let stderr = view.stderr.take().unwrap();
    let (said, heard) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = said.send(line);
        }
    });
    loop {
        let line = heard
            .recv_timeout(Duration::from_secs(20))
            .expect("the viewer says where it serves within 20 s");
        if let Some(rest) = line.split(before).nth(1)
            && let Some(url) = rest.split_whitespace().find(|w| w.starts_with("ws://"))
        {
            break url.to_string();
        }
    }
}

/// A TCP port free on loopback now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_foxglove_client_watches_the_firmware_live() {
    if !cli::python_has("websockets", "websockets", "RIDGELINE_REQUIRE_WEBSOCKETS") {
        return;
    }
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let config = cli::isolated_config(dir.path(), "view");
    let port = free_port();
    // The viewer first: it waits for the firmware's messages.
    let mut view = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["--json", "view", "--sim", "--port", &port.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let address = listening(&mut view, "serving the firmware's bus on ");
    // A second viewer on the bus is refused, naming the one that serves
    // (bounded: one that served instead is killed, and the test fails).
    let mut second = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["view", "--sim", "--port", "0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let asked = Instant::now();
    while second.try_wait().unwrap().is_none() && asked.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = second.kill();
    let second = second.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&second.stderr);
    assert!(
        !second.status.success() && e.contains("a viewer already serves the bus"),
        "{e}"
    );
    // Localhost by default.
    assert_eq!(address, format!("ws://127.0.0.1:{port}"));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/foxglove_client.py");
    let client = Command::new("python3")
        .arg(script)
        .arg(&address)
        .arg("16")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // And one that subscribes to everything, then never reads.
    let stalled = Command::new("python3")
        .arg(script)
        .arg(&address)
        .arg("16")
        .arg("--stall")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let cpu_before = cpu_s(view.id());
    let ran = Instant::now();
    let recording = dir.path().join("run.mcap");
    let run = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["run", "--sim", "--geometric", "--timeout", "12", "--record"])
        .arg(&recording)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let seen = client.wait_with_output().unwrap();
    assert!(
        seen.status.success(),
        "{}",
        String::from_utf8_lossy(&seen.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&seen.stdout).unwrap();
    let stalled = stalled.wait_with_output().unwrap();
    assert!(
        stalled.status.success(),
        "{}",
        String::from_utf8_lossy(&stalled.stderr)
    );
    let stalled: serde_json::Value = serde_json::from_slice(&stalled.stdout).unwrap();
    // What the viewer cost: its CPU over the run, and its memory at its
    // peak with a client that never read (each client's queue is bounded:
    // [view] client_queue messages, 41 MB at most).
    let cpu = (cpu_s(view.id()) - cpu_before) / ran.elapsed().as_secs_f64();
    let peak_mb = peak_rss_mb(view.id());
    eprintln!(
        "the viewer: {:.1} % of a core, peak RSS {peak_mb:.0} MB",
        cpu * 100.0
    );
    assert!(peak_mb < 200.0, "peak RSS {peak_mb:.0} MB");
    // The firmware restarts: the viewer, still attached, serves the new
    // run's poses (3 s at 100 Hz, checked below).
    let again = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["run", "--sim", "--geometric", "--timeout", "3"])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let second_run = String::from_utf8_lossy(&again.stderr);
    assert!(second_run.contains("autonomous"), "{second_run}");
    // The viewer ends on SIGINT and says what it served.
    // SAFETY: kill(2) on the child's pid.
    unsafe { libc::kill(view.id() as i32, libc::SIGINT) };
    let ended = view.wait_with_output().unwrap();
    assert!(ended.status.success(), "{:?}", ended.status);
    let served: serde_json::Value = serde_json::from_slice(&ended.stdout).unwrap();
    let runs = String::from_utf8_lossy(&run.stderr);
    // The client that never read was disconnected by the viewer, told why
    // (its queue of the server's time filled): both clients counted.
    assert_eq!(stalled["closed"], true, "{stalled}");
    assert!(
        stalled["said"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m.as_str().unwrap().contains("backlog")),
        "{stalled}"
    );
    assert_eq!(served["clients"]["connected"], 2, "{served}");
    assert_eq!(served["clients"]["disconnected"], 2, "{served}");
    // It takes no commands: no client publishing, no services.
    let capabilities = seen["capabilities"].as_array().unwrap();
    assert!(
        !capabilities
            .iter()
            .any(|c| c == "clientPublish" || c == "services"),
        "{seen}"
    );
    // Every channel, with Foxglove's schemas where Foxglove has one.
    let channels = seen["channels"].as_object().unwrap();
    for (topic, schema) in [
        ("/costmap", "foxglove.Grid"),
        ("/pose", "foxglove.PoseInFrame"),
        ("/tf", "foxglove.FrameTransform"),
        ("/plan", "foxglove.PosesInFrame"),
        ("/target", "foxglove.PoseInFrame"),
        ("/lidar", "foxglove.PointCloud"),
        ("/tf_static", "foxglove.FrameTransform"),
        ("/footprint", "foxglove.SceneUpdate"),
        ("/terrain", "foxglove.Grid"),
        ("/track", "foxglove.PosesInFrame"),
        ("/status", "ridgeline.Status"),
        ("/command", "ridgeline.WheelCommand"),
    ] {
        assert_eq!(channels[topic]["schema"], schema, "{topic}: {seen}\n{runs}");
        let n = seen["messages"][topic].as_u64().unwrap_or(0);
        assert!(n > 0, "{topic}: no message in {seen}");
        let sent = served["served"][topic]["messages"].as_u64().unwrap();
        assert!(sent >= n, "{topic}: served {sent}, the client saw {n}");
    }
    // The layout shipped for Foxglove (docs/foxglove-layout.json) names
    // only channels the viewer serves, and fields its messages have.
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/docs/foxglove-layout.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let mut named = Vec::new();
    layout_topics(&layout["configById"], &mut named);
    assert!(named.len() >= 10, "{named:?}");
    for path in &named {
        let (topic, fields) = path.split_once('.').unwrap_or((path, ""));
        assert!(channels.contains_key(topic), "the layout's {path}: {seen}");
        if !fields.is_empty() {
            // Each field a key of the one before (a null value is fine: a
            // reason when there is none).
            let sample = &seen["samples"][topic];
            let mut at = Some(sample);
            for f in fields.split('.') {
                at = at.and_then(|v| v.get(f));
            }
            assert!(
                at.is_some(),
                "the layout's {path}: no such field in {sample}"
            );
        }
    }
    // The driven track: a point each 0.2 m of the more than 3 m driven.
    assert!(seen["track"].as_u64().unwrap() > 10, "{}", seen["track"]);
    // The frame tree: world → base (the pose), base → lidar (the clouds').
    let frames = seen["frames"].as_array().unwrap();
    for link in [["world", "base"], ["base", "lidar"]] {
        assert!(
            frames.iter().any(|f| f == &serde_json::json!(link)),
            "{link:?} not in {frames:?}"
        );
    }
    // The grid is the firmware's rolling map.
    let c = ridgeline::config::Config::default();
    let g = &seen["grids"][0];
    assert_eq!(g["columns"], c.mapping.cells, "{g}");
    assert_eq!(g["rows"], c.mapping.cells, "{g}");
    assert_eq!(g["cell_m"][0], c.mapping.resolution_m, "{g}");
    // Cost and elevation, and the cost's colour (lethal and unobserved
    // distinct) as Foxglove's RGBA fields.
    assert_eq!(
        g["fields"],
        serde_json::json!(["cost", "elevation", "red", "green", "blue", "alpha"]),
        "{g}"
    );
    // The terrain's features of it, drawn since a client asked.
    let t = &seen["terrain"];
    assert_eq!(t["columns"], c.mapping.cells, "{t}");
    assert_eq!(
        t["fields"],
        serde_json::json!(["slope_rad", "roughness", "step_m"]),
        "{t}"
    );
    // Standby, then autonomous once the goal's path came.
    let modes: Vec<&str> = seen["modes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap())
        .collect();
    assert!(
        modes.starts_with(&["standby", "autonomous"]),
        "{modes:?}\n{runs}"
    );
    // Toward the goal of scenario A (17.5, 10).
    let (first, last) = (&seen["poses"][0], &seen["poses"][1]);
    let to_goal = |p: &serde_json::Value| {
        let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        ((17.5 - x).powi(2) + (10.0 - y).powi(2)).sqrt()
    };
    assert!(
        to_goal(last) < to_goal(first) - 3.0,
        "from {first} to {last}\n{runs}"
    );
    // The clouds have points, at [view] lidar_cloud_hz (2 Hz) at most.
    let clouds = seen["clouds"].as_array().unwrap();
    assert!(
        clouds.iter().all(|n| n.as_u64().unwrap() > 1000),
        "{clouds:?}"
    );
    assert!(clouds.len() <= 2 * 16 + 2, "{} clouds", clouds.len());

    // The run's recording, served: played through at 8× by Foxglove's
    // playback control, every channel the viewer serves of it came whole
    // (its count is `log info`'s of the channel it comes from); then a
    // seek to its middle plays from there.
    let info = ridgeline()
        .args(["--json", "log", "info"])
        .arg(&recording)
        .output()
        .unwrap();
    assert!(
        info.status.success(),
        "{}",
        String::from_utf8_lossy(&info.stderr)
    );
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    let recorded = |topic: &str| {
        info["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .map_or(0, |c| c["messages"].as_u64().unwrap())
    };
    // The restarted firmware's poses were served too: more than the first
    // run recorded, by most of 3 s of them.
    let poses = served["served"]["/pose"]["messages"].as_u64().unwrap();
    let first = recorded("/pose");
    assert!(
        poses > first + 200,
        "{poses} poses served, {first} in the first run"
    );
    let mut view = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["--json", "view", "--port", "0"])
        .arg(&recording)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let address = listening(&mut view, "on ");
    let played = Command::new("python3")
        .arg(script)
        .arg(&address)
        .arg("30")
        .args(["--play", "8"])
        .output()
        .unwrap();
    assert!(
        played.status.success(),
        "{}",
        String::from_utf8_lossy(&played.stderr)
    );
    let played: serde_json::Value = serde_json::from_slice(&played.stdout).unwrap();
    // SAFETY: kill(2) on the child's pid.
    unsafe { libc::kill(view.id() as i32, libc::SIGINT) };
    let ended = view.wait_with_output().unwrap();
    assert!(ended.status.success(), "{:?}", ended.status);
    let served: serde_json::Value = serde_json::from_slice(&ended.stdout).unwrap();
    assert!(
        played["capabilities"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c == "playbackControl"),
        "{played}"
    );
    let passes = played["passes"].as_array().unwrap();
    assert_eq!(passes.len(), 2, "{played}");
    // At 8x: the recording's length over 8 (a server that sent it all at
    // once, or at 1x, fails).
    let length_s =
        (info["end_ns"].as_u64().unwrap() - info["start_ns"].as_u64().unwrap()) as f64 * 1e-9;
    let wall_s = passes[0]["wall_s"].as_f64().unwrap();
    assert!(
        wall_s > 0.8 * length_s / 8.0 && wall_s < length_s / 2.0,
        "{length_s:.1} s played in {wall_s:.2} s at 8x"
    );
    let whole = &passes[0]["messages"];
    for channel in [
        "/pose", "/tf", "/costmap", "/plan", "/target", "/lidar", "/status", "/command",
    ] {
        let from = served["served"][channel]["from"].as_str().unwrap();
        let n = recorded(from);
        assert!(n > 0, "{from} recorded: {info}");
        assert_eq!(whole[channel], n, "{channel} from {from}: {played}");
    }
    // Every served channel accounted for; what the viewer draws (the
    // outline, the track, the LiDAR's mounting) drawn from the recording.
    for (channel, s) in served["served"].as_object().unwrap() {
        let n = recorded(s["from"].as_str().unwrap());
        if s["drawn"] == true {
            let drawn = whole[channel].as_u64().unwrap_or(0);
            assert!(n > 0 && drawn > 0, "{channel}: {played}");
            continue;
        }
        assert_eq!(
            whole[channel].as_u64().unwrap_or(0),
            n,
            "{channel}: {played}"
        );
    }
    // From the middle: only what was logged from there on, about half.
    let middle = &passes[1];
    let seek = middle["seek"].as_u64().unwrap();
    assert!(middle["first_log_ns"].as_u64().unwrap() >= seek, "{middle}");
    let (all, half) = (
        whole["/pose"].as_u64().unwrap(),
        middle["messages"]["/pose"].as_u64().unwrap(),
    );
    assert!(
        (all / 2).abs_diff(half) <= all / 10,
        "{half} poses after the middle of {all}"
    );
    let states: Vec<(&str, bool)> = played["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["status"].as_str().unwrap(),
                s["did_seek"].as_bool().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        states,
        [
            ("playing", false),
            ("ended", false),
            ("playing", true),
            ("ended", false)
        ],
        "{played}"
    );
}
