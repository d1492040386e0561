//! Learning the reward from demonstrations: maximum causal entropy inverse
//! reinforcement learning over the k² feature states (docs/method.md, eq. 11–14).
//!
//! [`learn`] is the method's one learning step: `ridgeline train`, the
//! evaluation and `run --sim`'s built-in reward all call it, so what is
//! evaluated is what ships.
//!
//! * [`trajectory`]: a demonstration's poses → the grid cells it crosses →
//!   its (feature state, action) pairs.
//! * [`mdp`]: the feature-state MDP, its transitions counted on the training DEM.
//! * [`mce`]: soft value iteration, the policy, state visitation, the
//!   gradient, and the optimiser that learns θ.

pub mod mce;
pub mod mdp;
pub mod trajectory;

use std::time::Instant;

use thiserror::Error;

use crate::config::Config;
use crate::domain::DemoPose;
use crate::terrain::Grid;
use crate::terrain::features::{FeatureBins, FeatureParams, compute_features};
use mce::{MceSettings, Training, assign_unseen_states, train_with_progress};
use mdp::FeatureMdp;
use trajectory::{StateActions, TrajectoryError, cell_path, state_actions};

/// Everything the learning step depends on besides its data: how features
/// are computed and binned (which defines the feature states θ is over),
/// and the learner's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnSettings {
    pub features: FeatureParams,
    pub bins: FeatureBins,
    pub mce: MceSettings,
}

impl LearnSettings {
    /// The settings of a configuration (`[features]`, `robot.wheel_diameter_m`, `[irl]`).
    pub fn from_config(config: &Config) -> Self {
        Self {
            features: config.feature_params(),
            bins: config.feature_bins(),
            mce: MceSettings::from_config(&config.irl),
        }
    }
}

/// The feature state of every cell of `dem`; k² (the unknown state) where
/// its features are unknown.
pub fn feature_states(dem: &Grid<f64>, settings: &LearnSettings) -> Grid<usize> {
    let k2 = settings.bins.state_count();
    settings
        .bins
        .state_map(&compute_features(dem, &settings.features))
        .map(|&s| if s < 0 { k2 } else { s as usize })
}

/// What MCE IRL learns from: the feature-state MDP of the training DEM and
/// the demonstrations as its state-action sequences.
#[derive(Debug, Clone)]
pub struct Problem {
    pub mdp: FeatureMdp,
    /// The demonstrations the DEM holds, in their given order.
    pub demos: Vec<StateActions>,
    /// Those it does not hold: (index among the given, why).
    pub skipped: Vec<(usize, TrajectoryError)>,
}

/// The learning problem of `drives` (poses in the DEM's world frame) on `dem`.
pub fn problem(dem: &Grid<f64>, drives: &[Vec<DemoPose>], settings: &LearnSettings) -> Problem {
    let states = feature_states(dem, settings);
    let mdp = FeatureMdp::estimate(&states, settings.bins.state_count());
    let mut demos = Vec::with_capacity(drives.len());
    let mut skipped = Vec::new();
    for (i, d) in drives.iter().enumerate() {
        match cell_path(d, dem.geometry()) {
            Ok(cells) => demos.push(state_actions(&cells, &states)),
            Err(e) => skipped.push((i, e)),
        }
    }
    Problem {
        mdp,
        demos,
        skipped,
    }
}

/// Why nothing could be learned.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LearnError {
    /// No demonstration lies on the DEM and crosses two cells.
    #[error("no usable demonstration ({given} given){}", skipped.first().map_or(String::new(), |(i, e)| format!("; demonstration {i}: {e}")))]
    NoDemonstration {
        given: usize,
        /// Each left out (index among the given), and why.
        skipped: Vec<(usize, TrajectoryError)>,
    },
    #[error(
        "the demonstrations cross no cell with known features (is the DEM empty there?); nothing to learn from"
    )]
    NoKnownGround,
}

/// A reward learned from demonstrations.
#[derive(Debug, Clone)]
pub struct LearnedReward {
    /// θ per feature state (k² values), the states with no cell on the
    /// training DEM set as [`assign_unseen_states`] says: the reward that
    /// ships and that is evaluated.
    pub theta: Vec<f64>,
    /// Those unseen states.
    pub unseen_states: Vec<usize>,
    /// The optimisation's record (its `theta` is before the unseen states were set).
    pub training: Training,
    /// The problem solved.
    pub problem: Problem,
    /// Wall time of the optimisation alone (s).
    pub optimisation_s: f64,
}

