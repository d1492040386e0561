//! Per-cell terrain features: slope γ (eq. 3) and roughness ω (eq. 4) from a
//! least-squares plane over the N × N window around each cell, plus the step
//! height used by the geometric lethal rule, and the binning of features into
//! the k² feature states of the method (docs/method.md).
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

/// Slope γ (rad) of the plane z = A·x + B·y + C from its squared gradient
/// A² + B², eq. 3: γ = π/2 − asin(1/√(A² + B² + 1)), computed as the equal and
/// better conditioned atan(√(A² + B²)).
#[inline(always)]
pub fn slope_from_gradient_sq(gradient_sq: f64) -> f64 {
    super::math::atan(gradient_sq.sqrt())
}

/// Roughness ω of eq. 4: a height spread (m), given as its variance (m²),
/// divided by the wheel diameter d (m). With the variance of the window
/// heights about their mean this is exactly eq. 4; with the mean squared
/// residual about the fitted plane it is the [`RoughnessKind::PlaneResidual`] form.
#[inline(always)]
pub fn roughness_from_variance(variance_m2: f64, wheel_diameter_m: f64) -> f64 {
    // A product with the reciprocal: in a loop the division is hoisted out.
    variance_m2.max(0.0).sqrt() * (1.0 / wheel_diameter_m)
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

/// Least-squares plane of one window: (A² + B², height variance) with the
/// variance about the mean or about the plane per `roughness`; both NaN when
/// the window holds fewer than 3 valid cells or they are collinear.
/// `resolution_m` turns the per-cell gradient into dz/dx, dz/dy.
#[inline(always)]
pub fn plane_fit(m: &WindowMoments, resolution_m: f64, roughness: RoughnessKind) -> (f64, f64) {
    // n² × the centred second moments. For the mask terms these are integers,
    // so det == 0 exactly when the valid cells are collinear.
    let duu = m.n * m.suu - m.su * m.su;
    let dvv = m.n * m.svv - m.sv * m.sv;
    let duv = m.n * m.suv - m.su * m.sv;
    let det = duu * dvv - duv * duv;
    let duz = m.n * m.suz - m.su * m.sz;
    let dvz = m.n * m.svz - m.sv * m.sz;
    // One division serves both 1/det and 1/n².
    let n2 = m.n * m.n;
    let inverse = 1.0 / (det * n2);
    let (inv_det, inv_n2) = (inverse * n2, inverse * det);
    let a = (dvv * duz - duv * dvz) * inv_det;
    let b = (duu * dvz - duv * duz) * inv_det;
    // A product with the reciprocal: in a loop the division is hoisted out.
    let gradient_sq = (a * a + b * b) * (1.0 / (resolution_m * resolution_m));
    let dzz = m.n * m.szz - m.sz * m.sz;
    let spread_n2 = match roughness {
        RoughnessKind::Std => dzz,
        RoughnessKind::PlaneResidual => dzz - a * duz - b * dvz,
    };
    // A spread that is the small difference of large terms (an almost exact
    // fit, heights far from the reference) has lost most of its digits, and
    // the square root of the roughness would magnify what is left: such a
    // window is marked (variance −1) for the direct two-pass computation of
    // [`exact_window_features`].
    let scale = m.n * m.szz.abs() + (a * duz).abs() + (b * dvz).abs();
    let variance = if spread_n2 <= 1e-6 * scale {
        -1.0
    } else {
        spread_n2 * inv_n2
    };
    if m.n < 3.0 || det < 0.5 {
        (f64::NAN, f64::NAN)
    } else {
        (gradient_sq, variance)
    }
}

/// Roughness of the window around (row, col) by a direct two-pass
/// computation: centroid first, then sums of centred products and of the
/// residuals themselves. O(N²); used only for windows whose sliding moments
/// lost their precision (see [`plane_fit`]), so the result never depends on
/// how far the heights lie from the reference.
pub fn exact_window_roughness(
    dem: &Grid<f64>,
    row: usize,
    col: usize,
    h: usize,
    params: &FeatureParams,
) -> f64 {
    let (rows, cols) = (dem.rows(), dem.cols());
    let (r0, r1) = (row.saturating_sub(h), (row + h).min(rows - 1));
    let (c0, c1) = (col.saturating_sub(h), (col + h).min(cols - 1));
    let points = || {
        (r0..=r1)
            .flat_map(move |r| (c0..=c1).map(move |c| (r, c)))
            .filter_map(|(r, c)| {
                let z = dem.data()[r * cols + c];
                (!z.is_nan()).then_some((c as f64 - col as f64, r as f64 - row as f64, z))
            })
    };
    let (mut n, mut su, mut sv, mut sz) = (0.0, 0.0, 0.0, 0.0);
    for (u, v, z) in points() {
        n += 1.0;
        su += u;
        sv += v;
        sz += z;
    }
    let (mu, mv, mz) = (su / n, sv / n, sz / n);
    let (mut cuu, mut cvv, mut cuv, mut cuz, mut cvz, mut czz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (u, v, z) in points() {
        let (du, dv, dz) = (u - mu, v - mv, z - mz);
        cuu += du * du;
        cvv += dv * dv;
        cuv += du * dv;
        cuz += du * dz;
        cvz += dv * dz;
        czz += dz * dz;
    }
    let det = cuu * cvv - cuv * cuv;
    let a = (cvv * cuz - cuv * cvz) / det;
    let b = (cuu * cvz - cuv * cuz) / det;
    let spread = match params.roughness {
        RoughnessKind::Std => czz,
        RoughnessKind::PlaneResidual => points()
            .map(|(u, v, z)| (z - mz - a * (u - mu) - b * (v - mv)).powi(2))
            .sum(),
    };
    roughness_from_variance(spread / n, params.wheel_diameter_m)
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

/// Rows of feature maps to be computed: whole rows from `first_row` on.
#[derive(Debug)]
pub struct FeatureRowsMut<'a> {
    pub first_row: usize,
    pub slope_rad: &'a mut [f64],
    pub roughness: &'a mut [f64],
    pub step_m: &'a mut [f64],
}

/// Rows computed as one piece; the unit of [`FeatureWorkspace::compute_rows`].
pub const BAND_ROWS: usize = 32;

impl FeatureMaps {
    /// All rows, to compute in one call.
    pub fn all_rows_mut(&mut self) -> FeatureRowsMut<'_> {
        FeatureRowsMut {
            first_row: 0,
            slope_rad: self.slope_rad.data_mut(),
            roughness: self.roughness.data_mut(),
            step_m: self.step_m.data_mut(),
        }
    }

    /// Rows `rows` alone (whole rows; the first on a band boundary), to
    /// recompute after a part of the DEM changed.
    pub fn rows_mut(&mut self, rows: std::ops::Range<usize>) -> FeatureRowsMut<'_> {
        let cols = self.slope_rad.cols();
        let cells = rows.start * cols..rows.end * cols;
        FeatureRowsMut {
            first_row: rows.start,
            slope_rad: &mut self.slope_rad.data_mut()[cells.clone()],
            roughness: &mut self.roughness.data_mut()[cells.clone()],
            step_m: &mut self.step_m.data_mut()[cells],
        }
    }

    /// Rows before and from `row`, to compute apart (for example on two threads).
    pub fn split_rows_mut(&mut self, row: usize) -> (FeatureRowsMut<'_>, FeatureRowsMut<'_>) {
        let (rows, cols) = (self.slope_rad.rows(), self.slope_rad.cols());
        let row = row.min(rows);
        let at = row * cols;
        let (s0, s1) = self.slope_rad.data_mut().split_at_mut(at);
        let (r0, r1) = self.roughness.data_mut().split_at_mut(at);
        let (t0, t1) = self.step_m.data_mut().split_at_mut(at);
        (
            FeatureRowsMut {
                first_row: 0,
                slope_rad: s0,
                roughness: r0,
                step_m: t0,
            },
            FeatureRowsMut {
                first_row: row,
                slope_rad: s1,
                roughness: r1,
                step_m: t1,
            },
        )
    }

    /// Maps of NaN on `geometry`, to be filled by [`FeatureWorkspace::compute`].
    pub fn unknown(geometry: GridGeometry) -> Self {
        Self {
            slope_rad: Grid::filled(geometry, f64::NAN),
            roughness: Grid::filled(geometry, f64::NAN),
            step_m: Grid::filled(geometry, f64::NAN),
        }
    }
}

