//! The `ridgeline` binary end to end: scenario → costmap, the files it
//! writes, and the errors a person sees for bad input.

use crate::common::cli;

use std::path::Path;
use std::process::Command;

use ridgeline::files::dem::{GeometryOverride, load_dem};
use ridgeline::files::demo::{SetMeta, read_demo_csv};
use ridgeline::files::npy::{NpyData, read_npy};

use cli::{fails, ok, ridgeline, ridgeline_in, scenario_set, tree, with_stdout_closed};

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let info = decoder.read_info().unwrap();
    (info.info().width, info.info().height)
}

/// Scenario C with one demonstration in `dir/C`: its DEM and its start and
/// goal region centres.
fn scenario_c(dir: &Path) -> (std::path::PathBuf, [f64; 2], [f64; 2]) {
    let set = scenario_set(dir, "C");
    let meta = SetMeta::load(&set.join("meta.json")).unwrap();
    (
        set.join("dem.npy"),
        meta.start_region.center_m,
        meta.goal_region.center_m,
    )
}

#[test]
fn scenario_then_costmap_writes_a_consistent_set() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("A");
    let set_s = set.to_str().unwrap();
    let stdout = ok(&[
        "scenario",
        "--name",
        "A",
        "--seed",
        "3",
        "--demos",
        "5",
        "--out-dir",
        set_s,
    ]);
    assert!(stdout.contains("5 demonstrations"), "{stdout}");

    let meta = SetMeta::load(&set.join("meta.json")).unwrap();
    assert_eq!(meta.demos.len(), 5);
    assert_eq!(meta.seed, Some(3));
    let dem = load_dem(&set.join(&meta.dem), GeometryOverride::default()).unwrap();
    assert_eq!((dem.rows(), dem.cols()), (200, 200));
    assert_eq!(dem.geometry().resolution_m(), 0.1);
    for d in &meta.demos {
        let poses = read_demo_csv(&set.join(d)).unwrap();
        let (a, b) = (poses[0], *poses.last().unwrap());
        assert!(meta.start_region.contains(a.x, a.y) && meta.goal_region.contains(b.x, b.y));
    }
    let (w, h) = png_size(&set.join("scenario.png"));
    assert!(w > 600 && h > 600, "{w}×{h}");

    let out = set.join("costmap");
    let stdout = ok(&[
        "costmap",
        "--dem",
        set.join("dem.npy").to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
    ]);
    assert!(
        stdout.contains("geometric cost map of 200 × 200 cells"),
        "{stdout}"
    );
    let state = read_npy(&out.join("state.npy")).unwrap();
    let NpyData::I32(states) = state.data else {
        panic!("state.npy must be int32")
    };
    assert!(states.iter().all(|&s| (-1..100).contains(&s)));
    let cost = read_npy(&out.join("cost.npy")).unwrap();
    let NpyData::F32(cost) = cost.data else {
        panic!("cost.npy must be float32")
    };
    let slope = read_npy(&out.join("slope.npy")).unwrap().to_f64();
    let rough = read_npy(&out.join("roughness.npy")).unwrap().to_f64();
    // The hill's front face is lethal; known cheap cells are γ + ω.
    assert!(cost.iter().filter(|c| c.is_infinite()).count() > 100);
    for i in 0..cost.len() {
        if states[i] >= 0 && cost[i].is_finite() {
            let geometric = (slope[i] + rough[i]) as f32;
            assert!(
                (cost[i] - geometric).abs() <= 1e-6 * geometric.max(1.0),
                "cell {i}"
            );
        }
        if states[i] < 0 {
            assert!(slope[i].is_nan());
        }
    }
    assert!(png_size(&out.join("costmap.png")).0 > 600);
    // Every .npy has its sidecar, so outputs load like inputs.
    let back = load_dem(&out.join("roughness.npy"), GeometryOverride::default()).unwrap();
    assert_eq!(back.geometry(), dem.geometry());
    assert!(out.join("cost.json").exists() && out.join("state.json").exists());
}

#[test]
fn same_seed_writes_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for d in [&a, &b] {
        ok(&[
            "scenario",
            "--name",
            "C",
            "--seed",
            "11",
            "--demos",
            "3",
            "--out-dir",
            d.to_str().unwrap(),
        ]);
    }
    for f in [
        "dem.npy",
        "demo-000.csv",
        "demo-002.csv",
        "meta.json",
        "scenario.png",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
}

#[test]
fn learned_reward_changes_the_cost_and_bad_rewards_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let set = scenario_set(dir.path(), "B");
    // A reward that prefers flat smooth ground (state 0) over everything else.
    let mut theta = vec![-1.0; 100];
    theta[0] = 0.0;
    let reward = serde_json::json!({
        "theta": theta, "bins": 10, "slope_scale_rad": std::f64::consts::FRAC_PI_4,
        "roughness_scale": 0.3, "window_cells": 5, "wheel_diameter_m": 0.33, "roughness": "std"
    });
    let reward_path = dir.path().join("reward.json");
    std::fs::write(&reward_path, reward.to_string()).unwrap();
    let (geo, learned) = (dir.path().join("geo"), dir.path().join("learned"));
    let dem = set.join("dem.npy");
    ok(&[
        "costmap",
        "--dem",
        dem.to_str().unwrap(),
        "--out-dir",
        geo.to_str().unwrap(),
    ]);
    let stdout = ok(&[
        "costmap",
        "--dem",
        dem.to_str().unwrap(),
        "--reward",
        reward_path.to_str().unwrap(),
        "--out-dir",
        learned.to_str().unwrap(),
    ]);
    assert!(stdout.starts_with("learned cost map"), "{stdout}");
    let g = read_npy(&geo.join("cost.npy")).unwrap().to_f64();
    let l = read_npy(&learned.join("cost.npy")).unwrap().to_f64();
    let s = read_npy(&geo.join("state.npy")).unwrap().to_f64();
    let mut scaled = 0;
    for i in 0..g.len() {
        if s[i] == 0.0 {
            assert_eq!(
                g[i], l[i],
                "the most preferred state keeps its geometric cost"
            );
        } else if l[i].is_finite() {
            // θ spans 1 nat, scaled to ln R_max: every other state costs R_max = 10 times more.
            assert!((l[i] - g[i] * 10.0).abs() < 1e-5 * l[i].max(1.0));
            scaled += 1;
        }
    }
    assert!(scaled > 1000);

    std::fs::write(&reward_path, r#"{"theta": [0.0, 1.0], "bins": 10}"#).unwrap();
    let err = fails(&[
        "costmap",
        "--dem",
        dem.to_str().unwrap(),
        "--reward",
        reward_path.to_str().unwrap(),
        "--out-dir",
        learned.to_str().unwrap(),
    ]);
    assert!(
        err.contains("reward.json") && err.contains("slope_scale_rad"),
        "{err}"
    );
}

#[test]
fn bad_input_gets_an_error_that_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out");
    let out_s = out.to_str().unwrap();

    let err = fails(&[
        "costmap",
        "--dem",
        d.join("missing.npy").to_str().unwrap(),
        "--out-dir",
        out_s,
    ]);
    assert!(
        err.contains("missing.npy") && err.contains("cannot read"),
        "{err}"
    );

    let truncated = d.join("t.npy");
    std::fs::write(
        &truncated,
        b"\x93NUMPY\x01\x00\x76\x00{'descr': '<f4', 'fortran_order': False, 'shape': (3, 3), }",
    )
    .unwrap();
    let err = fails(&[
        "costmap",
        "--dem",
        truncated.to_str().unwrap(),
        "--resolution",
        "0.1",
        "--origin=0,0",
        "--out-dir",
        out_s,
    ]);
    assert!(err.contains("t.npy") && err.contains("truncated"), "{err}");

    let asc = d.join("g.asc");
    std::fs::write(
        &asc,
        "ncols 6\nnrows 6\nxllcorner -3\nyllcorner -3\ncellsize 0.5\nNODATA_value -1\n".to_string()
            + &"0 0.1 0.2 0.3 0.4 -1\n".repeat(6),
    )
    .unwrap();
    let stdout = ok(&[
        "costmap",
        "--dem",
        asc.to_str().unwrap(),
        "--out-dir",
        out_s,
    ]);
    assert!(stdout.contains("6 × 6 cells"), "{stdout}");
    let back = load_dem(&out.join("slope.npy"), GeometryOverride::default()).unwrap();
    assert_eq!(back.geometry().origin_m(), [-3.0, -3.0]);
    let err = fails(&[
        "costmap",
        "--dem",
        asc.to_str().unwrap(),
        "--origin",
        "1;2",
        "--out-dir",
        out_s,
    ]);
    assert!(err.contains("x,y"), "{err}");

    // A header that promises more than the file holds is refused before allocating.
    let huge = d.join("huge.asc");
    std::fs::write(
        &huge,
        "ncols 100000000\nnrows 100000000\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n",
    )
    .unwrap();
    let err = fails(&[
        "costmap",
        "--dem",
        huge.to_str().unwrap(),
        "--out-dir",
        out_s,
    ]);
    assert!(
        err.contains("huge.asc") && err.contains("promises"),
        "{err}"
    );
    // A bad flag is named as the flag, not blamed on the file.
    let err = fails(&[
        "costmap",
        "--dem",
        asc.to_str().unwrap(),
        "--resolution=-1",
        "--out-dir",
        out_s,
    ]);
    assert!(err.starts_with("error: --resolution"), "{err}");
    // A byte-order mark before the header is fine.
    let bom = d.join("bom.asc");
    std::fs::write(
        &bom,
        "\u{feff}ncols 3\nnrows 3\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4 5 6\n7 8 9\n",
    )
    .unwrap();
    ok(&[
        "costmap",
        "--dem",
        bom.to_str().unwrap(),
        "--out-dir",
        out_s,
    ]);

    let config = d.join("bad.toml");
    std::fs::write(&config, "[features]\nwindow = 5\n").unwrap();
    let err = fails(&[
        "--config",
        config.to_str().unwrap(),
        "config",
        "--check",
        config.to_str().unwrap(),
    ]);
    assert!(err.contains("bad.toml") && err.contains("window"), "{err}");
    std::fs::write(&config, "[robot]\nwheel_diameter_m = -1\n").unwrap();
    let err = fails(&[
        "scenario",
        "--name",
        "A",
        "--config",
        config.to_str().unwrap(),
        "--out-dir",
        out_s,
    ]);
    assert!(err.contains("robot.wheel_diameter_m"), "{err}");
    let err = fails(&["scenario", "--name", "D", "--out-dir", out_s]);
    assert!(err.contains("possible values"), "{err}");
}

