//! Demonstration sets (DESIGN.md §5): a folder with the DEM (`dem.npy` +
//! `dem.json`), `meta.json`, and one CSV per demonstration with header
//! `t,x,y,yaw` (s, m, m, rad; world frame).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::RobotConfig;
use crate::sim::demonstrator::DemoPose;
use crate::sim::scenario::{Region, ScenarioName};

/// The header every demonstration CSV starts with.
pub const DEMO_HEADER: &str = "t,x,y,yaw";

#[derive(Debug, Error)]
pub enum DemoFileError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
    #[error("{path}: line {line}: {what}")]
    Line {
        path: String,
        line: usize,
        what: String,
    },
    #[error("{path}: {what}")]
    Meta { path: String, what: String },
}

/// `meta.json` of a demonstration set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetMeta {
    /// Which generated scenario, if the set is simulated.
    pub scenario: Option<ScenarioName>,
    /// Seed of the generated scenario and demonstrations.
    pub seed: Option<u64>,
    /// The DEM file of the set, relative to the set folder.
    pub dem: String,
    /// Demonstration files, relative to the set folder, in order.
    pub demos: Vec<String>,
    /// The robot the demonstrations were driven with.
    pub robot: RobotConfig,
    pub start_region: Region,
    pub goal_region: Region,
}

impl SetMeta {
    pub fn load(path: &Path) -> Result<Self, DemoFileError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|cause| DemoFileError::Read {
            path: p.clone(),
            cause,
        })?;
        serde_json::from_str(&text).map_err(|e| DemoFileError::Meta {
            path: p,
            what: e.to_string(),
        })
    }

    pub fn save(&self, path: &Path) -> Result<(), DemoFileError> {
        let text = serde_json::to_string_pretty(self).expect("meta serialises") + "\n";
        std::fs::write(path, text).map_err(|cause| DemoFileError::Write {
            path: path.display().to_string(),
            cause,
        })
    }
}

/// The file name of demonstration `index` in a set.
pub fn demo_file_name(index: usize) -> String {
    format!("demo-{index:03}.csv")
}

/// Write one demonstration as CSV. Values are printed with enough digits to read back exactly.
pub fn write_demo_csv(path: &Path, poses: &[DemoPose]) -> Result<(), DemoFileError> {
    let mut text = String::with_capacity(poses.len() * 48);
    text.push_str(DEMO_HEADER);
    text.push('\n');
    for p in poses {
        writeln!(text, "{},{},{},{}", p.t, p.x, p.y, p.yaw).expect("writing to a String");
    }
    std::fs::write(path, text).map_err(|cause| DemoFileError::Write {
        path: path.display().to_string(),
        cause,
    })
}

/// Read one demonstration CSV: header `t,x,y,yaw`, finite numbers, time
/// strictly increasing. Errors name the file and line.
pub fn read_demo_csv(path: &Path) -> Result<Vec<DemoPose>, DemoFileError> {
    read_demo_csv_lines(path).map(|(poses, _)| poses)
}

/// [`read_demo_csv`], with the file line (1-based) of every pose, so later
/// errors can name the line too.
pub fn read_demo_csv_lines(path: &Path) -> Result<(Vec<DemoPose>, Vec<usize>), DemoFileError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|cause| DemoFileError::Read {
        path: p.clone(),
        cause,
    })?;
    let err = |line: usize, what: String| DemoFileError::Line {
        path: p.clone(),
        line,
        what,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim().replace(' ', "") == DEMO_HEADER => {}
        Some((_, h)) => return Err(err(1, format!("header is '{h}', expected '{DEMO_HEADER}'"))),
        None => {
            return Err(err(
                1,
                format!("file is empty, expected header '{DEMO_HEADER}'"),
            ));
        }
    }
    let mut poses: Vec<DemoPose> = Vec::new();
    let mut line_numbers = Vec::new();
    for (n, line) in lines {
        let line_no = n + 1;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 4 {
            return Err(err(
                line_no,
                format!("{} fields, expected 4 (t,x,y,yaw)", fields.len()),
            ));
        }
        let mut v = [0.0; 4];
        for (i, (f, name)) in fields.iter().zip(["t", "x", "y", "yaw"]).enumerate() {
            v[i] = f
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(line_no, format!("{name} = '{f}' is not a finite number")))?;
        }
        if let Some(prev) = poses.last() {
            if v[0] <= prev.t {
                return Err(err(
                    line_no,
                    format!("time {} s does not increase (previous {} s)", v[0], prev.t),
                ));
            }
        }
        poses.push(DemoPose {
            t: v[0],
            x: v[1],
            y: v[2],
            yaw: v[3],
        });
        line_numbers.push(line_no);
    }
    Ok((poses, line_numbers))
}

/// The demonstration files of a set folder, from its `meta.json`.
pub fn demo_paths(set_dir: &Path, meta: &SetMeta) -> Vec<PathBuf> {
    meta.demos.iter().map(|d| set_dir.join(d)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trips_exactly_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demo-000.csv");
        let poses = vec![
            DemoPose {
                t: 0.0,
                x: 1.0 / 3.0,
                y: 2.5,
                yaw: -0.1,
            },
            DemoPose {
                t: 0.1,
                x: 0.4,
                y: 2.6,
                yaw: 3.0,
            },
        ];
        write_demo_csv(&path, &poses).unwrap();
        assert_eq!(read_demo_csv(&path).unwrap(), poses);

        for (text, needle) in [
            ("t,x,y\n", "header"),
            ("t,x,y,yaw\n0,1,2,3\n0,1,2,3\n", "line 3"),
            ("t,x,y,yaw\n0,1,NaN,3\n", "y = 'NaN'"),
            ("t,x,y,yaw\n0,1,2\n", "3 fields"),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = read_demo_csv(&path).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("demo-000.csv"), "{e}");
        }
    }
}
