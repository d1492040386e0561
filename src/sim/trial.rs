//! One trial of the paper's protocol (§5): plan on a cost map, drive the plan
//! with the MPC on the simulated robot over the true terrain, and judge the
//! run against the ground truth. The evaluation runs many of these per
//! scenario and method.

use ridgeline_hal::Clock;

use super::risk::GroundTruth;
use crate::config::Config;
use crate::control::tracker::{Run, TrackError, track};
use crate::metrics::{csr, trajectory_length};
use crate::plan::hybrid_astar::{PlanError, Planner};
use crate::plan::{PathPose, Pose};
use crate::terrain::Grid;

/// How a trial ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Reached the goal without tip-over, strike or entering a lethal area
    /// of the ground truth: counts for SR.
    Success,
    /// The planner found no path (or only a partial one).
    NoPlan(PlanError),
    /// The path could not be driven at all.
    Untrackable(TrackError),
    /// The run ended short of the goal (tip-over, strike, off-map, timeout).
    RunFailed(String),
    /// The goal was reached, but the robot's centre crossed ground-truth
    /// lethal ground on the way (where it was first, m).
    EnteredLethal { x: f64, y: f64 },
}

/// What one trial measured.
#[derive(Debug, Clone)]
pub struct TrialOutcome {
    pub verdict: Verdict,
    /// PT: planning time (ms); `None` without a plan.
    pub planning_ms: Option<f64>,
    /// TL of the planned path (m) and its CSR on the ground truth's
    /// features (γ + ω of the noise-free surface).
    pub length_m: Option<f64>,
    pub csr: Option<f64>,
    pub path: Vec<PathPose>,
    pub run: Option<Run>,
}

impl TrialOutcome {
    pub fn success(&self) -> bool {
        self.verdict == Verdict::Success
    }
}

/// Plan from `start` to `goal` on `cost` (the method's cost map), drive the
/// plan on `terrain` (the true surface), judge against `truth`. `seed`
/// drives the robot's noise.
#[allow(clippy::too_many_arguments)]
pub fn run_trial(
    planner: &mut Planner,
    cost: &Grid<f64>,
    terrain: &Grid<f64>,
    truth: &GroundTruth,
    start: Pose,
    goal: Pose,
    config: &Config,
    seed: u64,
    clock: &dyn Clock,
) -> TrialOutcome {
    let mut path = Vec::new();
    let planned = planner.plan(cost, start, goal, clock, &mut path);
    let report = match planned {
        Ok(r) => r,
        Err(e) => {
            return TrialOutcome {
                verdict: Verdict::NoPlan(e),
                planning_ms: None,
                length_m: None,
                csr: None,
                path,
                run: None,
            };
        }
    };
    let points = path.iter().map(|p| [p.x, p.y]);
    let length_m = Some(trajectory_length(points.clone()));
    let csr = csr(points, &truth.features.slope_rad, &truth.features.roughness)
        .ok()
        .flatten();
    let cost_at = |x: f64, y: f64| {
        cost.at_world(x, y)
            .map_or(config.costmap.c_max, |&c| c.min(config.costmap.c_max))
    };
    let mut outcome = TrialOutcome {
        verdict: Verdict::Success,
        planning_ms: Some(report.planning_ms),
        length_m,
        csr,
        path,
        run: None,
    };
    let run = match track(terrain, &outcome.path, cost_at, config, seed, clock) {
        Ok(run) => run,
        Err(e) => {
            outcome.verdict = Verdict::Untrackable(e);
            return outcome;
        }
    };
    outcome.verdict = if let Some(f) = &run.failure {
        Verdict::RunFailed(f.to_string())
    } else if let Some(s) = run.samples.iter().find(|s| {
        truth
            .hazard
            .at_world(s.pose.x, s.pose.y)
            .is_some_and(Option::is_some)
    }) {
        Verdict::EnteredLethal {
            x: s.pose.x,
            y: s.pose.y,
        }
    } else if run.reached {
        Verdict::Success
    } else {
        Verdict::RunFailed("the goal was not reached".to_string())
    };
    outcome.run = Some(run);
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::costmap::CostModel;
    use crate::sim::risk::ground_truth;
    use crate::sim::scenario::{ScenarioName, generate};
    use crate::terrain::features::compute_features;
    use ridgeline_hal::MonotonicClock;

    #[test]
    fn the_geometric_map_crosses_c_by_a_ramp_and_a_blind_map_strikes_the_curb() {
        let config = Config::default();
        let s = generate(ScenarioName::C, 1, &config);
        let truth = ground_truth(&s.truth, &config);
        let features = compute_features(&s.dem, &config.feature_params());
        let cost = CostModel::from_config(&config, 0.1, None).cost_map(&features);
        let mut planner = Planner::new(*cost.geometry(), &config).unwrap();
        let [sx, sy] = s.start.center_m;
        let [gx, gy] = s.goal.center_m;
        let north = std::f64::consts::FRAC_PI_2;
        let (start, goal) = (Pose::new(sx, sy, north), Pose::new(gx, gy, north));
        let clock = MonotonicClock::new();
        let good = run_trial(
            &mut planner,
            &cost,
            &s.truth,
            &truth,
            start,
            goal,
            &config,
            1,
            &clock,
        );
        assert!(good.success(), "{:?}", good.verdict);
        assert!(good.planning_ms.is_some() && good.csr.is_some_and(|c| c > 0.0));
        // A map that sees nothing plans straight over the curb: the run strikes it.
        let blind = Grid::filled(*cost.geometry(), 0.05);
        let bad = run_trial(
            &mut planner,
            &blind,
            &s.truth,
            &truth,
            start,
            goal,
            &config,
            1,
            &clock,
        );
        match &bad.verdict {
            Verdict::RunFailed(why) => assert!(why.contains("strike"), "{why}"),
            other => panic!("{other:?}"),
        }
        assert!(!bad.success());
    }
}
