//! Rigid transforms of 3-D points: a sensor's pose in the world, a
//! sensor's mounting on the base (docs/file-formats.md, conventions).

/// A rotation (row-major 3 × 3) and a translation (m): `apply` maps points
/// of the frame it describes into its parent frame (world ← sensor, say).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub position_m: [f64; 3],
    pub rotation: [[f64; 3]; 3],
}

impl Transform {
    pub const IDENTITY: Self = Self {
        position_m: [0.0; 3],
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    };

    /// From a position and roll, pitch, yaw (rad; R = Rz(yaw)·Ry(pitch)·Rx(roll),
    /// REP-103: pitch positive nose down, roll positive left side up).
    pub fn from_rpy(position_m: [f64; 3], [roll, pitch, yaw]: [f64; 3]) -> Self {
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        Self {
            position_m,
            rotation: [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ],
        }
    }

    /// A point of this frame in the parent frame.
    #[inline]
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let (r, t) = (&self.rotation, &self.position_m);
        [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i])
    }

    /// A direction of this frame in the parent frame.
    #[inline]
    pub fn rotate(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2])
    }

    /// `self ∘ inner`: first `inner`, then `self` (world ← base ∘ base ← sensor
    /// = world ← sensor).
    pub fn compose(&self, inner: &Self) -> Self {
        let (a, b) = (&self.rotation, &inner.rotation);
        let rotation =
            [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum::<f64>()));
        Self {
            position_m: self.apply(inner.position_m),
            rotation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composition_is_applying_one_after_the_other() {
        let a = Transform::from_rpy([1.0, -2.0, 0.5], [0.1, -0.2, 0.7]);
        let b = Transform::from_rpy([0.2, 0.0, 0.6], [0.0, 0.05, -0.3]);
        let p = [0.3, -0.4, 2.0];
        let (once, twice) = (a.compose(&b).apply(p), a.apply(b.apply(p)));
        for k in 0..3 {
            assert!((once[k] - twice[k]).abs() < 1e-12);
        }
        assert_eq!(Transform::IDENTITY.apply(p), p);
        // Yaw turns x toward y; positive pitch puts the nose down.
        let yaw = Transform::from_rpy([0.0; 3], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!((yaw.rotate([1.0, 0.0, 0.0])[1] - 1.0).abs() < 1e-12);
        let pitch = Transform::from_rpy([0.0; 3], [0.0, 0.3, 0.0]);
        assert!(pitch.rotate([1.0, 0.0, 0.0])[2] < 0.0);
    }
}
