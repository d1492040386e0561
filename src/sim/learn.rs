//! The method end to end on a generated scenario, without files: simulated
//! demonstrations → [`irl::learn`](crate::irl::learn) → θ. What benchmarks,
//! the evaluation and `run --sim` use; `ridgeline train` calls the same
//! learning step on a demonstration set.

use thiserror::Error;

use super::demonstrator::{DemonstratorError, demonstrate};

use super::risk::ground_truth;
use super::scenario::Scenario;
use super::scenario::{generate, query_pairs};
use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::domain::DemoPose;
use crate::domain::ScenarioName;
use crate::irl::{LearnError, LearnSettings, LearnedReward, learn};
use crate::plan::Pose;
use crate::plan::hybrid_astar::Planner;
use crate::terrain::Grid;
use crate::terrain::features::compute_features;

/// Why a scenario's reward could not be learned.
#[derive(Debug, Error)]
pub enum ScenarioLearnError {
    #[error("the simulated demonstrations: {0}")]
    Demonstrations(#[from] DemonstratorError),
    #[error(transparent)]
    Learn(#[from] LearnError),
}

/// `demos` simulated demonstrations on `scenario`, between its regions.
pub fn scenario_demonstrations(
    scenario: &Scenario,
    config: &Config,
    demos: usize,
    seed: u64,
) -> Result<Vec<Vec<DemoPose>>, DemonstratorError> {
    let truth = ground_truth(&scenario.truth, config);
    demonstrate(
        &truth,
        &scenario.start,
        &scenario.goal,
        demos,
        &config.demonstrator,
        &config.robot,
        seed,
    )
}

/// The reward learned from `demos` simulated demonstrations on `scenario`'s DEM.
pub fn learn_reward(
    scenario: &Scenario,
    config: &Config,
    demos: usize,
    seed: u64,
) -> Result<LearnedReward, ScenarioLearnError> {
    let drives = scenario_demonstrations(scenario, config, demos, seed)?;
    Ok(learn(
        &scenario.dem,
        &drives,
        &LearnSettings::from_config(config),
        |_, _| {},
    )?)
}

/// A cost map with start/goal pairs to plan between.
pub struct PlanningCase {
    /// "A learned", "B geometric", …
    pub label: String,
    pub cost: Grid<f64>,
    pub pairs: Vec<(Pose, Pose)>,
}

/// The planner's benchmark cases: the cost maps of A, B and C learned from
/// A's 20 demonstrations (as the evaluation uses them) and their geometric
/// cost maps (γ + ω), each with `pairs` start/goal pairs drawn around the
/// scenario's regions where the robot fits (fewer if the regions hold fewer).
pub fn planning_cases(
    config: &Config,
    pairs: usize,
    seed: u64,
) -> Result<Vec<PlanningCase>, ScenarioLearnError> {
    let a = generate(ScenarioName::A, 1, config);
    let theta = learn_reward(&a, config, 20, 1)?.theta;
    let factors = inverse_preference(&theta, config.costmap.max_inverse_preference);
    let cases = [
        (ScenarioName::A, true),
        (ScenarioName::B, true),
        (ScenarioName::C, true),
        (ScenarioName::A, false),
        (ScenarioName::B, false),
        (ScenarioName::C, false),
    ];
    Ok(cases
        .into_iter()
        .map(|(name, learned)| {
            let s = generate(name, 1, config);
            let features = compute_features(&s.dem, &config.feature_params());
            let model = CostModel::from_config(
                config,
                s.dem.geometry().resolution_m(),
                learned.then_some(&factors[..]),
            );
            let cost = model.cost_map(&features);
            let planner = Planner::new(*cost.geometry(), config).and_then(|mut p| {
                p.set_map(&cost)?;
                Ok(p)
            });
            let pairs = match planner {
                Ok(mut planner) => query_pairs(&s, pairs, seed, |a, b| planner.fits(a, b)),
                Err(_) => Vec::new(),
            };
            let label = format!("{name:?} {}", if learned { "learned" } else { "geometric" });
            PlanningCase { label, cost, pairs }
        })
        .collect())
}
