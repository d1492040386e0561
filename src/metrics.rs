//! How good a trajectory is (paper §4.3, §5.2; docs/method.md, metrics).

use crate::irl::trajectory::{TrajectoryError, cells_crossed};
use crate::terrain::{Cell, Grid, GridGeometry};

/// TL: length of the polyline through `points` (m).
pub fn trajectory_length(points: impl IntoIterator<Item = [f64; 2]>) -> f64 {
    let mut points = points.into_iter();
    let Some(mut last) = points.next() else {
        return 0.0;
    };
    points
        .map(|p| {
            let d = (p[0] - last[0]).hypot(p[1] - last[1]);
            last = p;
            d
        })
        .sum()
}

/// CSR: the sum of γ + ω over the cells the trajectory passes (each cell of
/// its 8-connected cell sequence once per visit), divided by its length TL.
/// Cells whose features are unknown (NaN) add nothing. `None` for a
/// trajectory of zero length.
pub fn csr(
    points: impl IntoIterator<Item = [f64; 2]> + Clone,
    slope_rad: &Grid<f64>,
    roughness: &Grid<f64>,
) -> Result<Option<f64>, TrajectoryError> {
    let geometry: &GridGeometry = slope_rad.geometry();
    let tl = trajectory_length(points.clone());
    let cells = cells_crossed(points, geometry)?;
    let sum: f64 = cells
        .iter()
        .map(|&c| slope_rad[c] + roughness[c])
        .filter(|v| !v.is_nan())
        .sum();
    Ok((tl > 0.0).then(|| sum / tl))
}

/// MHD, eq. 19: the modified Hausdorff distance from trajectory `a` to the
/// reference cells `b` (ζ_E: the cells one or more demonstrations pass,
/// see [`cells_of`]), (1/|a|) Σ_{s∈a} min_{s'∈b} d(s, s'), over the cells
/// `a` passes (cell centres, metres). Directed: how far, on average, the
/// trajectory strays from the demonstrations. `None` if either is empty.
pub fn mhd(
    a: impl IntoIterator<Item = [f64; 2]>,
    b: &[Cell],
    geometry: &GridGeometry,
) -> Result<Option<f64>, TrajectoryError> {
    let a = cells_crossed(a, geometry)?;
    if a.is_empty() || b.is_empty() {
        return Ok(None);
    }
    let centres_b: Vec<[f64; 2]> = b.iter().map(|&c| geometry.cell_center(c)).collect();
    let sum: f64 = a
        .iter()
        .map(|&c| {
            let [x, y] = geometry.cell_center(c);
            centres_b
                .iter()
                .map(|q| (q[0] - x).hypot(q[1] - y))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    Ok(Some(sum / a.len() as f64))
}

/// The cells any of `trajectories` passes, each trajectory walked on its
/// own (the end of one is never joined to the start of the next), each
/// cell once.
pub fn cells_of<T: IntoIterator<Item = [f64; 2]>>(
    trajectories: impl IntoIterator<Item = T>,
    geometry: &GridGeometry,
) -> Result<Vec<Cell>, TrajectoryError> {
    let mut seen = Grid::filled(*geometry, false);
    let mut cells = Vec::new();
    for t in trajectories {
        for c in cells_crossed(t, geometry)? {
            if !seen[c] {
                seen[c] = true;
                cells.push(c);
            }
        }
    }
    Ok(cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn length_and_csr_of_a_straight_line() {
        let g = GridGeometry::new(10, 10, 0.1, [0.0, 0.0]).unwrap();
        let slope = Grid::filled(g, 0.2);
        let mut rough = Grid::filled(g, 0.05);
        rough.data_mut()[5] = f64::NAN; // row 0, col 5: unknown, adds nothing
        let pts = [[0.05, 0.05], [0.55, 0.05], [0.95, 0.05]];
        assert!((trajectory_length(pts) - 0.9).abs() < 1e-12);
        // Cells (0,0)..(0,9): 10 cells, one unknown: 9 × 0.25 / 0.9.
        let v = csr(pts, &slope, &rough).unwrap().unwrap();
        assert!((v - 9.0 * 0.25 / 0.9).abs() < 1e-12, "{v}");
        assert_eq!(csr([[0.05, 0.05]], &slope, &rough).unwrap(), None);
        assert!(csr([[0.05, 0.05], [5.0, 0.0]], &slope, &rough).is_err());
    }

    #[test]
    fn mhd_of_parallel_lines_is_their_distance_and_directed() {
        let g = GridGeometry::new(20, 20, 0.1, [0.0, 0.0]).unwrap();
        let a = [[0.05, 0.55], [1.95, 0.55]];
        let b = [[0.05, 0.25], [1.95, 0.25]];
        let cells = |t: [[f64; 2]; 2]| cells_of([t], &g).unwrap();
        assert!((mhd(a, &cells(b), &g).unwrap().unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(mhd(a, &cells(a), &g).unwrap(), Some(0.0));
        // A short stub near the start of a long line is close to it, not the reverse.
        let stub = [[0.05, 0.35], [0.35, 0.35]];
        let to_line = mhd(stub, &cells(b), &g).unwrap().unwrap();
        let from_line = mhd(b, &cells(stub), &g).unwrap().unwrap();
        assert!(
            (to_line - 0.1).abs() < 1e-12 && from_line > 0.5,
            "{to_line} {from_line}"
        );
    }

    #[test]
    fn demonstrations_are_walked_each_on_its_own() {
        let g = GridGeometry::new(20, 20, 0.1, [0.0, 0.0]).unwrap();
        // Two drives along the south and north edges, east-bound both: the
        // first's end and the second's start are not joined by a diagonal.
        let south = [[0.05, 0.05], [1.95, 0.05]];
        let north = [[0.05, 1.95], [1.95, 1.95]];
        let both = cells_of([south, north], &g).unwrap();
        assert_eq!(both.len(), 40, "two rows of 20, no line between them");
        // A path through the middle of the map is 0.9 m from both rows.
        let middle = [[0.05, 0.95], [1.95, 0.95]];
        let d = mhd(middle, &both, &g).unwrap().unwrap();
        assert!((d - 0.9).abs() < 1e-12, "{d}");
    }
}