/// The six vertical window moments (sums down a column of the window).
#[derive(Debug, Clone)]
struct VerticalMoments {
    /// Σ m, Σ v·m, Σ v²·m over the valid-cell mask m.
    m0: Vec<f64>,
    m1: Vec<f64>,
    m2: Vec<f64>,
    /// Σ z, Σ v·z, Σ z² over valid cells.
    z0: Vec<f64>,
    z1: Vec<f64>,
    zz0: Vec<f64>,
}

impl VerticalMoments {
    fn zeros(len: usize) -> Self {
        let v = vec![0.0; len];
        Self {
            m0: v.clone(),
            m1: v.clone(),
            m2: v.clone(),
            z0: v.clone(),
            z1: v.clone(),
            zz0: v,
        }
    }
}

/// Output rows processed side by side: the lanes of the horizontal pass.
const LANES: usize = 8;
/// Columns whose window sums are gathered before their planes are fitted.
const CHUNK: usize = 32;
/// Largest window half-width supported (N ≤ 51).
pub const MAX_HALF_WINDOW: usize = 25;

/// Whether `n` is a valid window side N: odd, 3 ≤ N ≤ 51.
pub fn window_cells_valid(n: usize) -> bool {
    n % 2 == 1 && (3..=2 * MAX_HALF_WINDOW + 1).contains(&n)
}

/// Valid numbers of intervals k per feature.
pub const BINS_RANGE: std::ops::RangeInclusive<usize> = 2..=64;
/// Zero columns either side of a block, so windows that overhang the map
/// read zeros instead of testing bounds.
const PAD: usize = MAX_HALF_WINDOW + 1;

