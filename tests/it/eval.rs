//! `ridgeline eval --quick` end to end: every output written, every trial
//! of every set and arm accounted for, the table's numbers and the paired
//! differences recomputed from the trial records, a user DEM (the real
//! terrain of tests/data/jacksboro) evaluated;
//! then the same run as three serial shards, merged: the records of the
//! parallel run, so the same seed gives the same trials whatever the
//! threads and the cut.

use crate::common::cli;

use std::path::{Path, PathBuf};

use serde_json::Value;

use cli::{fails, ok, ridgeline};

const METHODS: [&str; 5] = ["ours", "ours+step", "MPL", "IOC", "geometric"];
const SETTINGS: [&str; 2] = ["deployed", "learned_only"];
const TERRAINS: [&str; 4] = ["A", "B", "C", "jacksboro"];

/// `eval --quick --seed 3` on A, B, C and `test_dem` into `out`, with the
/// baselines' training cut short by `config` (the machinery is tested
/// here, not how well IOC learns); `more` are further flags.
fn quick(out: &Path, test_dem: &Path, config: &Path, more: &[&str]) -> (String, String, Value) {
    let mut args = vec![
        "--config",
        config.to_str().unwrap(),
        "eval",
        "--quick",
        "--seed",
        "3",
        "--test-dem",
        test_dem.to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(more);
    let stdout = ok(&args);
    let (table, json) = outputs(out);
    (stdout, table, json)
}

fn outputs(out: &Path) -> (String, Value) {
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    (table, json)
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

fn shown(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.digits$}"))
}

/// The table's cells of the row `| first | second |` under the heading
/// `section`, one per terrain.
fn row<'a>(table: &'a str, section: &str, first: &str, second: &str) -> Vec<&'a str> {
    let from = table
        .find(section)
        .unwrap_or_else(|| panic!("no section {section} in\n{table}"));
    let prefix = format!("| {first} | {second} |");
    let line = table[from..]
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("no row {prefix} under {section} in\n{table}"));
    line[prefix.len()..]
        .split('|')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .collect()
}

/// A metric of the records, `None` where it does not apply.
fn metric(r: &Value, key: &str) -> Option<f64> {
    let success = r["success"].as_bool().unwrap();
    match key {
        "sr" => Some(if success { 100.0 } else { 0.0 }),
        "planning_ms" => r[key].as_f64(),
        _ => r[key].as_f64().filter(|_| success),
    }
}

fn records<'a>(json: &'a Value, terrain: &str, setting: &str, method: &str) -> &'a [Value] {
    json["terrains"][terrain][setting]["methods"][method]["trials"]
        .as_array()
        .unwrap_or_else(|| panic!("{terrain} {setting} {method}: no trials"))
}

/// Every record but its planning time, which is the wall clock's.
fn without_time(rs: &[Value]) -> Vec<Value> {
    rs.iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().unwrap().remove("planning_ms");
            r
        })
        .collect()
}

fn config_file(dir: &Path) -> PathBuf {
    let path = dir.join("fast-baselines.toml");
    std::fs::write(
        &path,
        "[mpl]\nmax_iterations = 8\n\n[ioc]\nmax_iterations = 8\n",
    )
    .unwrap();
    path
}

