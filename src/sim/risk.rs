//! Ground-truth risk of the simulated world, from the robot's physics: tip-over
//! risk from slope against the robot's limit, wheel-scale roughness, and step
//! height against ground clearance. It judges and demonstrates; the learner
//! never sees it.

use crate::config::{Config, CostmapConfig, GroundTruthConfig, RobotConfig};
pub use crate::costmap::Hazard;
use crate::costmap::LethalLimits;
use crate::terrain::features::{FeatureMaps, FeatureParams, RoughnessKind, compute_features};
use crate::terrain::{Cell, Grid};

/// The true risk of every cell.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    /// True cost of driving one metre through the cell; +∞ where impassable.
    pub cost_per_m: Grid<f64>,
    /// What makes a cell impassable, if anything.
    pub hazard: Grid<Option<Hazard>>,
    /// Features of the noise-free surface (plane-residual roughness).
    pub features: FeatureMaps,
}

/// True cost per metre of a passable cell: base + tip-over + roughness terms.
pub fn true_cost_per_m(
    slope_rad: f64,
    residual_roughness: f64,
    robot: &RobotConfig,
    weights: &GroundTruthConfig,
) -> f64 {
    let tip = (slope_rad / robot.max_slope_rad).powi(2);
    weights.base_cost_per_m
        + weights.tip_weight * tip
        + weights.roughness_weight * residual_roughness / 0.1
}

/// The ground truth of a noise-free surface.
pub fn ground_truth(truth: &Grid<f64>, config: &Config) -> GroundTruth {
    let params = FeatureParams {
        window_cells: config.features.window_cells,
        wheel_diameter_m: config.robot.wheel_diameter_m,
        roughness: RoughnessKind::PlaneResidual,
    };
    let features = compute_features(truth, &params);
    // The physics' limits are the robot's, whatever the cost-map switches say.
    let limits = LethalLimits::from_config(
        &config.robot,
        &CostmapConfig::default(),
        truth.geometry().resolution_m(),
    );
    let mut hazard = Grid::filled(*truth.geometry(), None);
    let mut cost = Grid::filled(*truth.geometry(), f64::INFINITY);
    for i in 0..truth.geometry().len() {
        let (g, w, s) = (
            features.slope_rad.data()[i],
            features.roughness.data()[i],
            features.step_m.data()[i],
        );
        let h = limits.hazard(g, s);
        hazard.data_mut()[i] = h;
        if h.is_none() && g.is_finite() && w.is_finite() {
            cost.data_mut()[i] = true_cost_per_m(g, w, &config.robot, &config.ground_truth);
        }
    }
    GroundTruth {
        cost_per_m: cost,
        hazard,
        features,
    }
}

impl GroundTruth {
    /// Cells closer than `radius_m` to an impassable cell: where the robot's
    /// body would overlap one when its centre is there.
    pub fn inflated_hazard(&self, radius_m: f64) -> Grid<bool> {
        let g = *self.hazard.geometry();
        // No body reaches further than the map is wide.
        let r = (radius_m / g.resolution_m())
            .ceil()
            .min((g.rows() + g.cols()) as f64) as isize;
        let r2 = (radius_m / g.resolution_m()).powi(2);
        let mut out = Grid::filled(g, false);
        for i in 0..g.len() {
            if self.hazard.data()[i].is_none() {
                continue;
            }
            let c = g.cell_at(i);
            for dr in -r..=r {
                for dc in -r..=r {
                    if (dr * dr + dc * dc) as f64 > r2 {
                        continue;
                    }
                    let (Some(row), Some(col)) =
                        (c.row.checked_add_signed(dr), c.col.checked_add_signed(dc))
                    else {
                        continue;
                    };
                    if let Some(v) = out.get_mut(Cell::new(row, col)) {
                        *v = true;
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::ScenarioName;
    use crate::sim::scenario::{CURB_HEIGHT_M, generate};

    fn count(truth: &GroundTruth, hazard: Hazard) -> usize {
        truth
            .hazard
            .data()
            .iter()
            .filter(|h| **h == Some(hazard))
            .count()
    }

    #[test]
    fn hill_front_is_tip_over_and_curb_is_a_step() {
        let config = Config::default();
        let a = generate(ScenarioName::A, 1, &config);
        let truth = ground_truth(&a.truth, &config);
        let tip = count(&truth, Hazard::TipOver);
        assert!(
            tip > 100,
            "the steep front face is impassable ({tip} cells)"
        );
        // Start and goal regions are passable at their centres.
        for r in [a.start, a.goal] {
            let v = truth
                .cost_per_m
                .at_world(r.center_m[0], r.center_m[1])
                .unwrap();
            assert!(v.is_finite() && *v < 3.0, "{v}");
        }
        let c = generate(ScenarioName::C, 1, &config);
        assert!(CURB_HEIGHT_M > config.robot.ground_clearance_m);
        let truth = ground_truth(&c.truth, &config);
        let steps = count(&truth, Hazard::Step);
        // The curb runs across the map, two cells thick, less the ramps, and the planter box.
        assert!((300..700).contains(&steps), "{steps}");
    }

    #[test]
    fn cost_grows_with_slope_and_roughness() {
        let c = Config::default();
        let flat = true_cost_per_m(0.0, 0.0, &c.robot, &c.ground_truth);
        assert_eq!(flat, c.ground_truth.base_cost_per_m);
        assert!(true_cost_per_m(0.3, 0.0, &c.robot, &c.ground_truth) > flat);
        assert!(true_cost_per_m(0.0, 0.1, &c.robot, &c.ground_truth) > flat);
    }
}
