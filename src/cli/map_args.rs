//! The DEM a cost map is made of and the reward that prices it, as
//! `costmap`, `plan` and `track` take them.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;

use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::files::dem::{GeometryOverride, load_dem};
use crate::files::outputs::FileUse;
use crate::reward::Reward;
use crate::terrain::Grid;
use crate::terrain::features::{FeatureMaps, compute_features};

/// The DEM a cost map is made of, and the reward that prices it.
#[derive(Debug, Clone, clap::Args)]
pub struct MapArgs {
    /// DEM: .npy (with a .json sidecar) or .asc.
    #[arg(long, value_name = "FILE")]
    pub dem: PathBuf,
    /// Learned reward (reward.json); without it the cost is the geometric γ + ω.
    #[arg(long, value_name = "FILE")]
    pub reward: Option<PathBuf>,
    /// Cell side (m), overriding the DEM's own.
    #[arg(long)]
    pub resolution: Option<f64>,
    /// World x,y (m) of the outer corner of cell (0, 0), overriding the DEM's own.
    #[arg(long, value_parser = super::values::parse_origin, allow_hyphen_values = true)]
    pub origin: Option<[f64; 2]>,
}

impl MapArgs {
    /// A DEM without a reward or overrides.
    pub fn dem(dem: impl Into<PathBuf>) -> Self {
        Self {
            dem: dem.into(),
            reward: None,
            resolution: None,
            origin: None,
        }
    }

    /// The DEM and the reward, as inputs.
    pub fn inputs(&self, f: FileUse) -> FileUse {
        f.dem_input("--dem", &self.dem)
            .input_opt("--reward", self.reward.as_deref())
    }

    fn overrides(&self) -> GeometryOverride {
        GeometryOverride {
            resolution_m: self.resolution,
            origin_m: self.origin,
        }
    }
}

/// A DEM with its features and cost map, as `costmap` and `plan` build them.
pub struct CostInputs {
    pub dem: Grid<f64>,
    pub features: FeatureMaps,
    /// Feature state per cell, −1 unknown.
    pub states: Grid<i32>,
    /// +∞ lethal, `costmap.unknown_cost` where features are unknown.
    pub cost: Grid<f64>,
    /// Cells whose features are unknown and that no limit makes lethal.
    pub unknown: Grid<bool>,
    pub learned: bool,
    pub features_ms: f64,
}

impl MapArgs {
    /// Load the DEM (and the reward, checked against the configuration's
    /// feature settings) and compute its features and cost map.
    pub fn load(&self, config: &Config) -> Result<CostInputs> {
        let dem = load_dem(&self.dem, self.overrides())?;
        let reward = self
            .reward
            .as_deref()
            .map(|p| Reward::load_for(p, config))
            .transpose()?;
        let (params, bins) = (config.feature_params(), config.feature_bins());
        let t0 = Instant::now();
        let features = compute_features(&dem, &params);
        let features_ms = t0.elapsed().as_secs_f64() * 1e3;
        let states = bins.state_map(&features);
        let factors = reward
            .as_ref()
            .map(|r| inverse_preference(&r.theta, config.costmap.max_inverse_preference));
        let model =
            CostModel::from_config(config, dem.geometry().resolution_m(), factors.as_deref());
        let cost = model.cost_map(&features);
        // Lethal wins over unknown: a cell whose window is too sparse for a plane
        // but whose step to a neighbour is too tall is lethal, and drawn so.
        let unknown: Grid<bool> = Grid::from_vec(
            *cost.geometry(),
            states
                .data()
                .iter()
                .zip(cost.data())
                .map(|(&s, c)| s < 0 && c.is_finite())
                .collect(),
        )
        .expect("same geometry");
        Ok(CostInputs {
            dem,
            features,
            states,
            cost,
            unknown,
            learned: reward.is_some(),
            features_ms,
        })
    }
}
