//! Demonstration sets (docs/file-formats.md): a folder with the DEM (`dem.npy` +
//! `dem.json`), `meta.json`, and one CSV per demonstration with header
//! `t,x,y,yaw` (s, m, m, rad; world frame).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::csv::{CsvError, read_header, read_table, write_table};
use crate::config::RobotConfig;
use crate::domain::DemoPose;
use crate::domain::{Region, ScenarioName};

#[derive(Debug, Error)]
pub enum DemoFileError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
    #[error(transparent)]
    Csv(#[from] CsvError),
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
    /// Recordings begun and not finished (a crash, a power loss): their
    /// poses stay in `<name>.part`, never read as demonstrations.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub incomplete: Vec<String>,
    /// Where the world frame is (WGS84 latitude, longitude °, altitude m)
    /// for a recorded set: every recording into it shares that frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub datum: Option<[f64; 3]>,
}

impl SetMeta {
    pub fn load(path: &Path) -> Result<Self, DemoFileError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|cause| DemoFileError::Read {
            path: p.clone(),
            cause,
        })?;
        let meta: Self = serde_json::from_str(&text).map_err(|e| DemoFileError::Meta {
            path: p.clone(),
            what: e.to_string(),
        })?;
        meta.check_names()
            .map_err(|what| DemoFileError::Meta { path: p, what })?;
        Ok(meta)
    }

    /// The files the meta names are the set's own: relative to its folder
    /// and inside it (no `..`, no absolute path), each named once.
    pub fn check_names(&self) -> Result<(), String> {
        use std::path::Component;
        let mut seen: Vec<(PathBuf, &str)> = Vec::new();
        let named = std::iter::once(("dem", &self.dem))
            .filter(|(_, d)| !d.is_empty())
            .chain(self.demos.iter().map(|d| ("demos", d)))
            .chain(self.incomplete.iter().map(|d| ("incomplete", d)));
        for (key, name) in named {
            let path = Path::new(name);
            let own = !name.is_empty()
                && path
                    .components()
                    .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
            if !own {
                return Err(format!(
                    "{key} lists {name:?}, which is not a file of the set: name its files relative to the set's folder, inside it"
                ));
            }
            let clean: PathBuf = path
                .components()
                .filter(|c| *c != Component::CurDir)
                .collect();
            if let Some((_, first)) = seen.iter().find(|(p, _)| *p == clean) {
                return Err(format!(
                    "{key} lists {name:?} again ({first} names it already): each file of a set is listed once"
                ));
            }
            seen.push((clean, key));
        }
        Ok(())
    }

    /// Write it so that a crash leaves the old meta or the new, never half
    /// of one ([`super::AtomicFile`]).
    pub fn save(&self, path: &Path) -> Result<(), DemoFileError> {
        super::write_json(path, self).map_err(|cause| DemoFileError::Write {
            path: path.display().to_string(),
            cause,
        })
    }
}

/// The file `name` of the set in `dir`, as [`SetMeta::check_names`]
/// allows it, and where it is: inside the set's folder also through
/// symlinks (a set names none of the machine's other files).
pub fn set_file(dir: &Path, name: &str) -> Result<PathBuf, DemoFileError> {
    let path = dir.join(name);
    let inside = match (std::fs::canonicalize(dir), std::fs::canonicalize(&path)) {
        (Ok(d), Ok(p)) => p.starts_with(&d),
        // Missing: reading it says so.
        _ => true,
    };
    if inside {
        Ok(path)
    } else {
        Err(DemoFileError::Meta {
            path: path.display().to_string(),
            what: "a link out of the set's folder: a set's files are inside it".into(),
        })
    }
}

/// The file name of demonstration `index` in a set.
pub fn demo_file_name(index: usize) -> String {
    format!("demo-{index:03}.csv")
}

/// The columns of a demonstration CSV.
const DEMO_COLUMNS: [&str; 4] = ["t", "x", "y", "yaw"];

/// Write one demonstration as CSV. Values are printed with enough digits to read back exactly.
pub fn write_demo_csv(path: &Path, poses: &[DemoPose]) -> Result<(), DemoFileError> {
    Ok(write_table(
        path,
        DEMO_COLUMNS,
        poses.iter().map(|p| [p.t, p.x, p.y, p.yaw]),
    )?)
}

/// Read one demonstration CSV: header `t,x,y,yaw`, finite numbers, time
/// strictly increasing. Errors name the file and line.
pub fn read_demo_csv(path: &Path) -> Result<Vec<DemoPose>, DemoFileError> {
    read_demo_csv_lines(path).map(|(poses, _)| poses)
}

/// [`read_demo_csv`], with the file line (1-based) of every pose, so later
/// errors can name the line too.
pub fn read_demo_csv_lines(path: &Path) -> Result<(Vec<DemoPose>, Vec<usize>), DemoFileError> {
    let rows = read_table(path, DEMO_COLUMNS)?;
    let mut poses: Vec<DemoPose> = Vec::with_capacity(rows.len());
    let mut line_numbers = Vec::with_capacity(rows.len());
    for (line, [t, x, y, yaw]) in rows {
        if let Some(prev) = poses.last()
            && t <= prev.t
        {
            return Err(CsvError::Line {
                path: path.display().to_string(),
                line,
                what: format!("time {t} s does not increase (previous {} s)", prev.t),
            }
            .into());
        }
        poses.push(DemoPose { t, x, y, yaw });
        line_numbers.push(line);
    }
    Ok((poses, line_numbers))
}

/// A drive's trajectory: a demonstration CSV (`t,x,y,yaw`) or a run
/// that `ridgeline track` wrote (`t,x,y,yaw,v,omega`; the speeds are not
/// needed). Times must increase.
pub fn read_trajectory_csv(path: &Path) -> Result<Vec<DemoPose>, DemoFileError> {
    let header = read_header(path)?;
    if header != "t,x,y,yaw,v,omega" {
        return read_demo_csv(path);
    }
    let mut poses: Vec<DemoPose> = Vec::new();
    for (line, [t, x, y, yaw, _, _]) in read_table(path, ["t", "x", "y", "yaw", "v", "omega"])? {
        if poses.last().is_some_and(|p| t <= p.t) {
            return Err(CsvError::Line {
                path: path.display().to_string(),
                line,
                what: format!("time {t} s does not increase"),
            }
            .into());
        }
        poses.push(DemoPose { t, x, y, yaw });
    }
    Ok(poses)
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