#[test]
fn printed_default_config_is_valid_and_documented() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["config", "--print-default"]);
    for key in [
        "[robot]",
        "wheel_diameter_m",
        "[features]",
        "window_cells",
        "[costmap]",
        "c_max",
        "# valid:",
    ] {
        assert!(text.contains(key), "{key} missing");
    }
    let path = dir.path().join("ridgeline.toml");
    std::fs::write(&path, &text).unwrap();
    let checked = ok(&["config", "--check", path.to_str().unwrap()]);
    assert!(checked.contains("valid"), "{checked}");
}

#[test]
fn train_learns_from_a_set_and_explains_bad_sets() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("C");
    ok(&[
        "scenario",
        "--name",
        "C",
        "--demos",
        "4",
        "--out-dir",
        set.to_str().unwrap(),
    ]);
    // One recording is broken: it is skipped with a warning, the rest is used.
    std::fs::write(
        set.join("demo-002.csv"),
        "t,x,y,yaw\n0,10,1,0\n\n\n1,25,2,0\n",
    )
    .unwrap();
    let reward = dir.path().join("reward.json");
    let out = Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args([
            "train",
            "--demos",
            set.to_str().unwrap(),
            "--out",
            reward.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains("trained on 3 demonstrations (1 skipped"),
        "{stdout}"
    );
    assert!(
        stdout.contains("converged") && stdout.contains("gradient norm"),
        "{stdout}"
    );
    assert!(
        stderr.contains("demo-002.csv") && stderr.contains("line 5") && stderr.contains("outside"),
        "{stderr}"
    );
    let text = std::fs::read_to_string(&reward).unwrap();
    for key in [
        "\"theta\"",
        "\"stop_reason\"",
        "\"trace_log10_max_step\"",
        "\"sha256\"",
        "\"optimiser\"",
    ] {
        assert!(text.contains(key), "{key} missing from reward.json");
    }

    // The reward's feature settings must be the configuration's.
    let config = dir.path().join("k8.toml");
    std::fs::write(&config, "[features]\nbins = 8\n").unwrap();
    let err = fails(&[
        "--config",
        config.to_str().unwrap(),
        "costmap",
        "--dem",
        set.join("dem.npy").to_str().unwrap(),
        "--reward",
        reward.to_str().unwrap(),
        "--out-dir",
        dir.path().join("x").to_str().unwrap(),
    ]);
    assert!(err.contains("bins = 10 (configuration: 8)"), "{err}");

    // No meta.json, or nothing usable: an error that says what a set needs.
    let err = fails(&[
        "train",
        "--demos",
        dir.path().to_str().unwrap(),
        "--out",
        reward.to_str().unwrap(),
    ]);
    assert!(err.contains("meta.json"), "{err}");
    for i in [0, 1, 3] {
        std::fs::write(set.join(format!("demo-00{i}.csv")), "t,x,y,yaw\n0,-5,1,0\n").unwrap();
    }
    let err = fails(&[
        "train",
        "--demos",
        set.to_str().unwrap(),
        "--out",
        reward.to_str().unwrap(),
    ]);
    assert!(err.contains("no usable demonstration"), "{err}");
}

#[test]
fn plan_writes_a_path_a_picture_and_json_and_names_bad_poses() {
    let dir = tempfile::tempdir().unwrap();
    let (dem, [sx, sy], [gx, gy]) = scenario_c(dir.path());
    let dem_s = dem.to_str().unwrap();
    let out = dir.path().join("plans/path.csv");
    let png = dir.path().join("plans/plan.png");
    let (start, goal) = (format!("{sx},{sy},90deg"), format!("{gx},{gy},1.5708"));
    let out_s = out.to_str().unwrap();
    let plan_args = |extra: &[&'static str]| -> Vec<String> {
        let base = [
            "plan", "--dem", dem_s, "--start", &start, "--goal", &goal, "--out", out_s,
        ];
        base.iter().chain(extra).map(|s| s.to_string()).collect()
    };
    let args = plan_args(&["--json", "--png"]);
    let mut args: Vec<&str> = args.iter().map(String::as_str).collect();
    args.push(png.to_str().unwrap());
    let stdout = ok(&args);
    let line: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(line["status"], "reached", "{line}");
    assert_eq!(line["cost_function"], "risk");
    for key in ["planning_ms", "length_m", "cost", "csr", "expansions"] {
        assert!(
            line[key].as_f64().is_some_and(|v| v > 0.0),
            "{key} in {line}"
        );
    }
    // The curb lies between start and goal: the path is longer than the straight line.
    let straight = (gx - sx).hypot(gy - sy);
    assert!(line["length_m"].as_f64().unwrap() > straight, "{line}");
    let poses = ridgeline::files::path::read_path_csv(&out).unwrap();
    assert!((poses[0].x - sx).abs() < 1e-9 && (poses[0].y - sy).abs() < 1e-9);
    let end = poses.last().unwrap();
    assert!((end.x - gx).abs() < 1e-6 && (end.y - gy).abs() < 1e-6);
    assert!(
        std::fs::read_to_string(&out)
            .unwrap()
            .starts_with("x,y,yaw,dir\n")
    );
    assert!(png_size(&png).0 > 400);

    // Both cost functions: two paths, a TL/CSR table.
    let args = plan_args(&["--cost-function", "both"]);
    let stdout = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(stdout.contains("cost function   TL (m)   CSR"), "{stdout}");
    assert!(
        stdout.contains("risk") && stdout.contains("standard"),
        "{stdout}"
    );
    assert!(dir.path().join("plans/path-standard.csv").exists());

    // Bad requests, each with its message.
    let e = fails(&["plan", "--dem", dem_s, "--start", "1,2", "--goal", &goal]);
    assert!(e.contains("x,y,yaw") && e.contains("--start"), "{e}");
    let e = fails(&[
        "plan",
        "--dem",
        dem_s,
        "--start",
        &start,
        "--goal",
        "50,10,0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("goal (50, 10) is outside the map"), "{e}");
    let e = fails(&[
        "plan", "--dem", dem_s, "--start", "nan,1,0", "--goal", &goal,
    ]);
    assert!(e.contains("finite"), "{e}");
}

#[test]
fn track_drives_a_planned_path_and_reports_a_strike() {
    let dir = tempfile::tempdir().unwrap();
    let (dem, [sx, sy], [gx, gy]) = scenario_c(dir.path());
    let dem_s = dem.to_str().unwrap();
    let path = dir.path().join("path.csv");
    let path_s = path.to_str().unwrap();
    let (start, goal) = (format!("{sx},{sy},90deg"), format!("{gx},{gy},90deg"));
    ok(&[
        "plan", "--dem", dem_s, "--start", &start, "--goal", &goal, "--out", path_s,
    ]);
    let run = dir.path().join("run.csv");
    let png = dir.path().join("track.png");
    let stdout = ok(&[
        "track",
        "--dem",
        dem_s,
        "--path",
        path_s,
        "--out",
        run.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--json",
        "--seed",
        "4",
    ]);
    let line: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(line["reached"], true, "{line}");
    assert!(line["failure"].is_null());
    for key in [
        "time_s",
        "cross_track_rms_m",
        "cross_track_max_m",
        "heading_rms_rad",
        "solve_us_p50",
        "solve_us_p99",
        "max_roll_rad",
        "max_pitch_rad",
    ] {
        assert!(
            line[key].as_f64().is_some_and(|v| v >= 0.0),
            "{key} in {line}"
        );
    }
    assert!(line["cross_track_rms_m"].as_f64().unwrap() < 0.05, "{line}");
    let text = std::fs::read_to_string(&run).unwrap();
    assert!(text.starts_with("t,x,y,yaw,v,omega\n") && text.lines().count() > 100);
    assert!(png_size(&png).0 > 400);

    // Straight north across the curb, away from its ramps: a strike,
    // reported, and a failing exit.
    let mut text = String::from("x,y,yaw,dir\n");
    for k in 0..=80 {
        text.push_str(&format!("{sx},{},1.5708,1\n", sy + 0.1 * k as f64));
    }
    std::fs::write(&path, text).unwrap();
    let out = ridgeline(&["track", "--dem", dem_s, "--path", path_s, "--json"]);
    assert!(!out.status.success());
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(line["reached"], false);
    assert_eq!(line["failure_kind"], "strike", "{line}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("strike at"));
    let e = fails(&["track", "--dem", dem_s, "--path", "/nonexistent/path.csv"]);
    assert!(e.contains("/nonexistent/path.csv"), "{e}");
}

#[test]
fn inspect_can_decodes_a_candump_log_and_names_a_missing_interface() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bus.log");
    std::fs::write(
        &log,
        "(1700000000.000000) can0 421#0100000000000000\n\
         (1700000000.020000) can0 111#FF6A000000000000 T\n\
         (1700000000.100000) can0 311#000003E8FFFFFC18\n\
         junk\n",
    )
    .unwrap();
    let out = ok(&["inspect", "can", "--candump", log.to_str().unwrap()]);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4, "{out}");
    assert_eq!(lines[1]["v_m_s"], -0.15);
    assert_eq!(lines[2]["kind"], "odometry");
    assert_eq!(lines[2]["left_m"], 1.0);
    assert_eq!(lines[3]["summary"]["frames"], 3);
    assert_eq!(lines[3]["summary"]["bad_lines"], 1);
    let err = fails(&["inspect", "can", "--iface", "nosuchcan7"]);
    assert!(
        err.contains("nosuchcan7") && err.contains("ip link"),
        "{err}"
    );
}

#[test]
fn inspect_ins_decodes_a_recording_and_names_a_missing_port() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("ins.bin");
    // The sbgECom C library's EKF_EULER frame, after garbage, twice.
    let frame: Vec<u8> = (0..49)
        .map(|i| {
            let hex = "ff5a0600280015cd5b07cdcccc3dcdcc4cbe000040400ad7233c0ad7a33c8fc2f53c34000000cdcc4c3dcdcc8c3f503433";
            u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap()
        })
        .collect();
    let mut bytes = b"\x13\x37noise".to_vec();
    bytes.extend_from_slice(&frame);
    bytes.extend_from_slice(&frame);
    std::fs::write(&rec, bytes).unwrap();
    let out = ok(&["inspect", "ins", "--file", rec.to_str().unwrap()]);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{out}");
    assert_eq!(lines[0]["rpy_rad"], serde_json::json!([0.1, -0.2, 3.0]));
    assert_eq!(lines[0]["status"]["mode"], "NavPosition");
    assert_eq!(lines[2]["summary"]["frames"], 2);
    assert_eq!(lines[2]["summary"]["skipped_bytes"], 7);
    let err = fails(&["inspect", "ins", "--serial", "/dev/nonexistent-ins"]);
    assert!(err.contains("/dev/nonexistent-ins"), "{err}");
}

