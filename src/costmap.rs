//! Reward → risk cost map (eq. 15, 16), with hard lethal limits from the
//! robot's geometry applied whatever the reward says.

use crate::config::{CostmapConfig, RobotConfig};
use crate::terrain::Grid;
use crate::terrain::features::{FeatureBins, FeatureMaps};

/// The preference of every feature state, in (0, 1], from the reward θ: the
/// positive, monotone map that eq. 15 inverts. We use
/// `preference(s) = exp(θ_s − max θ)`: positive, 1 for the most preferred
/// state, strictly increasing in θ_s, so the inverse exists and a more
/// preferred state always costs less. Differences of θ keep their meaning
/// (a state one nat less rewarded costs e times more).
pub fn state_preference(theta: &[f64]) -> Vec<f64> {
    let max = theta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    theta.iter().map(|t| (t - max).exp()).collect()
}

/// Cost of one cell, eq. 15: C = (γ + ω) · R⁻¹(s), with R⁻¹ = 1 / preference.
/// Without a learned reward every preference is 1 and this is the paper's
/// geometric cost γ + ω.
pub fn risk_cost(slope_rad: f64, roughness: f64, preference: f64) -> f64 {
    (slope_rad + roughness) / preference
}

/// Eq. 16: a cell whose cost exceeds C_max is lethal (+∞).
pub fn apply_lethal_threshold(cost: f64, c_max: f64) -> f64 {
    if cost > c_max { f64::INFINITY } else { cost }
}

/// Geometric limits that make a cell lethal regardless of the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LethalLimits {
    /// Steepest climbable slope (rad), `None` if the rule is off.
    pub max_slope_rad: Option<f64>,
    /// Tallest passable step (m), `None` if the rule is off.
    pub max_step_m: Option<f64>,
}

impl LethalLimits {
    pub fn from_config(robot: &RobotConfig, costmap: &CostmapConfig) -> Self {
        Self {
            max_slope_rad: costmap.lethal_slope.then_some(robot.max_slope_rad),
            max_step_m: costmap.lethal_step.then_some(robot.ground_clearance_m),
        }
    }

    /// Whether a cell with these features breaks a geometric limit. NaN never does.
    pub fn is_lethal(&self, slope_rad: f64, step_m: f64) -> bool {
        self.max_slope_rad.is_some_and(|m| slope_rad > m)
            || self.max_step_m.is_some_and(|m| step_m > m)
    }
}

/// Everything the cost of a cell depends on besides its features.
#[derive(Debug, Clone, Copy)]
pub struct CostModel<'a> {
    pub bins: FeatureBins,
    /// Preference per feature state ([`state_preference`]); `None`: geometric cost.
    pub preference: Option<&'a [f64]>,
    /// C_max of eq. 16.
    pub c_max: f64,
    /// Cost of cells whose features are unknown.
    pub unknown_cost: f64,
    pub limits: LethalLimits,
}

impl CostModel<'_> {
    /// Cost of one cell (+∞ lethal, `unknown_cost` where features are NaN).
    pub fn cell_cost(&self, slope_rad: f64, roughness: f64, step_m: f64) -> f64 {
        if self.limits.is_lethal(slope_rad, step_m) {
            return f64::INFINITY;
        }
        let Some(state) = self.bins.feature_state(slope_rad, roughness) else {
            return self.unknown_cost;
        };
        let preference = self.preference.map_or(1.0, |p| p[state]);
        apply_lethal_threshold(risk_cost(slope_rad, roughness, preference), self.c_max)
    }

    /// The cost of every cell into `out` (same geometry); allocates nothing.
    #[inline(never)]
    pub fn cost_map_into(&self, features: &FeatureMaps, out: &mut Grid<f64>) {
        assert_eq!(
            features.slope_rad.geometry(),
            out.geometry(),
            "cost map must match the features"
        );
        let cells = features
            .slope_rad
            .data()
            .iter()
            .zip(features.roughness.data())
            .zip(features.step_m.data());
        for (c, ((&g, &w), &s)) in out.data_mut().iter_mut().zip(cells) {
            *c = self.cell_cost(g, w, s);
        }
    }

    pub fn cost_map(&self, features: &FeatureMaps) -> Grid<f64> {
        let mut out = Grid::filled(*features.slope_rad.geometry(), 0.0);
        self.cost_map_into(features, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(preference: Option<&[f64]>) -> CostModel<'_> {
        CostModel {
            bins: FeatureBins {
                bins: 2,
                slope_scale_rad: 1.0,
                roughness_scale: 1.0,
            },
            preference,
            c_max: 1.0,
            unknown_cost: 0.75,
            limits: LethalLimits {
                max_slope_rad: Some(0.5),
                max_step_m: Some(0.135),
            },
        }
    }

    #[test]
    fn geometric_cost_is_slope_plus_roughness_with_eq16() {
        let m = model(None);
        assert_eq!(m.cell_cost(0.2, 0.3, 0.0), 0.5);
        assert_eq!(m.cell_cost(0.4, 0.7, 0.0), f64::INFINITY, "above C_max");
        assert_eq!(m.cell_cost(f64::NAN, 0.1, 0.0), 0.75, "unknown");
    }

    #[test]
    fn geometric_limits_override_the_reward() {
        let pref = [1.0; 4];
        let m = model(Some(&pref));
        assert_eq!(m.cell_cost(0.51, 0.0, 0.0), f64::INFINITY);
        assert_eq!(m.cell_cost(0.1, 0.0, 0.14), f64::INFINITY);
        let mut off = model(Some(&pref));
        off.limits = LethalLimits {
            max_slope_rad: None,
            max_step_m: None,
        };
        assert!(off.cell_cost(0.51, 0.0, 0.14).is_finite());
    }

    #[test]
    fn preferred_states_cost_less() {
        let pref = state_preference(&[0.0, -1.0, 2.0, 2.0]);
        assert_eq!(pref[2], 1.0);
        assert!(pref.iter().all(|&p| p > 0.0 && p <= 1.0));
        let mut m = model(Some(&pref));
        m.c_max = 10.0;
        // Same features, state 0 (θ=0) vs. a state with higher θ costs less.
        let c0 = m.cell_cost(0.1, 0.1, 0.0); // state 0
        assert!((c0 - 0.2 * 2f64.exp()).abs() < 1e-12);
        let c2 = m.cell_cost(0.6 - 0.1, 0.2, 0.0); // bγ=1, bω=0 → state 2
        assert!((c2 - 0.7).abs() < 1e-12);
    }
}
