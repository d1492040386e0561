//! File formats a person hands to Ridgeline or gets back from it (DESIGN.md §5).

pub mod csv;
pub mod dem;
pub mod demo;
pub mod npy;
pub mod path;
pub mod poses;