/// The SBG twin writing into a pseudo-terminal at 50 Hz (for at most
/// 10 s, until the flag is set), as the INS writes into its USB port.
struct SbgOnPty {
    pty: ridgeline_hal::stream::PtyPair,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    writer: Option<std::thread::JoinHandle<()>>,
}

impl SbgOnPty {
    fn start() -> Self {
        use ridgeline_hal::sbg_twin::{SbgTwin, TwinPose};
        let pty = ridgeline_hal::stream::PtyPair::new().unwrap();
        let mut device = pty.device.try_clone_native().unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let writer = std::thread::spawn({
            let stop = stop.clone();
            move || {
                let mut twin = SbgTwin::new([47.4, 8.5, 430.0], 5);
                let start = std::time::Instant::now();
                for k in 0..500u32 {
                    if stop.load(std::sync::atomic::Ordering::Relaxed) {
                        break;
                    }
                    let t = f64::from(k) * 0.02;
                    let due = start + std::time::Duration::from_secs_f64(t);
                    std::thread::sleep(due.saturating_duration_since(std::time::Instant::now()));
                    let pose = TwinPose {
                        t_s: t,
                        position_m: [t, 0.0, 0.0],
                        rpy_rad: [0.0, 0.0, 0.3],
                    };
                    twin.write_pose(&pose, &mut device).unwrap();
                }
            }
        });
        Self {
            pty,
            stop,
            writer: Some(writer),
        }
    }
}

impl Drop for SbgOnPty {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(w) = self.writer.take() {
            w.join().unwrap();
        }
    }
}

/// One byte that is not UTF-8 (and a line too long to be candump's) is a
/// bad line like any other: skipped and counted, the rest of the log and
/// the summary printed.
#[test]
fn inspect_can_skips_and_counts_lines_that_are_not_text() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bus.log");
    let mut bytes = b"(1700000000.000000) can0 421#0100000000000000\n".to_vec();
    bytes.extend_from_slice(b"(1700000000.010000) can0 111#\xFF\xFE00\n");
    bytes.extend_from_slice(&[b'7'; 10_000]);
    bytes.extend_from_slice(b"\n(1700000000.100000) can0 311#000003E8FFFFFC18\n");
    std::fs::write(&log, bytes).unwrap();
    let out = ridgeline(&["inspect", "can", "--candump", log.to_str().unwrap()]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    assert_eq!(lines[1]["kind"], "odometry");
    assert_eq!(lines[2]["summary"]["frames"], 2);
    assert_eq!(lines[2]["summary"]["bad_lines"], 2);
    assert!(
        stderr.contains("bus.log:2") && stderr.contains("UTF-8"),
        "{stderr}"
    );
    assert!(stderr.contains("bus.log:3"), "{stderr}");
}

/// Counts, durations and rates that mean nothing are refused by flag name
/// with the valid range, before anything is opened.
#[test]
fn inspect_refuses_nonsense_counts_durations_and_rates() {
    for (args, flag, range) in [
        ("ins --file x --seconds nan", "--seconds", "at most"),
        ("ins --file x --seconds -1", "--seconds", "more than 0"),
        ("ins --file x --seconds 0", "--seconds", "more than 0"),
        ("ins --file x --seconds inf", "--seconds", "a year"),
        ("ins --file x --logs 0", "--logs", "1.."),
        ("ins --serial /dev/null --baud 0", "--baud", "50..=4000000"),
        ("can --iface vcan0 --seconds nan", "--seconds", "at most"),
        ("can --candump x --frames 0", "--frames", "1.."),
        ("lidar --metadata m --pcap x --frames 0", "--frames", "1.."),
        ("lidar --metadata m --pcap x --frames -3", "--frames", "-3"),
    ] {
        let args: Vec<&str> = std::iter::once("inspect").chain(args.split(' ')).collect();
        let err = fails(&args);
        assert!(err.contains(flag) && err.contains(range), "{args:?}: {err}");
    }
}

