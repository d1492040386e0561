//! The method end to end on a generated scenario, without files: simulated
//! demonstrations → feature states → MCE IRL → θ. What benchmarks and the
//! evaluation use; `ridgeline train` does the same from a demonstration set.

use super::demonstrator::{DemonstratorError, demonstrate};
use super::risk::ground_truth;
use super::scenario::Scenario;
use crate::config::Config;
use crate::irl::mce::{Training, assign_unseen_states, train};
use crate::irl::mdp::FeatureMdp;
use crate::irl::trajectory::{cell_path, state_actions};
use crate::terrain::features::compute_features;

/// θ learned from `demos` simulated demonstrations on `scenario` (unseen
/// states assigned as `ridgeline train` does), with the training record.
pub fn learn_reward(
    scenario: &Scenario,
    config: &Config,
    demos: usize,
    seed: u64,
) -> Result<(Vec<f64>, Training), DemonstratorError> {
    let truth = ground_truth(&scenario.truth, config);
    let drives = demonstrate(
        &truth,
        &scenario.start,
        &scenario.goal,
        demos,
        &config.demonstrator,
        &config.robot,
        seed,
    )?;
    let bins = config.feature_bins();
    let features = compute_features(&scenario.dem, &config.feature_params());
    let k2 = bins.state_count();
    let states = bins
        .state_map(&features)
        .map(|&v| if v < 0 { k2 } else { v as usize });
    let mdp = FeatureMdp::estimate(&states, k2);
    let demos: Vec<_> = drives
        .iter()
        .filter_map(|d| cell_path(d, scenario.dem.geometry()).ok())
        .map(|cells| state_actions(&cells, &states))
        .collect();
    let training = train(&mdp, &demos, &config.mce_settings());
    let mut theta = training.theta.clone();
    assign_unseen_states(&mut theta, &mdp);
    Ok((theta, training))
}