/// The ten window sums of `CHUNK` columns × `LANES` rows, index `c·LANES + lane`.
#[derive(Debug, Clone)]
struct WindowChunk {
    n: Vec<f64>,
    su: Vec<f64>,
    sv: Vec<f64>,
    suu: Vec<f64>,
    svv: Vec<f64>,
    suv: Vec<f64>,
    sz: Vec<f64>,
    suz: Vec<f64>,
    svz: Vec<f64>,
    szz: Vec<f64>,
}

impl WindowChunk {
    fn zeros() -> Self {
        let v = vec![0.0; CHUNK * LANES];
        Self {
            n: v.clone(),
            su: v.clone(),
            sv: v.clone(),
            suu: v.clone(),
            svv: v.clone(),
            suv: v.clone(),
            sz: v.clone(),
            suz: v.clone(),
            svz: v.clone(),
            szz: v,
        }
    }
}

/// Running horizontal window sums of `LANES` cells side by side.
#[derive(Debug, Clone, Copy, Default)]
struct LaneSums {
    n: [f64; LANES],
    su: [f64; LANES],
    sv: [f64; LANES],
    suu: [f64; LANES],
    svv: [f64; LANES],
    suv: [f64; LANES],
    sz: [f64; LANES],
    suz: [f64; LANES],
    svz: [f64; LANES],
    szz: [f64; LANES],
}

/// Scratch memory for [`FeatureWorkspace::compute`], allocated once for a map
/// width so that repeated computation (the cost-map updater) allocates nothing.
///
/// The vertical pass slides down the rows working on whole rows (vector code
/// across columns). Every `LANES` rows its moments are laid side by side,
/// column-major within the block, so the horizontal pass slides along the
/// columns working on `LANES` rows at once (vector code across rows); the
/// plane fits then run over contiguous chunks of cells.
#[derive(Debug, Clone)]
pub struct FeatureWorkspace {
    cols: usize,
    /// Running vertical moments of the current row, one value per column.
    vertical: VerticalMoments,
    /// Vertical moments of a block of `LANES` rows, row after row.
    stage: VerticalMoments,
    /// The same, rows side by side: index `(PAD + c)·LANES + lane`, zero outside the map.
    block: VerticalMoments,
    /// Window sums of a chunk of the block.
    chunk: WindowChunk,
    /// Per cell of the block: the slope (rad).
    slope: Vec<f64>,
    /// Per cell of the block: the roughness.
    roughness: Vec<f64>,
    /// A row of unknown heights: a row outside the map.
    nan_row: Vec<f64>,
}

impl FeatureWorkspace {
    pub fn new(cols: usize) -> Self {
        Self {
            cols,
            vertical: VerticalMoments::zeros(cols),
            stage: VerticalMoments::zeros(cols * LANES),
            block: VerticalMoments::zeros((cols + 2 * PAD) * LANES),
            chunk: WindowChunk::zeros(),
            slope: vec![0.0; cols * LANES],
            roughness: vec![0.0; cols * LANES],
            nan_row: vec![f64::NAN; cols],
        }
    }

    /// Compute slope, roughness and step height of every cell of `dem` into `out`
    /// (same geometry). Allocates nothing when the map width matches the workspace.
    pub fn compute(&mut self, dem: &Grid<f64>, params: &FeatureParams, out: &mut FeatureMaps) {
        assert_eq!(
            dem.geometry(),
            out.slope_rad.geometry(),
            "feature maps must match the DEM"
        );
        self.compute_rows(dem, params, out.all_rows_mut());
    }

    /// Compute the features of the rows `out` covers. Rows are computed in
    /// bands of [`BAND_ROWS`], each from the DEM alone, so the result of a
    /// cell does not depend on which other rows are computed with it: a part
    /// computed alone (another thread's half, a region recomputed after an
    /// update) is bit-identical to the same rows of a full computation.
    /// `out.first_row` must therefore be a multiple of [`BAND_ROWS`].
    pub fn compute_rows(
        &mut self,
        dem: &Grid<f64>,
        params: &FeatureParams,
        mut out: FeatureRowsMut<'_>,
    ) {
        let cols = dem.cols();
        assert!(
            window_cells_valid(params.window_cells),
            "window_cells = {} must be odd and at most {} (validated with the configuration)",
            params.window_cells,
            2 * MAX_HALF_WINDOW + 1
        );
        assert_eq!(
            out.first_row % BAND_ROWS,
            0,
            "rows must start on a band boundary"
        );
        assert!(
            out.slope_rad.len() == out.roughness.len()
                && out.slope_rad.len() == out.step_m.len()
                && out.slope_rad.len().is_multiple_of(cols)
                && out.first_row + out.slope_rad.len() / cols <= dem.rows(),
            "output rows must be whole rows of the DEM"
        );
        if self.cols != cols {
            *self = Self::new(cols);
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has just been checked to support AVX-512F.
            unsafe { self.compute_avx512(dem, params, &mut out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has just been checked to support AVX2.
            unsafe { self.compute_avx2(dem, params, &mut out) };
            return;
        }
        self.compute_portable(dem, params, &mut out);
    }

    /// The same code compiled for AVX2: four lanes per vector instead of two.
    /// IEEE arithmetic without contraction gives bit-identical results.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn compute_avx2(
        &mut self,
        dem: &Grid<f64>,
        params: &FeatureParams,
        out: &mut FeatureRowsMut<'_>,
    ) {
        self.compute_portable(dem, params, out);
    }

    /// The same code compiled for AVX-512: eight lanes per vector.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn compute_avx512(
        &mut self,
        dem: &Grid<f64>,
        params: &FeatureParams,
        out: &mut FeatureRowsMut<'_>,
    ) {
        self.compute_portable(dem, params, out);
    }

