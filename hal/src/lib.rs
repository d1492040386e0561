//! `ridgeline-hal`: the hardware boundary of Ridgeline.
//!
//! Traits here are small and injectable so that the algorithms and the
//! runtime never open a device themselves; every trait comes with a real
//! implementation and a test one. For now this holds the clock; the LiDAR,
//! INS and chassis-CAN traits and drivers (DESIGN.md §6) follow.

pub mod clock;

pub use clock::{Clock, ManualClock, MonotonicClock};
