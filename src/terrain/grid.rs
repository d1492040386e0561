//! The one grid type of Ridgeline: elevation, features and costs all live on it.
//!
//! Conventions (docs/file-formats.md): `rows × cols` cells of side `resolution` metres;
//! `origin` is the world (x, y) of the outer corner of cell (0, 0); cell
//! (row, col) spans x ∈ [x0 + col·res, x0 + (col+1)·res) and
//! y ∈ [y0 + row·res, y0 + (row+1)·res). Row index grows with y; storage is
//! row-major, index = row·cols + col. Unknown elevation is NaN.

use thiserror::Error;

/// A grid was described by impossible numbers.
#[derive(Debug, Error, PartialEq)]
pub enum GridError {
    #[error("grid has {rows} × {cols} cells; both must be at least 1")]
    Empty { rows: usize, cols: usize },
    #[error("grid resolution {} m is not between 1 µm and 1000 km", short(*.0))]
    BadResolution(f64),
    #[error("grid origin ({}, {}) m is not finite", short(*.0), short(*.1))]
    BadOrigin(f64, f64),
    #[error("grid data holds {actual} values but {rows} × {cols} = {expected} are needed")]
    WrongLength {
        rows: usize,
        cols: usize,
        expected: usize,
        actual: usize,
    },
}

/// A number as a person reads it: plain where that is short, else in exponent form.
pub fn short(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Finest cell side a grid may have (m); finer is a unit error.
pub const MIN_RESOLUTION_M: f64 = 1e-6;
/// Coarsest cell side a grid may have (m).
pub const MAX_RESOLUTION_M: f64 = 1e6;

/// A cell address. `row` grows with y, `col` with x.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    pub row: usize,
    pub col: usize,
}

impl Cell {
    pub const fn new(row: usize, col: usize) -> Self {
        Self { row, col }
    }
}

/// Where a grid lies in the world and how finely it is cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    rows: usize,
    cols: usize,
    resolution_m: f64,
    origin_m: [f64; 2],
}

