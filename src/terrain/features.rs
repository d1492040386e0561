//! Per-cell terrain features: slope γ (eq. 3) and roughness ω (eq. 4) from a
//! least-squares plane over the N × N window around each cell, plus the step
//! height used by the geometric lethal rule, and the binning of features into
//! the k² feature states of the method (DESIGN.md §4).
//!
//! All cells are computed in O(cells), independent of N: the window sums the
//! plane fit needs (Σ1, Σu, Σv, Σu², Σv², Σuv, Σz, Σuz, Σvz, Σz², with u, v the
//! column and row offsets from the centre cell) are carried as sliding window
//! moments, first down the rows (whole rows at a time, which vectorises), then
//! along each row. Moments are taken about the centre cell rather than as
//! global summed-area tables so the running sums stay window-sized and keep
//! f64 precision; heights are taken relative to the map's mean height for the
//! same reason. The mask moments are integers and therefore exact, which makes
//! the collinearity test exact too.

use serde::{Deserialize, Serialize};

use super::{Grid, GridGeometry};

/// How roughness is measured over the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoughnessKind {
    /// The paper's eq. 4: population standard deviation of the window heights
    /// about their mean, over the wheel diameter. It grows with slope on
    /// perfectly smooth ground.
    Std,
    /// RMS residual of the window heights about the fitted plane, over the
    /// wheel diameter: zero on any smooth incline.
    PlaneResidual,
}

/// What the feature computation needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureParams {
    /// Window side N in cells (odd, ≥ 3).
    pub window_cells: usize,
    /// Wheel diameter d (m), the roughness scale of eq. 4.
    pub wheel_diameter_m: f64,
    pub roughness: RoughnessKind,
}

/// Slope γ (rad) of the plane z = A·x + B·y + C, eq. 3:
/// γ = π/2 − asin(1/√(A² + B² + 1)), computed as the equal and better
/// conditioned atan(√(A² + B²)).
pub fn slope_from_plane(a: f64, b: f64) -> f64 {
    a.hypot(b).atan()
}

/// Roughness ω of eq. 4: a height spread (m), given as its variance (m²),
/// divided by the wheel diameter d (m). With the variance of the window
/// heights about their mean this is exactly eq. 4; with the mean squared
/// residual about the fitted plane it is the [`RoughnessKind::PlaneResidual`] form.
pub fn roughness_from_variance(variance_m2: f64, wheel_diameter_m: f64) -> f64 {
    variance_m2.max(0.0).sqrt() / wheel_diameter_m
}

/// The window sums of one cell, in cells (u along columns, v along rows, both
/// relative to the centre cell) and metres (z relative to a reference height).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WindowMoments {
    pub n: f64,
    pub su: f64,
    pub sv: f64,
    pub suu: f64,
    pub svv: f64,
    pub suv: f64,
    pub sz: f64,
    pub suz: f64,
    pub svz: f64,
    pub szz: f64,
}

/// Slope and roughness of one window, or `None` when it holds fewer than 3
/// valid cells or they are collinear. `resolution_m` turns the per-cell
/// gradient into dz/dx, dz/dy.
pub fn plane_features(
    m: &WindowMoments,
    resolution_m: f64,
    params: &FeatureParams,
) -> Option<(f64, f64)> {
    if m.n < 3.0 {
        return None;
    }
    // n² × the centred second moments. For the mask terms these are integers,
    // so det == 0 exactly when the valid cells are collinear.
    let duu = m.n * m.suu - m.su * m.su;
    let dvv = m.n * m.svv - m.sv * m.sv;
    let duv = m.n * m.suv - m.su * m.sv;
    let det = duu * dvv - duv * duv;
    if det < 0.5 {
        return None;
    }
    let duz = m.n * m.suz - m.su * m.sz;
    let dvz = m.n * m.svz - m.sv * m.sz;
    let a = (dvv * duz - duv * dvz) / det;
    let b = (duu * dvz - duv * duz) / det;
    let slope = slope_from_plane(a / resolution_m, b / resolution_m);
    let dzz = m.n * m.szz - m.sz * m.sz;
    let spread_n2 = match params.roughness {
        RoughnessKind::Std => dzz,
        RoughnessKind::PlaneResidual => dzz - a * duz - b * dvz,
    };
    // A spread below the rounding noise of the sums is zero, not √noise.
    let floor = 1e-12 * m.n * m.szz.abs();
    let variance = if spread_n2 <= floor {
        0.0
    } else {
        spread_n2 / (m.n * m.n)
    };
    Some((
        slope,
        roughness_from_variance(variance, params.wheel_diameter_m),
    ))
}

