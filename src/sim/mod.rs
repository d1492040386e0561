//! The simulated world: terrain scenarios (the paper's A, B, C), their
//! ground-truth risk, and a simulated human demonstrator.

pub mod chassis;
pub mod demonstrator;
pub mod learn;
mod noise;
pub mod risk;
pub mod robot;
pub mod scenario;
pub mod trial;
