//! Reward → risk cost map (eq. 15, 16), with hard lethal limits from the
//! robot's geometry applied whatever the reward says.

use crate::config::{Config, CostmapConfig, RobotConfig};
use crate::terrain::Grid;
use crate::terrain::features::{FeatureBins, FeatureMaps};

/// R_θ⁻¹ of every feature state, the factor eq. 15 multiplies γ + ω by.
///
/// The reward is first mapped to a positive, monotone preference in (0, 1]:
///
/// `preference(s) = exp(−ln(R_max) · (max θ − θ_s) / (max θ − min θ))`,
///
/// 1 for the most preferred state, 1/R_max for the least, strictly
/// increasing in θ_s in between, so its inverse exists and a more preferred
/// state always costs less. It is exp(θ_s − max θ) with θ rescaled so that
/// its span is ln R_max nats: MCE IRL's θ spans several nats when the
/// demonstrations keep to a few states (on scenario A, 6.5), and unscaled
/// the states nobody drove would cost hundreds of times the driven ones,
/// which prices every slope as a wall. `max_factor` = R_max
/// (`costmap.max_inverse_preference`); with R_max = ∞ the mapping is the
/// unscaled exp(θ_s − max θ). This returns the inverse, ≥ 1, so that
/// building a cost map multiplies instead of dividing. It is capped at
/// `f64::MAX` so that (γ + ω) = 0 never meets an infinite factor (0 · ∞ is
/// NaN); a reward file whose θ spans more than [`MAX_THETA_SPAN`] is
/// refused before it gets here.
pub fn inverse_preference(theta: &[f64], max_factor: f64) -> Vec<f64> {
    let max = theta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = theta.iter().copied().fold(f64::INFINITY, f64::min);
    let span = max - min;
    // Nats of scaled θ per nat of θ.
    let scale = if max_factor.is_finite() && span > 0.0 {
        max_factor.ln() / span
    } else {
        1.0
    };
    theta
        .iter()
        .map(|t| (scale * (max - t)).exp().min(f64::MAX))
        .collect()
}

/// Largest max θ − min θ (nats) a reward may span: beyond it exp() overflows
/// and the least preferred states would have no finite cost factor.
pub const MAX_THETA_SPAN: f64 = 700.0;

/// Cost of one cell, eq. 15: C = (γ + ω) · R⁻¹(s). Without a learned reward
/// R⁻¹ is 1 and this is the paper's geometric cost γ + ω.
#[inline(always)]
pub fn risk_cost(slope_rad: f64, roughness: f64, inverse_preference: f64) -> f64 {
    (slope_rad + roughness) * inverse_preference
}

/// Eq. 16: a cell whose cost exceeds C_max is lethal (+∞).
#[inline(always)]
pub fn apply_lethal_threshold(cost: f64, c_max: f64) -> f64 {
    if cost > c_max { f64::INFINITY } else { cost }
}

/// Why a cell is impassable whatever the reward says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hazard {
    /// A step taller than the ground clearance.
    Step,
    /// A slope above the robot's tip-over limit.
    TipOver,
}

/// Geometric limits that make a cell lethal regardless of the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LethalLimits {
    /// Steepest climbable slope (rad), `None` if the rule is off.
    pub max_slope_rad: Option<f64>,
    /// Largest height change to a neighbour that is not a step (m), `None`
    /// if the rule is off: see [`LethalLimits::from_config`].
    pub max_step_m: Option<f64>,
}

