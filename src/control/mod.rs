//! Path tracking: the MPC and the loop that turns a planned path into commands.

pub mod mpc;
pub mod tracker;