    #[inline(always)]
    fn compute_portable(
        &mut self,
        dem: &Grid<f64>,
        params: &FeatureParams,
        out: &mut FeatureRowsMut<'_>,
    ) {
        let cols = dem.cols();
        let rows = out.slope_rad.len() / cols;
        for start in (0..rows).step_by(BAND_ROWS) {
            let end = (start + BAND_ROWS).min(rows);
            let first = out.first_row + start;
            let cells = start * cols..end * cols;
            self.plane_features_band(
                dem,
                params,
                first..out.first_row + end,
                &mut out.slope_rad[cells.clone()],
                &mut out.roughness[cells.clone()],
            );
            step_height_rows(dem, first, &mut out.step_m[cells]);
        }
    }

    /// Slope and roughness of the DEM rows `band` into `slope` / `rough` (those rows only).
    #[inline(always)]
    fn plane_features_band(
        &mut self,
        dem: &Grid<f64>,
        params: &FeatureParams,
        band: std::ops::Range<usize>,
        slope_out: &mut [f64],
        rough_out: &mut [f64],
    ) {
        let (rows, cols) = (dem.rows(), dem.cols());
        let h = params.window_cells / 2;
        // Everything the band reads, and nothing else, decides its result.
        let read = band.start.saturating_sub(h)..(band.end + h).min(rows);
        let z_ref = mean_height(&dem.data()[read.start * cols..read.end * cols]);
        {
            let acc = &mut self.vertical;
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
            // Window of the band's first row: rows within h of it, at offsets v = row − first.
            for r in read.start..=(band.start + h).min(rows - 1) {
                let v = r as f64 - band.start as f64;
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
        }
        let mut first = band.start;
        while first < band.end {
            let in_block = LANES.min(band.end - first);
            let acc = &mut self.vertical;
            for lane in 0..LANES {
                let r = first + lane;
                if lane < in_block && r > band.start {
                    // Slide from centre row r−1 to r: row r−1−h leaves at offset
                    // −h−1, row r+h enters at offset h.
                    let none = &self.nan_row[..];
                    let leaving = (r - 1).checked_sub(h).map_or(none, |lr| dem.row(lr));
                    let entering = if r + h < rows { dem.row(r + h) } else { none };
                    slide_down(acc, leaving, entering, h, z_ref);
                }
                // Lanes past the last row hold empty windows: NaN features, never stored.
                let st = &mut self.stage;
                for (dst, src) in [
                    (&mut st.m0, &acc.m0),
                    (&mut st.m1, &acc.m1),
                    (&mut st.m2, &acc.m2),
                    (&mut st.z0, &acc.z0),
                    (&mut st.z1, &acc.z1),
                    (&mut st.zz0, &acc.zz0),
                ] {
                    let row = &mut dst[lane * cols..(lane + 1) * cols];
                    if lane < in_block {
                        row.copy_from_slice(src);
                    } else {
                        row.fill(0.0);
                    }
                }
            }
            // Lay the block's rows side by side: one contiguous store of LANES per column.
            let (st, b) = (&self.stage, &mut self.block);
            for (dst, src) in [
                (&mut b.m0, &st.m0),
                (&mut b.m1, &st.m1),
                (&mut b.m2, &st.m2),
                (&mut b.z0, &st.z0),
                (&mut b.z1, &st.z1),
                (&mut b.zz0, &st.zz0),
            ] {
                transpose_block(src, &mut dst[PAD * LANES..(PAD + cols) * LANES], cols);
            }
            self.block_features(dem.geometry().resolution_m(), h, params);
            for lane in 0..in_block {
                let at = (first - band.start + lane) * cols;
                let slope_row = &mut slope_out[at..at + cols];
                for (o, s) in slope_row.iter_mut().zip(self.slope.chunks_exact(LANES)) {
                    *o = s[lane];
                }
                let rough_row = &mut rough_out[at..at + cols];
                for (o, w) in rough_row.iter_mut().zip(self.roughness.chunks_exact(LANES)) {
                    *o = w[lane];
                }
                let r = first + lane;
                for c in 0..cols {
                    if rough_out[at + c] < 0.0 {
                        // The slope is well conditioned; only the spread is recomputed.
                        rough_out[at + c] = exact_window_roughness(dem, r, c, h, params);
                    }
                }
            }
            first += in_block;
        }
    }

    /// Horizontal window sums along the block, chunk by chunk, and the
    /// features of every cell of the block.
    #[inline(always)]
    fn block_features(&mut self, resolution_m: f64, h: usize, params: &FeatureParams) {
        let cols = self.cols;
        let b = &self.block;
        // Lanes of map column c (which may lie in the zero padding).
        let lanes = |v: &[f64], c: isize| -> [f64; LANES] {
            let i = (c + PAD as isize) as usize * LANES;
            v[i..i + LANES].try_into().expect("LANES values")
        };
        let mut w = LaneSums::default();
        // Window of column 0: columns 0..=h at offsets u = col.
        for c in 0..=h as isize {
            let u = c as f64;
            let (m0, m1, m2) = (lanes(&b.m0, c), lanes(&b.m1, c), lanes(&b.m2, c));
            let (z0, z1, zz0) = (lanes(&b.z0, c), lanes(&b.z1, c), lanes(&b.zz0, c));
            for l in 0..LANES {
                w.n[l] += m0[l];
                w.su[l] += u * m0[l];
                w.suu[l] += u * u * m0[l];
                w.sv[l] += m1[l];
                w.suv[l] += u * m1[l];
                w.svv[l] += m2[l];
                w.sz[l] += z0[l];
                w.suz[l] += u * z0[l];
                w.svz[l] += z1[l];
                w.szz[l] += zz0[l];
            }
        }
        let (hl, he) = ((h + 1) as f64, h as f64);
        let k = &mut self.chunk;
        for start in (0..cols).step_by(CHUNK) {
            let end = (start + CHUNK).min(cols);
            for c in start..end {
                if c > 0 {
                    // Column c−1−h leaves at offset −h−1, column c+h enters at offset h.
                    let (lc, ec) = (c as isize - 1 - h as isize, (c + h) as isize);
                    let (l0, e0) = (lanes(&b.m0, lc), lanes(&b.m0, ec));
                    let (l1, e1) = (lanes(&b.m1, lc), lanes(&b.m1, ec));
                    let (l2, e2) = (lanes(&b.m2, lc), lanes(&b.m2, ec));
                    let (lz, ez) = (lanes(&b.z0, lc), lanes(&b.z0, ec));
                    let (lz1, ez1) = (lanes(&b.z1, lc), lanes(&b.z1, ec));
                    let (lzz, ezz) = (lanes(&b.zz0, lc), lanes(&b.zz0, ec));
                    for l in 0..LANES {
                        w.suu[l] += -2.0 * w.su[l] + w.n[l] - hl * hl * l0[l] + he * he * e0[l];
                        w.su[l] += -w.n[l] + hl * l0[l] + he * e0[l];
                        w.n[l] += -l0[l] + e0[l];
                        w.suv[l] += -w.sv[l] + hl * l1[l] + he * e1[l];
                        w.sv[l] += -l1[l] + e1[l];
                        w.svv[l] += -l2[l] + e2[l];
                        w.suz[l] += -w.sz[l] + hl * lz[l] + he * ez[l];
                        w.sz[l] += -lz[l] + ez[l];
                        w.svz[l] += -lz1[l] + ez1[l];
                        w.szz[l] += -lzz[l] + ezz[l];
                    }
                }
                let at = (c - start) * LANES;
                for (dst, src) in [
                    (&mut k.n, &w.n),
                    (&mut k.su, &w.su),
                    (&mut k.sv, &w.sv),
                    (&mut k.suu, &w.suu),
                    (&mut k.svv, &w.svv),
                    (&mut k.suv, &w.suv),
                    (&mut k.sz, &w.sz),
                    (&mut k.suz, &w.suz),
                    (&mut k.svz, &w.svz),
                    (&mut k.szz, &w.szz),
                ] {
                    dst[at..at + LANES].copy_from_slice(src);
                }
            }
            // The planes of the chunk: contiguous, branch-free, vector code.
            let len = (end - start) * LANES;
            let slope = &mut self.slope[start * LANES..start * LANES + len];
            let rough = &mut self.roughness[start * LANES..start * LANES + len];
            let (n, su, sv, suu, svv) = (
                &k.n[..len],
                &k.su[..len],
                &k.sv[..len],
                &k.suu[..len],
                &k.svv[..len],
            );
            let (suv, sz, suz, svz, szz) = (
                &k.suv[..len],
                &k.sz[..len],
                &k.suz[..len],
                &k.svz[..len],
                &k.szz[..len],
            );
            for i in 0..len {
                let m = WindowMoments {
                    n: n[i],
                    su: su[i],
                    sv: sv[i],
                    suu: suu[i],
                    svv: svv[i],
                    suv: suv[i],
                    sz: sz[i],
                    suz: suz[i],
                    svz: svz[i],
                    szz: szz[i],
                };
                let (g, var) = plane_fit(&m, resolution_m, params.roughness);
                slope[i] = slope_from_gradient_sq(g);
                let r = roughness_from_variance(var, params.wheel_diameter_m);
                // NaN stays NaN; −1 marks a window to recompute exactly.
                rough[i] = if var.is_nan() || var < 0.0 { var } else { r };
            }
        }
    }
}

/// `LANES` rows of `cols` values, row after row, into column-major order
/// (`dst[c·LANES + lane] = src[lane·cols + c]`), in `LANES` × `LANES` tiles
/// that stay in registers.
#[inline(always)]
fn transpose_block(src: &[f64], dst: &mut [f64], cols: usize) {
    let rows: [&[f64]; LANES] = std::array::from_fn(|l| &src[l * cols..(l + 1) * cols]);
    let full = cols / LANES * LANES;
    for c0 in (0..full).step_by(LANES) {
        let tile: [[f64; LANES]; LANES] =
            std::array::from_fn(|l| rows[l][c0..c0 + LANES].try_into().expect("LANES values"));
        let out: &mut [f64; LANES * LANES] = (&mut dst[c0 * LANES..(c0 + LANES) * LANES])
            .try_into()
            .expect("a tile");
        for c in 0..LANES {
            for l in 0..LANES {
                out[c * LANES + l] = tile[l][c];
            }
        }
    }
    for c in full..cols {
        for l in 0..LANES {
            dst[c * LANES + l] = rows[l][c];
        }
    }
}

/// Mean of about a thousand known heights spread over the map (0 when none
/// is known): the reference that keeps the window sums small. Any height
/// within the data's range serves; a sample costs a fraction of a full pass.
#[inline(always)]
fn mean_height(z: &[f64]) -> f64 {
    let stride = (z.len() / 1024).max(1);
    let (sum, n) = z
        .iter()
        .step_by(stride)
        .filter(|v| !v.is_nan())
        .fold((0.0, 0usize), |(s, n), &v| (s + v, n + 1));
    if n > 0 {
        return sum / n as f64;
    }
    // The sample saw only unknown cells: take any known one.
    z.iter().copied().find(|v| !v.is_nan()).unwrap_or(0.0)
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

/// Move the vertical window moments one row down: `leaving` leaves at offset
/// −h−1, `entering` enters at offset h (a row of NaN stands for no row).
#[inline(always)]
fn slide_down(acc: &mut VerticalMoments, leaving: &[f64], entering: &[f64], h: usize, z_ref: f64) {
    let cols = acc.m0.len();
    let (hl, he) = ((h + 1) as f64, h as f64);
    // Equal lengths, stated once, let the compiler drop bounds checks and vectorise.
    let (leaving, entering) = (&leaving[..cols], &entering[..cols]);
    let (m0, m1, m2) = (
        &mut acc.m0[..cols],
        &mut acc.m1[..cols],
        &mut acc.m2[..cols],
    );
    let (z0, z1, zz0) = (
        &mut acc.z0[..cols],
        &mut acc.z1[..cols],
        &mut acc.zz0[..cols],
    );
    for c in 0..cols {
        let (ml, zl) = masked(leaving[c], z_ref);
        let (me, ze) = masked(entering[c], z_ref);
        // Re-centring on the next row: Σ(v−1)·a = Σv·a − Σa, Σ(v−1)²·a = Σv²·a − 2Σv·a + Σa.
        let (a0, a1) = (m0[c], m1[c]);
        m2[c] += -2.0 * a1 + a0 - hl * hl * ml + he * he * me;
        m1[c] += -a0 + hl * ml + he * me;
        m0[c] += -ml + me;
        let b0 = z0[c];
        z1[c] += -b0 + hl * zl + he * ze;
        z0[c] += -zl + ze;
        zz0[c] += -zl * zl + ze * ze;
    }
}

/// Step height of every cell: the largest |Δz| to a known 8-neighbour (m);
/// NaN for unknown cells and for cells with no known neighbour.
///
/// A difference involving an unknown cell is NaN and never wins `d > best`,
/// so unknown neighbours drop out without a branch; a cell left at the −1
/// sentinel had no known neighbour. Interior cells take a branch-free path
/// over whole rows (vector code); the border ring takes the bounds-checked one.
/// This computes the DEM rows from `first_row` that `out` covers.
#[inline(always)]
fn step_height_rows(dem: &Grid<f64>, first_row: usize, out: &mut [f64]) {
    #[inline(always)]
    fn raise(best: f64, d: f64) -> f64 {
        if d > best { d } else { best }
    }
    #[inline(always)]
    fn finish(best: f64) -> f64 {
        if best < 0.0 { f64::NAN } else { best }
    }
    let (rows, cols) = (dem.rows(), dem.cols());
    let z = dem.data();
    let border = |r: usize, c: usize| {
        let zc = z[r * cols + c];
        let mut best = -1.0;
        for nr in r.saturating_sub(1)..=(r + 1).min(rows - 1) {
            for nc in c.saturating_sub(1)..=(c + 1).min(cols - 1) {
                if (nr, nc) != (r, c) {
                    best = raise(best, (z[nr * cols + nc] - zc).abs());
                }
            }
        }
        finish(best)
    };
    for (i, here) in out.chunks_exact_mut(cols).enumerate() {
        let r = first_row + i;
        if r == 0 || r + 1 == rows || cols < 3 {
            for (c, o) in here.iter_mut().enumerate() {
                *o = border(r, c);
            }
            continue;
        }
        // Slices of one stated length let the compiler drop bounds checks and vectorise.
        let (dn, row, up) = (
            &z[(r - 1) * cols..][..cols],
            &z[r * cols..][..cols],
            &z[(r + 1) * cols..][..cols],
        );
        let here = &mut here[..cols];
        for c in 1..cols - 1 {
            let zc = row[c];
            let mut best = -1.0;
            for n in [
                row[c - 1],
                row[c + 1],
                dn[c - 1],
                dn[c],
                dn[c + 1],
                up[c - 1],
                up[c],
                up[c + 1],
            ] {
                best = raise(best, (n - zc).abs());
            }
            here[c] = finish(best);
        }
        here[0] = border(r, 0);
        here[cols - 1] = border(r, cols - 1);
    }
}

/// Convenience: compute all features of a DEM into fresh maps.
pub fn compute_features(dem: &Grid<f64>, params: &FeatureParams) -> FeatureMaps {
    let mut out = FeatureMaps::unknown(*dem.geometry());
    FeatureWorkspace::new(dem.cols()).compute(dem, params, &mut out);
    out
}

/// Binning of the two features into k intervals each, and optionally of
/// the step height into `step_bins` more (docs/method.md, feature states).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureBins {
    /// Number of intervals per feature, k.
    pub bins: usize,
    /// Slope that maps to 1 on the [0, 1] scale (rad); steeper saturates.
    pub slope_scale_rad: f64,
    /// Roughness that maps to 1 on the [0, 1] scale; rougher saturates.
    pub roughness_scale: f64,
    /// Intervals of the step height, S: 1 is the paper's k² states.
    pub step_bins: usize,
    /// Step height that maps to 1 on the [0, 1] scale (m); taller saturates.
    pub step_scale_m: f64,
}

/// Most step intervals.
pub const MAX_STEP_BINS: usize = 8;

impl FeatureBins {
    /// Number of feature states, S·k² (k² with the paper's S = 1).
    pub fn state_count(&self) -> usize {
        self.step_bins * self.bins * self.bins
    }