/// Slope, roughness and step height of every cell of a DEM.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMaps {
    /// Slope γ (rad), eq. 3; NaN where the window holds too little data.
    pub slope_rad: Grid<f64>,
    /// Roughness ω (dimensionless, heights over wheel diameter), eq. 4.
    pub roughness: Grid<f64>,
    /// Largest height difference to an 8-neighbour (m); NaN for unknown cells.
    pub step_m: Grid<f64>,
}

impl FeatureMaps {
    /// Maps of NaN on `geometry`, to be filled by [`FeatureWorkspace::compute`].
    pub fn unknown(geometry: GridGeometry) -> Self {
        Self {
            slope_rad: Grid::filled(geometry, f64::NAN),
            roughness: Grid::filled(geometry, f64::NAN),
            step_m: Grid::filled(geometry, f64::NAN),
        }
    }
}

/// Six rows of vertical window moments, one value per column.
#[derive(Debug, Clone)]
struct ColumnMoments {
    /// Σ m, Σ v·m, Σ v²·m over the valid-cell mask m.
    m0: Vec<f64>,
    m1: Vec<f64>,
    m2: Vec<f64>,
    /// Σ z, Σ v·z, Σ z² over valid cells.
    z0: Vec<f64>,
    z1: Vec<f64>,
    zz0: Vec<f64>,
}

/// Scratch memory for [`FeatureWorkspace::compute`], allocated once for a map
/// size so that repeated computation (the cost-map updater) allocates nothing.
#[derive(Debug, Clone)]
pub struct FeatureWorkspace {
    cols: usize,
    acc: ColumnMoments,
}

impl FeatureWorkspace {
    pub fn new(cols: usize) -> Self {
        let row = vec![0.0; cols];
        Self {
            cols,
            acc: ColumnMoments {
                m0: row.clone(),
                m1: row.clone(),
                m2: row.clone(),
                z0: row.clone(),
                z1: row.clone(),
                zz0: row,
            },
        }
    }

    /// Compute slope, roughness and step height of every cell of `dem` into `out`
    /// (same geometry). Allocates nothing when `dem.cols()` matches the workspace.
    pub fn compute(&mut self, dem: &Grid<f64>, params: &FeatureParams, out: &mut FeatureMaps) {
        assert_eq!(
            dem.geometry(),
            out.slope_rad.geometry(),
            "feature maps must match the DEM"
        );
        if self.cols != dem.cols() {
            *self = Self::new(dem.cols());
        }
        self.plane_features(dem, params, out);
        step_height_into(dem, &mut out.step_m);
    }

    fn plane_features(&mut self, dem: &Grid<f64>, params: &FeatureParams, out: &mut FeatureMaps) {
        let (rows, cols) = (dem.rows(), dem.cols());
        let h = params.window_cells / 2;
        let resolution = dem.geometry().resolution_m();
        let z_ref = mean_height(dem.data());
        let acc = &mut self.acc;
        for v in [
            &mut acc.m0,
            &mut acc.m1,
            &mut acc.m2,
            &mut acc.z0,
            &mut acc.z1,
            &mut acc.zz0,
        ] {
            v.fill(0.0);
        }
        // Window of output row 0: rows 0..=h, at offsets v = row.
        for r in 0..=h.min(rows - 1) {
            let v = r as f64;
            for (c, &z) in dem.row(r).iter().enumerate() {
                let (m, dz) = masked(z, z_ref);
                acc.m0[c] += m;
                acc.m1[c] += v * m;
                acc.m2[c] += v * v * m;
                acc.z0[c] += dz;
                acc.z1[c] += v * dz;
                acc.zz0[c] += dz * dz;
            }
        }
        for r in 0..rows {
            if r > 0 {
                // Slide the window from centre row r−1 to r: row r−1−h leaves at
                // offset −h−1, row r+h enters at offset h.
                let leaving = (r - 1).checked_sub(h).map(|lr| dem.row(lr));
                let entering = (r + h < rows).then(|| dem.row(r + h));
                slide_down(acc, leaving, entering, h, z_ref);
            }
            let slope_row = &mut out.slope_rad.data_mut()[r * cols..(r + 1) * cols];
            let rough_row = &mut out.roughness.data_mut()[r * cols..(r + 1) * cols];
            features_along_row(acc, h, resolution, params, slope_row, rough_row);
        }
    }
}

