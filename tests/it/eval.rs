//! `ridgeline eval --quick` end to end: every output written, every trial
//! accounted for, the table's numbers recomputed from the trial records,
//! a user DEM evaluated, the same seed giving the same trials.

use crate::common::cli;

use std::path::Path;

use serde_json::Value;

use cli::{ok, ridgeline, scenario_set};

const METHODS: [&str; 3] = ["ours", "MPL", "IOC"];

fn quick(out: &Path, test_dem: &Path) -> (String, Value) {
    let stdout = ok(&[
        "eval",
        "--quick",
        "--seed",
        "3",
        "--test-dem",
        test_dem.to_str().unwrap(),
        "--out-dir",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("evaluated in"), "{stdout}");
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(stdout.starts_with(&table), "stdout shows the table");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    (table, json)
}

fn mean_min(values: &[f64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    (Some(mean), values.iter().copied().reduce(f64::min))
}

fn shown(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.digits$}"))
}

/// The table's cells for a metric row and method: [mean, best] per terrain.
fn row<'a>(table: &'a str, metric: &str, method: &str) -> Vec<&'a str> {
    let prefix = format!("| {metric} | {method} |");
    let line = table
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("no row {prefix} in\n{table}"));
    line[prefix.len()..]
        .split('|')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .collect()
}

#[test]
fn quick_evaluation_is_complete_consistent_and_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    // A user DEM: scenario B written as a demonstration set.
    let set = scenario_set(dir.path(), "B");
    let test_dem = set.join("dem.npy");
    let out = dir.path().join("eval");
    let (table, json) = quick(&out, &test_dem);
    for f in [
        "table.md",
        "results.json",
        "fig6.png",
        "fig7.png",
        "scenario_A.png",
        "scenario_B.png",
        "scenario_C.png",
        "scenario_dem.png",
    ] {
        let len = std::fs::metadata(out.join(f))
            .unwrap_or_else(|_| panic!("{f} written"))
            .len();
        assert!(len > 1000, "{f}: {len} bytes");
    }
    let trials = json["settings"]["trials"].as_u64().unwrap() as usize;
    assert_eq!(trials, 3);
    let terrains = ["A", "B", "C", "dem"];
    for (column, terrain) in terrains.iter().enumerate() {
        for method in METHODS {
            let s = &json[*terrain][method];
            let records = s["trials"].as_array().unwrap();
            // Every trial accounted for, each with an outcome.
            assert_eq!(records.len(), trials, "{terrain} {method}");
            assert_eq!(s["trial_count"].as_u64().unwrap() as usize, trials);
            let outcomes: u64 = s["outcomes"]
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_u64().unwrap())
                .sum();
            assert_eq!(outcomes as usize, trials, "{terrain} {method}");
            let ids: Vec<u64> = records
                .iter()
                .map(|r| r["trial"].as_u64().unwrap())
                .collect();
            assert_eq!(ids, (0..trials as u64).collect::<Vec<_>>());
            // The metrics, recomputed from the records.
            let ok: Vec<&Value> = records
                .iter()
                .filter(|r| r["success"].as_bool().unwrap())
                .collect();
            for r in records {
                assert_eq!(
                    r["success"].as_bool().unwrap(),
                    r["outcome"] == "success",
                    "{r}"
                );
            }
            let sr = 100.0 * ok.len() as f64 / trials as f64;
            assert!((s["sr_percent"].as_f64().unwrap() - sr).abs() < 1e-9);
            let field = |rs: &[&Value], k: &str| -> Vec<f64> {
                rs.iter().filter_map(|r| r[k].as_f64()).collect()
            };
            let all: Vec<&Value> = records.iter().collect();
            let mut metrics = vec![
                ("PT (ms)", "pt_ms", field(&all, "planning_ms"), 2),
                ("TL (m)", "tl_m", field(&ok, "length_m"), 2),
                ("CSR", "csr", field(&ok, "csr"), 3),
            ];
            if *terrain == "A" {
                metrics.push(("MHD (m)", "mhd_m", field(&ok, "mhd_m"), 3));
            } else {
                assert!(s["mhd_m"].is_null(), "MHD only where demonstrations are");
            }
            assert_eq!(
                row(&table, "SR (%)", method)[2 * column],
                format!("{sr:.1}")
            );
            for (label, key, values, digits) in metrics {
                let (mean, best) = mean_min(&values);
                let stat = &s[key];
                assert_eq!(stat["n"].as_u64().unwrap() as usize, values.len());
                assert_eq!(stat["mean"].as_f64(), mean, "{terrain} {method} {key}");
                assert_eq!(stat["best"].as_f64(), best, "{terrain} {method} {key}");
                let cells = row(&table, label, method);
                assert_eq!(cells[2 * column], shown(mean, digits), "{label} {method}");
                assert_eq!(
                    cells[2 * column + 1],
                    shown(best, digits),
                    "{label} {method}"
                );
            }
        }
    }
    // Training: one record per method, its trace one value per iteration.
    let training = json["training"].as_array().unwrap();
    assert_eq!(training.len(), 3);
    for t in training {
        let n = t["iterations"].as_u64().unwrap() as usize;
        assert!(n > 0);
        assert_eq!(t["trace_log10_max_step"].as_array().unwrap().len(), n);
        assert!(t["seconds"].as_f64().unwrap() > 0.0);
        assert!(table.contains(&format!("| {} | ", t["method"].as_str().unwrap())));
    }
    // The learning curve: each count × each method.
    let curve = json["learning_curve"].as_array().unwrap();
    assert_eq!(curve.len(), 2 * 3);
    // The method, trained on A, reaches the goal on A.
    assert!(
        json["A"]["ours"]["successes"].as_u64().unwrap() >= 2,
        "{table}"
    );

    // The same seed, the same trials (planning times aside).
    let again = dir.path().join("again");
    let (_, json2) = quick(&again, &test_dem);
    for terrain in terrains {
        for method in METHODS {
            let a = json[terrain][method]["trials"].as_array().unwrap();
            let b = json2[terrain][method]["trials"].as_array().unwrap();
            for (x, y) in a.iter().zip(b) {
                for k in ["start", "goal", "outcome", "length_m", "csr", "mhd_m"] {
                    assert_eq!(x[k], y[k], "{terrain} {method} trial {} {k}", x["trial"]);
                }
            }
        }
    }
    for (t, u) in training.iter().zip(json2["training"].as_array().unwrap()) {
        assert_eq!(t["parameters"], u["parameters"]);
    }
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
