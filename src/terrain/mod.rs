//! Terrain: the grid, slope/roughness features and their binning into feature states.

pub mod features;
mod grid;
pub mod math;
pub mod search;

pub use grid::{Cell, Grid, GridError, GridGeometry, MOVES, move_length_m, short};
