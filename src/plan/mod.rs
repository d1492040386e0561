//! Planning: Reeds-Shepp curves, the cost-aware 2-D heuristic and the
//! risk-aware Hybrid A* of eq. 17, 18.

pub mod cost;
pub mod footprint;
pub mod hybrid_astar;
pub mod motion;
pub mod reeds_shepp;

/// A planar pose in the world frame (DESIGN.md §3): metres, yaw in radians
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

/// `angle` wrapped into (−π, π].
#[inline]
pub fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let a = angle.rem_euclid(TAU);
    if a > PI { a - TAU } else { a }
}