    /// Interval index of a feature value scaled by `scale` to [0, 1]
    /// (saturating): intervals [0, 1/k), …, [(k−1)/k, 1]. `None` for NaN.
    #[inline(always)]
    pub fn bin(&self, value: f64, scale: f64) -> Option<usize> {
        // A product with the reciprocal: in a loop the division is hoisted out.
        // Computed before the NaN test so that cost-map loops stay branch-free.
        let unit = (value * (1.0 / scale)).clamp(0.0, 1.0);
        // Through i32: float → u64 conversion is slow on x86-64 (k ≤ 64 fits anyway).
        let bin = ((unit * self.bins as f64) as i32 as usize).min(self.bins - 1);
        (!value.is_nan()).then_some(bin)
    }

    /// Feature state s = b_s·k² + bγ·k + bω of a cell (the paper's
    /// bγ·k + bω with one step interval), `None` (unknown) if the slope or
    /// the roughness is NaN. A NaN step (a cell unknown itself, or with no
    /// known neighbour) is the lowest step interval: optimistic where a
    /// sparse map leaves cells unknown beside a curb (docs/method.md).
    #[inline(always)]
    pub fn feature_state(&self, slope_rad: f64, roughness: f64, step_m: f64) -> Option<usize> {
        let bg = self.bin(slope_rad, self.slope_scale_rad)?;
        let bw = self.bin(roughness, self.roughness_scale)?;
        Some(self.step_bin(step_m) * self.bins * self.bins + bg * self.bins + bw)
    }