impl LethalLimits {
    /// The limits of a robot on a map of `resolution_m`.
    ///
    /// A height change between neighbouring cells is a step when it is taller
    /// than the ground clearance *and* steeper than a climbable slope over the
    /// distance between the cells (√2·resolution at most): on a coarse map a
    /// smooth incline also changes height by more than the clearance from cell
    /// to cell, and that is the slope rule's business. At 0.1 m the second
    /// condition allows 0.08 m and the rule is the clearance alone; on maps
    /// coarser than clearance / (√2·tan γ_max) ≈ 0.17 m a step and a steep
    /// ramp cannot be told apart, and steps are judged as slopes.
    pub fn from_config(robot: &RobotConfig, costmap: &CostmapConfig, resolution_m: f64) -> Self {
        let climbable_rise_m = std::f64::consts::SQRT_2 * resolution_m * robot.max_slope_rad.tan();
        Self {
            max_slope_rad: costmap.lethal_slope.then_some(robot.max_slope_rad),
            max_step_m: costmap
                .lethal_step
                .then_some(robot.ground_clearance_m.max(climbable_rise_m)),
        }
    }

    /// Which limit a cell with these features breaks, if any; a step first. NaN breaks none.
    #[inline(always)]
    pub fn hazard(&self, slope_rad: f64, step_m: f64) -> Option<Hazard> {
        if self.max_step_m.is_some_and(|m| step_m > m) {
            Some(Hazard::Step)
        } else if self.max_slope_rad.is_some_and(|m| slope_rad > m) {
            Some(Hazard::TipOver)
        } else {
            None
        }
    }

    /// Whether a cell with these features breaks a geometric limit. NaN never does.
    #[inline(always)]
    pub fn is_lethal(&self, slope_rad: f64, step_m: f64) -> bool {
        self.max_slope_rad.is_some_and(|m| slope_rad > m)
            || self.max_step_m.is_some_and(|m| step_m > m)
    }
}

/// Everything the cost of a cell depends on besides its features.
#[derive(Debug, Clone, Copy)]
pub struct CostModel<'a> {
    pub bins: FeatureBins,
    /// R_θ⁻¹ per feature state ([`inverse_preference`]); `None`: geometric cost.
    pub inverse_preference: Option<&'a [f64]>,
    /// C_max of eq. 16.
    pub c_max: f64,
    /// Cost of cells whose features are unknown.
    pub unknown_cost: f64,
    pub limits: LethalLimits,
}

impl<'a> CostModel<'a> {
    /// The cost model of the configuration for a map of `resolution_m`, with
    /// the R_θ⁻¹ table of a learned reward or none (geometric cost).
    pub fn from_config(
        config: &Config,
        resolution_m: f64,
        inverse_preference: Option<&'a [f64]>,
    ) -> Self {
        Self {
            bins: config.feature_bins(),
            inverse_preference,
            c_max: config.costmap.c_max,
            unknown_cost: config.costmap.unknown_cost,
            limits: LethalLimits::from_config(&config.robot, &config.costmap, resolution_m),
        }
    }

    /// Cost of one cell (+∞ lethal, `unknown_cost` where features are NaN).
    pub fn cell_cost(&self, slope_rad: f64, roughness: f64, step_m: f64) -> f64 {
        let factor = self.factor_of(slope_rad, roughness, step_m);
        self.cost_with_factor(slope_rad, roughness, step_m, factor)
    }

    /// R_θ⁻¹ of the cell's feature state; 1 without a reward, any value for unknown cells.
    #[inline(always)]
    fn factor_of(&self, slope_rad: f64, roughness: f64, step_m: f64) -> f64 {
        self.inverse_preference.map_or(1.0, |p| {
            p[self
                .bins
                .feature_state(slope_rad, roughness, step_m)
                .unwrap_or(0)]
        })
    }

    /// The one rule of a cell's cost, given its R_θ⁻¹: unknown, eq. 15 with
    /// eq. 16, then the geometric limits over everything (a cell whose window
    /// is too sparse for a plane but whose step to a neighbour is known to be
    /// too tall is lethal, not unknown).
    #[inline(always)]
    fn cost_with_factor(&self, slope_rad: f64, roughness: f64, step_m: f64, factor: f64) -> f64 {
        let cost = if slope_rad.is_nan() || roughness.is_nan() {
            self.unknown_cost
        } else {
            apply_lethal_threshold(risk_cost(slope_rad, roughness, factor), self.c_max)
        };
        if self.limits.is_lethal(slope_rad, step_m) {
            f64::INFINITY
        } else {
            cost
        }
    }

