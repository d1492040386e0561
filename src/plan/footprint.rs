//! The robot's rectangular footprint against lethal cells.
//!
//! A pose collides when the centre of a lethal cell lies inside the
//! footprint rectangle grown by the configured margin and a quarter cell
//! (samples along a motion are spaced so that no point of the footprint
//! moves more than half a cell between two, so this covers the swept area;
//! the exact check,
//! [`Footprint::exact_contact`], used for start, goal and Reeds-Shepp
//! shots). The search's motion primitives use a faster, conservative check:
//! the cells each lattice heading covers, listed once per query from the
//! cell's centre, for a rectangle grown further by half a cell diagonal (the
//! pose may be anywhere in its cell) and by the sweep of half a heading step
//! (a sample's yaw is rounded to the nearest lattice heading), so it never
//! passes a pose the exact check refuses. A distance field (octile distance
//! from each cell to the nearest lethal cell) answers most checks of either
//! kind without visiting cells: a pose closer to a lethal cell than the
//! rectangle's inscribed radius collides, one farther than its
//! circumscribed radius does not, and only poses in between walk the cells.
//! Both shortcuts give exactly what the walk would.

use std::f64::consts::SQRT_2;

use crate::terrain::{Cell, Grid, GridGeometry};

/// Largest ratio of octile to Euclidean distance (at 22.5°): octile / this ≤ Euclidean.
const OCTILE_OVER_EUCLID: f64 = 1.082_392_200_292_394;

/// Octile distance (in cells) from each cell's centre to the nearest lethal
/// cell's centre; cells off the map count as lethal when `outside_lethal`.
#[derive(Debug, Clone)]
pub struct LethalField {
    geometry: GridGeometry,
    distance_cells: Vec<f32>,
    outside_lethal: bool,
}

impl LethalField {
    pub fn new(geometry: GridGeometry) -> Self {
        Self {
            geometry,
            distance_cells: vec![f32::INFINITY; geometry.len()],
            outside_lethal: false,
        }
    }

    /// The same field over a map moved to `geometry` (same shape): its
    /// distances are stale until the next [`update`](Self::update).
    pub(crate) fn move_to(&mut self, geometry: GridGeometry) {
        debug_assert_eq!(geometry.len(), self.geometry.len());
        self.geometry = geometry;
    }

    /// Recompute from a cost map (+∞ = lethal); allocates nothing. Two
    /// raster passes of the 1/√2 chamfer give the exact octile distance;
    /// each row takes the row before it in one vectorisable sweep, then
    /// its own left (right) neighbour in a second, which is the same
    /// recurrence as the cell-by-cell raster order.
    pub fn update(&mut self, cost: &Grid<f64>, outside_lethal: bool) {
        assert_eq!(cost.geometry(), &self.geometry, "lethal field geometry");
        self.outside_lethal = outside_lethal;
        let (rows, cols) = (self.geometry.rows(), self.geometry.cols());
        let d = &mut self.distance_cells;
        for r in 0..rows {
            let row = &mut d[r * cols..(r + 1) * cols];
            let costs = &cost.data()[r * cols..(r + 1) * cols];
            for (c, (di, cost)) in row.iter_mut().zip(costs).enumerate() {
                *di = if cost.is_infinite() {
                    0.0
                } else if outside_lethal {
                    (r + 1).min(c + 1).min(rows - r).min(cols - c) as f32
                } else {
                    f32::INFINITY
                };
            }
        }
        let diag = SQRT_2 as f32;
        // Row `r` from the finished row `from` beside it (the one before in
        // the forward pass, after in the backward one).
        let from_row = |d: &mut [f32], r: usize, from: usize| {
            let (a, b) = d.split_at_mut(r.max(from) * cols);
            let (row, other) = if r > from {
                (&mut b[..cols], &a[from * cols..(from + 1) * cols])
            } else {
                (&mut a[r * cols..(r + 1) * cols], &b[..cols])
            };
            for (v, c) in row.iter_mut().zip(other) {
                *v = v.min(c + 1.0);
            }
            // Diagonals, as whole shifted slices so the loops vectorise.
            for (v, c) in row[1..].iter_mut().zip(&other[..cols - 1]) {
                *v = v.min(c + diag);
            }
            for (v, c) in row[..cols - 1].iter_mut().zip(&other[1..]) {
                *v = v.min(c + diag);
            }
        };
        for r in 0..rows {
            if r > 0 {
                from_row(d, r, r - 1);
            }
            let row = &mut d[r * cols..(r + 1) * cols];
            for c in 1..cols {
                row[c] = row[c].min(row[c - 1] + 1.0);
            }
        }
        for r in (0..rows).rev() {
            if r + 1 < rows {
                from_row(d, r, r + 1);
            }
            let row = &mut d[r * cols..(r + 1) * cols];
            for c in (0..cols.saturating_sub(1)).rev() {
                row[c] = row[c].min(row[c + 1] + 1.0);
            }
        }
    }