    /// The step interval of a step height: [0, 1/S), …, [(S−1)/S, 1] of
    /// `step_scale_m` (saturating); 0 for NaN and with one interval.
    #[inline(always)]
    fn step_bin(&self, step_m: f64) -> usize {
        let unit = (step_m * (1.0 / self.step_scale_m)).clamp(0.0, 1.0);
        let bin = ((unit * self.step_bins as f64) as i32 as usize).min(self.step_bins - 1);
        if step_m.is_nan() { 0 } else { bin }
    }

    /// The feature state of every cell, −1 for unknown (the `state.npy` convention).
    pub fn state_map(&self, features: &FeatureMaps) -> Grid<i32> {
        let mut out = Grid::filled(*features.slope_rad.geometry(), -1);
        self.state_rows_into(features, 0..out.rows(), &mut out);
        out
    }

    /// The feature states of rows `rows` into the same rows of `out` (same
    /// geometry; −1 where the features are unknown); allocates nothing.
    pub fn state_rows_into(
        &self,
        features: &FeatureMaps,
        rows: std::ops::Range<usize>,
        out: &mut Grid<i32>,
    ) {
        assert_eq!(
            features.slope_rad.geometry(),
            out.geometry(),
            "states must match the features"
        );
        let cols = out.cols();
        let cells = rows.start.min(out.rows()) * cols..rows.end.min(out.rows()) * cols;
        let (g, w, h) = (
            &features.slope_rad.data()[cells.clone()],
            &features.roughness.data()[cells.clone()],
            &features.step_m.data()[cells.clone()],
        );
        for (i, s) in out.data_mut()[cells].iter_mut().enumerate() {
            *s = self
                .feature_state(g[i], w[i], h[i])
                .map_or(-1, |s| s as i32);
        }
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
        // (4, 4) is known, but none of its neighbours is: no step height.
        assert!(f.step_m[Cell::new(4, 4)].is_nan());
        assert!(f.step_m[Cell::new(0, 0)].is_nan(), "unknown cell");
        assert_eq!(
            f.step_m[Cell::new(2, 1)],
            1.0,
            "to (2, 0), (2, 2) and (3, 2)"
        );
    }