/// `inspect ins --file FIFO --seconds 1` ends after about a second when
/// the FIFO stays silent: no writer at all, or one that holds it open and
/// sends nothing; so does `--serial` on a silent serial device.
#[test]
fn inspect_ins_honours_seconds_on_a_silent_fifo() {
    use std::os::unix::ffi::OsStrExt;
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("ins.fifo");
    let c = std::ffi::CString::new(fifo.as_os_str().as_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let run_on = |source: &str, path: &str| {
        let t0 = std::time::Instant::now();
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
            .args(["inspect", "ins", source, path, "--seconds", "1"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        while child.try_wait().unwrap().is_none() && t0.elapsed().as_secs() < 20 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let took = t0.elapsed();
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
        }
        let out = child.wait_with_output().unwrap();
        (took, out)
    };
    let run = || run_on("--file", fifo.to_str().unwrap());
    let (took, out) = run();
    assert!(
        took.as_secs_f64() < 4.0,
        "still running after {took:?} with no writer"
    );
    assert!(took.as_secs_f64() >= 0.9, "ended after {took:?}");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(summary["summary"]["logs"], 0, "{summary}");
    // A writer that keeps the FIFO open and never writes.
    let _writer = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&fifo)
        .unwrap();
    let (took, out) = run();
    assert!(
        took.as_secs_f64() < 4.0,
        "still running after {took:?} with a silent writer"
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A serial device (a pseudo-terminal) that sends nothing.
    let pty = ridgeline_hal::stream::PtyPair::new().unwrap();
    let (took, out) = run_on("--serial", pty.path());
    assert!(
        (0.9..4.0).contains(&took.as_secs_f64()),
        "a silent tty: {took:?}"
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A capture of three frames of lidar packets (the last one never closed):
/// its metadata file and the capture in both formats.
fn lidar_captures(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use ridgeline_hal::ouster::{Metadata, frame_packets, sample};
    let meta_path = dir.join("meta.json");
    std::fs::write(&meta_path, sample::OS0_128_1024X10_LEGACY).unwrap();
    let meta = Metadata::parse(sample::OS0_128_1024X10_LEGACY).unwrap();
    let mut datagrams = Vec::new();
    for id in 0..4u16 {
        let range = move |u: usize, v: usize| 1000 + 10 * u32::from(id) + (u * 7 + v) as u32 % 500;
        for p in frame_packets(&meta, id, |v| v as u64 * 97_656, range) {
            datagrams.push((1.7e9 + f64::from(id) * 0.1, p));
        }
    }
    let (pcap, pcapng) = (dir.join("drive.pcap"), dir.join("drive.pcapng"));
    let mut bytes = Vec::new();
    ridgeline_hal::pcap::write_pcap(&datagrams, meta.udp_port_lidar, 1500, &mut bytes);
    std::fs::write(&pcap, &bytes).unwrap();
    bytes.clear();
    ridgeline_hal::pcap::write_pcapng(&datagrams, meta.udp_port_lidar, 1500, &mut bytes);
    std::fs::write(&pcapng, &bytes).unwrap();
    (meta_path, pcap, pcapng)
}

/// `inspect lidar … | head -1`: the reader going ends the lines, not the
/// file; the .npy holds every frame asked for, byte for byte as with stdout
/// open, and the command ends quietly with 141.
#[test]
fn inspect_lidar_with_stdout_closed_still_writes_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (meta, pcap, _) = lidar_captures(dir.path());
    let args = |out: &Path| {
        [
            "inspect",
            "lidar",
            "--metadata",
            meta.to_str().unwrap(),
            "--pcap",
            pcap.to_str().unwrap(),
            "--frames",
            "3",
            "--out",
            out.to_str().unwrap(),
        ]
        .map(String::from)
    };
    let (open, closed) = (dir.path().join("open.npy"), dir.path().join("closed.npy"));
    let a = args(&open);
    let printed = ok(&a.each_ref().map(String::as_str));
    assert_eq!(
        printed.lines().count(),
        4,
        "three frames and the summary: {printed}"
    );
    let b = args(&closed);
    let out = with_stdout_closed(&b.each_ref().map(String::as_str));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{err}");
    assert!(err.is_empty(), "{err}");
    let open_bytes = std::fs::read(&open).unwrap();
    assert!(
        open_bytes.len() > 3 * 128 * 1024 * 3 * 4,
        "{}",
        open_bytes.len()
    );
    assert!(std::fs::read(&closed).unwrap() == open_bytes);
}

/// `inspect lidar` reads pcapng (tcpdump's and Wireshark's default) to the
/// same XYZ as pcap, and writes frames as they come: a count past what the
/// capture holds is "until it ends", in bounded memory (the process is
/// limited to 1 GiB of address space; 10 000 frames of this sensor are
/// 15.7 GB), never a panic.
#[test]
fn inspect_lidar_reads_pcapng_and_streams_any_count_of_frames() {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let (meta, pcap, pcapng) = lidar_captures(dir.path());
    let inspect = |capture: &Path, frames: &str, out: &Path| {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"));
        command.args([
            "inspect",
            "lidar",
            "--metadata",
            meta.to_str().unwrap(),
            "--pcap",
            capture.to_str().unwrap(),
            "--frames",
            frames,
            "--out",
            out.to_str().unwrap(),
        ]);
        // SAFETY: setrlimit only, between fork and exec.
        unsafe {
            command.pre_exec(|| {
                let limit = libc::rlimit {
                    rlim_cur: 1 << 30,
                    rlim_max: 1 << 30,
                };
                if libc::setrlimit(libc::RLIMIT_AS, &limit) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        command.output().unwrap()
    };
    let mut written = Vec::new();
    for (capture, frames) in [
        (&pcap, "2"),
        (&pcapng, "2"),
        (&pcapng, "10000"),
        (&pcap, "18446744073709551615"),
    ] {
        let npy = dir.path().join(format!("xyz-{}.npy", written.len()));
        let out = inspect(capture, frames, &npy);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{} --frames {frames}: {}",
            capture.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let summary: serde_json::Value =
            serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
        assert_eq!(
            summary["summary"]["frames_written"],
            3.min(frames.parse::<u64>().unwrap())
        );
        let bytes = std::fs::read(&npy).unwrap();
        let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize + 10;
        let n = summary["summary"]["frames_written"].as_u64().unwrap() as usize;
        assert!(
            String::from_utf8_lossy(&bytes[..header])
                .contains(&format!("'shape': ({n}, 128, 1024, 3)")),
            "{}",
            String::from_utf8_lossy(&bytes[..header])
        );
        assert_eq!(bytes.len() - header, n * 128 * 1024 * 3 * 4);
        written.push(bytes[header..].to_vec());
    }
    // pcap and pcapng give the same points; more frames asked, the same first ones.
    assert_eq!(written[0], written[1]);
    assert_eq!(written[2], written[3]);
    assert_eq!(written[2][..written[0].len()], written[0][..]);
    // A capture cut short is named with where it ends.
    let bytes = std::fs::read(&pcapng).unwrap();
    let cut = dir.path().join("cut.pcapng");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let npy = dir.path().join("cut.npy");
    let out = inspect(&cut, "5", &npy);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("cut.pcapng") && err.contains("ends inside block") && err.contains("at byte"),
        "{err}"
    );
    assert!(!npy.exists());
}

/// `inspect ins --serial` on a pseudo-terminal the SBG twin writes into at
/// 50 Hz: the field tool reads it as it reads the INS's USB port.
#[test]
fn inspect_ins_reads_the_sbg_twin_through_a_serial_port() {
    let sbg = SbgOnPty::start();
    let out = ok(&["inspect", "ins", "--serial", sbg.pty.path(), "--logs", "12"]);
    drop(sbg);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 13, "{out}");
    let summary = &lines[12]["summary"];
    assert_eq!(summary["crc_errors"], 0, "{out}");
    assert!(lines.iter().any(|l| l["kind"] == "ekf_nav"), "{out}");
    assert!(lines.iter().any(|l| l["kind"] == "status"), "{out}");
}

/// `inspect ins --serial … --seconds 60` ends on SIGINT with the summary of
/// what came, exit 130.
#[test]
fn inspect_ends_on_sigint_with_its_summary() {
    use std::io::BufRead;
    let sbg = SbgOnPty::start();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args([
            "inspect",
            "ins",
            "--serial",
            sbg.pty.path(),
            "--seconds",
            "60",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    assert!(line.starts_with('{'), "{line}");
    // SAFETY: kill(2) with a child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let out = child.wait_with_output().unwrap();
    drop(sbg);
    assert_eq!(out.status.code(), Some(130), "{out:?}");
    let last: serde_json::Value = serde_json::from_str(rest.lines().last().unwrap()).unwrap();
    assert!(last["summary"]["logs"].as_u64().unwrap() >= 1, "{last}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("interrupted by SIGINT: the summary is of what came before"),
        "{err}"
    );
}

/// `map --sim` over a short stretch of scenario A: the files, the summary,
/// and a DEM that `costmap` takes.
#[test]
fn map_sim_builds_a_dem_that_costmap_takes() {
    let dir = tempfile::tempdir().unwrap();
    let trajectory = dir.path().join("drive.csv");
    // A run as `track` writes it (the speeds are not used).
    std::fs::write(
        &trajectory,
        "t,x,y,yaw,v,omega\n0,3,10,0,1,0\n1,4,10,0,1,0\n",
    )
    .unwrap();
    let out = dir.path().join("map");
    let text = ok(&[
        "map",
        "--sim",
        "--scenario",
        "A",
        "--trajectory",
        trajectory.to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
    ]);
    assert!(text.contains("mapped 11 frames"), "{text}");
    let rms: f64 = text
        .split("RMS height error ")
        .nth(1)
        .and_then(|t| t.split(" mm").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{text}"));
    assert!(rms < 30.0, "{text}");
    for f in [
        "dem.npy",
        "dem.json",
        "variance.npy",
        "variance.json",
        "map.png",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    // Variances: positive and small where the DEM is known, NaN where not.
    let floats = |name: &str| -> Vec<f32> {
        let bytes = std::fs::read(out.join(name)).unwrap();
        let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize + 10;
        bytes[header..]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    };
    let (dem, var) = (floats("dem.npy"), floats("variance.npy"));
    assert_eq!(dem.len(), var.len());
    for (h, v) in dem.iter().zip(&var) {
        assert_eq!(h.is_finite(), v.is_finite(), "height {h}, variance {v}");
        assert!(!v.is_finite() || (*v > 0.0 && *v < 0.01), "variance {v}");
    }
    let cm = dir.path().join("cm");
    let text = ok(&[
        "costmap",
        "--dem",
        out.join("dem.npy").to_str().unwrap(),
        "--out-dir",
        cm.to_str().unwrap(),
    ]);
    assert!(text.contains("cost map of 200 × 200 cells"), "{text}");
}

/// `map --pcap --poses` on a capture of the Ouster twin's packets: the
/// recorded path, and its errors.
#[test]
fn map_reads_a_capture_with_its_poses_and_names_what_is_wrong() {
    use ridgeline_hal::geometry::Transform;
    use ridgeline_hal::ouster::{Metadata, sample};
    use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};
    let dir = tempfile::tempdir().unwrap();
    let meta_path = dir.path().join("meta.json");
    std::fs::write(&meta_path, sample::OS0_128_1024X10_LEGACY).unwrap();
    let meta = Metadata::parse(sample::OS0_128_1024X10_LEGACY).unwrap();
    // Flat ground at 0.5 m with a 0.3 m block at x, y ∈ [2, 3) m; the robot
    // still at (0, 0), three frames.
    let ground: Vec<f64> = (0..400 * 400)
        .map(|i| {
            let (x, y) = ((i % 400) as f64 * 0.1 - 20.0, (i / 400) as f64 * 0.1 - 20.0);
            if (2.0..3.0).contains(&x) && (2.0..3.0).contains(&y) {
                0.8
            } else {
                0.5
            }
        })
        .collect();
    let field = HeightField::new(ground, 400, 400, [-20.0, -20.0], 0.1).unwrap();
    let mounting = Transform::from_rpy([0.2, 0.0, 0.6], [0.0; 3]);
    let sensor = Transform::from_rpy([0.0, 0.0, 0.5], [0.0; 3]).compose(&mounting);
    let mut twin = OusterTwin::new(meta.clone(), TwinConfig::default());
    let datagrams = twin.record(&field, 1_000_000_000, 3, &mut |_| sensor);
    let mut capture = Vec::new();
    ridgeline_hal::pcap::write_pcap(&datagrams, meta.udp_port_lidar, 9000, &mut capture);
    let pcap = dir.path().join("drive.pcap");
    std::fs::write(&pcap, capture).unwrap();
    let poses = dir.path().join("poses.csv");
    std::fs::write(
        &poses,
        "t,x,y,z,roll,pitch,yaw\n0.9,0,0,0.5,0,0,0\n1.2,0,0,0.5,0,0,0\n1.5,0,0,0.5,0,0,0\n",
    )
    .unwrap();
    let out = dir.path().join("map");
    let args = |poses: &std::path::Path| {
        vec![
            "map".to_string(),
            "--metadata".into(),
            meta_path.display().to_string(),
            "--pcap".into(),
            pcap.display().to_string(),
            "--poses".into(),
            poses.display().to_string(),
            "--margin-m".into(),
            "6".into(),
            "--out-dir".into(),
            out.display().to_string(),
        ]
    };
    let a = args(&poses);
    let text = ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(text.contains("mapped 3 frames"), "{text}");
    // A DEM of the 12 m × 12 m around the poses: the ground at 0.5 m.
    let dem = std::fs::read(out.join("dem.npy")).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dem.json")).unwrap()).unwrap();
    assert_eq!(json["resolution"], 0.1, "{json}");
    assert_eq!(json["origin"], serde_json::json!([-6.0, -6.0]), "{json}");
    let header_len = u16::from_le_bytes([dem[8], dem[9]]) as usize + 10;
    let heights: Vec<f32> = dem[header_len..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    assert_eq!(heights.len(), 120 * 120);
    let known = heights.iter().filter(|h| h.is_finite()).count();
    assert!(known > 5000, "{known} cells known");
    // Cell (row, col) of the 12 m map from (−6, −6): the block's top where
    // it is in the world.
    let at =
        |x: f64, y: f64| heights[((y + 6.0) / 0.1) as usize * 120 + ((x + 6.0) / 0.1) as usize];
    let top = (0..10)
        .flat_map(|r| (0..10).map(move |c| (2.05 + 0.1 * c as f64, 2.05 + 0.1 * r as f64)))
        .filter(|&(x, y)| (at(x, y) - 0.8).abs() < 0.02)
        .count();
    assert!(top >= 10, "{top} cells of the block read its top");
    // Everywhere away from the block, the ground: a map shifted from its
    // stated origin would put the block's top there.
    for r in 0..120 {
        for c in 0..120 {
            let (x, y) = (-6.0 + 0.1 * c as f64 + 0.05, -6.0 + 0.1 * r as f64 + 0.05);
            let near = (1.7..3.3).contains(&x) && (1.7..3.3).contains(&y);
            let h = heights[r * 120 + c];
            assert!(
                near || !h.is_finite() || (h - 0.5).abs() < 0.02,
                "{h} m at ({x:.2}, {y:.2})"
            );
        }
    }
    // Poses on another clock: named.
    let late = dir.path().join("late.csv");
    std::fs::write(&late, "t,x,y,yaw\n100,0,0,0\n101,0,0,0\n").unwrap();
    let a = args(&late);
    let err = fails(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(err.contains("LiDAR's clock"), "{err}");
    // A missing capture and a bad poses file are named.
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "t,x,y,yaw\n0,0,0\n").unwrap();
    let a = args(&bad);
    let err = fails(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(err.contains("bad.csv") && err.contains("line 2"), "{err}");
    let err = fails(&["map", "--pcap", "x.pcap", "--out-dir", "o"]);
    assert!(err.contains("--poses"), "{err}");
}

// ---------------------------------------------------------------------------
// No command destroys a user's file (issue 18 §1).

/// [`scenario_c`] with its start and goal as `--start`/`--goal` values
/// facing `yaw`.
fn c_with_poses(dir: &Path, yaw: &str) -> (std::path::PathBuf, String, String) {
    let (dem, [sx, sy], [gx, gy]) = scenario_c(dir);
    (dem, format!("{sx},{sy},{yaw}"), format!("{gx},{gy},{yaw}"))
}

/// `ridgeline args` (run in `dir`) is refused before any work: exit 1, a
/// message with each of `says`, and every file under `dir` byte-identical
/// afterwards (the inputs untouched, no output begun).
fn refused_untouched(dir: &Path, args: &[&str], says: &[&str]) {
    let before = tree(dir);
    let out = ridgeline_in(dir, args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{args:?} should be refused: {err}"
    );
    for s in says {
        assert!(err.contains(s), "{args:?}: {s:?} not in {err}");
    }
    assert!(
        tree(dir) == before,
        "{args:?} changed files under {}",
        dir.display()
    );
}

/// `args` followed by `extra`.
fn with<'a>(args: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    args.iter().chain(extra).copied().collect()
}

#[test]
fn plan_never_writes_over_its_dem_by_any_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (dem, start, goal) = c_with_poses(d, "0");
    std::os::unix::fs::symlink(&dem, d.join("link.npy")).unwrap();
    std::fs::hard_link(&dem, d.join("hard.npy")).unwrap();
    let plan = [
        "plan",
        "--dem",
        "C/dem.npy",
        "--start",
        &start,
        "--goal",
        &goal,
    ];
    let is_dem = "is the --dem input C/dem.npy";
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--out", "C/dem.npy"],
            &[&format!("--out C/dem.npy {is_dem}: give another path")],
        ),
        (
            &["--out", "p.csv", "--png", "C/dem.npy"],
            &["--png C/dem.npy", is_dem],
        ),
        (
            &["--out", "C/dem.json"],
            &["the sidecar C/dem.json of the --dem input"],
        ),
        (
            &["--out", "link.npy"],
            &["--out link.npy", is_dem, "(the same file)"],
        ),
        (
            &["--out", "hard.npy"],
            &["--out hard.npy", is_dem, "(the same file)"],
        ),
        (&["--out", "C/../C/./dem.npy"], &[is_dem]),
    ];
    for (extra, says) in cases {
        refused_untouched(d, &with(&plan, extra), says);
    }
    refused_untouched(
        d,
        &[
            "plan",
            "--dem",
            "link.npy",
            "--start",
            &start,
            "--goal",
            &goal,
            "--out",
            "C/dem.npy",
        ],
        &["is the --dem input link.npy (the same file)"],
    );
    // The standard path of `both` beside --out, and two outputs in one file.
    refused_untouched(
        d,
        &with(
            &plan,
            &[
                "--cost-function",
                "both",
                "--out",
                "C/dem",
                "--png",
                "C/dem-standard",
            ],
        ),
        &["is also --out (its standard path) C/dem-standard"],
    );
    refused_untouched(
        d,
        &with(&plan, &["--out", "p.csv", "--png", "p.csv"]),
        &["--png p.csv is also --out p.csv"],
    );
    // And --force never allows it.
    refused_untouched(
        d,
        &with(&plan, &["--force", "--out", "hard.npy"]),
        &[is_dem],
    );
    // The DEM is read as before.
    ok(&[
        "plan",
        "--dem",
        dem.to_str().unwrap(),
        "--start",
        &start,
        "--goal",
        &goal,
        "--out",
        d.join("p.csv").to_str().unwrap(),
    ]);
}

#[test]
fn train_never_writes_over_its_set() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::rename(scenario_set(d, "C"), d.join("set")).unwrap();
    std::fs::hard_link(d.join("set/meta.json"), d.join("meta-link.json")).unwrap();
    let train = ["train", "--demos", "set"];
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--out", "set/meta.json"],
            &["--out set/meta.json is set/meta.json of the --demos set"],
        ),
        (
            &["--out", "set/demo-000.csv"],
            &["set/demo-000.csv of the --demos set"],
        ),
        (
            &["--out", "r.json", "--dump-mdp", "set/dem.npy"],
            &["--dump-mdp set/dem.npy"],
        ),
        (
            &["--out", "r.json", "--plot", "set/dem.json"],
            &["--plot set/dem.json"],
        ),
        (
            &["--out", "meta-link.json"],
            &["set/meta.json of the --demos set (the same file)"],
        ),
    ];
    for (extra, says) in cases {
        refused_untouched(d, &with(&train, extra), says);
    }
    // A new file in the set's folder is no file of the set.
    ok(&[
        "train",
        "--demos",
        d.join("set").to_str().unwrap(),
        "--out",
        d.join("set/reward.json").to_str().unwrap(),
    ]);
}

#[test]
fn track_never_writes_over_its_path_or_dem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (dem, start, goal) = c_with_poses(d, "90deg");
    let p = d.join("p.csv");
    ok(&[
        "plan",
        "--dem",
        dem.to_str().unwrap(),
        "--start",
        &start,
        "--goal",
        &goal,
        "--out",
        p.to_str().unwrap(),
    ]);
    std::os::unix::fs::symlink("p.csv", d.join("latest.csv")).unwrap();
    let track = ["track", "--dem", "C/dem.npy", "--path", "p.csv"];
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--out", "p.csv"],
            &["--out p.csv is the --path input p.csv: give another path"],
        ),
        (
            &["--png", "latest.csv"],
            &["--png latest.csv is the --path input p.csv (the same file)"],
        ),
        (&["--out", "C/dem.npy"], &["is the --dem input"]),
        (
            &["--out", "run.csv", "--png", "run.csv"],
            &["is also --out"],
        ),
    ];
    for (extra, says) in cases {
        refused_untouched(d, &with(&track, extra), says);
    }
}

