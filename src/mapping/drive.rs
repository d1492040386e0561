//! The DEM of a whole drive (a recorded demonstration's): the rolling
//! map's known cells kept in a fixed world grid as the map moves on, and
//! the union of two such DEMs (recordings into one set share one DEM in
//! one world frame). Every grid here lies on the world lattice — cell
//! edges at whole multiples of the resolution from (0, 0) — so that DEMs
//! of different drives line up cell for cell.

use thiserror::Error;

use crate::config::RECORDING_MAX_CELLS;
use crate::terrain::{Cell, Grid, GridError, GridGeometry};

#[derive(Debug, Error)]
pub enum DriveDemError {
    #[error(transparent)]
    Grid(#[from] GridError),
    #[error(
        "the set's DEM has {old} m cells, this drive's {new} m: record into another set, or map at {old} m"
    )]
    Resolution { old: f64, new: f64 },
    #[error(
        "the set's DEM at origin ({x}, {y}) m is not on the world lattice of its {res} m cells: it was not recorded by Ridgeline"
    )]
    OffLattice { x: f64, y: f64, res: f64 },
    #[error("the union of the two DEMs would be {rows} × {cols} cells, more than {max}")]
    TooLarge {
        rows: usize,
        cols: usize,
        max: usize,
    },
}

/// A square world grid `extent_m` on a side around `center`, on the world
/// lattice of `resolution_m` cells, every cell unknown (NaN).
fn world_geometry(
    center: [f64; 2],
    extent_m: f64,
    resolution_m: f64,
) -> Result<GridGeometry, GridError> {
    let n = (extent_m / resolution_m).ceil().max(1.0) as usize;
    let corner = |c: f64| ((c - 0.5 * extent_m) / resolution_m).floor() * resolution_m;
    GridGeometry::new(n, n, resolution_m, [corner(center[0]), corner(center[1])])
}

/// Whether `origin` lies on the world lattice of `res` cells.
fn on_lattice(origin: [f64; 2], res: f64) -> bool {
    origin.iter().all(|&o| {
        let k = o / res;
        (k - k.round()).abs() < 1e-6
    })
}

/// The DEM of a drive so far.
#[derive(Debug, Clone)]
pub struct DriveDem {
    grid: Grid<f64>,
    /// Rows and columns seen: [row_lo, row_hi, col_lo, col_hi] (inclusive).
    seen: Option<[usize; 4]>,
    /// Known cells of the rolling map that fell outside the grid.
    pub dropped: u64,
}

impl DriveDem {
    /// Room for a drive within `extent_m` × `extent_m` around `center`
    /// (allocated here, once: absorbing allocates nothing).
    pub fn around(center: [f64; 2], extent_m: f64, resolution_m: f64) -> Result<Self, GridError> {
        let g = world_geometry(center, extent_m, resolution_m)?;
        Ok(Self {
            grid: Grid::filled(g, f64::NAN),
            seen: None,
            dropped: 0,
        })
    }

    /// Copy in every known cell of `map` (the rolling map; its newest
    /// heights win), each into the world cell holding its centre.
    pub fn absorb(&mut self, map: &Grid<f64>) {
        let g = *map.geometry();
        let world = *self.grid.geometry();
        for (i, &h) in map.data().iter().enumerate() {
            if !h.is_finite() {
                continue;
            }
            let [x, y] = g.cell_center(g.cell_at(i));
            let Some(c) = world.cell_of(x, y) else {
                self.dropped += 1;
                continue;
            };
            *self.grid.get_mut(c).expect("inside") = h;
            self.seen = Some(match self.seen {
                None => [c.row, c.row, c.col, c.col],
                Some([r0, r1, c0, c1]) => {
                    [r0.min(c.row), r1.max(c.row), c0.min(c.col), c1.max(c.col)]
                }
            });
        }
    }

    /// The DEM of what was seen, cropped to it (`None`: nothing yet).
    pub fn snapshot(&self) -> Option<Grid<f64>> {
        let [r0, r1, c0, c1] = self.seen?;
        let w = self.grid.geometry();
        let res = w.resolution_m();
        let o = w.origin_m();
        let g = GridGeometry::new(
            r1 - r0 + 1,
            c1 - c0 + 1,
            res,
            [o[0] + c0 as f64 * res, o[1] + r0 as f64 * res],
        )
        .ok()?;
        let mut out = Grid::filled(g, f64::NAN);
        for r in r0..=r1 {
            let row = &self.grid.row(r)[c0..=c1];
            for (c, &h) in row.iter().enumerate() {
                *out.get_mut(Cell::new(r - r0, c)).expect("inside") = h;
            }
        }
        Some(out)
    }
}