    /// Every compiled variant (portable, AVX2, AVX-512) gives the same bits.
    #[test]
    fn vector_variants_agree_to_the_bit() {
        let mut d = dem(37, 29, |x, y| (3.0 * x).sin() + 0.2 * y * y);
        for i in (0..d.data().len()).step_by(7) {
            d.data_mut()[i] = f64::NAN;
        }
        let p = params(7, RoughnessKind::PlaneResidual);
        let bits = |m: &FeatureMaps| {
            [&m.slope_rad, &m.roughness, &m.step_m]
                .iter()
                .flat_map(|g| g.data().iter().map(|v| v.to_bits()))
                .collect::<Vec<_>>()
        };
        let mut ws = FeatureWorkspace::new(d.cols());
        let mut portable = FeatureMaps::unknown(*d.geometry());
        ws.compute_portable(&d, &p, &mut portable.all_rows_mut());
        let mut dispatched = FeatureMaps::unknown(*d.geometry());
        ws.compute(&d, &p, &mut dispatched);
        assert_eq!(bits(&portable), bits(&dispatched));
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let mut avx2 = FeatureMaps::unknown(*d.geometry());
            // SAFETY: checked just above.
            unsafe { ws.compute_avx2(&d, &p, &mut avx2.all_rows_mut()) };
            assert_eq!(bits(&portable), bits(&avx2));
        }
    }

