//! Seeded smooth 2-D value noise, the texture of generated terrain.

use rand::Rng;

/// A lattice of random values in [−1, 1] with smooth (C¹) interpolation between them.
#[derive(Debug, Clone)]
pub struct ValueNoise {
    lattice: Vec<f64>,
    side: usize,
    /// Lattice spacing (m).
    wavelength_m: f64,
}

impl ValueNoise {
    /// Noise over a square of `extent_m` with features of about `wavelength_m`.
    pub fn new(rng: &mut impl Rng, extent_m: f64, wavelength_m: f64) -> Self {
        let side = (extent_m / wavelength_m).ceil() as usize + 2;
        Self {
            lattice: (0..side * side)
                .map(|_| rng.random_range(-1.0..=1.0))
                .collect(),
            side,
            wavelength_m,
        }
    }

    /// Noise at world (x, y) (m), for x, y in [0, extent]; clamped outside.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let max = (self.side - 2) as f64;
        let gx = (x / self.wavelength_m).clamp(0.0, max);
        let gy = (y / self.wavelength_m).clamp(0.0, max);
        let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let (tx, ty) = (smooth(gx - ix as f64), smooth(gy - iy as f64));
        let v = |i: usize, j: usize| self.lattice[j * self.side + i];
        let bottom = v(ix, iy) * (1.0 - tx) + v(ix + 1, iy) * tx;
        let top = v(ix, iy + 1) * (1.0 - tx) + v(ix + 1, iy + 1) * tx;
        bottom * (1.0 - ty) + top * ty
    }
}
