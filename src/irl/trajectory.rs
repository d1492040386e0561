//! From a demonstration's poses to the (state, action) sequence of the cells it crosses.

use thiserror::Error;

use crate::domain::DemoPose;
use crate::terrain::{Cell, Grid, GridGeometry, MOVES};

#[derive(Debug, Clone, Error, PartialEq)]
pub enum TrajectoryError {
    /// `pose` is the index of the pose in the demonstration (0-based).
    #[error("pose {pose} at ({x}, {y}) m lies outside the DEM")]
    Outside { pose: usize, x: f64, y: f64 },
    #[error("the demonstration stays within {cells} cell(s); at least 2 distinct cells are needed")]
    TooShort { cells: usize },
}

/// A demonstration as the MDP sees it: `states[t]` and the action taken
/// there, `actions[t]` (an index into [`MOVES`]); one more state than actions.
#[derive(Debug, Clone, PartialEq)]
pub struct StateActions {
    pub states: Vec<usize>,
    pub actions: Vec<usize>,
}

/// The 8-connected sequence of cells a polyline of poses crosses. A pose that
/// stays in the previous cell adds nothing; a jump over several cells is
/// filled in by a line walk (Bresenham), so consecutive cells are neighbours.
pub fn cell_path(
    poses: &[DemoPose],
    geometry: &GridGeometry,
) -> Result<Vec<Cell>, TrajectoryError> {
    let cells = cells_crossed(poses.iter().map(|p| [p.x, p.y]), geometry)?;
    if cells.len() < 2 {
        return Err(TrajectoryError::TooShort { cells: cells.len() });
    }
    Ok(cells)
}

/// The 8-connected sequence of cells a polyline through `points` (world x, y)
/// crosses, as [`cell_path`] describes; `Outside` names the first point off
/// the grid.
pub fn cells_crossed(
    points: impl IntoIterator<Item = [f64; 2]>,
    geometry: &GridGeometry,
) -> Result<Vec<Cell>, TrajectoryError> {
    let points = points.into_iter();
    let mut cells: Vec<Cell> = Vec::with_capacity(points.size_hint().0);
    for (i, [x, y]) in points.enumerate() {
        let cell = geometry
            .cell_of(x, y)
            .ok_or(TrajectoryError::Outside { pose: i, x, y })?;
        match cells.last().copied() {
            None => cells.push(cell),
            Some(last) if last == cell => {}
            Some(last) => line_walk(last, cell, &mut cells),
        }
    }
    Ok(cells)
}

/// Append the cells after `from` up to and including `to`, 8-connected (Bresenham).
fn line_walk(from: Cell, to: Cell, out: &mut Vec<Cell>) {
    let (r0, c0) = (from.row as isize, from.col as isize);
    let (r1, c1) = (to.row as isize, to.col as isize);
    let (dr, dc) = ((r1 - r0).abs(), (c1 - c0).abs());
    let (sr, sc) = ((r1 - r0).signum(), (c1 - c0).signum());
    let (mut r, mut c) = (r0, c0);
    let mut err = dc - dr;
    while (r, c) != (r1, c1) {
        let e2 = 2 * err;
        if e2 > -dr {
            err -= dr;
            c += sc;
        }
        if e2 < dc {
            err += dc;
            r += sr;
        }
        out.push(Cell::new(r as usize, c as usize));
    }
}

/// The (state, action) pairs of an 8-connected cell path on a grid of states.
pub fn state_actions(cells: &[Cell], states: &Grid<usize>) -> StateActions {
    let actions = cells
        .windows(2)
        .map(|w| {
            let d = (
                w[1].row as isize - w[0].row as isize,
                w[1].col as isize - w[0].col as isize,
            );
            MOVES
                .iter()
                .position(|&m| m == d)
                .expect("cell paths are 8-connected")
        })
        .collect();
    StateActions {
        states: cells.iter().map(|&c| states[c]).collect(),
        actions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64) -> DemoPose {
        DemoPose {
            t: 0.0,
            x,
            y,
            yaw: 0.0,
        }
    }

    #[test]
    fn poses_become_connected_cells_and_actions() {
        let g = GridGeometry::new(10, 10, 1.0, [0.0, 0.0]).unwrap();
        // Stay, then jump four cells east and two north in one pose.
        let poses = [
            pose(0.5, 0.5),
            pose(0.7, 0.6),
            pose(4.5, 2.5),
            pose(4.5, 3.5),
        ];
        let cells = cell_path(&poses, &g).unwrap();
        assert_eq!(cells[0], Cell::new(0, 0));
        assert_eq!(*cells.last().unwrap(), Cell::new(3, 4));
        for w in cells.windows(2) {
            assert!(w[0] != w[1]);
            assert!(w[0].row.abs_diff(w[1].row) <= 1 && w[0].col.abs_diff(w[1].col) <= 1);
        }
        assert_eq!(
            cells.len(),
            6,
            "4 diagonal-or-east steps, then one north: {cells:?}"
        );
        let states = Grid::from_vec(g, (0..100).collect()).unwrap();
        let sa = state_actions(&cells, &states);
        assert_eq!(sa.states.len(), sa.actions.len() + 1);
        assert_eq!(sa.states[0], 0);
        assert_eq!(*sa.actions.last().unwrap(), 2, "north");
    }

    #[test]
    fn bad_demonstrations_say_why() {
        let g = GridGeometry::new(10, 10, 1.0, [0.0, 0.0]).unwrap();
        assert_eq!(
            cell_path(&[pose(0.5, 0.5), pose(12.0, 0.5)], &g),
            Err(TrajectoryError::Outside {
                pose: 1,
                x: 12.0,
                y: 0.5
            })
        );
        assert_eq!(
            cell_path(&[pose(0.5, 0.5), pose(0.6, 0.6)], &g),
            Err(TrajectoryError::TooShort { cells: 1 })
        );
    }
}