#[test]
fn quick_evaluation_is_complete_consistent_and_its_shards_merge_to_it() {
    let dir = tempfile::tempdir().unwrap();
    // A user DEM: the real terrain kept as test data.
    let test_dem = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/jacksboro/jacksboro.npy");
    let config = config_file(dir.path());
    let out = dir.path().join("eval");
    let (stdout, table, json) = quick(&out, &test_dem, &config, &["--jobs", "2"]);
    assert!(stdout.starts_with(&table), "stdout shows the table");
    assert!(stdout.contains("evaluated in"), "{stdout}");
    let mut pictures = Vec::new();
    for t in TERRAINS {
        pictures.push(format!("scenario_{t}.png"));
        pictures.push(format!("scenario_{t}-learned-only.png"));
    }
    for f in ["table.md", "results.json", "fig6.png", "fig7.png"]
        .iter()
        .map(|s| s.to_string())
        .chain(pictures.iter().cloned())
    {
        let len = std::fs::metadata(out.join(&f))
            .unwrap_or_else(|_| panic!("{f} written"))
            .len();
        assert!(len > 1000, "{f}: {len} bytes");
    }
    let trials = json["settings"]["trials"].as_u64().unwrap() as usize;
    let sets = json["settings"]["sets"].as_u64().unwrap() as usize;
    assert_eq!((trials, sets), (3, 2));
    let cells: Vec<(u64, u64)> = (0..sets as u64)
        .flat_map(|s| (0..trials as u64).map(move |t| (s, t)))
        .collect();
    for (column, terrain) in TERRAINS.iter().enumerate() {
        for setting in SETTINGS {
            let section = if setting == "deployed" {
                "## Deployed"
            } else {
                "## Learned only"
            };
            for method in METHODS {
                let s = &json["terrains"][terrain][setting]["methods"][method];
                let rs = records(&json, terrain, setting, method);
                // Every set meets every trial, in (set, trial) order, each with an outcome.
                let ids: Vec<(u64, u64)> = rs
                    .iter()
                    .map(|r| (r["set"].as_u64().unwrap(), r["trial"].as_u64().unwrap()))
                    .collect();
                assert_eq!(ids, cells, "{terrain} {setting} {method}");
                assert_eq!(s["trial_count"].as_u64().unwrap() as usize, cells.len());
                let outcomes: u64 = s["outcomes"]
                    .as_object()
                    .unwrap()
                    .values()
                    .map(|v| v.as_u64().unwrap())
                    .sum();
                assert_eq!(outcomes as usize, cells.len());
                for r in rs {
                    assert_eq!(r["success"].as_bool().unwrap(), r["outcome"] == "success");
                }
                // The paired design: every arm's trial t starts and ends where the others' do.
                // Set 0's trial t is every set's trial t.
                let first = records(&json, terrain, "deployed", "ours");
                for (i, r) in rs.iter().enumerate() {
                    let f = &first[i % trials];
                    assert_eq!((&r["start"], &r["goal"]), (&f["start"], &f["goal"]));
                }
                // The metrics, recomputed from the records, inside their intervals.
                let mut keys = vec![
                    ("SR (%)", "sr_percent", "sr", 1),
                    ("PT (ms)", "pt_ms", "planning_ms", 2),
                    ("TL (m)", "tl_m", "length_m", 2),
                    ("CSR", "csr", "csr", 3),
                ];
                if *terrain == "A" {
                    keys.push(("MHD (m)", "mhd_m", "mhd_m", 3));
                } else {
                    assert!(s["mhd_m"].is_null(), "MHD only where demonstrations are");
                }
                for (label, key, field, digits) in keys {
                    let values: Vec<f64> = rs.iter().filter_map(|r| metric(r, field)).collect();
                    let stat = &s[key];
                    let m = mean(&values);
                    assert_eq!(stat["n"].as_u64().unwrap() as usize, values.len());
                    let got = stat["mean"].as_f64();
                    assert!(
                        got.zip(m)
                            .is_some_and(|(g, m)| (g - m).abs() <= 1e-9 * m.abs().max(1.0))
                            || got == m,
                        "{terrain} {setting} {method} {key}: {got:?} against {m:?}"
                    );
                    if key == "sr_percent" {
                        assert!(stat["low"].is_f64() && stat["high"].is_f64(), "{stat}");
                        let cell = row(&table, section, label, method)[column];
                        assert!(cell.contains(" ["), "SR with its interval: {cell}");
                    }
                    if let (Some(l), Some(h), Some(m)) =
                        (stat["low"].as_f64(), stat["high"].as_f64(), m)
                    {
                        assert!(
                            l <= m + 1e-9 && m <= h + 1e-9,
                            "{key}: {m} outside [{l}, {h}]"
                        );
                    }
                    let shown_cell = row(&table, section, label, method)[column];
                    assert!(
                        shown_cell.starts_with(&shown(m, digits)),
                        "{label} {method} on {terrain}: {shown_cell}"
                    );
                }
            }
            // Each pair's CSR difference, recomputed over the trials both succeeded.
            let diffs = json["terrains"][terrain][setting]["differences"]
                .as_array()
                .unwrap();
            assert_eq!(diffs.len(), 10, "every pair of five methods");
            for d in diffs {
                let (a, b) = (d["a"].as_str().unwrap(), d["b"].as_str().unwrap());
                let (ra, rb) = (
                    records(&json, terrain, setting, a),
                    records(&json, terrain, setting, b),
                );
                let both: Vec<(f64, f64)> = ra
                    .iter()
                    .zip(rb)
                    .filter_map(|(x, y)| metric(x, "csr").zip(metric(y, "csr")))
                    .collect();
                assert_eq!(d["both_succeeded"].as_u64().unwrap() as usize, both.len());
                let expected = (!both.is_empty()).then(|| {
                    let (sa, sb) = both
                        .iter()
                        .fold((0.0, 0.0), |(p, q), (x, y)| (p + x, q + y));
                    100.0 * (sa / sb - 1.0)
                });
                let got = d["csr_percent"]["estimate"].as_f64();
                assert!(
                    got.zip(expected).is_some_and(|(g, e)| (g - e).abs() < 1e-9) || got == expected,
                    "{terrain} {setting} {a} − {b}: {got:?} against {expected:?}"
                );
                let sr = |rs: &[Value]| {
                    mean(
                        &rs.iter()
                            .filter_map(|r| metric(r, "sr"))
                            .collect::<Vec<_>>(),
                    )
                    .unwrap()
                };
                let points = d["sr_points"]["estimate"].as_f64().unwrap();
                assert!((points - (sr(ra) - sr(rb))).abs() < 1e-9, "{d}");
                let shown_cell = row(&table, section, "CSR (%)", &format!("{a} − {b}"))[column];
                assert!(shown_cell.starts_with(&shown(got, 1)), "{shown_cell}");
            }
        }
    }
    // The geometric cost learns nothing: one run stands for every set.
    for terrain in TERRAINS {
        let rs = records(&json, terrain, "deployed", "geometric");
        let (s0, s1) = rs.split_at(trials);
        for (x, y) in s0.iter().zip(s1) {
            // The planning time is the wall clock's: equal only if one run was copied.
            assert_eq!(x["planning_ms"], y["planning_ms"]);
            assert_eq!(x["length_m"], y["length_m"]);
        }
    }
    // Training: each learning method once per set, its trace one value per iteration.
    let training = json["training"].as_array().unwrap();
    assert_eq!(training.len(), 4 * sets);
    for t in training {
        let n = t["iterations"].as_u64().unwrap() as usize;
        assert!(n > 0);
        assert_eq!(t["trace_log10_max_step"].as_array().unwrap().len(), n);
        assert!(t["seconds"].as_f64().unwrap() > 0.0);
    }
    // The sets are independent draws: ours learns another θ from each.
    let theta = |set: u64| {
        training
            .iter()
            .find(|t| t["method"] == "ours" && t["set"] == set)
            .unwrap()["parameters"]
            .clone()
    };
    assert_ne!(theta(0), theta(1));
    // ours+step learns one weight per state of its three step intervals.
    let k = 10; // [features] bins, the default
    let step = training
        .iter()
        .find(|t| t["method"] == "ours+step" && t["set"] == 0)
        .unwrap();
    assert_eq!(step["parameters"].as_array().unwrap().len(), 3 * k * k);
    assert_eq!(theta(0).as_array().unwrap().len(), k * k);
    // The learning curve: each count × each method.
    assert_eq!(json["learning_curve"].as_array().unwrap().len(), 2 * 5);
    // The method, trained on A, reaches the goal on A.
    let ours_a = &json["terrains"]["A"]["deployed"]["methods"]["ours"]["successes"];
    assert!(ours_a.as_u64().unwrap() >= 4, "{table}");

    // The same run as three shards, one thread each, at once, then merged.
    let shards: Vec<PathBuf> = (1..=3)
        .map(|i| dir.path().join(format!("shard{i}")))
        .collect();
    let runs: Vec<std::process::Child> = shards
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let shard = format!("{}/3", i + 1);
            std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
                .args([
                    "--config",
                    config.to_str().unwrap(),
                    "eval",
                    "--quick",
                    "--seed",
                    "3",
                ])
                .args(["--test-dem", test_dem.to_str().unwrap()])
                .args([
                    "--jobs",
                    "1",
                    "--shard",
                    &shard,
                    "--out-dir",
                    d.to_str().unwrap(),
                ])
                .env("RUST_LOG", "warn")
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for mut r in runs {
        assert!(r.wait().unwrap().success(), "a shard failed");
    }
    // A shard holds its own trials only.
    let (_, two) = outputs(&shards[1]);
    let ids: Vec<u64> = records(&two, "B", "deployed", "ours")
        .iter()
        .map(|r| r["trial"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [1, 1], "trial 1 of each set");
    let merged = dir.path().join("merged");
    let mut args = vec!["eval", "merge"];
    // In any order.
    for d in shards.iter().rev() {
        args.push(d.to_str().unwrap());
    }
    args.extend(["--out-dir", merged.to_str().unwrap()]);
    let stdout = ok(&args);
    assert!(stdout.contains("wrote"), "{stdout}");
    let (merged_table, m) = outputs(&merged);
    assert!(m["settings"]["shard"].is_null(), "a whole run again");
    assert_eq!(m["settings"], json["settings"]);
    assert_eq!(m["config"], json["config"]);
    for terrain in TERRAINS {
        for setting in SETTINGS {
            for method in METHODS {
                assert_eq!(
                    without_time(records(&m, terrain, setting, method)),
                    without_time(records(&json, terrain, setting, method)),
                    "{terrain} {setting} {method}: the merged shards' records"
                );
                let (x, y) = (
                    &m["terrains"][terrain][setting]["methods"][method],
                    &json["terrains"][terrain][setting]["methods"][method],
                );
                for k in ["sr_percent", "tl_m", "csr", "mhd_m", "outcomes"] {
                    assert_eq!(x[k], y[k], "{terrain} {setting} {method} {k}");
                }
            }
            let d = "differences";
            assert_eq!(
                m["terrains"][terrain][setting][d],
                json["terrains"][terrain][setting][d]
            );
        }
    }
    let merged_training = m["training"].as_array().unwrap();
    assert_eq!(merged_training.len(), training.len());
    for (t, u) in training.iter().zip(merged_training) {
        assert_eq!(t["parameters"], u["parameters"]);
    }
    let curve = |v: &Value| -> Vec<Value> {
        v["learning_curve"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| serde_json::json!([p["demos"], p["method"], p["csr"], p["mhd_m"]]))
            .collect()
    };
    assert_eq!(curve(&m), curve(&json));
    let csr_rows = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| l.starts_with("| CSR"))
            .map(String::from)
            .collect()
    };
    assert_eq!(csr_rows(&merged_table), csr_rows(&table));
    for p in &pictures {
        assert!(merged.join(p).exists(), "{p} copied from shard 1");
    }
    // A shard missing, or given twice, is named.
    let s = |i: usize| shards[i].to_str().unwrap();
    let elsewhere = dir.path().join("m2");
    let e = fails(&[
        "eval",
        "merge",
        s(0),
        s(2),
        "--out-dir",
        elsewhere.to_str().unwrap(),
    ]);
    assert!(e.contains("shard 2 of 3 is missing"), "{e}");
    let e = fails(&[
        "eval",
        "merge",
        s(0),
        s(1),
        s(1),
        s(2),
        "--out-dir",
        elsewhere.to_str().unwrap(),
    ]);
    assert!(e.contains("both shard 2/3"), "{e}");
    // A whole run is no shard, and a shard's folder is no place for the merge.
    let e = fails(&[
        "eval",
        "merge",
        out.to_str().unwrap(),
        "--out-dir",
        elsewhere.to_str().unwrap(),
    ]);
    assert!(e.contains("a whole run, not a shard"), "{e}");
    let e = fails(&["eval", "merge", s(0), s(1), s(2), "--out-dir", s(0)]);
    assert!(
        e.contains("results.json") && e.contains("give another"),
        "{e}"
    );
    // A shard's results altered: another version, another DEM, a count out of range.
    let altered = |name: &str, change: &dyn Fn(&mut Value)| -> String {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        let (_, mut v) = outputs(&shards[2]);
        change(&mut v);
        std::fs::write(d.join("results.json"), v.to_string()).unwrap();
        fails(&[
            "eval",
            "merge",
            s(0),
            s(1),
            d.to_str().unwrap(),
            "--out-dir",
            elsewhere.to_str().unwrap(),
        ])
    };
    let e = altered("version", &|v| v["ridgeline_version"] = "0.0.0".into());
    assert!(e.contains("written by ridgeline 0.0.0"), "{e}");
    let e = altered("dem", &|v| {
        v["terrains"]["jacksboro"]["surface_sha256"] = "00".into()
    });
    assert!(e.contains("other terrains (names or DEMs)"), "{e}");
    let e = altered("sets", &|v| v["settings"]["sets"] = 1_000_000_000u64.into());
    assert!(e.contains("--sets 1000000000 is out of range"), "{e}");
    let e = altered("seed", &|v| v["settings"]["seed"] = 4.into());
    assert!(e.contains("other settings (seed: 4 against 3)"), "{e}");
    assert!(!elsewhere.exists(), "nothing written by a refused merge");
}

#[test]
fn a_missing_test_dem_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = ridgeline(&[
        "eval",
        "--quick",
        "--test-dem",
        "/nonexistent/terrain.npy",
        "--out-dir",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/terrain.npy"), "{err}");
}

#[test]
fn a_test_dem_without_known_ground_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let dem = dir.path().join("nothing.asc");
    let mut text = String::from(
        "ncols 100\nnrows 100\nxllcorner 0\nyllcorner 0\ncellsize 0.1\nNODATA_value -9999\n",
    );
    for _ in 0..100 {
        text.push_str(&vec!["-9999"; 100].join(" "));
        text.push('\n');
    }
    std::fs::write(&dem, text).unwrap();
    // With the info log on, which names each training as it ends.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args([
            "eval",
            "--quick",
            "--test-dem",
            dem.to_str().unwrap(),
            "--out-dir",
            dir.path().join("out").to_str().unwrap(),
        ])
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("terrain nothing") && err.contains("known, passable ground"),
        "{err}"
    );
    // Refused while drawing the pairs, before any method is trained.
    assert!(!err.contains("trained on A"), "{err}");
}