impl GridGeometry {
    pub fn new(
        rows: usize,
        cols: usize,
        resolution_m: f64,
        origin_m: [f64; 2],
    ) -> Result<Self, GridError> {
        if rows == 0 || cols == 0 {
            return Err(GridError::Empty { rows, cols });
        }
        if !(MIN_RESOLUTION_M..=MAX_RESOLUTION_M).contains(&resolution_m) {
            return Err(GridError::BadResolution(resolution_m));
        }
        if !(origin_m[0].is_finite() && origin_m[1].is_finite()) {
            return Err(GridError::BadOrigin(origin_m[0], origin_m[1]));
        }
        Ok(Self {
            rows,
            cols,
            resolution_m,
            origin_m,
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// Side of one cell (m).
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    /// World (x, y) of the outer corner of cell (0, 0) (m).
    pub fn origin_m(&self) -> [f64; 2] {
        self.origin_m
    }
    pub fn len(&self) -> usize {
        self.rows * self.cols
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Extent along x and y (m).
    pub fn size_m(&self) -> [f64; 2] {
        [
            self.cols as f64 * self.resolution_m,
            self.rows as f64 * self.resolution_m,
        ]
    }

    /// Row-major storage index of a cell, `None` outside the grid.
    pub fn index(&self, cell: Cell) -> Option<usize> {
        self.contains(cell).then(|| cell.row * self.cols + cell.col)
    }

    /// The cell at a storage index (`index < len()`).
    pub fn cell_at(&self, index: usize) -> Cell {
        Cell::new(index / self.cols, index % self.cols)
    }

    pub fn contains(&self, cell: Cell) -> bool {
        cell.row < self.rows && cell.col < self.cols
    }

    /// The cell holding world point (x, y), `None` outside the grid or for a
    /// non-finite point. Cells are half-open: a point on the far edge is outside.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<Cell> {
        let cx = (x - self.origin_m[0]) / self.resolution_m;
        let cy = (y - self.origin_m[1]) / self.resolution_m;
        // Non-negative and finite: truncation is floor (and, unlike `floor`
        // on baseline x86-64, not a library call in the planner's inner loop).
        if !(cx >= 0.0 && cy >= 0.0 && cx.is_finite() && cy.is_finite()) {
            return None;
        }
        let cell = Cell::new(cy as usize, cx as usize);
        self.contains(cell).then_some(cell)
    }

    /// World (x, y) of a cell's centre (m).
    pub fn cell_center(&self, cell: Cell) -> [f64; 2] {
        [
            self.origin_m[0] + (cell.col as f64 + 0.5) * self.resolution_m,
            self.origin_m[1] + (cell.row as f64 + 0.5) * self.resolution_m,
        ]
    }

    /// The up-to-8 neighbours of a cell that lie inside the grid, in the order of [`MOVES`].
    pub fn neighbours8(&self, cell: Cell) -> impl Iterator<Item = Cell> + '_ {
        MOVES.iter().filter_map(move |&m| self.step(cell, m))
    }

    /// The cell one move from `cell`, `None` off the grid.
    pub fn step(&self, cell: Cell, (dr, dc): (isize, isize)) -> Option<Cell> {
        let n = Cell::new(
            cell.row.checked_add_signed(dr)?,
            cell.col.checked_add_signed(dc)?,
        );
        self.contains(n).then_some(n)
    }
}

/// Length of a neighbour move (Δrow, Δcol) on cells of `resolution_m`:
/// the resolution, √2 times it on a diagonal.
pub fn move_length_m((dr, dc): (isize, isize), resolution_m: f64) -> f64 {
    if dr != 0 && dc != 0 {
        resolution_m * std::f64::consts::SQRT_2
    } else {
        resolution_m
    }
}

/// The 8 neighbour moves as (Δrow, Δcol), numbered 0–7 counter-clockwise from
/// east: 0 E, 1 NE, 2 N, 3 NW, 4 W, 5 SW, 6 S, 7 SE (row grows northwards).
/// These are the actions of the feature-state MDP.
pub const MOVES: [(isize, isize); 8] = [
    (0, 1),
    (1, 1),
    (1, 0),
    (1, -1),
    (0, -1),
    (-1, -1),
    (-1, 0),
    (-1, 1),
];

/// Values on a grid, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid<T> {
    geometry: GridGeometry,
    data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    /// A grid with every cell set to `fill`.
    pub fn filled(geometry: GridGeometry, fill: T) -> Self {
        Self {
            data: vec![fill; geometry.len()],
            geometry,
        }
    }
}

impl<T> Grid<T> {
    /// A grid over `data`, which must hold exactly rows × cols values in row-major order.
    pub fn from_vec(geometry: GridGeometry, data: Vec<T>) -> Result<Self, GridError> {
        if data.len() != geometry.len() {
            return Err(GridError::WrongLength {
                rows: geometry.rows,
                cols: geometry.cols,
                expected: geometry.len(),
                actual: data.len(),
            });
        }
        Ok(Self { geometry, data })
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }
    pub fn rows(&self) -> usize {
        self.geometry.rows
    }
    pub fn cols(&self) -> usize {
        self.geometry.cols
    }
    pub fn data(&self) -> &[T] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_data(self) -> Vec<T> {
        self.data
    }

    /// The same values on a moved grid of the same size (a rolling map's
    /// window after it moved; the caller refreshes the values). Nothing
    /// is reallocated.
    pub fn move_to(&mut self, geometry: GridGeometry) -> Result<(), GridError> {
        if geometry.rows != self.geometry.rows || geometry.cols != self.geometry.cols {
            return Err(GridError::WrongLength {
                rows: geometry.rows,
                cols: geometry.cols,
                expected: geometry.len(),
                actual: self.data.len(),
            });
        }
        self.geometry = geometry;
        Ok(())
    }

    pub fn get(&self, cell: Cell) -> Option<&T> {
        self.geometry.index(cell).map(|i| &self.data[i])
    }

    pub fn get_mut(&mut self, cell: Cell) -> Option<&mut T> {
        self.geometry.index(cell).map(|i| &mut self.data[i])
    }