    /// Rows computed apart, in two calls as two threads would, equal the
    /// same rows of one full computation, to the bit.
    #[test]
    fn bands_computed_apart_equal_the_whole() {
        let mut d = dem(3 * BAND_ROWS + 5, 23, |x, y| (2.0 * x).cos() * y + 0.1 * x);
        for i in (3..d.data().len()).step_by(11) {
            d.data_mut()[i] = f64::NAN;
        }
        let p = params(9, RoughnessKind::Std);
        let whole = compute_features(&d, &p);
        let mut parts = FeatureMaps::unknown(*d.geometry());
        let (a, b) = parts.split_rows_mut(2 * BAND_ROWS);
        let mut ws = FeatureWorkspace::new(d.cols());
        ws.compute_rows(&d, &p, b);
        ws.compute_rows(&d, &p, a);
        for (x, y) in [
            (&whole.slope_rad, &parts.slope_rad),
            (&whole.roughness, &parts.roughness),
            (&whole.step_m, &parts.step_m),
        ] {
            let bits = |g: &Grid<f64>| g.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(x), bits(y));
        }
    }

    #[test]
    fn binning_saturates_and_numbers_states() {
        let mut bins = FeatureBins {
            bins: 10,
            slope_scale_rad: 1.0,
            roughness_scale: 0.5,
            step_bins: 1,
            step_scale_m: 0.2,
        };
        assert_eq!(bins.bin(0.0, 1.0), Some(0));
        assert_eq!(bins.bin(0.0999, 1.0), Some(0));
        assert_eq!(bins.bin(0.1, 1.0), Some(1));
        assert_eq!(bins.bin(1.0, 1.0), Some(9));
        assert_eq!(bins.bin(7.0, 1.0), Some(9));
        assert_eq!(bins.bin(f64::NAN, 1.0), None);
        assert_eq!(bins.feature_state(0.35, 0.26, 0.5), Some(3 * 10 + 5));
        assert_eq!(bins.feature_state(0.35, f64::NAN, 0.0), None);
        assert_eq!(bins.state_count(), 100);
        // Three step intervals of 0.2 m: below 0.067, below 0.133, above.
        bins.step_bins = 3;
        assert_eq!(bins.state_count(), 300);
        assert_eq!(bins.feature_state(0.35, 0.26, 0.05), Some(35));
        assert_eq!(bins.feature_state(0.35, 0.26, 0.1), Some(100 + 35));
        assert_eq!(bins.feature_state(0.35, 0.26, 0.18), Some(200 + 35));
        assert_eq!(bins.feature_state(0.35, 0.26, 9.0), Some(200 + 35));
        assert_eq!(bins.feature_state(0.35, 0.26, f64::NAN), Some(35));
    }
}