#[test]
fn costmap_never_writes_over_its_dem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (dem, _, _) = scenario_c(d);
    // The DEM as the cost.npy of the folder written.
    std::fs::create_dir(d.join("m")).unwrap();
    std::fs::copy(&dem, d.join("m/cost.npy")).unwrap();
    std::fs::copy(dem.with_extension("json"), d.join("m/cost.json")).unwrap();
    refused_untouched(
        d,
        &["costmap", "--dem", "m/cost.npy", "--out-dir", "m"],
        &["--out-dir m (its cost.npy) is the --dem input m/cost.npy: give another folder"],
    );
    // Through a hard link and a symlinked folder.
    std::fs::create_dir(d.join("h")).unwrap();
    std::fs::hard_link(&dem, d.join("h/slope.npy")).unwrap();
    refused_untouched(
        d,
        &["costmap", "--dem", "C/dem.npy", "--out-dir", "h"],
        &["(its slope.npy) is the --dem input C/dem.npy (the same file)"],
    );
    std::os::unix::fs::symlink("m", d.join("mlink")).unwrap();
    refused_untouched(
        d,
        &["costmap", "--dem", "m/cost.npy", "--out-dir", "mlink"],
        &["(its cost.npy) is the --dem input m/cost.npy"],
    );
    // The files it writes are the ones it declares (so the check sees them all).
    ok(&[
        "costmap",
        "--dem",
        dem.to_str().unwrap(),
        "--out-dir",
        d.join("out").to_str().unwrap(),
    ]);
    let mut written: Vec<String> = std::fs::read_dir(d.join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    written.sort();
    let mut declared = ridgeline::cli::costmap::FILES.map(String::from).to_vec();
    declared.sort();
    assert_eq!(written, declared);
}