/// Mean of the known heights (0 when none), the reference that keeps sums small.
fn mean_height(z: &[f64]) -> f64 {
    let (sum, n) = z
        .iter()
        .filter(|v| !v.is_nan())
        .fold((0.0, 0usize), |(s, n), &v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// (mask, height − reference) of a cell; unknown cells contribute (0, 0).
#[inline(always)]
fn masked(z: f64, z_ref: f64) -> (f64, f64) {
    if z.is_nan() {
        (0.0, 0.0)
    } else {
        (1.0, z - z_ref)
    }
}

/// Move the vertical window moments one row down.
fn slide_down(
    acc: &mut ColumnMoments,
    leaving: Option<&[f64]>,
    entering: Option<&[f64]>,
    h: usize,
    z_ref: f64,
) {
    let cols = acc.m0.len();
    let (hl, he) = ((h + 1) as f64, h as f64);
    for c in 0..cols {
        let (ml, zl) = leaving.map_or((0.0, 0.0), |row| masked(row[c], z_ref));
        let (me, ze) = entering.map_or((0.0, 0.0), |row| masked(row[c], z_ref));
        // Re-centring on the next row: Σ(v−1)·a = Σv·a − Σa, Σ(v−1)²·a = Σv²·a − 2Σv·a + Σa.
        let (m0, m1) = (acc.m0[c], acc.m1[c]);
        acc.m2[c] += -2.0 * m1 + m0 - hl * hl * ml + he * he * me;
        acc.m1[c] += -m0 + hl * ml + he * me;
        acc.m0[c] += -ml + me;
        let z0 = acc.z0[c];
        acc.z1[c] += -z0 + hl * zl + he * ze;
        acc.z0[c] += -zl + ze;
        acc.zz0[c] += -zl * zl + ze * ze;
    }
}

/// Horizontal window moments along one row of vertical moments, and the
/// features of each cell of the row.
fn features_along_row(
    acc: &ColumnMoments,
    h: usize,
    resolution_m: f64,
    params: &FeatureParams,
    slope_out: &mut [f64],
    rough_out: &mut [f64],
) {
    let cols = acc.m0.len();
    let mut w = WindowMoments::default();
    // Window of column 0: columns 0..=h at offsets u = col.
    for c in 0..=h.min(cols - 1) {
        let u = c as f64;
        w.n += acc.m0[c];
        w.su += u * acc.m0[c];
        w.suu += u * u * acc.m0[c];
        w.sv += acc.m1[c];
        w.suv += u * acc.m1[c];
        w.svv += acc.m2[c];
        w.sz += acc.z0[c];
        w.suz += u * acc.z0[c];
        w.svz += acc.z1[c];
        w.szz += acc.zz0[c];
    }
    let (hl, he) = ((h + 1) as f64, h as f64);
    for c in 0..cols {
        if c > 0 {
            let l = (c - 1).checked_sub(h);
            let e = (c + h < cols).then_some(c + h);
            let take = |v: &[f64], i: Option<usize>| i.map_or(0.0, |i| v[i]);
            let (l0, e0) = (take(&acc.m0, l), take(&acc.m0, e));
            let (l1, e1) = (take(&acc.m1, l), take(&acc.m1, e));
            let (l2, e2) = (take(&acc.m2, l), take(&acc.m2, e));
            let (lz, ez) = (take(&acc.z0, l), take(&acc.z0, e));
            let (lz1, ez1) = (take(&acc.z1, l), take(&acc.z1, e));
            let (lzz, ezz) = (take(&acc.zz0, l), take(&acc.zz0, e));
            w.suu += -2.0 * w.su + w.n - hl * hl * l0 + he * he * e0;
            w.su += -w.n + hl * l0 + he * e0;
            w.n += -l0 + e0;
            w.suv += -w.sv + hl * l1 + he * e1;
            w.sv += -l1 + e1;
            w.svv += -l2 + e2;
            w.suz += -w.sz + hl * lz + he * ez;
            w.sz += -lz + ez;
            w.svz += -lz1 + ez1;
            w.szz += -lzz + ezz;
        }
        let (slope, rough) =
            plane_features(&w, resolution_m, params).unwrap_or((f64::NAN, f64::NAN));
        slope_out[c] = slope;
        rough_out[c] = rough;
    }
}

/// Step height of every cell: the largest |Δz| to a known 8-neighbour (m);
/// NaN for unknown cells and for cells with no known neighbour.
pub fn step_height_into(dem: &Grid<f64>, out: &mut Grid<f64>) {
    let (rows, cols) = (dem.rows(), dem.cols());
    let z = dem.data();
    let o = out.data_mut();
    for r in 0..rows {
        for c in 0..cols {
            let zc = z[r * cols + c];
            let mut step = f64::NAN;
            if !zc.is_nan() {
                for nr in r.saturating_sub(1)..=(r + 1).min(rows - 1) {
                    for nc in c.saturating_sub(1)..=(c + 1).min(cols - 1) {
                        let d = (z[nr * cols + nc] - zc).abs();
                        // NaN neighbours fail the comparison; max ignores NaN.
                        if (nr, nc) != (r, c) && !d.is_nan() {
                            step = step.max(d);
                        }
                    }
                }
            }
            o[r * cols + c] = step;
        }
    }
}

/// Convenience: compute all features of a DEM into fresh maps.
pub fn compute_features(dem: &Grid<f64>, params: &FeatureParams) -> FeatureMaps {
    let mut out = FeatureMaps::unknown(*dem.geometry());
    FeatureWorkspace::new(dem.cols()).compute(dem, params, &mut out);
    out
}

/// Binning of the two features into k intervals each (DESIGN.md §4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureBins {
    /// Number of intervals per feature, k.
    pub bins: usize,
    /// Slope that maps to 1 on the [0, 1] scale (rad); steeper saturates.
    pub slope_scale_rad: f64,
    /// Roughness that maps to 1 on the [0, 1] scale; rougher saturates.
    pub roughness_scale: f64,
}

impl FeatureBins {
    /// Number of feature states, k².
    pub fn state_count(&self) -> usize {
        self.bins * self.bins
    }

    /// Interval index of a feature value scaled by `scale` to [0, 1]
    /// (saturating): intervals [0, 1/k), …, [(k−1)/k, 1]. `None` for NaN.
    pub fn bin(&self, value: f64, scale: f64) -> Option<usize> {
        if value.is_nan() {
            return None;
        }
        let unit = (value / scale).clamp(0.0, 1.0);
        Some(((unit * self.bins as f64) as usize).min(self.bins - 1))
    }

    /// Feature state s = bγ·k + bω of a cell, `None` (unknown) if either feature is NaN.
    pub fn feature_state(&self, slope_rad: f64, roughness: f64) -> Option<usize> {
        let bg = self.bin(slope_rad, self.slope_scale_rad)?;
        let bw = self.bin(roughness, self.roughness_scale)?;
        Some(bg * self.bins + bw)
    }

    /// The feature state of every cell, −1 for unknown (the `state.npy` convention).
    pub fn state_map(&self, features: &FeatureMaps) -> Grid<i32> {
        let data = features
            .slope_rad
            .data()
            .iter()
            .zip(features.roughness.data())
            .map(|(&g, &w)| self.feature_state(g, w).map_or(-1, |s| s as i32))
            .collect();
        Grid::from_vec(*features.slope_rad.geometry(), data).expect("same geometry")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::Cell;

    fn params(n: usize, kind: RoughnessKind) -> FeatureParams {
        FeatureParams {
            window_cells: n,
            wheel_diameter_m: 0.5,
            roughness: kind,
        }
    }

    fn dem(rows: usize, cols: usize, f: impl Fn(f64, f64) -> f64) -> Grid<f64> {
        let g = GridGeometry::new(rows, cols, 0.1, [-1.0, 2.0]).unwrap();
        let data = (0..rows * cols)
            .map(|i| {
                let [x, y] = g.cell_center(g.cell_at(i));
                f(x, y)
            })
            .collect();
        Grid::from_vec(g, data).unwrap()
    }

    #[test]
    fn inclined_plane_has_its_slope_everywhere() {
        // z = 0.3x − 0.4y: gradient 0.5, slope atan(0.5), border cells included.
        let d = dem(12, 9, |x, y| 0.3 * x - 0.4 * y + 7.0);
        for kind in [RoughnessKind::Std, RoughnessKind::PlaneResidual] {
            let f = compute_features(&d, &params(5, kind));
            for (&s, &w) in f.slope_rad.data().iter().zip(f.roughness.data()) {
                assert!((s - 0.5f64.atan()).abs() < 1e-12, "{s}");
                if kind == RoughnessKind::PlaneResidual {
                    assert!(w.abs() < 1e-6, "{w}");
                } else {
                    assert!(w > 0.0, "std about the mean grows with slope");
                }
            }
        }
    }

    #[test]
    fn flat_ground_is_zero_and_std_matches_eq4_by_hand() {
        let f = compute_features(&dem(7, 7, |_, _| 1.25), &params(3, RoughnessKind::Std));
        assert!(f.slope_rad.data().iter().all(|&s| s == 0.0));
        assert!(f.roughness.data().iter().all(|&w| w == 0.0));
        // A single 0.1 m bump in the centre of a 3×3 window: mean 0.1/9,
        // population std = 0.1·√8 / 9; over d = 0.5.
        let mut d = dem(3, 3, |_, _| 0.0);
        d[Cell::new(1, 1)] = 0.1;
        let f = compute_features(&d, &params(3, RoughnessKind::Std));
        let expected = 0.1 * 8f64.sqrt() / 9.0 / 0.5;
        assert!((f.roughness[Cell::new(1, 1)] - expected).abs() < 1e-12);
        assert_eq!(f.slope_rad[Cell::new(1, 1)], 0.0);
        assert!((f.step_m[Cell::new(0, 0)] - 0.1).abs() < 1e-15);
    }

    #[test]
    fn too_few_or_collinear_cells_are_unknown() {
        let mut d = dem(5, 5, |x, y| x + y);
        d.data_mut().fill(f64::NAN);
        // A full row of known cells is collinear; two cells are too few.
        for c in 0..5 {
            d[Cell::new(2, c)] = c as f64;
        }
        d[Cell::new(4, 4)] = 1.0;
        let f = compute_features(&d, &params(3, RoughnessKind::Std));
        assert!(f.slope_rad[Cell::new(2, 2)].is_nan());
        assert!(f.roughness[Cell::new(2, 2)].is_nan());
        assert!(f.slope_rad[Cell::new(4, 4)].is_nan());
        // Add one off-line cell: now a plane exists for windows that see it.
        d[Cell::new(3, 2)] = 2.0;
        let f = compute_features(&d, &params(3, RoughnessKind::Std));
        assert!(f.slope_rad[Cell::new(2, 2)].is_finite());
        assert!(f.step_m[Cell::new(0, 0)].is_nan());
    }

    #[test]
    fn binning_saturates_and_numbers_states() {
        let bins = FeatureBins {
            bins: 10,
            slope_scale_rad: 1.0,
            roughness_scale: 0.5,
        };
        assert_eq!(bins.bin(0.0, 1.0), Some(0));
        assert_eq!(bins.bin(0.0999, 1.0), Some(0));
        assert_eq!(bins.bin(0.1, 1.0), Some(1));
        assert_eq!(bins.bin(1.0, 1.0), Some(9));
        assert_eq!(bins.bin(7.0, 1.0), Some(9));
        assert_eq!(bins.bin(f64::NAN, 1.0), None);
        assert_eq!(bins.feature_state(0.35, 0.26), Some(3 * 10 + 5));
        assert_eq!(bins.feature_state(0.35, f64::NAN), None);
        assert_eq!(bins.state_count(), 100);
    }
}
