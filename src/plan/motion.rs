//! Motion along one piece of a path: a straight, an arc of constant
//! curvature, or a turn in place. The one integration of the planner, used by
//! the motion primitives, the Reeds-Shepp shots and the path output.

use super::{Pose, wrap_angle};

/// One piece of constant curvature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// Signed curvature (1/m): positive turns left (counter-clockwise when
    /// driving forward), 0 is straight.
    pub curvature_per_m: f64,
    /// Signed arc length (m): negative drives in reverse.
    pub length_m: f64,
    /// Heading change of a turn in place (rad, counter-clockwise); only when
    /// `length_m` is 0.
    pub turn_rad: f64,
}

impl Piece {
    pub const fn arc(curvature_per_m: f64, length_m: f64) -> Self {
        Self {
            curvature_per_m,
            length_m,
            turn_rad: 0.0,
        }
    }

    pub const fn turn_in_place(turn_rad: f64) -> Self {
        Self {
            curvature_per_m: 0.0,
            length_m: 0.0,
            turn_rad,
        }
    }

    /// +1 forward, −1 reverse (a turn in place counts as forward).
    pub fn direction(&self) -> i8 {
        if self.length_m < 0.0 { -1 } else { 1 }
    }

    /// The pose after driving `s` metres of this piece (signed like
    /// `length_m`) from `pose`, by the exact arc formula.
    pub fn advance(&self, pose: Pose, s: f64) -> Pose {
        let k = self.curvature_per_m;
        if self.length_m == 0.0 {
            let fraction = if self.turn_rad == 0.0 { 0.0 } else { 1.0 };
            return Pose::new(
                pose.x,
                pose.y,
                wrap_angle(pose.yaw + fraction * self.turn_rad),
            );
        }
        let (sin0, cos0) = pose.yaw.sin_cos();
        let yaw = pose.yaw + k * s;
        if k.abs() < 1e-12 {
            return Pose::new(pose.x + s * cos0, pose.y + s * sin0, wrap_angle(pose.yaw));
        }
        let (sin1, cos1) = yaw.sin_cos();
        Pose::new(
            pose.x + (sin1 - sin0) / k,
            pose.y + (cos0 - cos1) / k,
            wrap_angle(yaw),
        )
    }

    /// The pose at the end of the piece.
    pub fn end(&self, pose: Pose) -> Pose {
        self.advance(pose, self.length_m)
    }

    /// Calls `f(pose, travelled_m)` at every `step_m` of |length| along the
    /// piece after its start, the last call exactly at its end (a turn in
    /// place: one call at its end). `travelled_m` is the unsigned distance
    /// since the previous call. Allocation-free; the samples use a rotation
    /// recurrence (two multiplications per step) and the end the exact
    /// formula, so the end is exact whatever the step.
    pub fn for_each_sample(&self, pose: Pose, step_m: f64, mut f: impl FnMut(Pose, f64)) {
        let length = self.length_m.abs();
        if length == 0.0 {
            f(self.end(pose), 0.0);
            return;
        }
        let n = (length / step_m).ceil().max(1.0) as usize;
        let h = self.length_m / n as f64; // signed step
        let k = self.curvature_per_m;
        // Displacement of one step in the frame of the heading at its start,
        // and the heading's rotation per step.
        let dtheta = k * h;
        let (local_x, local_y) = if k.abs() < 1e-12 {
            (h, 0.0)
        } else {
            (dtheta.sin() / k, (1.0 - dtheta.cos()) / k)
        };
        let (rs, rc) = dtheta.sin_cos();
        let (mut s, mut c) = pose.yaw.sin_cos();
        let (mut x, mut y) = (pose.x, pose.y);
        for i in 1..n {
            x += c * local_x - s * local_y;
            y += s * local_x + c * local_y;
            (c, s) = (c * rc - s * rs, s * rc + c * rs);
            let yaw = wrap_angle(pose.yaw + k * h * i as f64);
            f(Pose::new(x, y, yaw), h.abs());
        }
        f(self.end(pose), h.abs());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn quarter_circle_and_straight_end_where_geometry_says() {
        let p = Piece::arc(1.0 / 2.0, PI); // quarter circle of radius 2, left
        let e = p.end(Pose::new(1.0, 1.0, 0.0));
        assert!((e.x - 3.0).abs() < 1e-12 && (e.y - 3.0).abs() < 1e-12);
        assert!((e.yaw - PI / 2.0).abs() < 1e-12);
        // Reverse along a right arc: heading grows (the car backs and turns its tail right).
        let e = Piece::arc(-1.0, -PI / 2.0).end(Pose::new(0.0, 0.0, 0.0));
        assert!(
            (e.x + 1.0).abs() < 1e-12 && (e.y + 1.0).abs() < 1e-12,
            "{e:?}"
        );
        assert!((e.yaw - PI / 2.0).abs() < 1e-12);
        let e = Piece::arc(0.0, -2.0).end(Pose::new(0.0, 0.0, PI / 2.0));
        assert!(e.x.abs() < 1e-12 && (e.y + 2.0).abs() < 1e-12);
        let e = Piece::turn_in_place(-PI / 2.0).end(Pose::new(1.0, 2.0, 0.0));
        assert_eq!((e.x, e.y), (1.0, 2.0));
        assert!((e.yaw + PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn samples_follow_the_exact_arc_and_end_exactly() {
        let start = Pose::new(0.3, -0.2, 2.5);
        for piece in [
            Piece::arc(0.7, 9.0),
            Piece::arc(-1.3, -4.0),
            Piece::arc(0.0, 3.0),
        ] {
            let mut count = 0;
            let mut travelled = 0.0;
            let mut last = start;
            piece.for_each_sample(start, 0.1, |pose, d| {
                count += 1;
                travelled += d;
                let exact = piece.advance(start, piece.length_m.signum() * travelled);
                assert!((pose.x - exact.x).abs() < 1e-9 && (pose.y - exact.y).abs() < 1e-9);
                assert!(wrap_angle(pose.yaw - exact.yaw).abs() < 1e-9);
                assert!(d <= 0.1 + 1e-12 && d > 0.0);
                last = pose;
            });
            assert_eq!(count, (piece.length_m.abs() / 0.1).ceil() as usize);
            assert_eq!(last, piece.end(start));
            assert!((travelled - piece.length_m.abs()).abs() < 1e-9);
        }
    }
}
