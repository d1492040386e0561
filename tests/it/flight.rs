//! The flight recorder, as a user runs it: `run --sim --record`, then
//! `log info`, checked against an independent reader (Python's `mcap`
//! package) and against what the firmware is configured to publish; and a
//! firmware killed mid-recording.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ridgeline::config::Config;
use ridgeline::runtime::messages::CostMap;

fn ridgeline() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ridgeline"));
    c.env("RUST_LOG", "warn");
    c
}

/// The JSON a command that succeeded printed.
fn json_of(command: &mut Command) -> serde_json::Value {
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `log info --json FILE`.
fn log_info(file: &Path) -> serde_json::Value {
    json_of(ridgeline().args(["--json", "log", "info"]).arg(file))
}

/// The channels of `log info` by topic.
fn channels(info: &serde_json::Value) -> std::collections::BTreeMap<String, serde_json::Value> {
    info["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["topic"].as_str().unwrap().to_string(), c.clone()))
        .collect()
}

/// What Python's `mcap` package reads in `file`; None where it is not
/// installed and the run does not require it (CI does).
fn python_reader(file: &Path) -> Option<serde_json::Value> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/mcap_counts.py");
    if !crate::common::cli::python_has("mcap.reader", "mcap", "RIDGELINE_REQUIRE_MCAP") {
        return None;
    }
    let out = Command::new("python3")
        .arg(script)
        .arg(file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn a_recorded_run_holds_every_stages_messages_and_another_reader_agrees() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let run = json_of(
        ridgeline()
            .args([
                "--json",
                "run",
                "--sim",
                "--geometric",
                "--lockstep",
                "--scenario",
                "A",
            ])
            .arg("--record")
            .arg(&file),
    );
    assert_eq!(run["recording"]["stats"]["dropped"], 0, "{run}");
    let ticks = run["run"]["ticks"].as_u64().unwrap();
    assert!(ticks > 500, "{run}");

    let info = log_info(&file);
    assert_eq!(info["complete"], true, "{info}");
    let ch = channels(&info);
    // Every stage's output, as its bytes, and Foxglove's views of them.
    for (topic, schema) in [
        ("/bus/ins/pose", "ridgeline::Pose.v1"),
        ("/bus/costmap", "ridgeline::CostMap.v3"),
        ("/bus/planner/path", "ridgeline::Path.v2"),
        ("/bus/planner/event", "ridgeline::PlanEvent.v1"),
        ("/bus/chassis/command", "ridgeline::WheelCommand.v1"),
        ("/bus/status", "ridgeline::Status.v2"),
        ("/bus/goal", "ridgeline::Goal.v1"),
        ("/costmap", "foxglove.Grid"),
        ("/pose", "foxglove.PoseInFrame"),
        ("/tf", "foxglove.FrameTransform"),
        ("/plan", "foxglove.PosesInFrame"),
        ("/lidar", "foxglove.PointCloud"),
        ("/recorder/stats", "ridgeline.RecorderStats"),
    ] {
        let c = ch
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic} in {info}"));
        assert_eq!(c["schema"], schema, "{topic}");
        assert!(c["messages"].as_u64().unwrap() > 0, "{topic}");
    }
    // One wheel command per tick (the lock-step recorder keeps up; a tick
    // or two at either end may fall outside its window).
    let commands = ch["/bus/chassis/command"]["messages"].as_u64().unwrap();
    assert!(
        commands + 2 >= ticks && commands <= ticks,
        "{commands} commands, {ticks} ticks"
    );
    // Each view as many as what it draws.
    assert_eq!(ch["/costmap"]["messages"], ch["/bus/costmap"]["messages"]);
    assert_eq!(ch["/plan"]["messages"], ch["/bus/planner/path"]["messages"]);
    assert_eq!(ch["/tf"]["messages"], ch["/pose"]["messages"]);

    // The recorded cost map is the firmware's: its bytes read back as the
    // message, of the configured size.
    let bytes = std::fs::read(&file).unwrap();
    let stream = mcap::MessageStream::new(&bytes).unwrap();
    let config = Config::default();
    let mut maps = 0;
    for m in stream {
        let m = m.unwrap();
        if m.channel.topic == "/bus/costmap" {
            let at = std::mem::offset_of!(CostMap, cells);
            let head = &m.data[..at];
            let cols_at = std::mem::offset_of!(CostMap, cols);
            let rows_at = std::mem::offset_of!(CostMap, rows);
            let res_at = std::mem::offset_of!(CostMap, resolution_m);
            let get = |o: usize| u32::from_le_bytes(head[o..o + 4].try_into().unwrap());
            let (rows, cols) = (get(rows_at) as usize, get(cols_at) as usize);
            let res = f64::from_le_bytes(head[res_at..res_at + 8].try_into().unwrap());
            assert_eq!((rows, cols), (config.mapping.cells, config.mapping.cells));
            assert_eq!(res, config.mapping.resolution_m);
            let cell = std::mem::size_of::<ridgeline::runtime::messages::MapCell>();
            assert_eq!(m.data.len(), at + cell * rows * cols);
            maps += 1;
        }
    }
    assert_eq!(maps, ch["/bus/costmap"]["messages"].as_u64().unwrap());

    // What people plot, as CSV: a row per message, the values the run
    // logged (its command log has the same ticks and speeds).
    let csv = dir.path().join("commands.csv");
    let exported = json_of(
        ridgeline()
            .args(["--json", "log", "export"])
            .arg(&file)
            .args(["--channel", "commands", "--out"])
            .arg(&csv),
    );
    assert_eq!(
        exported["rows"], ch["/bus/chassis/command"]["messages"],
        "{exported}"
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("log_ns,stamp_ns,tick,v_m_s,omega_rad_s"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len() as u64, commands);
    assert!(rows.windows(2).all(|w| w[1][2] > w[0][2]), "ticks in order");
    assert!(
        rows.iter().any(|r| r[3] > 0.3),
        "the robot was commanded to drive"
    );
    for (channel, columns) in [("poses", 10), ("status", 15)] {
        let out = dir.path().join(format!("{channel}.csv"));
        let e = json_of(
            ridgeline()
                .args(["--json", "log", "export"])
                .arg(&file)
                .args(["--channel", channel, "--out"])
                .arg(&out),
        );
        assert!(e["rows"].as_u64().unwrap() > 100, "{e}");
        assert_eq!(e["skipped"], 0, "{e}");
        let text = std::fs::read_to_string(&out).unwrap();
        assert!(
            text.lines().all(|l| l.split(',').count() == columns),
            "{channel}"
        );
    }
    // The plans: one row per plan event, each with its trigger, outcome
    // and the inputs it was made on.
    let plans_csv = dir.path().join("plans.csv");
    let e = json_of(
        ridgeline()
            .args(["--json", "log", "export"])
            .arg(&file)
            .args(["--channel", "plans", "--out"])
            .arg(&plans_csv),
    );
    assert_eq!(e["rows"], ch["/bus/planner/event"]["messages"], "{e}");
    let text = std::fs::read_to_string(&plans_csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[3], "trigger");
    let first: Vec<&str> = lines.next().expect("a plan").split(',').collect();
    assert_eq!(first[2], "1", "the first plan: {first:?}");
    assert_eq!(first[3], "goal", "planned for the goal: {first:?}");
    assert_eq!(first[4], "1", "and adopted: {first:?}");
    assert!(
        first[9].parse::<u64>().unwrap() > 0,
        "on a cost map: {first:?}"
    );
    // The recording as input is not an output; a channel it cannot export
    // is named.
    let out = ridgeline()
        .args(["log", "export"])
        .arg(&file)
        .args(["--channel", "commands", "--out"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert_eq!(
        log_info(&file)["complete"],
        true,
        "the recording is untouched"
    );
    let out = ridgeline()
        .args(["log", "export"])
        .arg(&file)
        .args(["--channel", "lidar", "--out"])
        .arg(dir.path().join("x.csv"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("commands, poses, status, plans"), "{e}");

    // An independent reader sees the same channels, schemas and counts.
    if let Some(py) = python_reader(&file) {
        assert!(py["reader"].as_str().unwrap().starts_with("mcap "), "{py}");
        let theirs = py["channels"].as_object().unwrap();
        assert_eq!(theirs.len(), ch.len(), "{py}");
        for (topic, c) in &ch {
            let t = &theirs[topic];
            assert_eq!(t["messages"], c["messages"], "{topic}");
            assert_eq!(t["schema"], c["schema"], "{topic}");
            assert_eq!(t["encoding"], c["encoding"], "{topic}");
        }
        assert_eq!(py["summary_messages"], info["messages"]);
    }

    // A lock-step run's devices are tapped as the threads' are (on its
    // simulated clock): every stage replays identically.
    for stage in ["lidar", "ins", "costmap", "control"] {
        let replay = replay_stage(&file, stage, None);
        assert!(
            replay["outputs"].as_u64().unwrap() > 100,
            "{stage}: {replay}"
        );
        assert_eq!(replay["identical"], replay["outputs"], "{stage}: {replay}");
        assert!(replay["cut_short"].is_null(), "{stage}: {replay}");
    }
    // The whole graph from the devices' records, in lock-step at the
    // recorded ticks: every stage and every wheel command bit for bit.
    let whole = json_of(ridgeline().args(["--json", "replay"]).arg(&file));
    assert_eq!(whole["commands"]["ticks"], ticks, "{whole}");
    assert_eq!(whole["commands"]["differ"], 0, "{whole}");
    assert!(whole["first_cause"].is_null(), "{whole}");
    let stages: Vec<&str> = whole["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            assert!(s["outputs"].as_u64().unwrap() > 100, "{s}");
            assert_eq!(s["identical"], s["outputs"], "{s}");
            s["stage"].as_str().unwrap()
        })
        .collect();
    assert_eq!(stages, ["ins", "costmap", "planner", "control"]);
    // Under a changed planner key it parts at the planner first, and the
    // commands drift from there.
    let changed = recorded_config(&file);
    let mut changed = changed;
    changed["planner"]["path_step_m"] = toml::Value::Float(0.2);
    let changed_path = dir.path().join("wider.toml");
    std::fs::write(&changed_path, toml::to_string(&changed).unwrap()).unwrap();
    let out = ridgeline()
        .arg("--config")
        .arg(&changed_path)
        .args(["--json", "replay"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let whole: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(whole["first_cause"][0], "planner", "{whole}");
    assert!(whole["commands"]["differ"].as_u64().unwrap() > 0, "{whole}");
    assert_eq!(
        whole["stages"][1]["differences"], 0,
        "the updater's inputs are unchanged: {whole}"
    );
    // The same through the changed key into a new recording (--out): every
    // stage's outputs are the replay's, every channel keeps its count (the
    // inputs are the recorded ones), and it replays whole identically
    // under the configuration it holds, and differs under the original.
    let graph_out = dir.path().join("graph.mcap");
    let out = ridgeline()
        .arg("--config")
        .arg(&changed_path)
        .args(["--json", "replay"])
        .arg(&file)
        .arg("--out")
        .arg(&graph_out)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let whole: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let written = &whole["written"];
    assert!(written["replayed"].as_u64().unwrap() > 1000, "{whole}");
    assert_eq!(written["replayed"], written["left_out"], "{whole}");
    let graph_info = log_info(&graph_out);
    assert_eq!(graph_info["complete"], true, "{graph_info}");
    let graph_ch = channels(&graph_info);
    assert_eq!(
        graph_ch.keys().collect::<Vec<_>>(),
        ch.keys().collect::<Vec<_>>()
    );
    for (topic, c) in &ch {
        assert_eq!(graph_ch[topic]["messages"], c["messages"], "{topic}");
    }
    let again = json_of(ridgeline().args(["--json", "replay"]).arg(&graph_out));
    assert_eq!(again["commands"]["ticks"], ticks, "{again}");
    assert_eq!(again["commands"]["differ"], 0, "{again}");
    assert!(again["first_cause"].is_null(), "{again}");
    let original_path = dir.path().join("original.toml");
    std::fs::write(
        &original_path,
        toml::to_string(&recorded_config(&file)).unwrap(),
    )
    .unwrap();
    let out = ridgeline()
        .arg("--config")
        .arg(&original_path)
        .args(["--json", "replay"])
        .arg(&graph_out)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "the new paths are the replay's");
    let back: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(back["first_cause"][0], "planner", "{back}");

    // The planner replayed from the recording publishes what it published.
    let replay = replay_planner(&file, None);
    assert!(replay["steps"].as_u64().unwrap() > 5, "{replay}");
    assert!(replay["outputs"].as_u64().unwrap() > 10, "{replay}");
    assert_eq!(replay["identical"], replay["outputs"], "{replay}");
    assert_eq!(replay["config"], "recorded", "{replay}");
    // The recorder takes its topics in turn, so a step's plan event may
    // come after the next step's path: the same recording with every plan
    // event moved past the path that follows it replays identically too.
    let shuffled = dir.path().join("shuffled.mcap");
    shuffle_events(&file, &shuffled);
    let replay = replay_planner(&shuffled, None);
    assert_eq!(replay["identical"], replay["outputs"], "{replay}");
    assert!(replay["outputs"].as_u64().unwrap() > 10, "{replay}");
    // Under a changed key (the path's pose spacing) it differs, and says
    // where first.
    let (code, text, err) = replay_changed(&file, "planner", ("planner", "path_step_m", 0.2));
    assert_eq!(code, Some(1), "{text}{err}");
    assert!(
        text.contains("the first at t = ") && text.contains("path"),
        "{text}"
    );
    assert!(err.contains("differs from the recording at t = "), "{err}");

    // The same inputs through the changed key into a new recording
    // (--out): the planner's outputs are the replay's, every other channel
    // as recorded, and it replays identically under the configuration it
    // holds, and differs under the original.
    let new = dir.path().join("new.mcap");
    let changed = ("planner", "path_step_m", 0.2);
    let (code, text, err) = replay_changed_with(
        &file,
        "planner",
        changed,
        &["--out".as_ref(), new.as_os_str()],
    );
    assert_eq!(code, Some(1), "{text}{err}");
    assert!(text.contains(&format!("wrote {}", new.display())), "{text}");
    let new_info = log_info(&new);
    assert_eq!(new_info["complete"], true, "{new_info}");
    let new_ch = channels(&new_info);
    assert_eq!(
        new_ch.keys().collect::<Vec<_>>(),
        ch.keys().collect::<Vec<_>>(),
        "the same channels"
    );
    for (topic, c) in &ch {
        if !["/bus/planner/path", "/bus/planner/event", "/plan"].contains(&topic.as_str()) {
            assert_eq!(new_ch[topic]["messages"], c["messages"], "{topic}");
        }
    }
    let again = replay_planner(&new, None);
    assert_eq!(again["identical"], again["outputs"], "{again}");
    assert!(again["outputs"].as_u64().unwrap() > 10, "{again}");
    let original = recorded_key(&file, "planner", "path_step_m");
    assert_ne!(original, 0.2);
    let (code, text, _) = replay_changed(&new, "planner", ("planner", "path_step_m", original));
    assert_eq!(
        code,
        Some(1),
        "the new recording's paths are the replay's: {text}"
    );
    // An existing --out is replaced only with --force; refused, it is
    // left as it was, and nothing is left beside it.
    let before = std::fs::read(&new).unwrap();
    let (code, _, err) = replay_changed_with(
        &file,
        "planner",
        changed,
        &["--out".as_ref(), new.as_os_str()],
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("exists") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&new).unwrap(), before);
    let (code, text, err) = replay_changed_with(
        &file,
        "planner",
        ("planner", "path_step_m", original),
        &["--force".as_ref(), "--out".as_ref(), new.as_os_str()],
    );
    assert_eq!(code, Some(0), "{text}{err}");
    assert_eq!(replay_planner(&new, None)["config"], "recorded");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // The LiDAR driver's frames are not recorded: nothing to put in their
    // place.
    let out = ridgeline()
        .args(["replay", "--stage", "lidar", "--out"])
        .arg(dir.path().join("lidar.mcap"))
        .arg(&file)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("--out: the LiDAR"),
        "{e}"
    );
    assert!(!dir.path().join("lidar.mcap").exists());
}

/// `[section] key` of the configuration `file` was recorded with.
fn recorded_key(file: &Path, section: &str, key: &str) -> f64 {
    recorded_config(file)[section][key].as_float().unwrap()
}

/// The configuration `file` was recorded with.
fn recorded_config(file: &Path) -> toml::Table {
    let bytes = std::fs::read(file).unwrap();
    let meta = ridgeline::files::flight_log::read_metadata(
        &bytes,
        ridgeline::files::flight_log::CONFIG_METADATA,
    )
    .unwrap()
    .expect("the run's configuration is recorded");
    meta["toml"].parse().unwrap()
}

/// `replay --stage STAGE FILE` under the recorded configuration with
/// `[section] key = value`: its exit status, output and error.
fn replay_changed(
    file: &Path,
    stage: &str,
    (section, key, value): (&str, &str, f64),
) -> (Option<i32>, String, String) {
    replay_changed_with(file, stage, (section, key, value), &[])
}

/// [`replay_changed`] with more arguments.
fn replay_changed_with(
    file: &Path,
    stage: &str,
    (section, key, value): (&str, &str, f64),
    more: &[&std::ffi::OsStr],
) -> (Option<i32>, String, String) {
    let mut config = recorded_config(file);
    config[section][key] = toml::Value::Float(value);
    let dir = tempfile::tempdir().unwrap();
    let changed = dir.path().join("changed.toml");
    std::fs::write(&changed, toml::to_string(&config).unwrap()).unwrap();
    let out = ridgeline()
        .arg("--config")
        .arg(&changed)
        .args(["replay", "--stage", stage])
        .arg(file)
        .args(more)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `from`'s bus channels and configuration into `to`, each plan event
/// written after the next path rather than before it.
fn shuffle_events(from: &Path, to: &Path) {
    use ridgeline::files::flight_log::{self, ChannelSpec, FlightLogWriter};
    let bytes = std::fs::read(from).unwrap();
    let mut w = FlightLogWriter::create(to).unwrap();
    let meta = flight_log::read_metadata(&bytes, flight_log::CONFIG_METADATA)
        .unwrap()
        .unwrap();
    w.metadata(flight_log::CONFIG_METADATA, meta).unwrap();
    let mut held: Option<(u16, u64, u64, Vec<u8>)> = None;
    let mut moved = 0;
    flight_log::read_messages(&bytes, |c, h, data| {
        if !c.topic.starts_with("/bus/") {
            return;
        }
        let id = w
            .channel(&ChannelSpec::pod(&c.topic, &c.schema, data.len()))
            .unwrap();
        if c.topic == "/bus/planner/event" {
            // (Two events with no path between: the first is written.)
            if let Some((id, log, publish, data)) = held.take() {
                w.write(id, log, publish, &data).unwrap();
            }
            held = Some((id, h.log_time, h.publish_time, data.to_vec()));
            return;
        }
        w.write(id, h.log_time, h.publish_time, data).unwrap();
        if c.topic == "/bus/planner/path"
            && let Some((id, log, publish, data)) = held.take()
        {
            w.write(id, log, publish, &data).unwrap();
            moved += 1;
        }
    });
    if let Some((id, log, publish, data)) = held {
        w.write(id, log, publish, &data).unwrap();
    }
    assert!(moved > 0, "no plan event was moved");
    w.finish().unwrap();
}

/// `replay --stage planner FILE` as JSON, under `config` if given; the
/// exit status is not judged here.
fn replay_planner(file: &Path, config: Option<&Path>) -> serde_json::Value {
    replay_stage(file, "planner", config)
}

/// `replay --stage STAGE FILE` as JSON, under `config` if given; the exit
/// status is not judged here.
fn replay_stage(file: &Path, stage: &str, config: Option<&Path>) -> serde_json::Value {
    let mut c = ridgeline();
    if let Some(config) = config {
        c.arg("--config").arg(config);
    }
    let out = c
        .args(["--json", "replay", "--stage", stage])
        .arg(file)
        .output()
        .unwrap();
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "replay printed no summary ({e}): {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

#[test]
fn a_firmware_killed_mid_recording_leaves_what_it_had_closed() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("killed.mcap");
    // A bus of its own: the killed firmware's leftovers are this test's.
    let prefix = format!("tfk{}_", std::process::id());
    let config = dir.path().join("bus.toml");
    std::fs::write(
        &config,
        format!(
            "[runtime]\nbus_prefix = \"{prefix}\"\nbus_root = \"{}/\"\n",
            dir.path().display()
        ),
    )
    .unwrap();
    let mut child = ridgeline()
        .arg("--config")
        .arg(&config)
        .args(["run", "--sim", "--geometric", "--scenario", "A", "--record"])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Real time: chunks close every second; let a few close.
    let began = Instant::now();
    while began.elapsed() < Duration::from_secs(60)
        && std::fs::metadata(&file).map_or(0, |m| m.len()) < 2 << 20
    {
        std::thread::sleep(Duration::from_millis(200));
    }
    // `status` says what the recorder is doing.
    let status = json_of(
        ridgeline()
            .arg("--config")
            .arg(&config)
            .args(["--json", "status", "--sim"]),
    );
    let r = &status["recorder"];
    assert_eq!(r["recording"], true, "{status}");
    assert_eq!(r["file"], file.display().to_string(), "{status}");
    assert!(r["received"].as_u64().unwrap() > 100, "{status}");
    assert_eq!(r["dropped"], 0, "{status}");
    std::thread::sleep(Duration::from_millis(500));
    // SIGKILL: nothing of the process runs after it.
    child.kill().unwrap();
    child.wait().unwrap();
    let info = log_info(&file);
    assert_eq!(info["complete"], false, "{info}");
    assert!(info["cut_short"].is_string(), "{info}");
    let ch = channels(&info);
    let poses = ch["/bus/ins/pose"]["messages"].as_u64().unwrap();
    assert!(poses > 100, "{info}");
    // Every device's raw input and output, at the hal boundary.
    for topic in [
        "/device/ouster/udp",
        "/device/sbg/serial",
        "/device/can/rx",
        "/device/can/tx",
    ] {
        let n = ch.get(topic).map_or(0, |c| c["messages"].as_u64().unwrap());
        assert!(n > 10, "{topic}: {n} in {info}");
    }
    // The CAN frames sent are the firmware's motion commands (0x111), as
    // many as its wheel commands within a few at the cut.
    let bytes = std::fs::read(&file).unwrap();
    let (mut sent, mut motion, mut sizes) = (0u64, 0u64, std::collections::BTreeSet::new());
    ridgeline::files::flight_log::read_messages(&bytes, |c, _, data| match c.topic.as_str() {
        "/device/can/tx" => {
            sent += 1;
            let f = ridgeline_hal::tap::decode_frame(data).expect("a frame");
            motion += u64::from(f.id() == 0x111);
        }
        "/device/ouster/udp" => {
            sizes.insert(data.len());
        }
        _ => {}
    });
    let commands = ch["/bus/chassis/command"]["messages"].as_u64().unwrap();
    assert!(
        motion > 0 && motion.abs_diff(commands) <= 5,
        "{motion} 0x111 of {sent}, {commands} commands"
    );
    // Every datagram is one whole packet of the sensor's profile.
    assert_eq!(sizes.len(), 1, "{sizes:?}");
    // The counters of the last closed chunk say nothing was dropped.
    assert_eq!(info["stats"]["dropped"], 0, "{info}");
    // The text says where it ends.
    let out = ridgeline()
        .args(["log", "info"])
        .arg(&file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("cut short"), "{text}");
    // What was kept of a real-time run replays: the planner, given its
    // recorded inputs at their recorded times, publishes what it did.
    // So do the other stages: each driver from its device's recorded
    // bytes, the updater from the frames the LiDAR driver rebuilds and
    // the recorded poses.
    // The control loop from its tick records, the inputs they name and
    // the chassis's recorded frames: its decisions and frames sent.
    for (stage, at_least) in [
        ("planner", 5),
        ("ins", 100),
        ("lidar", 5),
        ("costmap", 5),
        ("control", 100),
    ] {
        let replay = replay_stage(&file, stage, None);
        assert!(
            replay["outputs"].as_u64().unwrap() > at_least,
            "{stage}: {replay}"
        );
        assert_eq!(replay["identical"], replay["outputs"], "{stage}: {replay}");
        assert_eq!(replay["differences"], 0, "{stage}: {replay}");
        assert!(replay["cut_short"].is_string(), "{stage}: {replay}");
        if stage != "planner" {
            assert!(
                replay["steps"].as_u64().unwrap() > at_least,
                "{stage}: {replay}"
            );
        }
    }
    // The updater under a changed key (the cost of unknown cells) makes other
    // maps, and says where first.
    let (code, text, _) = replay_changed(&file, "costmap", ("costmap", "unknown_cost", 7.5));
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("the first at t = 0.000 s") && text.contains("cells differ"),
        "{text}"
    );
    // The control loop under a weaker cross-track weight steers otherwise;
    // kept as a new recording (--out), its ticks, frames sent and commands
    // are the replay's, and it replays identically under what it holds.
    let steered = dir.path().join("steered.mcap");
    let (code, text, _) = replay_changed_with(
        &file,
        "control",
        ("mpc", "q_cross", 5.0),
        &["--out".as_ref(), steered.as_os_str()],
    );
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("the first at t = ") && text.contains("command ("),
        "{text}"
    );
    let again = replay_stage(&steered, "control", None);
    assert!(again["outputs"].as_u64().unwrap() > 100, "{again}");
    assert_eq!(again["identical"], again["outputs"], "{again}");
    let steered_ch = channels(&log_info(&steered));
    let ticks = steered_ch["/stage/control/tick"]["messages"]
        .as_u64()
        .unwrap();
    assert_eq!(steered_ch["/bus/chassis/command"]["messages"], ticks);
    assert_eq!(
        steered_ch["/device/ouster/udp"]["messages"],
        ch["/device/ouster/udp"]["messages"]
    );
    // The whole graph in lock-step at the recorded times: a real-time run
    // does not repeat (its stages ran when their threads did), and the
    // report says how far the commands drift and which stage parted first.
    let out = ridgeline()
        .args(["--json", "replay"])
        .arg(&file)
        .output()
        .unwrap();
    let whole: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        whole["commands"]["ticks"].as_u64().unwrap() > 100,
        "{whole}"
    );
    assert_eq!(
        whole["stages"][0]["differences"], 0,
        "the INS driver repeats: {whole}"
    );
    if !whole["first_cause"].is_null() {
        assert_eq!(out.status.code(), Some(1), "{whole}");
        assert!(whole["first_cause"][1]["what"].is_string(), "{whole}");
    }
    // `log recover` makes what was kept whole: every message kept, in a
    // complete file that replays as the cut one does (the outputs whose
    // inputs went with the cut still not judged).
    let whole = dir.path().join("whole.mcap");
    let recovered = json_of(
        ridgeline()
            .args(["--json", "log", "recover"])
            .arg(&file)
            .arg("--out")
            .arg(&whole),
    );
    assert_eq!(recovered["messages"], info["messages"], "{recovered}");
    assert!(recovered["read"][0]["cut_short"].is_string(), "{recovered}");
    let whole_info = log_info(&whole);
    assert_eq!(whole_info["complete"], true, "{whole_info}");
    assert_eq!(whole_info["messages"], info["messages"]);
    assert_eq!(channels(&whole_info), ch);
    let replay = replay_stage(&whole, "control", None);
    assert!(replay["outputs"].as_u64().unwrap() > 100, "{replay}");
    assert_eq!(replay["identical"], replay["outputs"], "{replay}");
    assert!(
        replay["cut_short"]
            .as_str()
            .unwrap()
            .contains("log recover"),
        "{replay}"
    );
    // A rotated run's later part starts mid-run: its drivers, updater and
    // control loop are refused, saying how to join the run.
    let part = dir.path().join("part2.mcap");
    as_part_two(&whole, &part);
    let out = ridgeline()
        .args(["replay", "--stage", "ins"])
        .arg(&part)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && e.contains("part 2 of a rotated recording")
            && e.contains("log recover"),
        "{e}"
    );
    let text = String::from_utf8_lossy(
        &ridgeline()
            .args(["log", "info"])
            .arg(&part)
            .output()
            .unwrap()
            .stdout,
    )
    .into_owned();
    assert!(text.contains("starts: mid-run, part 2"), "{text}");
    remove_shm(&format!("rlsim_{prefix}"));
}

/// `from` as the second file of a rotated recording would be: its records,
/// a part record, its messages.
fn as_part_two(from: &Path, to: &Path) {
    use ridgeline::files::flight_log::{self, FlightLogWriter};
    let bytes = std::fs::read(from).unwrap();
    let mut w = FlightLogWriter::create(to).unwrap();
    for (name, entries) in flight_log::read_all_metadata(&bytes).unwrap() {
        w.metadata(&name, entries).unwrap();
    }
    w.metadata(
        flight_log::PART_METADATA,
        [("part", "2"), ("follows", "part1.mcap")]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
    )
    .unwrap();
    flight_log::read_messages(&bytes, |c, h, data| {
        let id = w.channel(&c.spec()).unwrap();
        w.write(id, h.log_time, h.publish_time, data).unwrap();
    });
    w.finish().unwrap();
}

/// Remove what a killed firmware's bus left in /dev/shm.
fn remove_shm(prefix: &str) {
    for e in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        if e.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}