#[test]
fn scenario_refuses_a_folder_that_holds_a_set() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let set = scenario_set(d, "C");
    std::fs::rename(&set, d.join("userset")).unwrap();
    refused_untouched(
        d,
        &[
            "scenario",
            "--name",
            "B",
            "--demos",
            "1",
            "--out-dir",
            "userset",
        ],
        &[
            "--out-dir userset already holds a demonstration set (userset/meta.json): give another folder, or --force",
        ],
    );
    // A folder without a set is fine; --force replaces a set, writing what it declares.
    std::fs::create_dir(d.join("empty")).unwrap();
    ok(&[
        "scenario",
        "--name",
        "C",
        "--demos",
        "1",
        "--out-dir",
        d.join("empty").to_str().unwrap(),
    ]);
    let userset = d.join("userset");
    ok(&[
        "--force",
        "scenario",
        "--name",
        "B",
        "--demos",
        "2",
        "--out-dir",
        userset.to_str().unwrap(),
    ]);
    assert_eq!(
        SetMeta::load(&userset.join("meta.json")).unwrap().scenario,
        Some(ridgeline::domain::ScenarioName::B)
    );
    let config = ridgeline::config::Config::default();
    let args = ridgeline::cli::scenario::Args {
        name: ridgeline::domain::ScenarioName::B,
        seed: 1,
        demos: Some(2),
        out_dir: userset.clone(),
    };
    for f in args.file_names(&config).unwrap() {
        assert!(userset.join(&f).exists(), "{f}");
    }
    // A set replaced by a smaller one loses the demonstrations the new
    // one does not write; a file of the user's in the folder stays.
    std::fs::write(userset.join("notes.txt"), "mine").unwrap();
    let out = ok(&[
        "--force",
        "scenario",
        "--name",
        "C",
        "--demos",
        "1",
        "--out-dir",
        userset.to_str().unwrap(),
    ]);
    assert!(
        out.contains("removed 1 demonstration(s) of the set replaced"),
        "{out}"
    );
    assert!(userset.join("demo-000.csv").exists());
    assert!(!userset.join("demo-001.csv").exists());
    assert_eq!(
        std::fs::read_to_string(userset.join("notes.txt")).unwrap(),
        "mine"
    );
    assert_eq!(
        SetMeta::load(&userset.join("meta.json")).unwrap().demos,
        ["demo-000.csv"]
    );
}

/// `scenario --force` removes only what was the old set's and is none of
/// the new set's files, however meta.json spells the names; a recorded set
/// is never replaced.
#[test]
fn scenario_force_removes_nothing_it_writes_and_never_recorded_drives() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let set = d.join("set");
    let make = |demos: &str| {
        ok(&[
            "--force",
            "scenario",
            "--name",
            "C",
            "--demos",
            demos,
            "--out-dir",
            set.to_str().unwrap(),
        ])
    };
    make("3");
    let meta_path = set.join("meta.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["demos"] = serde_json::json!(["./demo-000.csv", "demo-001.csv", "demo-002.csv"]);
    meta["incomplete"] = serde_json::json!(["dem.json"]);
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    let out = make("1");
    assert!(out.contains("removed 2 demonstration(s)"), "{out}");
    for kept in [
        "demo-000.csv",
        "dem.json",
        "dem.npy",
        "meta.json",
        "scenario.png",
    ] {
        assert!(set.join(kept).exists(), "{kept}: {out}");
    }
    assert!(!set.join("demo-001.csv").exists() && !set.join("demo-002.csv").exists());
    SetMeta::load(&meta_path).unwrap();
    load_dem(&set.join("dem.npy"), GeometryOverride::default()).unwrap();

    // A recorded set (no scenario in its meta.json): refused, untouched.
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["scenario"] = serde_json::Value::Null;
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    refused_untouched(
        d,
        &[
            "--force",
            "scenario",
            "--name",
            "B",
            "--demos",
            "1",
            "--out-dir",
            "set",
        ],
        &["recorded drives are never replaced, even with --force"],
    );
}

