//! The simulated world: terrain scenarios (the paper's A, B, C), their
//! ground-truth risk, a simulated human demonstrator, the simulated robot
//! and LiDAR, and the algorithms run against them (learning, mapping a
//! drive, tracking a path, whole trials).

pub mod chassis;
pub mod demonstrator;
pub mod learn;
pub mod lidar;
mod noise;
pub mod risk;
pub mod robot;
pub mod scenario;
pub mod track;
pub mod trial;
