//! Elevation mapping, the cost-map updater's library: LiDAR frames and the
//! base's poses → a robot-centred, fused elevation map → features and the
//! learned cost map over what changed (docs/method.md, elevation mapping).

pub mod drive;
pub mod fusion;
pub mod points;
pub mod pose;
pub mod updater;
