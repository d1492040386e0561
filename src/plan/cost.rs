//! The planner's cost (eq. 17) and heuristic (eq. 18).

use crate::config::PlannerConfig;

/// The weights of eq. 17.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    /// w1: per metre driven.
    pub length: f64,
    /// w2: per metre driven per unit of cell cost C.
    pub risk: f64,
}

impl CostWeights {
    pub fn from_config(config: &PlannerConfig) -> Self {
        Self {
            length: config.length_weight,
            risk: config.risk_weight,
        }
    }

    /// Eq. 17 for one step of `length_m` into a cell of cost `cell_cost`:
    /// `w1·l + w2·C·l`. The paper sums w1·l_{k,k+1} + w2·C(cell_{k+1}) over
    /// steps of about one cell; weighting C by the step's length too makes
    /// the sum the integral of (w1 + w2·C) along the path, the same whatever
    /// the sampling step, so primitives, Reeds-Shepp curves and the grid
    /// heuristic's diagonal moves all price ground alike.
    #[inline(always)]
    pub fn step_cost(&self, length_m: f64, cell_cost: f64) -> f64 {
        length_m * (self.length + self.risk * cell_cost)
    }
}

/// Eq. 18: the heuristic of a node is the larger of its Reeds-Shepp
/// estimate (kinematics, no obstacles) and its 2-D grid estimate (obstacles,
/// no kinematics).
#[inline(always)]
pub fn heuristic(h_rs: f64, h_2d: f64) -> f64 {
    h_rs.max(h_2d)
}
