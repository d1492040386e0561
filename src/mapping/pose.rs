//! The base's poses over time (from the INS), interpolated at any column's
//! time stamp: what deskewing a LiDAR sweep needs.

use std::collections::VecDeque;

use ridgeline_hal::geometry::Transform;

/// A pose of the base in the world (docs/file-formats.md, conventions), stamped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    /// Time (ns), on the LiDAR's clock.
    pub t_ns: u64,
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (rad; REP-103).
    pub rpy_rad: [f64; 3],
    /// Standard deviation of the position (m; 0 where unknown).
    pub position_std_m: f64,
}

/// The last poses, in time order, in a buffer of fixed capacity allocated
/// once: a new pose beyond the capacity pushes the oldest out.
#[derive(Debug, Clone)]
pub struct PoseTrack {
    poses: VecDeque<StampedPose>,
    capacity: usize,
    tolerance_ns: u64,
    max_gap_ns: u64,
}

/// Positions farther than this from the world origin are refused (m): far
/// beyond any drive, and where f64 keeps less than a micrometre.
pub const MAX_POSITION_M: f64 = 1e7;

/// Why a pose was not taken.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("a pose with a non-finite value: {0:?}")]
    NotFinite(StampedPose),
    #[error(
        "a pose at {got} ns, older than the last one ({last} ns): poses must come in time order"
    )]
    OutOfOrder { got: u64, last: u64 },
    #[error("a pose at {0:?} m, more than 1e7 m from the world origin: is the datum set?")]
    Far([f64; 3]),
}

impl PoseTrack {
    /// Room for `capacity` poses; a time is interpolated between two poses
    /// at most `max_gap_ns` apart, or held from the nearest one within
    /// `tolerance_ns`.
    pub fn new(capacity: usize, tolerance_ns: u64, max_gap_ns: u64) -> Self {
        let capacity = capacity.max(2);
        Self {
            poses: VecDeque::with_capacity(capacity),
            capacity,
            tolerance_ns,
            max_gap_ns,
        }
    }

    /// Room for `capacity` poses, with `[mapping]`'s tolerance and gap.
    pub fn from_config(capacity: usize, m: &crate::config::MappingConfig) -> Self {
        Self::new(
            capacity,
            (m.pose_tolerance_ms * 1e6) as u64,
            (m.pose_max_gap_ms * 1e6) as u64,
        )
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    pub fn latest(&self) -> Option<&StampedPose> {
        self.poses.back()
    }

    pub fn clear(&mut self) {
        self.poses.clear();
    }

    /// Add the newest pose. A pose at the same time as the last replaces it.
    pub fn push(&mut self, pose: StampedPose) -> Result<(), PoseError> {
        let finite = pose
            .position_m
            .iter()
            .chain(&pose.rpy_rad)
            .all(|v| v.is_finite())
            && pose.position_std_m.is_finite();
        if !finite {
            return Err(PoseError::NotFinite(pose));
        }
        if pose.position_m.iter().any(|v| v.abs() > MAX_POSITION_M) {
            return Err(PoseError::Far(pose.position_m));
        }
        if let Some(last) = self.poses.back() {
            if pose.t_ns < last.t_ns {
                return Err(PoseError::OutOfOrder {
                    got: pose.t_ns,
                    last: last.t_ns,
                });
            }
            if pose.t_ns == last.t_ns {
                self.poses.pop_back();
            }
        }
        if self.poses.len() == self.capacity {
            self.poses.pop_front();
        }
        self.poses.push_back(pose);
        Ok(())
    }

    /// The base's pose at `t_ns` (world ← base) and its position variance
    /// (m²): position linear between the poses around it, each angle along
    /// the shorter way; held from the nearest pose within the tolerance
    /// outside them; `None` beyond, and across a gap wider than the
    /// largest allowed.
    pub fn at(&self, t_ns: u64) -> Option<(Transform, f64)> {
        let (first, last) = (self.poses.front()?, self.poses.back()?);
        let pose = |p: &StampedPose| {
            (
                Transform::from_rpy(p.position_m, p.rpy_rad),
                p.position_std_m * p.position_std_m,
            )
        };
        if t_ns <= first.t_ns {
            return (first.t_ns - t_ns <= self.tolerance_ns).then(|| pose(first));
        }
        if t_ns >= last.t_ns {
            return (t_ns - last.t_ns <= self.tolerance_ns).then(|| pose(last));
        }
        let after = self.poses.partition_point(|p| p.t_ns <= t_ns);
        let (a, b) = (&self.poses[after - 1], &self.poses[after]);
        if b.t_ns - a.t_ns > self.max_gap_ns {
            return None;
        }
        let s = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
        let lerp = |x: f64, y: f64| x + s * (y - x);
        let angle = |x: f64, y: f64| {
            let d = (y - x + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            x + s * d
        };
        let position = [0, 1, 2].map(|k| lerp(a.position_m[k], b.position_m[k]));
        let rpy = [0, 1, 2].map(|k| angle(a.rpy_rad[k], b.rpy_rad[k]));
        let std = lerp(a.position_std_m, b.position_std_m);
        Some((Transform::from_rpy(position, rpy), std * std))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t_ms: u64, x: f64, yaw: f64) -> StampedPose {
        StampedPose {
            t_ns: t_ms * 1_000_000,
            position_m: [x, 0.0, 0.0],
            rpy_rad: [0.0, 0.0, yaw],
            position_std_m: 0.01,
        }
    }

    #[test]
    fn interpolates_between_and_holds_within_the_tolerance() {
        let mut track = PoseTrack::new(4, 20_000_000, 150_000_000);
        track.push(pose(0, 0.0, 3.1)).unwrap();
        track.push(pose(100, 1.0, -3.1)).unwrap();
        let (mid, var) = track.at(50_000_000).unwrap();
        assert!((mid.position_m[0] - 0.5).abs() < 1e-12);
        assert!((var - 1e-4).abs() < 1e-12);
        // Across ±π the short way: through π, not through 0.
        let x = mid.rotate([1.0, 0.0, 0.0]);
        assert!((x[0] + 1.0).abs() < 1e-3, "{x:?}");
        assert!(track.at(115_000_000).is_some());
        assert!(track.at(125_000_000).is_none());
        // Across a dropout wider than the gap: unknown.
        track.push(pose(400, 2.0, 0.0)).unwrap();
        assert!(track.at(300_000_000).is_none());
        assert!(track.at(400_000_000).is_some());
        assert!(matches!(
            track.push(pose(500, 2e7, 0.0)),
            Err(PoseError::Far(_))
        ));
        // The capacity is kept: the oldest pose goes.
        for k in 5..9 {
            track.push(pose(100 * k, k as f64, 0.0)).unwrap();
        }
        assert_eq!(track.len(), 4);
        assert!(track.at(50_000_000).is_none());
        // Bad poses are refused with the reason.
        assert!(matches!(
            track.push(pose(10, 0.0, 0.0)),
            Err(PoseError::OutOfOrder { .. })
        ));
        assert!(matches!(
            track.push(pose(1900, f64::NAN, 0.0)),
            Err(PoseError::NotFinite(_))
        ));
    }
}