    /// The cost of every cell into `out` (same geometry); allocates nothing.
    pub fn cost_map_into(&self, features: &FeatureMaps, out: &mut Grid<f64>) {
        let rows = out.rows();
        self.cost_rows_into(features, 0..rows, out);
    }

    /// The cost of the cells of `rows` into the same rows of `out` (same
    /// geometry), the others untouched: what a map update recomputes.
    /// Each cell's cost depends on its own features only, so rows computed
    /// apart are bit-identical to the same rows of a whole map.
    pub fn cost_rows_into(
        &self,
        features: &FeatureMaps,
        rows: std::ops::Range<usize>,
        out: &mut Grid<f64>,
    ) {
        assert_eq!(
            features.slope_rad.geometry(),
            out.geometry(),
            "cost map must match the features"
        );
        let cols = out.cols();
        let cells = rows.start.min(out.rows()) * cols..rows.end.min(out.rows()) * cols;
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has just been checked to support AVX2.
            unsafe { self.cost_cells_avx2(features, cells, out) };
            return;
        }
        self.cost_cells_portable(features, cells, out);
    }

    /// The same loop compiled for AVX2 (vector conversions and gathers);
    /// bit-identical results.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn cost_cells_avx2(
        &self,
        features: &FeatureMaps,
        cells: std::ops::Range<usize>,
        out: &mut Grid<f64>,
    ) {
        self.cost_cells_portable(features, cells, out);
    }

    #[inline(always)]
    fn cost_cells_portable(
        &self,
        features: &FeatureMaps,
        cells: std::ops::Range<usize>,
        out: &mut Grid<f64>,
    ) {
        // Two copies of the loop: without a reward it needs no feature state.
        match self.inverse_preference {
            None => self.fill(features, cells, out, |_, _, _| 1.0),
            Some(_) => self.fill(features, cells, out, |g, w, s| self.factor_of(g, w, s)),
        }
    }

    #[inline(always)]
    fn fill(
        &self,
        features: &FeatureMaps,
        cells: std::ops::Range<usize>,
        out: &mut Grid<f64>,
        factor: impl Fn(f64, f64, f64) -> f64,
    ) {
        let (g, w, s) = (
            &features.slope_rad.data()[cells.clone()],
            &features.roughness.data()[cells.clone()],
            &features.step_m.data()[cells.clone()],
        );
        for (i, c) in out.data_mut()[cells].iter_mut().enumerate() {
            *c = self.cost_with_factor(g[i], w[i], s[i], factor(g[i], w[i], s[i]));
        }
    }

    /// The cost of every cell with R⁻¹ given by `factor(slope, roughness)`
    /// instead of the reward's table (the evaluation's baselines, whose
    /// learned cost is a function of the continuous features); the same
    /// rule of a cell's cost otherwise.
    pub fn cost_map_with(
        &self,
        features: &FeatureMaps,
        factor: impl Fn(f64, f64) -> f64,
    ) -> Grid<f64> {
        let mut out = Grid::filled(*features.slope_rad.geometry(), 0.0);
        let cells = 0..out.data().len();
        self.fill(features, cells, &mut out, |g, w, _| factor(g, w));
        out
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

    fn model(inverse_preference: Option<&[f64]>) -> CostModel<'_> {
        CostModel {
            bins: FeatureBins {
                bins: 2,
                slope_scale_rad: 1.0,
                roughness_scale: 1.0,
                step_bins: 1,
                step_scale_m: 0.2,
            },
            inverse_preference,
            c_max: 1.0,
            unknown_cost: 0.75,
            limits: LethalLimits {
                max_slope_rad: Some(0.5),
                max_step_m: Some(0.135),
            },
        }
    }

    /// With a step dimension, two cells of one slope and roughness but
    /// different steps are different states with their own R⁻¹.
    #[test]
    fn a_step_dimension_prices_a_step_apart_from_an_incline() {
        let table = [1.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0, 3.0];
        let mut m = model(Some(&table));
        m.c_max = 100.0;
        m.limits = LethalLimits {
            max_slope_rad: None,
            max_step_m: None,
        };
        let (g, w) = (0.2, 0.1);
        assert_eq!(m.cell_cost(g, w, 0.05), (g + w) * 1.0, "the paper's states");
        m.bins.step_bins = 2;
        assert_eq!(m.cell_cost(g, w, 0.05), (g + w) * 1.0, "a low step");
        assert_eq!(m.cell_cost(g, w, 0.18), (g + w) * 3.0, "a curb");
        assert_eq!(
            m.cell_cost(g, w, f64::NAN),
            (g + w) * 1.0,
            "no neighbour known"
        );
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
    fn steps_are_steps_only_where_a_slope_could_not_make_them() {
        let (robot, costmap) = (RobotConfig::default(), CostmapConfig::default());
        let fine = LethalLimits::from_config(&robot, &costmap, 0.1);
        assert_eq!(fine.max_step_m, Some(robot.ground_clearance_m));
        assert_eq!(fine.hazard(0.1, 0.18), Some(Hazard::Step));
        assert_eq!(fine.hazard(0.6, 0.0), Some(Hazard::TipOver));
        assert_eq!(fine.hazard(f64::NAN, f64::NAN), None);
        // A smooth 15° incline at 0.7 m cells rises 0.27 m per diagonal cell: a slope, not a step.
        let coarse = LethalLimits::from_config(&robot, &costmap, 0.7);
        let rise = 0.7 * std::f64::consts::SQRT_2 * 15f64.to_radians().tan();
        assert!(rise > robot.ground_clearance_m);
        assert_eq!(coarse.hazard(15f64.to_radians(), rise), None);
    }

    #[test]
    fn extreme_rewards_never_make_nan_costs() {
        let factors = inverse_preference(&[0.0, -1000.0, 0.0, 0.0], f64::INFINITY);
        assert_eq!(factors[1], f64::MAX);
        let m = model(Some(&factors));
        // Flat smooth ground in the hated state: γ + ω = 0, cost 0, not 0·∞.
        let c = m.cell_cost(0.0, 0.0, 0.0);
        assert!(!c.is_nan(), "{c}");
    }

    #[test]
    fn the_preference_spans_r_max_and_keeps_the_order() {
        let theta = [0.0, -1.0, 2.0, 2.0, 5.0];
        let f = inverse_preference(&theta, 10.0);
        assert_eq!(f[4], 1.0);
        assert!((f[1] - 10.0).abs() < 1e-12, "{f:?}");
        // θ = 2 is 3 of the 6 nats below the top: √10.
        assert!((f[2] - 10f64.sqrt()).abs() < 1e-12, "{f:?}");
        assert!(f[1] > f[0] && f[0] > f[2] && f[2] == f[3] && f[3] > f[4]);
        // A flat reward prices every state alike.
        assert_eq!(inverse_preference(&[1.5, 1.5], 10.0), vec![1.0, 1.0]);
    }

    #[test]
    fn preferred_states_cost_less() {
        let pref = inverse_preference(&[0.0, -1.0, 2.0, 2.0], f64::INFINITY);
        assert_eq!(pref[2], 1.0);
        assert!(pref.iter().all(|&p| p >= 1.0));
        assert!(pref[1] > pref[0], "less reward, higher cost factor");
        let mut m = model(Some(&pref));
        m.c_max = 10.0;
        // Same features, state 0 (θ=0) vs. a state with higher θ costs less.
        let c0 = m.cell_cost(0.1, 0.1, 0.0); // state 0
        assert!((c0 - 0.2 * 2f64.exp()).abs() < 1e-12);
        let c2 = m.cell_cost(0.6 - 0.1, 0.2, 0.0); // bγ=1, bω=0 → state 2
        assert!((c2 - 0.7).abs() < 1e-12);
    }
}