    /// Octile distance (cells) from `index`'s centre to the nearest lethal centre.
    #[inline(always)]
    pub fn distance_cells(&self, index: usize) -> f32 {
        self.distance_cells[index]
    }

    pub fn outside_lethal(&self) -> bool {
        self.outside_lethal
    }
}

/// The footprint's cells for each heading of the search lattice, and the
/// exact check.
#[derive(Debug, Clone)]
pub struct Footprint {
    /// Half length and half width of the rectangle grown by the margin and a
    /// quarter cell (m).
    exact_half_m: (f64, f64),
    /// The same grown for the lattice check (m).
    lattice_half_m: (f64, f64),
    resolution_m: f64,
    /// Inscribed and circumscribed radius of the lattice rectangle (cells;
    /// the circumscribed one scaled to compare with octile distances).
    inscribed_cells: f32,
    circumscribed_cells: f32,
    /// Cells a lattice heading's list spans at most from the centre.
    reach: i32,
    /// (Δrow, Δcol) of every covered cell, heading after heading.
    offsets: Vec<(i32, i32)>,
    /// Start of each heading's run in `offsets` (one more entry than headings).
    starts: Vec<usize>,
}

/// Largest footprint table (cells tried per heading × headings).
pub const MAX_FOOTPRINT_CELLS: usize = 1 << 24;

impl Footprint {
    /// A `length_m × width_m` rectangle centred on the pose, grown by
    /// `margin_m`, on a grid of `resolution_m`, for `headings` lattice
    /// headings; `None` if its table would exceed [`MAX_FOOTPRINT_CELLS`].
    pub fn new(
        length_m: f64,
        width_m: f64,
        margin_m: f64,
        resolution_m: f64,
        headings: usize,
    ) -> Option<Self> {
        // Samples along a motion are close enough that no point of the
        // footprint moves more than half a cell between two of them, so the
        // swept area lies within a quarter cell of the samples' rectangles.
        let grow_exact = margin_m + resolution_m / 4.0;
        let exact = (length_m / 2.0 + grow_exact, width_m / 2.0 + grow_exact);
        let half_step = std::f64::consts::PI / headings as f64;
        let grow = resolution_m * SQRT_2 / 2.0 + exact.0.hypot(exact.1) * half_step;
        let (hl, hw) = (exact.0 + grow, exact.1 + grow);
        let circumscribed = hl.hypot(hw);
        let reach = (circumscribed / resolution_m).ceil() + 1.0;
        let per_heading = (2.0 * reach + 1.0).powi(2);
        let cells = per_heading * headings as f64;
        if cells.is_nan() || cells > MAX_FOOTPRINT_CELLS as f64 {
            return None;
        }
        // The rectangle's own cells, not the square around it, plus a rim.
        let estimate = ((2.0 * hl / resolution_m + 3.0) * (2.0 * hw / resolution_m + 3.0)) as usize;
        Some(Self {
            exact_half_m: exact,
            lattice_half_m: (hl, hw),
            resolution_m,
            inscribed_cells: (hl.min(hw) / resolution_m) as f32,
            circumscribed_cells: (circumscribed / resolution_m * OCTILE_OVER_EUCLID) as f32,
            reach: reach as i32,
            offsets: Vec::with_capacity(estimate.min(per_heading as usize) * headings),
            starts: Vec::with_capacity(headings + 1),
        })
    }

