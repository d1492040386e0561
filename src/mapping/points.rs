//! One LiDAR frame to world points: each point from the sensor through the
//! mounting to the base and from the base to the world with the base's
//! pose at its column's time stamp (deskewing: the robot moves and turns
//! during a 100 ms sweep), filtered, with its height variance.

use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::Frame;

use crate::config::MappingConfig;
use crate::mapping::pose::PoseTrack;

/// A point in the world with the variance of its height (m, m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldPoint {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub variance_m2: f64,
}

/// What became of a frame's pixels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PointStats {
    /// Pixels with a return in valid columns.
    pub returns: u64,
    pub kept: u64,
    /// Nearer than `min_range_m` or farther than `max_range_m`.
    pub out_of_range: u64,
    /// Inside the robot's body box.
    pub body: u64,
    /// Higher than `max_height_above_base_m` above the base (base frame).
    pub too_high: u64,
    /// In columns whose time has no pose.
    pub no_pose: u64,
}

/// How the sweep's motion is handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deskew {
    /// Each column with the pose at its own time stamp.
    PerColumn,
    /// Every column with the pose at the frame's first valid column (what a
    /// mapper that ignores the sweep does; for comparison).
    Off,
}

/// The points of `frame` into `out` (cleared; its capacity is kept, so a
/// buffer of a frame's size allocates nothing). `mounting` is base ←
/// sensor; `poses` the base's poses on the LiDAR's clock.
pub fn frame_points(
    frame: &Frame,
    mounting: &Transform,
    poses: &PoseTrack,
    deskew: Deskew,
    config: &MappingConfig,
    out: &mut Vec<WorldPoint>,
) -> PointStats {
    out.clear();
    let mut stats = PointStats::default();
    let (rows, cols) = (frame.rows, frame.cols);
    let (min_mm, max_mm) = (config.min_range_m * 1e3, config.max_range_m * 1e3);
    let (lo, hi) = (config.body_min_m, config.body_max_m);
    let fixed = frame
        .column_valid
        .iter()
        .position(|&v| v)
        .and_then(|v| poses.at(frame.column_ts_ns[v]));
    for v in 0..cols {
        if !frame.column_valid[v] {
            continue;
        }
        let pose = match deskew {
            Deskew::PerColumn => poses.at(frame.column_ts_ns[v]),
            Deskew::Off => fixed,
        };
        let column_returns = (0..rows)
            .filter(|&u| frame.range_mm[u * cols + v] != 0)
            .count() as u64;
        stats.returns += column_returns;
        let Some((base, pose_var)) = pose else {
            stats.no_pose += column_returns;
            continue;
        };
        let pose_var = if config.use_pose_variance {
            pose_var
        } else {
            0.0
        };
        for u in 0..rows {
            let i = u * cols + v;
            let range_mm = frame.range_mm[i];
            if range_mm == 0 {
                continue;
            }
            let r = range_mm as f64;
            if r < min_mm || r > max_mm {
                stats.out_of_range += 1;
                continue;
            }
            let p = frame.xyz[i].map(f64::from);
            let b = mounting.apply(p);
            if (0..3).all(|k| b[k] >= lo[k] && b[k] <= hi[k]) {
                stats.body += 1;
                continue;
            }
            // Above the base in the base's own frame: on a slope the ground
            // ahead rises with the robot and stays ground.
            if b[2] > config.max_height_above_base_m {
                stats.too_high += 1;
                continue;
            }
            let w = base.apply(b);
            let sigma = config.range_noise_m + config.range_noise_per_m * r * 1e-3;
            out.push(WorldPoint {
                x: w[0],
                y: w[1],
                z: w[2],
                variance_m2: sigma * sigma + pose_var,
            });
            stats.kept += 1;
        }
    }
    stats
}