/// The method's learning step: the feature states of `dem`, its MDP, the
/// demonstrations' state-action sequences (those the DEM does not hold are
/// left out and listed), θ by MCE IRL, and the unseen states' θ.
/// `progress(iteration, max |Δθ|)` is called after every step.
pub fn learn(
    dem: &Grid<f64>,
    drives: &[Vec<DemoPose>],
    settings: &LearnSettings,
    progress: impl FnMut(usize, f64),
) -> Result<LearnedReward, LearnError> {
    let problem = problem(dem, drives, settings);
    if problem.demos.is_empty() {
        return Err(LearnError::NoDemonstration {
            given: drives.len(),
            skipped: problem.skipped,
        });
    }
    let n_features = problem.mdp.n_features;
    if !problem
        .demos
        .iter()
        .flat_map(|d| &d.states)
        .any(|&s| s < n_features)
    {
        return Err(LearnError::NoKnownGround);
    }
    let t0 = Instant::now();
    let training = train_with_progress(&problem.mdp, &problem.demos, &settings.mce, progress);
    let optimisation_s = t0.elapsed().as_secs_f64();
    if training.value_caps > 0 {
        log::warn!(
            "{} soft value iterations stopped at irl.max_value_iterations = {} before irl.value_tolerance; \
             the gradient is approximate: raise the cap, or lower irl.discount",
            training.value_caps,
            settings.mce.max_value_iterations
        );
    }
    let mut theta = training.theta.clone();
    let unseen_states = assign_unseen_states(&mut theta, &problem.mdp);
    Ok(LearnedReward {
        theta,
        unseen_states,
        training,
        problem,
        optimisation_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeometry;

    /// A demonstration through these (x, y) points (m).
    fn drive(points: &[[f64; 2]]) -> Vec<DemoPose> {
        let pose = |(i, &[x, y]): (usize, &[f64; 2])| DemoPose {
            t: i as f64,
            x,
            y,
            yaw: 0.0,
        };
        points.iter().enumerate().map(pose).collect()
    }

    /// A 40 × 40 DEM (0.1 m cells): a plane rising eastwards, NaN (unknown) in the west half.
    fn dem(unknown_west: bool) -> Grid<f64> {
        let g = GridGeometry::new(40, 40, 0.1, [0.0, 0.0]).unwrap();
        let mut dem = Grid::filled(g, 0.0);
        for i in 0..g.len() {
            let c = g.cell_at(i);
            dem.data_mut()[i] = if unknown_west && c.col < 20 {
                f64::NAN
            } else {
                0.05 * c.col as f64
            };
        }
        dem
    }

    #[test]
    fn demonstrations_off_the_dem_are_refused_not_learned_as_nan() {
        let settings = LearnSettings::from_config(&Config::default());
        let off = drive(&[[100.0, 100.0], [101.0, 100.0]]);
        let still = drive(&[[2.0, 2.0], [2.01, 2.0]]);
        let e = learn(&dem(false), &[off, still], &settings, |_, _| {}).unwrap_err();
        let LearnError::NoDemonstration { given: 2, skipped } = &e else {
            panic!("{e:?}")
        };
        assert!(matches!(
            skipped[..],
            [
                (0, TrajectoryError::Outside { pose: 0, .. }),
                (1, TrajectoryError::TooShort { cells: 1 })
            ]
        ));
        assert!(e.to_string().contains("demonstration 0"), "{e}");
    }

    #[test]
    fn demonstrations_on_unknown_ground_only_are_refused() {
        let settings = LearnSettings::from_config(&Config::default());
        let west = drive(&[[0.5, 2.0], [1.5, 2.0]]);
        let e = learn(&dem(true), &[west], &settings, |_, _| {}).unwrap_err();
        assert_eq!(e, LearnError::NoKnownGround);
    }

    #[test]
    fn a_usable_demonstration_is_learned_and_the_others_listed() {
        let settings = LearnSettings::from_config(&Config::default());
        let east = drive(&[[2.5, 0.5], [2.5, 3.5]]);
        let off = drive(&[[100.0, 100.0], [101.0, 100.0]]);
        let mut steps = 0;
        let l = learn(&dem(false), &[off, east], &settings, |_, _| steps += 1).unwrap();
        assert_eq!(l.problem.demos.len(), 1);
        assert_eq!(l.problem.skipped.len(), 1);
        assert_eq!(l.problem.skipped[0].0, 0);
        assert_eq!(steps, l.training.iterations);
        assert!(l.theta.iter().all(|t| t.is_finite()));
        // The unseen states take the lowest θ of the seen ones.
        let seen_min = (0..l.problem.mdp.n_features)
            .filter(|&s| l.problem.mdp.cells_of_state[s] > 0)
            .map(|s| l.theta[s])
            .fold(f64::INFINITY, f64::min);
        assert!(!l.unseen_states.is_empty());
        assert!(l.unseen_states.iter().all(|&s| l.theta[s] == seen_min));
    }
}