    /// List the covered cells for headings `yaw0 + i·2π/headings`.
    pub fn set_headings(&mut self, yaw0: f64, headings: usize) {
        self.offsets.clear();
        self.starts.clear();
        let res = self.resolution_m;
        let (hl, hw) = self.lattice_half_m;
        let reach = self.reach;
        for h in 0..headings {
            self.starts.push(self.offsets.len());
            let (s, c) = (yaw0 + h as f64 * std::f64::consts::TAU / headings as f64).sin_cos();
            for dr in -reach..=reach {
                for dc in -reach..=reach {
                    let (x, y) = (dc as f64 * res, dr as f64 * res);
                    let along = x * c + y * s;
                    let across = -x * s + y * c;
                    if along.abs() <= hl && across.abs() <= hw {
                        self.offsets.push((dr, dc));
                    }
                }
            }
        }
        self.starts.push(self.offsets.len());
    }

    /// Inscribed radius of the lattice rectangle (cells): a cell whose
    /// centre is this close to a lethal one can hold the robot at no heading.
    pub fn inscribed_cells(&self) -> f32 {
        self.inscribed_cells
    }

    /// Circumscribed radius of the lattice rectangle (m): how far a corner
    /// is from the centre, which bounds how far it sweeps on a turn.
    pub fn circumscribed_m(&self) -> f64 {
        self.lattice_half_m.0.hypot(self.lattice_half_m.1)
    }

    /// Whether the robot at `cell` with lattice heading `heading` covers a
    /// lethal cell (or leaves the map where that is lethal), by the
    /// conservative lattice check.
    #[inline]
    pub fn collides(&self, field: &LethalField, cell: Cell, heading: usize) -> bool {
        let g = &field.geometry;
        let d = field.distance_cells(cell.row * g.cols() + cell.col);
        if d <= self.inscribed_cells {
            return true;
        }
        if d > self.circumscribed_cells {
            return false;
        }
        self.first_contact(field, cell, heading).is_some()
    }

    /// What the exact footprint at `pose` touches, if anything: a lethal cell
    /// whose centre lies inside the rectangle grown by the margin and a
    /// quarter cell, or the
    /// map's edge where that is lethal. `None` also for a pose off the map
    /// whose footprint touches nothing (the caller checks the pose itself).
    pub fn exact_contact(&self, field: &LethalField, pose: super::Pose) -> Option<Contact> {
        let g = &field.geometry;
        let res = self.resolution_m;
        let (hl, hw) = self.exact_half_m;
        if let Some(cell) = g.cell_of(pose.x, pose.y) {
            // The pose is within half a diagonal of its cell's centre.
            let d = field.distance_cells(cell.row * g.cols() + cell.col) as f64 * res;
            let slack = res * SQRT_2 / 2.0;
            if d + slack <= hl.min(hw) {
                // Some lethal centre (or the edge) is inside the inscribed circle.
                return Some(self.walk_exact(field, pose).unwrap_or(Contact::OffMap));
            }
            if d / OCTILE_OVER_EUCLID - slack > hl.hypot(hw) {
                return None;
            }
        }
        self.walk_exact(field, pose)
    }

    /// The exact check, cell by cell over the rectangle's bounding box.
    fn walk_exact(&self, field: &LethalField, pose: super::Pose) -> Option<Contact> {
        let g = &field.geometry;
        let res = self.resolution_m;
        let (hl, hw) = self.exact_half_m;
        let [x0, y0] = g.origin_m();
        let (s, c) = pose.yaw.sin_cos();
        let reach = hl.hypot(hw);
        let col_lo = ((pose.x - reach - x0) / res - 0.5).floor() as i64;
        let col_hi = ((pose.x + reach - x0) / res - 0.5).ceil() as i64;
        let row_lo = ((pose.y - reach - y0) / res - 0.5).floor() as i64;
        let row_hi = ((pose.y + reach - y0) / res - 0.5).ceil() as i64;
        let (rows, cols) = (g.rows() as i64, g.cols() as i64);
        for r in row_lo..=row_hi {
            for col in col_lo..=col_hi {
                let (x, y) = (x0 + (col as f64 + 0.5) * res, y0 + (r as f64 + 0.5) * res);
                let (dx, dy) = (x - pose.x, y - pose.y);
                if (dx * c + dy * s).abs() > hl || (-dx * s + dy * c).abs() > hw {
                    continue;
                }
                if r < 0 || col < 0 || r >= rows || col >= cols {
                    if field.outside_lethal {
                        return Some(Contact::OffMap);
                    }
                    continue;
                }
                if field.distance_cells((r * cols + col) as usize) == 0.0 {
                    return Some(Contact::Lethal(Cell::new(r as usize, col as usize)));
                }
            }
        }
        None
    }