    /// The value at world point (x, y), `None` outside the grid.
    pub fn at_world(&self, x: f64, y: f64) -> Option<&T> {
        self.geometry.cell_of(x, y).and_then(|c| self.get(c))
    }

    /// One row (constant y), west to east.
    pub fn row(&self, row: usize) -> &[T] {
        let cols = self.geometry.cols;
        &self.data[row * cols..(row + 1) * cols]
    }

    /// A grid of the same geometry holding `f` of every value.
    pub fn map<U>(&self, f: impl FnMut(&T) -> U) -> Grid<U> {
        Grid {
            geometry: self.geometry,
            data: self.data.iter().map(f).collect(),
        }
    }
}

impl<T> std::ops::Index<Cell> for Grid<T> {
    type Output = T;
    /// Panics outside the grid; use [`Grid::get`] for cells that may be outside.
    fn index(&self, cell: Cell) -> &T {
        assert!(self.geometry.contains(cell), "cell {cell:?} outside grid");
        &self.data[cell.row * self.geometry.cols + cell.col]
    }
}

impl<T> std::ops::IndexMut<Cell> for Grid<T> {
    fn index_mut(&mut self, cell: Cell) -> &mut T {
        assert!(self.geometry.contains(cell), "cell {cell:?} outside grid");
        &mut self.data[cell.row * self.geometry.cols + cell.col]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geo() -> GridGeometry {
        GridGeometry::new(3, 4, 0.5, [10.0, -2.0]).unwrap()
    }

    #[test]
    fn world_to_cell_follows_the_conventions() {
        let g = geo();
        assert_eq!(g.cell_of(10.0, -2.0), Some(Cell::new(0, 0)));
        assert_eq!(g.cell_of(10.49, -1.51), Some(Cell::new(0, 0)));
        assert_eq!(g.cell_of(10.5, -1.5), Some(Cell::new(1, 1)));
        // Row grows with y.
        assert_eq!(g.cell_of(10.1, -0.6), Some(Cell::new(2, 0)));
        // Far edges are outside (half-open cells).
        assert_eq!(g.cell_of(12.0, -1.0), None);
        assert_eq!(g.cell_of(11.0, -0.5), None);
        assert_eq!(g.cell_of(9.99, -1.0), None);
        assert_eq!(g.cell_of(f64::NAN, 0.0), None);
        assert_eq!(g.cell_of(f64::INFINITY, -1.0), None);
    }

    #[test]
    fn cell_centre_round_trips() {
        let g = geo();
        for i in 0..g.len() {
            let c = g.cell_at(i);
            let [x, y] = g.cell_center(c);
            assert_eq!(g.cell_of(x, y), Some(c));
            assert_eq!(g.index(c), Some(i));
        }
        assert_eq!(g.cell_center(Cell::new(2, 3)), [11.75, -0.75]);
    }

    #[test]
    fn neighbours_stay_inside() {
        let g = geo();
        assert_eq!(g.neighbours8(Cell::new(0, 0)).count(), 3);
        assert_eq!(g.neighbours8(Cell::new(1, 1)).count(), 8);
        assert_eq!(g.neighbours8(Cell::new(2, 3)).count(), 3);
    }

    #[test]
    fn bad_geometry_is_refused() {
        assert!(GridGeometry::new(0, 3, 0.1, [0.0, 0.0]).is_err());
        assert!(GridGeometry::new(3, 3, 0.0, [0.0, 0.0]).is_err());
        assert!(GridGeometry::new(3, 3, f64::NAN, [0.0, 0.0]).is_err());
        assert!(GridGeometry::new(3, 3, 1e-320, [0.0, 0.0]).is_err());
        assert!(GridGeometry::new(3, 3, 0.1, [f64::INFINITY, 0.0]).is_err());
        assert!(Grid::from_vec(geo(), vec![0.0; 11]).is_err());
        let grid = Grid::from_vec(geo(), (0..12).collect::<Vec<_>>()).unwrap();
        assert_eq!(grid[Cell::new(1, 2)], 6);
        assert_eq!(grid.row(2), &[8, 9, 10, 11]);
        assert_eq!(grid.get(Cell::new(3, 0)), None);
    }
}