/// Every command's summary as JSON (`--json`, anywhere on the line): one
/// object per line, holding what the text says.
#[test]
fn every_command_summarises_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &str| d.join(p).to_str().unwrap().to_string();
    let json = |args: &[&str]| -> Vec<serde_json::Value> {
        ok(args)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{args:?}: {l}: {e}")))
            .collect()
    };
    let one = |args: &[&str]| {
        let mut lines = json(args);
        assert_eq!(lines.len(), 1, "{args:?}: {lines:?}");
        lines.remove(0)
    };
    let set = s("set");
    let line = ok(&[
        "--json",
        "scenario",
        "--name",
        "C",
        "--demos",
        "1",
        "--out-dir",
        &set,
    ]);
    assert!(
        line.starts_with(r#"{"name":"C","seed":1,"demos":1,"#),
        "fields in their order: {line}"
    );
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(
        (v["name"].as_str(), v["demos"].as_u64()),
        (Some("C"), Some(1))
    );
    assert!(v["files"].as_array().unwrap().len() >= 5, "{v}");
    let dem = format!("{set}/dem.npy");
    let text = ok(&["costmap", "--dem", &dem, "--out-dir", &s("cm-text")]);
    let v = one(&["costmap", "--dem", &dem, "--out-dir", &s("cm"), "--json"]);
    let (rows, cols) = (v["rows"].as_u64().unwrap(), v["cols"].as_u64().unwrap());
    assert!(
        text.contains(&format!("{rows} × {cols} cells")),
        "{text} / {v}"
    );
    assert_eq!(v["learned"], false);
    let reward = s("r.json");
    let v = one(&["--json", "train", "--demos", &set, "--out", &reward]);
    assert_eq!(v["demos_used"], 1);
    assert_eq!(v["files"][0].as_str(), Some(reward.as_str()));
    let meta = SetMeta::load(&d.join("set/meta.json")).unwrap();
    let [sx, sy] = meta.start_region.center_m;
    let [gx, gy] = meta.goal_region.center_m;
    let (start, goal) = (format!("{sx},{sy},0"), format!("{gx},{gy},0"));
    let path = s("p.csv");
    let lines = json(&[
        "plan",
        "--dem",
        &dem,
        "--start",
        &start,
        "--goal",
        &goal,
        "--out",
        &path,
        "--json",
        "--cost-function",
        "both",
    ]);
    assert_eq!(lines.len(), 2, "{lines:?}");
    assert_eq!(lines[0]["cost_function"], "risk");
    assert_eq!(lines[1]["cost_function"], "standard");
    assert!(lines.iter().all(|l| l["status"] == "reached"), "{lines:?}");
    let v = one(&["--json", "track", "--dem", &dem, "--path", &path]);
    assert_eq!(v["reached"], true, "{v}");
    assert!(v["solves"].as_u64().unwrap() > 10, "{v}");
    let drive = s("drive.csv");
    std::fs::write(&drive, "t,x,y,yaw\n0,3,10,0\n0.3,3.3,10,0\n").unwrap();
    let v = one(&[
        "--json",
        "map",
        "--sim",
        "--trajectory",
        &drive,
        "--out-dir",
        &s("map"),
    ]);
    assert!(v["frames"].as_u64().unwrap() >= 1, "{v}");
    let v = one(&["--json", "config", "--print-default"]);
    assert!(
        v["file"].is_null() && v["config"]["planner"].is_object(),
        "{v}"
    );
    let toml = s("r.toml");
    std::fs::write(&toml, "[planner]\nrisk_weight = 2.5\n").unwrap();
    let v = one(&["--json", "config", "--check", &toml]);
    assert_eq!(v["config"]["planner"]["risk_weight"], 2.5);
    assert_eq!(v["file"].as_str(), Some(toml.as_str()));
}

#[test]
fn a_default_output_that_exists_is_not_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (_, start, goal) = c_with_poses(d, "0");
    let plan = [
        "plan",
        "--dem",
        "C/dem.npy",
        "--start",
        &start,
        "--goal",
        &goal,
    ];
    std::fs::write(d.join("path.csv"), "my path\n").unwrap();
    refused_untouched(
        d,
        &plan,
        &[
            "path.csv exists (the default of --out): name the output with --out FILE, or give --force to replace it",
        ],
    );
    // Named, or with --force, it is replaced.
    assert!(
        ridgeline_in(d, &with(&plan, &["--out", "path.csv"]))
            .status
            .success()
    );
    assert!(
        std::fs::read_to_string(d.join("path.csv"))
            .unwrap()
            .starts_with("x,y,yaw,dir\n")
    );
    std::fs::write(d.join("path.csv"), "my path\n").unwrap();
    assert!(ridgeline_in(d, &with(&["--force"], &plan)).status.success());
    assert!(
        std::fs::read_to_string(d.join("path.csv"))
            .unwrap()
            .starts_with("x,y,yaw,dir\n")
    );
    // train's reward.json and inspect lidar's xyz.npy alike.
    std::fs::write(d.join("reward.json"), "{}").unwrap();
    refused_untouched(
        d,
        &["train", "--demos", "C"],
        &["reward.json exists (the default of --out)"],
    );
    std::fs::write(d.join("xyz.npy"), "frames").unwrap();
    std::fs::write(d.join("meta.json"), "{}").unwrap();
    refused_untouched(
        d,
        &[
            "inspect",
            "lidar",
            "--metadata",
            "meta.json",
            "--udp",
            "127.0.0.1:0",
        ],
        &["xyz.npy exists (the default of --out)"],
    );
}

/// A write that fails half-way leaves neither a partial file nor a
/// temporary: here the picture's name is taken by a folder.
#[test]
fn a_failed_write_leaves_no_partial_file_and_no_temporary() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (_, start, goal) = c_with_poses(d, "0");
    std::fs::create_dir(d.join("plan.png")).unwrap();
    std::fs::write(d.join("plan.png/mine"), "x").unwrap();
    let out = ridgeline_in(
        d,
        &[
            "plan",
            "--dem",
            "C/dem.npy",
            "--start",
            &start,
            "--goal",
            &goal,
            "--out",
            "p.csv",
            "--png",
            "plan.png",
        ],
    );
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("plan.png"),
        "{out:?}"
    );
    let mut names: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["C", "p.csv", "plan.png"], "no temporary left");
    assert_eq!(
        std::fs::read_to_string(d.join("plan.png/mine")).unwrap(),
        "x"
    );
}

// ---------------------------------------------------------------------------
// A closed stdout ends a command quietly: exit 141, no panic (issue 18 §2).

#[test]
fn a_closed_stdout_ends_every_command_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (dem, start, goal) = c_with_poses(d, "90deg");
    let (dem, set) = (dem.to_str().unwrap(), d.join("C"));
    let s = |p: &str| d.join(p).to_str().unwrap().to_string();
    let (path, log, rec) = (s("p.csv"), s("bus.log"), s("ins.bin"));
    ok(&[
        "plan", "--dem", dem, "--start", &start, "--goal", &goal, "--out", &path,
    ]);
    std::fs::write(&log, "(1700000000.000000) can0 421#0100000000000000\n").unwrap();
    std::fs::write(&rec, b"\x13\x37noise").unwrap();
    let drive = s("drive.csv");
    std::fs::write(&drive, "t,x,y,yaw\n0,3,10,0\n0.3,3.3,10,0\n").unwrap();
    let (cm, sc, map, r) = (s("cm"), s("sc"), s("map"), s("r.json"));
    let commands: Vec<Vec<&str>> = vec![
        vec!["scenario", "--name", "C", "--demos", "1", "--out-dir", &sc],
        vec!["costmap", "--dem", dem, "--out-dir", &cm],
        vec!["train", "--demos", set.to_str().unwrap(), "--out", &r],
        vec![
            "plan",
            "--dem",
            dem,
            "--start",
            &start,
            "--goal",
            &goal,
            "--out",
            &path,
            "--cost-function",
            "both",
        ],
        vec![
            "plan", "--dem", dem, "--start", &start, "--goal", &goal, "--out", &path, "--json",
        ],
        vec!["track", "--dem", dem, "--path", &path],
        vec!["map", "--sim", "--trajectory", &drive, "--out-dir", &map],
        vec!["inspect", "can", "--candump", &log],
        vec!["inspect", "ins", "--file", &rec],
        vec!["config", "--print-default"],
        vec!["--help"],
    ];
    for args in &commands {
        let out = with_stdout_closed(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(141), "{args:?}: {err}");
        assert!(err.is_empty(), "{args:?} said: {err}");
    }
    // A reader that takes one line and goes: no panic, 0 or 141 (the
    // outputs are there from the first round: --force for the set).
    for args in &commands[..4] {
        let args = with(&["--force"], args);
        use std::io::BufRead;
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut first)
            .unwrap();
        assert!(!first.is_empty(), "{args:?}");
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            matches!(out.status.code(), Some(0 | 141)),
            "{args:?}: {:?} {err}",
            out.status
        );
    }
}

// ---------------------------------------------------------------------------
// Bounded inputs: one declaration per limit, checked by `config --check`
// and by the command alike (issue 18 §3).

