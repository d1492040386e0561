//! The fused elevation map: per cell a height estimate and its variance,
//! in a robot-centred window that rolls over a fixed world lattice as a
//! ring buffer.
//!
//! Global cell (i, j) of the lattice (row i along y, column j along x, of
//! side `resolution` from `anchor`) lives in slot (i mod rows, j mod cols),
//! whatever the window's position: moving the window changes which global
//! cells it covers and clears the slots of those that left. Nothing is
//! copied or reallocated.

use crate::terrain::{Grid, GridGeometry};

/// The fusion rule's parameters (`[mapping]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionParams {
    /// Mahalanobis gate (standard deviations of estimate and measurement together).
    pub gate: f64,
    /// Added to a cell's variance by a measurement below the gate from a later frame (m²).
    pub below_gate_variance_m2: f64,
    /// Variance growth per second (m²/s).
    pub variance_growth_m2_s: f64,
}

impl FusionParams {
    pub fn from_config(m: &crate::config::MappingConfig) -> Self {
        Self {
            gate: m.mahalanobis_gate,
            below_gate_variance_m2: m.below_gate_variance_m2,
            variance_growth_m2_s: m.variance_growth_m2_s,
        }
    }
}

/// What one measurement did to its cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fused {
    /// The cell had no estimate: the measurement is it.
    First,
    /// Fused by the Kalman update.
    Fused,
    /// Above the gate: the measurement replaced the estimate.
    Replaced,
    /// Below the gate in the same frame: ignored.
    Ignored,
    /// Below the gate from a later frame: the cell's variance grew.
    Doubted,
    /// Outside the window.
    Outside,
}

/// The elevation map. Unobserved cells are NaN.
#[derive(Debug, Clone)]
pub struct ElevationMap {
    rows: usize,
    cols: usize,
    resolution_m: f64,
    /// World (x, y) of the lattice's cell (0, 0) corner.
    anchor_m: [f64; 2],
    /// Global (row, column) of the window's first cell.
    first: [i64; 2],
    params: FusionParams,
    height_m: Vec<f64>,
    /// Variance as of `stamp_ns` (m²).
    variance_m2: Vec<f64>,
    stamp_ns: Vec<u64>,
    /// Frame of the last update that set the estimate.
    frame: Vec<u32>,
    /// Measurements taken into the cell.
    points: Vec<u32>,
    frame_count: u32,
    /// Window rows and columns (first, last) changed since last taken.
    changed: Option<[usize; 4]>,
}

impl ElevationMap {
    /// An empty `rows × cols` window of `resolution_m` whose first cell's
    /// corner is at `origin_m` (which also anchors the lattice).
    pub fn new(
        rows: usize,
        cols: usize,
        resolution_m: f64,
        origin_m: [f64; 2],
        params: FusionParams,
    ) -> Self {
        let n = rows * cols;
        Self {
            rows,
            cols,
            resolution_m,
            anchor_m: origin_m,
            first: [0, 0],
            params,
            height_m: vec![f64::NAN; n],
            variance_m2: vec![f64::NAN; n],
            stamp_ns: vec![0; n],
            frame: vec![0; n],
            points: vec![0; n],
            frame_count: 0,
            changed: None,
        }
    }

    /// The window's geometry now.
    pub fn geometry(&self) -> GridGeometry {
        let origin = [
            self.anchor_m[0] + self.first[1] as f64 * self.resolution_m,
            self.anchor_m[1] + self.first[0] as f64 * self.resolution_m,
        ];
        GridGeometry::new(self.rows, self.cols, self.resolution_m, origin)
            .expect("a validated geometry")
    }

    /// Measurements from here on belong to a new frame.
    pub fn begin_frame(&mut self) {
        self.frame_count = self.frame_count.wrapping_add(1);
    }

    /// Slot of window cell (row, col).
    #[inline]
    fn slot(&self, row: usize, col: usize) -> usize {
        let i = (self.first[0] + row as i64).rem_euclid(self.rows as i64) as usize;
        let j = (self.first[1] + col as i64).rem_euclid(self.cols as i64) as usize;
        i * self.cols + j
    }

