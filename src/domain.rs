//! Plain types that several layers share: what a demonstration is, where
//! one starts and ends, which built-in scenario a set comes from. No
//! behaviour beyond the obvious; every layer may use them.

use serde::{Deserialize, Serialize};

/// One pose of a demonstration (s, m, m, rad; world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemoPose {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// A disc where demonstrations start or end (world frame, m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Region {
    pub center_m: [f64; 2],
    pub radius_m: f64,
}

impl Region {
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (x - self.center_m[0]).hypot(y - self.center_m[1]) <= self.radius_m
    }
}

/// The built-in terrain scenarios (`sim::scenario` generates them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScenarioName {
    A,
    B,
    C,
}

impl ScenarioName {
    pub const ALL: [ScenarioName; 3] = [ScenarioName::A, ScenarioName::B, ScenarioName::C];
}
