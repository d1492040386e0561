//! Planned paths as CSV: header `x,y,yaw,dir` (m, m, rad in the world frame;
//! dir +1 forward, −1 reverse), one pose per line.

use std::path::Path;

use super::csv::{CsvError, read_table, write_table};
use crate::plan::PathPose;

const PATH_COLUMNS: [&str; 4] = ["x", "y", "yaw", "dir"];

pub fn write_path_csv(path: &Path, poses: &[PathPose]) -> Result<(), CsvError> {
    write_table(
        path,
        PATH_COLUMNS,
        poses.iter().map(|p| [p.x, p.y, p.yaw, p.dir as f64]),
    )
}

/// Read a path CSV; `dir` must be 1 or −1 and there must be at least two poses.
pub fn read_path_csv(path: &Path) -> Result<Vec<PathPose>, CsvError> {
    let rows = read_table(path, PATH_COLUMNS)?;
    let err = |line: usize, what: String| CsvError::Line {
        path: path.display().to_string(),
        line,
        what,
    };
    if rows.len() < 2 {
        return Err(err(
            rows.first().map_or(1, |r| r.0),
            format!("{} pose(s); a path needs at least 2", rows.len()),
        ));
    }
    rows.into_iter()
        .map(|(line, [x, y, yaw, dir])| {
            let dir = match dir {
                1.0 => 1,
                -1.0 => -1,
                _ => {
                    return Err(err(
                        line,
                        format!("dir = {dir}, expected 1 (forward) or -1 (reverse)"),
                    ));
                }
            };
            Ok(PathPose { x, y, yaw, dir })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_rows() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("path.csv");
        let poses = [
            PathPose {
                x: 0.1,
                y: 1.0 / 3.0,
                yaw: -3.0,
                dir: 1,
            },
            PathPose {
                x: 0.2,
                y: 0.4,
                yaw: 3.1,
                dir: -1,
            },
        ];
        write_path_csv(&file, &poses).unwrap();
        assert_eq!(read_path_csv(&file).unwrap(), poses);
        for (text, needle) in [
            ("x,y,yaw\n", "header"),
            ("x,y,yaw,dir\n0,0,0,1\n0,0,0,0\n", "line 3: dir = 0"),
            ("x,y,yaw,dir\n0,0,0,1\n", "at least 2"),
            ("x,y,yaw,dir\n0,0,inf,1\n1,1,1,1\n", "yaw = 'inf'"),
        ] {
            std::fs::write(&file, text).unwrap();
            let e = read_path_csv(&file).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("path.csv"), "{e}");
        }
    }
}
