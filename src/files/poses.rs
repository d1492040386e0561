//! A drive's poses as CSV, for `ridgeline map`: `t,x,y,yaw`, or
//! `t,x,y,z,roll,pitch,yaw` from an INS (s on the LiDAR's clock, m, rad;
//! world frame of docs/file-formats.md, conventions). With four columns the base is taken as
//! level at z = 0, right for flat ground only.

use std::path::Path;

use crate::files::csv::{CsvError, read_header, read_table};
use crate::mapping::pose::StampedPose;

const SHORT: [&str; 4] = ["t", "x", "y", "yaw"];
const FULL: [&str; 7] = ["t", "x", "y", "z", "roll", "pitch", "yaw"];

/// Read the poses; times must be non-negative and increase. Errors name
/// the file and line.
pub fn read_poses_csv(path: &Path) -> Result<Vec<StampedPose>, CsvError> {
    let p = path.display().to_string();
    let header = read_header(path)?;
    let rows: Vec<(usize, [f64; 7])> = if header == FULL.join(",") {
        read_table(path, FULL)?
    } else {
        read_table(path, SHORT)?
            .into_iter()
            .map(|(line, [t, x, y, yaw])| (line, [t, x, y, 0.0, 0.0, 0.0, yaw]))
            .collect()
    };
    let mut poses: Vec<StampedPose> = Vec::with_capacity(rows.len());
    for (line, [t, x, y, z, roll, pitch, yaw]) in rows {
        let bad = |what: String| CsvError::Line {
            path: p.clone(),
            line,
            what,
        };
        // u64 nanoseconds hold 584 years.
        if !(0.0..=1.8e10).contains(&t) {
            return Err(bad(format!("time {t} s is not between 0 and 1.8e10 s")));
        }
        let limit = crate::mapping::pose::MAX_POSITION_M;
        if [x, y, z].iter().any(|v| v.abs() > limit) {
            return Err(bad(format!(
                "position ({x}, {y}, {z}) m is more than {limit} m from the world origin"
            )));
        }
        let t_ns = (t * 1e9).round() as u64;
        if poses.last().is_some_and(|prev| t_ns <= prev.t_ns) {
            return Err(bad(format!("time {t} s does not increase")));
        }
        poses.push(StampedPose {
            t_ns,
            position_m: [x, y, z],
            rpy_rad: [roll, pitch, yaw],
            position_std_m: 0.0,
        });
    }
    if poses.is_empty() {
        return Err(CsvError::Line {
            path: p,
            line: 1,
            what: "no poses".into(),
        });
    }
    Ok(poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_layouts_read_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let short = dir.path().join("short.csv");
        std::fs::write(&short, "t,x,y,yaw\n0.0,1,2,0.5\n0.1,1.1,2,0.5\n").unwrap();
        let p = read_poses_csv(&short).unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p[1].t_ns, 100_000_000);
        assert_eq!(p[1].position_m, [1.1, 2.0, 0.0]);
        let full = dir.path().join("full.csv");
        std::fs::write(&full, "t,x,y,z,roll,pitch,yaw\n0.5,1,2,3,0.1,0.2,0.3\n").unwrap();
        let p = read_poses_csv(&full).unwrap();
        assert_eq!((p[0].position_m[2], p[0].rpy_rad), (3.0, [0.1, 0.2, 0.3]));
        let back = dir.path().join("back.csv");
        std::fs::write(&back, "t,x,y,yaw\n0.2,1,2,0\n0.1,1,2,0\n").unwrap();
        let e = read_poses_csv(&back).unwrap_err().to_string();
        assert!(
            e.contains("line 3") && e.contains("does not increase"),
            "{e}"
        );
        let wrong = dir.path().join("wrong.csv");
        std::fs::write(&wrong, "time,x,y\n").unwrap();
        let far = dir.path().join("far.csv");
        std::fs::write(&far, "t,x,y,yaw\n0,0,0,0\n1,1e15,1e15,0\n").unwrap();
        let e = read_poses_csv(&far).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("world origin"), "{e}");
        let late = dir.path().join("late.csv");
        std::fs::write(&late, "t,x,y,yaw\n1e300,0,0,0\n").unwrap();
        assert!(
            read_poses_csv(&late)
                .unwrap_err()
                .to_string()
                .contains("1.8e10")
        );
        assert!(
            read_poses_csv(&wrong)
                .unwrap_err()
                .to_string()
                .contains("header")
        );
    }
}
