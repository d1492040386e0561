//! The method end to end on a generated scenario, without files: simulated
//! demonstrations → feature states → MCE IRL → θ. What benchmarks and the
//! evaluation use; `ridgeline train` does the same from a demonstration set.

use super::demonstrator::{DemoPose, DemonstratorError, demonstrate};
use super::risk::ground_truth;
use super::scenario::Scenario;
use super::scenario::{ScenarioName, generate, query_pairs};
use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::irl::mce::{Training, assign_unseen_states, train};
use crate::irl::mdp::FeatureMdp;
use crate::irl::trajectory::{StateActions, cell_path, state_actions};
use crate::plan::Pose;
use crate::plan::hybrid_astar::Planner;
use crate::terrain::Grid;
use crate::terrain::features::compute_features;

/// The learning problem of a scenario: the feature-state MDP of its DEM and
/// `demos` simulated demonstrations as state-action sequences (those the
/// DEM cannot hold are left out).
pub fn scenario_problem(
    scenario: &Scenario,
    config: &Config,
    demos: usize,
    seed: u64,
) -> Result<(FeatureMdp, Vec<StateActions>), DemonstratorError> {
    let drives = scenario_demonstrations(scenario, config, demos, seed)?;
    Ok(feature_problem(&scenario.dem, &drives, config))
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

/// The feature-state MDP of `dem` and the drives as its state-action
/// sequences (drives the DEM cannot hold are left out): what MCE IRL
/// learns from.
pub fn feature_problem(
    dem: &Grid<f64>,
    drives: &[Vec<DemoPose>],
    config: &Config,
) -> (FeatureMdp, Vec<StateActions>) {
    let bins = config.feature_bins();
    let features = compute_features(dem, &config.feature_params());
    let k2 = bins.state_count();
    let states = bins
        .state_map(&features)
        .map(|&v| if v < 0 { k2 } else { v as usize });
    let mdp = FeatureMdp::estimate(&states, k2);
    let demos = drives
        .iter()
        .filter_map(|d| cell_path(d, dem.geometry()).ok())
        .map(|cells| state_actions(&cells, &states))
        .collect();
    (mdp, demos)
}

/// θ learned by MCE IRL on a feature problem, unseen states assigned as
/// `ridgeline train` does, with the training record.
pub fn learn_theta(
    mdp: &FeatureMdp,
    demos: &[StateActions],
    config: &Config,
) -> (Vec<f64>, Training) {
    let training = train(mdp, demos, &config.mce_settings());
    let mut theta = training.theta.clone();
    assign_unseen_states(&mut theta, mdp);
    (theta, training)
}

/// θ learned from `demos` simulated demonstrations on `scenario` (unseen
/// states assigned as `ridgeline train` does), with the training record.
pub fn learn_reward(
    scenario: &Scenario,
    config: &Config,
    demos: usize,
    seed: u64,
) -> Result<(Vec<f64>, Training), DemonstratorError> {
    let (mdp, demos) = scenario_problem(scenario, config, demos, seed)?;
    Ok(learn_theta(&mdp, &demos, config))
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
) -> Result<Vec<PlanningCase>, DemonstratorError> {
    let a = generate(ScenarioName::A, 1, config);
    let (theta, _) = learn_reward(&a, config, 20, 1)?;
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
                Ok(mut planner) => query_pairs(&s, pairs, seed, |a, b| {
                    crate::eval::fits(&mut planner, a, b)
                }),
                Err(_) => Vec::new(),
            };
            let label = format!("{name:?} {}", if learned { "learned" } else { "geometric" });
            PlanningCase { label, cost, pairs }
        })
        .collect())
}
