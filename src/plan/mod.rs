//! Planning: Reeds-Shepp curves, the cost-aware 2-D heuristic and the
//! risk-aware Hybrid A* of eq. 17, 18.

pub mod cost;
pub mod footprint;
pub mod hybrid_astar;
pub mod motion;
pub mod reeds_shepp;
pub mod replan;

/// A planar pose in the world frame (docs/file-formats.md, conventions): metres, yaw in radians
/// counter-clockwise from +x.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Pose {
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }
}

/// One pose of a planned path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// +1 driving forward, −1 in reverse.
    pub dir: i8,
}

/// A path as (x, y) points with their driving direction, for pictures.
pub fn trace(path: &[PathPose]) -> Vec<([f64; 2], i8)> {
    path.iter().map(|p| ([p.x, p.y], p.dir)).collect()
}

/// `angle` wrapped into (−π, π].
#[inline]
pub fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let a = angle.rem_euclid(TAU);
    if a > PI { a - TAU } else { a }
}

/// Append the poses of `piece` driven from `from`, every `step_m` at most
/// and exactly at its end, each with the piece's direction (the poses of a
/// path between its start and the piece's end).
pub fn append_piece(out: &mut Vec<PathPose>, from: Pose, piece: motion::Piece, step_m: f64) {
    let dir = piece.direction();
    piece.for_each_sample(from, step_m, |p, _| {
        out.push(PathPose {
            x: p.x,
            y: p.y,
            yaw: p.yaw,
            dir,
        })
    });
}

/// A path of poses every `step_m` along `pieces` driven one after the other from `start`.
pub fn path_of_pieces(start: Pose, pieces: &[motion::Piece], step_m: f64) -> Vec<PathPose> {
    let dir = pieces.first().map_or(1, |p| p.direction());
    let mut out = vec![PathPose {
        x: start.x,
        y: start.y,
        yaw: start.yaw,
        dir,
    }];
    let mut pose = start;
    for &piece in pieces {
        append_piece(&mut out, pose, piece, step_m);
        pose = piece.end(pose);
    }
    out
}