/// `new` over `old`: the union of their extents, `new`'s known cells over
/// `old`'s. Both must share the resolution and the world lattice.
pub fn merge(old: &Grid<f64>, new: &Grid<f64>) -> Result<Grid<f64>, DriveDemError> {
    let (go, gn) = (old.geometry(), new.geometry());
    let res = gn.resolution_m();
    if (go.resolution_m() - res).abs() > 1e-9 * res {
        return Err(DriveDemError::Resolution {
            old: go.resolution_m(),
            new: res,
        });
    }
    for o in [go.origin_m(), gn.origin_m()] {
        if !on_lattice(o, res) {
            return Err(DriveDemError::OffLattice {
                x: o[0],
                y: o[1],
                res,
            });
        }
    }
    // Everything in whole cells from the world's (0, 0).
    let cell0 = |g: &GridGeometry| {
        let o = g.origin_m();
        [(o[0] / res).round() as i64, (o[1] / res).round() as i64]
    };
    let (a, b) = (cell0(go), cell0(gn));
    let lo = [a[0].min(b[0]), a[1].min(b[1])];
    let hi = [
        (a[0] + go.cols() as i64).max(b[0] + gn.cols() as i64),
        (a[1] + go.rows() as i64).max(b[1] + gn.rows() as i64),
    ];
    let (cols, rows) = ((hi[0] - lo[0]) as usize, (hi[1] - lo[1]) as usize);
    if rows.saturating_mul(cols) > RECORDING_MAX_CELLS {
        return Err(DriveDemError::TooLarge {
            rows,
            cols,
            max: RECORDING_MAX_CELLS,
        });
    }
    let g = GridGeometry::new(rows, cols, res, [lo[0] as f64 * res, lo[1] as f64 * res])?;
    let mut out = Grid::filled(g, f64::NAN);
    for (grid, at) in [(old, a), (new, b)] {
        let (dc, dr) = ((at[0] - lo[0]) as usize, (at[1] - lo[1]) as usize);
        for r in 0..grid.rows() {
            for (c, &h) in grid.row(r).iter().enumerate() {
                if h.is_finite() {
                    *out.get_mut(Cell::new(r + dr, c + dc)).expect("inside") = h;
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rolling(origin: [f64; 2], n: usize, h: f64) -> Grid<f64> {
        Grid::filled(GridGeometry::new(n, n, 0.1, origin).unwrap(), h)
    }

    #[test]
    fn what_the_rolling_map_saw_is_kept_as_it_moves_on() {
        let mut d = DriveDem::around([0.0, 0.0], 20.0, 0.1).unwrap();
        assert!(d.snapshot().is_none());
        // Two positions of a 2 m map, off the lattice by a fraction.
        d.absorb(&rolling([-1.03, -1.03], 20, 1.0));
        d.absorb(&rolling([0.97, -1.03], 20, 2.0));
        let s = d.snapshot().unwrap();
        assert_eq!((s.rows(), s.cols()), (20, 40));
        assert!(on_lattice(s.geometry().origin_m(), 0.1));
        // The first map's cells that the second did not cover are kept.
        assert_eq!(*s.at_world(-0.5, 0.0).unwrap(), 1.0);
        assert_eq!(*s.at_world(1.5, 0.0).unwrap(), 2.0);
        assert!(s.data().iter().all(|h| h.is_finite()));
        // Unknown cells stay unknown; outside the extent is counted.
        d.absorb(&rolling([50.0, 50.0], 2, 3.0));
        assert_eq!(d.dropped, 4);
    }

    #[test]
    fn two_drives_merge_into_their_union_newest_on_top() {
        let a = rolling([0.0, 0.0], 10, 1.0);
        let mut b = rolling([0.5, 0.5], 10, 2.0);
        b.data_mut()[0] = f64::NAN; // unknown in b: a's kept there
        let m = merge(&a, &b).unwrap();
        assert_eq!((m.rows(), m.cols()), (15, 15));
        assert_eq!(*m.at_world(0.05, 0.05).unwrap(), 1.0);
        assert_eq!(
            *m.at_world(0.55, 0.55).unwrap(),
            1.0,
            "a under b's unknown cell"
        );
        assert_eq!(*m.at_world(0.65, 0.55).unwrap(), 2.0);
        assert!(m.at_world(1.4, 0.05).unwrap().is_nan(), "neither saw it");
        // Another resolution or an origin off the lattice is refused.
        let coarse = Grid::filled(GridGeometry::new(5, 5, 0.2, [0.0, 0.0]).unwrap(), 0.0);
        assert!(matches!(
            merge(&a, &coarse),
            Err(DriveDemError::Resolution { .. })
        ));
        let off = rolling([0.03, 0.0], 5, 0.0);
        assert!(matches!(
            merge(&off, &a),
            Err(DriveDemError::OffLattice { .. })
        ));
    }
}