/// `ridgeline args` with its address space limited to `bytes` (RLIMIT_AS).
fn ridgeline_within(bytes: u64, args: &[&str]) -> std::process::Output {
    use std::os::unix::process::CommandExt;
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"));
    command.args(args).env("RUST_LOG", "warn");
    // SAFETY: setrlimit is async-signal-safe, called in the child before exec.
    unsafe {
        command.pre_exec(move || {
            let limit = libc::rlimit {
                rlim_cur: bytes,
                rlim_max: bytes,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &limit) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    command.output().unwrap()
}

#[test]
fn limits_are_checked_by_config_check_and_by_the_command_alike() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let toml = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    // The rolling map's side: one limit, the cost-map message's.
    let wide = toml("wide.toml", "[mapping]\ncells = 4000\n");
    let e = fails(&["config", "--check", &wide]);
    assert!(
        e.contains("`mapping.cells` = 4000 is out of range: 16 ≤ n ≤ 400"),
        "{e}"
    );
    let e = fails(&["--config", &wide, "run", "--sim", "--lockstep"]);
    assert!(
        e.contains("`mapping.cells` = 4000") && !e.contains("training"),
        "{e}"
    );
    ok(&[
        "config",
        "--check",
        &toml("400.toml", "[mapping]\ncells = 400\n"),
    ]);
    // The planner's node pool: within what the process may allocate.
    let big = toml("big.toml", "[planner]\nmax_nodes = 100000000\n");
    let (start, goal) = ("2,10,0", "18,10,0");
    for args in [
        vec!["config", "--check", &big],
        vec![
            "--config", &big, "plan", "--dem", "d.npy", "--start", start, "--goal", goal,
        ],
    ] {
        let out = ridgeline_within(1 << 30, &args);
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains(
                "`planner.max_nodes` = 100000000 is out of range: its node pool would take 4."
            ) && e.contains(
                "GB, more than half of the 1.1 GB this process may allocate (RLIMIT_AS); at most"
            ),
            "{e}"
        );
    }
    let fits = toml("fits.toml", "[planner]\nmax_nodes = 1000000\n");
    assert!(
        ridgeline_within(1 << 30, &["config", "--check", &fits])
            .status
            .success()
    );
    // Command-line values within their keys' ranges, before any work.
    for t in ["nan", "0", "-1", "inf"] {
        let e = fails(&["run", "--sim", "--timeout", t]);
        assert!(
            e.contains("--timeout: `runtime.sim_timeout_s`") && !e.contains("training"),
            "{t}: {e}"
        );
    }
    // A yaw beyond two turns, wherever a pose is given.
    for args in [
        vec![
            "plan",
            "--dem",
            "d.npy",
            "--start",
            "2,10,1e300",
            "--goal",
            goal,
        ],
        vec!["run", "--sim", "--goal", "17,10,1e300"],
        vec!["goal", "17,10,-1e300"],
        vec!["goal", "17,10,800deg"],
    ] {
        let e = fails(&args);
        assert!(e.contains("is more than two turns"), "{args:?}: {e}");
    }
}

/// One pose parser: `run --goal` takes degrees as `plan` does (issue 18 §4).
#[test]
fn run_takes_a_goal_in_degrees() {
    let out = ridgeline(&[
        "run",
        "--sim",
        "--lockstep",
        "--geometric",
        "--goal",
        "17.5,10,90deg",
        "--timeout",
        "0.1",
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("the goal was not reached: not reached within 0.1 s"),
        "{e}"
    );
}

/// A set's meta.json names files of the set only, each once (issue 18 §4).
#[test]
fn train_reads_only_the_sets_own_files_each_once() {
    let dir = tempfile::tempdir().unwrap();
    let set = scenario_set(dir.path(), "C");
    let meta_path = set.join("meta.json");
    let good = std::fs::read_to_string(&meta_path).unwrap();
    let set_s = set.to_str().unwrap();
    let reward = dir.path().join("r.json");
    let train = ["train", "--demos", set_s, "--out", reward.to_str().unwrap()];
    let with_demos = |demos: &str| {
        good.replace(
            r#""demos": [
    "demo-000.csv"
  ]"#,
            &format!(r#""demos": {demos}"#),
        )
    };
    assert_ne!(with_demos("[]"), good, "the meta's layout changed");
    for (demos, says) in [
        (
            r#"["/etc/passwd"]"#,
            r#"demos lists "/etc/passwd", which is not a file of the set"#,
        ),
        (
            r#"["../../C/demo-000.csv"]"#,
            r#"demos lists "../../C/demo-000.csv", which is not a file of the set"#,
        ),
        (
            r#"["demo-000.csv", "demo-000.csv", "demo-000.csv", "demo-000.csv", "demo-000.csv"]"#,
            r#"demos lists "demo-000.csv" again (demos names it already)"#,
        ),
        (r#"["./demo-000.csv", "demo-000.csv"]"#, "again"),
        (
            r#"["dem.npy"]"#,
            r#"demos lists "dem.npy" again (dem names it already)"#,
        ),
    ] {
        std::fs::write(&meta_path, with_demos(demos)).unwrap();
        let e = fails(&train);
        assert!(e.contains(says), "{demos}: {e}");
        assert!(!reward.exists());
    }
    // Nor through a link out of the folder.
    std::fs::write(&meta_path, &good).unwrap();
    std::fs::remove_file(set.join("demo-000.csv")).unwrap();
    std::os::unix::fs::symlink("/etc/passwd", set.join("demo-000.csv")).unwrap();
    let e = fails(&train);
    assert!(
        e.contains("demo-000.csv: a link out of the set's folder"),
        "{e}"
    );
    assert!(!e.contains("root"), "nothing of the file shown: {e}");
}

/// Every file of the repository (what a clone has: not `target/`, not git's
/// own), as (path relative to the root, bytes).
fn repository_files() -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    let mut folders = vec![root.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if name == "target" || name == ".git" || (folder == root && name == "out") {
                continue;
            }
            if path.is_dir() {
                folders.push(path);
            } else if path.is_file() {
                let bytes = std::fs::read(&path).unwrap();
                files.push((path.strip_prefix(root).unwrap().to_path_buf(), bytes));
            }
        }
    }
    files
}

/// The docs live in the repository: nothing cites notes a clone does not
/// have, README stays short, and every page its map lists exists, as does
/// every page one of them links to.
#[test]
fn the_docs_are_in_the_repository_and_cite_nothing_outside_it() {
    // Spelt in pieces so that this file does not name them itself.
    let outside: Vec<String> = ["DESIGN", "PROTOCOLS", "RUNTIME-NOTES"]
        .iter()
        .map(|n| format!("{n}.md"))
        .chain([format!("..{}shared", '/')])
        .collect();
    let files = repository_files();
    assert!(files.iter().any(|(p, _)| p == Path::new("README.md")));
    for (path, bytes) in &files {
        for name in &outside {
            assert!(
                !bytes.windows(name.len()).any(|w| w == name.as_bytes()),
                "{} cites {name}, which a clone of the repository does not have: \
                 cite the docs/ page that holds the fact",
                path.display()
            );
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(
        lines < 250,
        "README.md has {lines} lines: move the detail into docs/"
    );
    // Links to Markdown pages, `](docs/x.md)` or `](x.md#part)`, resolved
    // against the linking file's folder.
    let links = |text: &str| -> Vec<String> {
        text.split("](")
            .skip(1)
            .filter_map(|rest| rest.split([')', '#']).next())
            .filter(|target| target.ends_with(".md") && !target.contains("://"))
            .map(str::to_string)
            .collect()
    };
    let map = links(&readme);
    let listed: Vec<&String> = map.iter().filter(|l| l.starts_with("docs/")).collect();
    assert!(listed.len() >= 8, "README's map lists {listed:?}");
    for (path, bytes) in files
        .iter()
        .filter(|(p, _)| p == Path::new("README.md") || p.parent() == Some(Path::new("docs")))
    {
        let text = String::from_utf8_lossy(bytes);
        let folder = root.join(path).parent().unwrap().to_path_buf();
        for target in links(&text) {
            assert!(
                folder.join(&target).is_file(),
                "{} links to {target}, which does not exist",
                path.display()
            );
        }
    }
}

/// docs/configuration.md lists every key `config --print-default` prints,
/// under its section.
#[test]
fn configuration_page_lists_every_key() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = std::fs::read_to_string(root.join("docs/configuration.md")).unwrap();
    let default = ok(&["config", "--print-default"]);
    let mut section = String::new();
    let mut keys = 0;
    for line in default.lines() {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_string();
            let heading = format!("## [{section}]");
            assert!(
                page.contains(&heading),
                "docs/configuration.md: no {heading}"
            );
        } else if let Some((key, _)) = line.split_once(" = ")
            && !line.starts_with('#')
        {
            let after = &page[page.find(&format!("## [{section}]")).unwrap()..];
            let part = after[3..]
                .find("\n## ")
                .map_or(after, |end| &after[..end + 3]);
            assert!(
                part.contains(&format!("| `{key}` |")),
                "docs/configuration.md: [{section}] {key} is not listed"
            );
            keys += 1;
        }
    }
    assert!(keys > 100, "{keys} keys read from the default file");
}

/// docs/method.md's table names, for every equation, the file and function
/// that implement it: each such function is in that file.
#[test]
fn method_page_names_functions_that_exist() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = std::fs::read_to_string(root.join("docs/method.md")).unwrap();
    let mut checked = 0;
    for row in page
        .lines()
        .filter(|l| l.starts_with("| ") && l.contains("`src/"))
    {
        // `src/a.rs`: `f`, `T::g` …; `src/b.rs`: `h` — names after a file are its own.
        for part in row.split("`src/").skip(1) {
            let (file, rest) = part.split_once('`').unwrap();
            let source = std::fs::read_to_string(root.join("src").join(file))
                .unwrap_or_else(|e| panic!("docs/method.md names src/{file}: {e}"));
            let names = rest.split('`').skip(1).step_by(2);
            for name in names.filter(|n| n.chars().all(|c| c.is_alphanumeric() || "_:".contains(c)))
            {
                let function = name.rsplit("::").next().unwrap();
                assert!(
                    source.contains(&format!("fn {function}("))
                        || source.contains(&format!("fn {function}<")),
                    "docs/method.md: src/{file} has no fn {function} ({name})"
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 25, "{checked} functions checked");
}