    /// Window (row, col) of world (x, y), if inside.
    #[inline]
    fn window_cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let gi = ((y - self.anchor_m[1]) / self.resolution_m).floor() - self.first[0] as f64;
        let gj = ((x - self.anchor_m[0]) / self.resolution_m).floor() - self.first[1] as f64;
        (gi >= 0.0 && gj >= 0.0 && gi < self.rows as f64 && gj < self.cols as f64)
            .then_some((gi as usize, gj as usize))
    }

    /// Fuse one height measurement `z` (m) of variance `variance_m2` at
    /// world (x, y), taken at `t_ns` (docs/method.md, elevation mapping, the
    /// rule of ANYbotics' elevation_mapping):
    /// * an empty cell takes the measurement;
    /// * within the Mahalanobis gate, |z − h| ≤ gate·√(σ²_h + σ²_z), the
    ///   Kalman update h += k(z − h), σ²_h ← (1 − k)σ²_h, k = σ²_h/(σ²_h + σ²_z);
    /// * above the gate the measurement replaces the estimate (something new
    ///   is there: a box put down, the top of a wall);
    /// * below the gate it is ignored within the frame that set the estimate
    ///   (a wall's lower face), and from a later frame adds
    ///   `below_gate_variance_m2` to the estimate's variance, so that the
    ///   ground under something that left is taken after a few frames.
    ///
    /// σ²_h grows by `variance_growth_m2_s` per second since the cell's last
    /// update (the map forgets), applied when the cell is next touched.
    #[inline]
    pub fn fuse(&mut self, x: f64, y: f64, z: f64, variance_m2: f64, t_ns: u64) -> Fused {
        let Some((row, col)) = self.window_cell(x, y) else {
            return Fused::Outside;
        };
        let i = self.slot(row, col);
        let outcome = self.fuse_slot(i, z, variance_m2, t_ns);
        if outcome != Fused::Ignored {
            self.mark(row, col);
        }
        outcome
    }

    #[inline]
    fn fuse_slot(&mut self, i: usize, z: f64, var_z: f64, t_ns: u64) -> Fused {
        let p = self.params;
        let h = self.height_m[i];
        if h.is_nan() {
            self.set(i, z, var_z, t_ns);
            return Fused::First;
        }
        let age_s = t_ns.saturating_sub(self.stamp_ns[i]) as f64 * 1e-9;
        let var_h = self.variance_m2[i] + p.variance_growth_m2_s * age_s;
        let d = z - h;
        let total = var_h + var_z;
        if d * d <= p.gate * p.gate * total {
            let k = var_h / total;
            self.height_m[i] = h + k * d;
            self.variance_m2[i] = (1.0 - k) * var_h;
            self.stamp_ns[i] = t_ns.max(self.stamp_ns[i]);
            self.points[i] = self.points[i].saturating_add(1);
            Fused::Fused
        } else if d > 0.0 {
            self.set(i, z, var_z, t_ns);
            Fused::Replaced
        } else if self.frame[i] == self.frame_count {
            Fused::Ignored
        } else {
            self.variance_m2[i] = var_h + p.below_gate_variance_m2;
            self.stamp_ns[i] = t_ns.max(self.stamp_ns[i]);
            Fused::Doubted
        }
    }

    fn set(&mut self, i: usize, z: f64, var_z: f64, t_ns: u64) {
        self.height_m[i] = z;
        self.variance_m2[i] = var_z;
        self.stamp_ns[i] = t_ns;
        self.frame[i] = self.frame_count;
        self.points[i] = self.points[i].saturating_add(1);
    }

    fn mark(&mut self, row: usize, col: usize) {
        self.changed = Some(match self.changed {
            None => [row, row, col, col],
            Some([r0, r1, c0, c1]) => [r0.min(row), r1.max(row), c0.min(col), c1.max(col)],
        });
    }

    /// The window rows and columns, `[first_row, last_row, first_col,
    /// last_col]`, changed since the last call.
    pub fn take_changed(&mut self) -> Option<[usize; 4]> {
        self.changed.take()
    }

    /// Move the window so that (x, y) is within `distance_m` of its centre,
    /// by whole cells; returns whether it moved. Cells that leave are
    /// cleared, the others keep their slots.
    pub fn recenter(&mut self, x: f64, y: f64, distance_m: f64) -> bool {
        let g = self.geometry();
        let [w, h] = g.size_m();
        let [ox, oy] = g.origin_m();
        let (cx, cy) = (ox + w / 2.0, oy + h / 2.0);
        if (x - cx).abs() <= distance_m && (y - cy).abs() <= distance_m {
            return false;
        }
        let res = self.resolution_m;
        let (gi, gj) = (
            ((y - self.anchor_m[1]) / res).floor(),
            ((x - self.anchor_m[0]) / res).floor(),
        );
        // Far beyond any drive (or not a number): stay.
        const REACH: f64 = 1e12;
        if !(gi.abs() < REACH && gj.abs() < REACH) {
            return false;
        }
        self.move_to([
            gi as i64 - self.rows as i64 / 2,
            gj as i64 - self.cols as i64 / 2,
        ])
    }

    /// Put the window's first cell at global cell `first`; returns whether
    /// it moved.
    pub fn move_to(&mut self, first: [i64; 2]) -> bool {
        let (Some(dr), Some(dc)) = (
            first[0].checked_sub(self.first[0]),
            first[1].checked_sub(self.first[1]),
        ) else {
            return false;
        };
        if dr == 0 && dc == 0 {
            return false;
        }
        if first.iter().any(|v| v.unsigned_abs() > 1 << 52) {
            return false;
        }
        let (rows, cols) = (self.rows as i64, self.cols as i64);
        // Global rows that enter the window reuse the slots of those that leave.
        let entering_rows = if dr > 0 {
            (self.first[0] + rows).max(first[0])..first[0] + rows
        } else {
            first[0]..(first[0] + rows).min(self.first[0])
        };
        let entering_cols = if dc > 0 {
            (self.first[1] + cols).max(first[1])..first[1] + cols
        } else {
            first[1]..(first[1] + cols).min(self.first[1])
        };
        for gi in entering_rows.take(self.rows) {
            let r = gi.rem_euclid(rows) as usize;
            for i in r * self.cols..(r + 1) * self.cols {
                self.clear_slot(i);
            }
        }
        for gj in entering_cols.take(self.cols) {
            let c = gj.rem_euclid(cols) as usize;
            for r in 0..self.rows {
                self.clear_slot(r * self.cols + c);
            }
        }
        self.first = first;
        // Everything is at a new place in the window.
        self.changed = Some([0, self.rows - 1, 0, self.cols - 1]);
        true
    }

    fn clear_slot(&mut self, i: usize) {
        self.height_m[i] = f64::NAN;
        self.variance_m2[i] = f64::NAN;
        self.stamp_ns[i] = 0;
        self.points[i] = 0;
    }

    /// Height at world (x, y) (NaN: unobserved); `None` outside.
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        self.window_cell(x, y)
            .map(|(r, c)| self.height_m[self.slot(r, c)])
    }

    /// Measurements taken into the cell at world (x, y).
    pub fn points_at(&self, x: f64, y: f64) -> Option<u32> {
        self.window_cell(x, y)
            .map(|(r, c)| self.points[self.slot(r, c)])
    }

    /// Copy window rows `rows` of the heights into the same rows of `dem`
    /// (the window's geometry).
    pub fn copy_rows_into(&self, rows: std::ops::Range<usize>, dem: &mut Grid<f64>) {
        let cols = self.cols;
        for r in rows {
            let i = (self.first[0] + r as i64).rem_euclid(self.rows as i64) as usize;
            let j0 = self.first[1].rem_euclid(self.cols as i64) as usize;
            let src = &self.height_m[i * cols..(i + 1) * cols];
            let dst = &mut dem.data_mut()[r * cols..(r + 1) * cols];
            // The window's row starts at slot column j0 and wraps.
            dst[..cols - j0].copy_from_slice(&src[j0..]);
            dst[cols - j0..].copy_from_slice(&src[..j0]);
        }
    }

    /// Heights as a grid of the window's geometry.
    pub fn heights(&self) -> Grid<f64> {
        let mut dem = Grid::filled(self.geometry(), f64::NAN);
        self.copy_rows_into(0..self.rows, &mut dem);
        dem
    }

    /// Variances at `t_ns` (their growth since each cell's update included)
    /// and measurement counts, as grids of the window's geometry.
    pub fn variances_and_counts(&self, t_ns: u64) -> (Grid<f64>, Grid<u32>) {
        let g = self.geometry();
        let mut var = Grid::filled(g, f64::NAN);
        let mut count = Grid::filled(g, 0u32);
        for r in 0..self.rows {
            for c in 0..self.cols {
                let i = self.slot(r, c);
                let age = t_ns.saturating_sub(self.stamp_ns[i]) as f64 * 1e-9;
                var.data_mut()[r * self.cols + c] =
                    self.variance_m2[i] + self.params.variance_growth_m2_s * age;
                count.data_mut()[r * self.cols + c] = self.points[i];
            }
        }
        (var, count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> FusionParams {
        FusionParams {
            gate: 3.0,
            below_gate_variance_m2: 0.01,
            variance_growth_m2_s: 0.0,
        }
    }

    #[test]
    fn the_kalman_update_averages_and_the_gate_replaces_or_doubts() {
        let mut m = ElevationMap::new(10, 10, 0.1, [0.0, 0.0], params());
        m.begin_frame();
        assert_eq!(m.fuse(0.55, 0.55, 1.0, 0.01, 0), Fused::First);
        assert_eq!(m.fuse(0.55, 0.55, 1.1, 0.01, 0), Fused::Fused);
        assert!((m.height_at(0.55, 0.55).unwrap() - 1.05).abs() < 1e-12);
        // Far above: replaced. Far below in the same frame: ignored.
        assert_eq!(m.fuse(0.55, 0.55, 3.0, 0.0001, 0), Fused::Replaced);
        assert_eq!(m.fuse(0.55, 0.55, 1.0, 0.0001, 0), Fused::Ignored);
        assert_eq!(m.height_at(0.55, 0.55), Some(3.0));
        // From later frames the ground comes back after a few.
        let mut frames = 0;
        while m.height_at(0.55, 0.55).unwrap() > 1.5 {
            m.begin_frame();
            m.fuse(0.55, 0.55, 1.0, 0.0001, 1);
            frames += 1;
            assert!(frames < 1000);
        }
        assert!(frames > 1, "{frames}");
        assert_eq!(m.fuse(5.0, 0.5, 1.0, 0.01, 0), Fused::Outside);
        assert_eq!(m.fuse(f64::NAN, 0.5, 1.0, 0.01, 0), Fused::Outside);
    }

    #[test]
    fn rolling_keeps_every_surviving_cell_and_clears_the_rest() {
        let mut m = ElevationMap::new(20, 30, 0.1, [-1.0, -1.0], params());
        m.begin_frame();
        let value = |x: f64, y: f64| 10.0 * x + y;
        let centre =
            |r: usize, c: usize, g: &GridGeometry| g.cell_center(crate::terrain::Cell::new(r, c));
        let g0 = m.geometry();
        for r in 0..20 {
            for c in 0..30 {
                let [x, y] = centre(r, c, &g0);
                m.fuse(x, y, value(x, y), 0.01, 0);
            }
        }
        for (dr, dc) in [(3i64, 7i64), (-5, 2), (0, -40), (25, 0), (1, 1)] {
            let before = m.heights();
            let first = [m.first[0] + dr, m.first[1] + dc];
            m.move_to(first);
            let g = m.geometry();
            for r in 0..20 {
                for c in 0..30 {
                    let [x, y] = centre(r, c, &g);
                    let now = m.height_at(x, y).unwrap();
                    match before.geometry().cell_of(x, y) {
                        Some(cell) => assert_eq!(
                            now.to_bits(),
                            before.get(cell).unwrap().to_bits(),
                            "cell ({r}, {c}) after a shift of ({dr}, {dc})"
                        ),
                        None => assert!(now.is_nan(), "a cell that entered holds {now}"),
                    }
                }
            }
            assert_eq!(m.take_changed(), Some([0, 19, 0, 29]));
        }
    }

    #[test]
    fn recentering_moves_by_whole_cells_only_when_far() {
        let mut m = ElevationMap::new(100, 100, 0.1, [0.0, 0.0], params());
        assert!(!m.recenter(5.5, 5.5, 1.0));
        assert!(m.recenter(7.03, 5.0, 1.0));
        let o = m.geometry().origin_m();
        assert!((o[0] - 2.0).abs() < 1e-9 && o[1].abs() < 1e-9, "{o:?}");
    }

    #[test]
    fn copy_rows_unwraps_the_ring() {
        let mut m = ElevationMap::new(4, 5, 1.0, [0.0, 0.0], params());
        m.move_to([2, 3]);
        m.begin_frame();
        let g = m.geometry();
        for r in 0..4 {
            for c in 0..5 {
                let [x, y] = g.cell_center(crate::terrain::Cell::new(r, c));
                m.fuse(x, y, (r * 10 + c) as f64, 0.01, 0);
            }
        }
        let dem = m.heights();
        for r in 0..4 {
            for c in 0..5 {
                assert_eq!(dem.data()[r * 5 + c], (r * 10 + c) as f64);
            }
        }
    }
}