    /// What the lattice footprint at `cell` with lattice heading `heading`
    /// touches first, walking the list: for the ambiguous band.
    pub fn first_contact(
        &self,
        field: &LethalField,
        cell: Cell,
        heading: usize,
    ) -> Option<Contact> {
        let g = &field.geometry;
        let (rows, cols) = (g.rows() as i32, g.cols() as i32);
        for &(dr, dc) in &self.offsets[self.starts[heading]..self.starts[heading + 1]] {
            let (r, c) = (cell.row as i32 + dr, cell.col as i32 + dc);
            if r < 0 || c < 0 || r >= rows || c >= cols {
                if field.outside_lethal {
                    return Some(Contact::OffMap);
                }
                continue;
            }
            if field.distance_cells((r * cols + c) as usize) == 0.0 {
                return Some(Contact::Lethal(Cell::new(r as usize, c as usize)));
            }
        }
        None
    }
}

/// What a footprint touched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contact {
    /// A lethal cell.
    Lethal(Cell),
    /// Ground beyond the map's edge (lethal for the planner, which keeps
    /// the footprint on the map).
    OffMap,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_is_the_octile_distance_and_shortcuts_agree_with_the_list() {
        let g = GridGeometry::new(40, 50, 0.1, [0.0, 0.0]).unwrap();
        let mut cost = Grid::filled(g, 0.1);
        let lethal = [Cell::new(10, 10), Cell::new(30, 35), Cell::new(22, 5)];
        for &c in &lethal {
            cost[c] = f64::INFINITY;
        }
        let mut field = LethalField::new(g);
        field.update(&cost, false);
        for r in 0..40usize {
            for c in 0..50usize {
                let octile = lethal
                    .iter()
                    .map(|l| {
                        let (a, b) = (r.abs_diff(l.row) as f64, c.abs_diff(l.col) as f64);
                        a.max(b) + (SQRT_2 - 1.0) * a.min(b)
                    })
                    .fold(f64::INFINITY, f64::min);
                let got = field.distance_cells(r * 50 + c) as f64;
                assert!((got - octile).abs() < 1e-4, "({r},{c}): {got} vs {octile}");
            }
        }
        let mut fp = Footprint::new(0.93, 0.70, 0.05, 0.1, 72).unwrap();
        fp.set_headings(0.3, 72);
        for outside_lethal in [false, true] {
            field.update(&cost, outside_lethal);
            for h in [0, 9, 17, 40] {
                for r in 0..40 {
                    for c in 0..50 {
                        let cell = Cell::new(r, c);
                        let slow = fp.first_contact(&field, cell, h).is_some();
                        assert_eq!(fp.collides(&field, cell, h), slow, "({r},{c}) heading {h}");
                    }
                }
            }
        }
        // Map edges: lethal only when asked for.
        let clear = Grid::filled(g, 0.1);
        field.update(&clear, true);
        assert!(fp.collides(&field, Cell::new(1, 25), 0));
        assert!(!fp.collides(&field, Cell::new(20, 25), 0));
        field.update(&clear, false);
        assert!(!fp.collides(&field, Cell::new(1, 25), 0));
    }

    #[test]
    fn footprint_turns_with_the_heading() {
        let mut fp = Footprint::new(1.0, 0.2, 0.0, 0.1, 4).unwrap();
        fp.set_headings(0.0, 4);
        let span = |h: usize| {
            let cells = &fp.offsets[fp.starts[h]..fp.starts[h + 1]];
            let cols =
                cells.iter().map(|o| o.1).max().unwrap() - cells.iter().map(|o| o.1).min().unwrap();
            let rows =
                cells.iter().map(|o| o.0).max().unwrap() - cells.iter().map(|o| o.0).min().unwrap();
            (rows, cols)
        };
        let (r0, c0) = span(0);
        let (r1, c1) = span(1);
        assert!(c0 > r0 && r1 > c1, "{r0}x{c0} then {r1}x{c1}");
    }
}
