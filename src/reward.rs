//! The learned reward θ over feature states and its file, `reward.json` (docs/file-formats.md).
//!
//! The file carries everything needed to turn a DEM into the same feature
//! states the reward was learned on (k, feature scales, window N, wheel
//! diameter, roughness form), so a cost map built from it never mixes settings.

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::Config;
use crate::costmap::MAX_THETA_SPAN;
use crate::terrain::features::{
    BINS_RANGE, FeatureBins, FeatureParams, RoughnessKind, window_cells_valid,
};

#[derive(Debug, Error)]
pub enum RewardError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: not a reward file: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {what}")]
    Invalid { path: String, what: String },
    #[error(
        "{path}: the reward was learned with other feature settings than the configuration's: {}; \
         set these in the configuration (the states would mean something else otherwise) or retrain",
        differences.join(", ")
    )]
    OtherFeatures {
        path: String,
        /// `key = reward's (configuration: configured)`, each.
        differences: Vec<String>,
    },
}

/// R_θ(s) = θ·φ(s) = θ_s (eq. 1, 10) and how states were formed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reward {
    /// θ, one weight per feature state s = b_s·k² + bγ·k + bω (S·k² values).
    pub theta: Vec<f64>,
    /// k, intervals per feature.
    pub bins: usize,
    /// Slope that maps to 1 on the feature scale (rad).
    pub slope_scale_rad: f64,
    /// Roughness that maps to 1 on the feature scale.
    pub roughness_scale: f64,
    /// S, intervals of the step height (1, the paper's, in files without
    /// it; not written when 1, so that such a file reads in older builds).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub step_bins: usize,
    /// Step height that maps to 1 on its scale (m); written unless it is
    /// the default (which a file without it has).
    #[serde(
        default = "default_step_scale",
        skip_serializing_if = "Reward::default_scale"
    )]
    pub step_scale_m: f64,
    /// Window side N (cells).
    pub window_cells: usize,
    /// Wheel diameter d (m) of eq. 4.
    pub wheel_diameter_m: f64,
    /// Roughness form the features were computed with.
    pub roughness: RoughnessKind,
    /// Everything the learner records about how θ was obtained (discount,
    /// iterations, convergence trace, digest of the demonstrations).
    #[serde(default)]
    pub training: serde_json::Map<String, serde_json::Value>,
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

fn default_step_scale() -> f64 {
    crate::config::FeatureConfig::default().step_scale_m
}

impl Reward {
    /// Whether the step scale is the default: not written, so that a file
    /// of the paper's states reads in builds without the step dimension.
    fn default_scale(scale: &f64) -> bool {
        *scale == default_step_scale()
    }

    pub fn load(path: &Path) -> Result<Self, RewardError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|cause| RewardError::Read {
            path: p.clone(),
            cause,
        })?;
        let reward: Reward = serde_json::from_str(&text).map_err(|e| RewardError::Parse {
            path: p.clone(),
            message: e.to_string(),
        })?;
        reward
            .validate()
            .map_err(|what| RewardError::Invalid { path: p, what })?;
        Ok(reward)
    }

    /// [`load`](Self::load), checked against the configuration's feature
    /// settings (its states would mean something else under others).
    pub fn load_for(path: &Path, config: &Config) -> Result<Self, RewardError> {
        let reward = Self::load(path)?;
        let differences = feature_setting_differences(&reward, config);
        if differences.is_empty() {
            Ok(reward)
        } else {
            Err(RewardError::OtherFeatures {
                path: path.display().to_string(),
                differences,
            })
        }
    }

    /// The consistency a cost map relies on.
    pub fn validate(&self) -> Result<(), String> {
        if !BINS_RANGE.contains(&self.bins) {
            return Err(format!("bins = {} must be in {BINS_RANGE:?}", self.bins));
        }
        if !(1..=crate::terrain::features::MAX_STEP_BINS).contains(&self.step_bins) {
            return Err(format!(
                "step_bins = {} must be in 1..={}",
                self.step_bins,
                crate::terrain::features::MAX_STEP_BINS
            ));
        }
        let states = self.step_bins * self.bins * self.bins;
        if self.theta.len() != states {
            return Err(format!(
                "theta holds {} values; bins = {} and step_bins = {} need S·k² = {states}",
                self.theta.len(),
                self.bins,
                self.step_bins,
            ));
        }
        if let Some(i) = self.theta.iter().position(|t| !t.is_finite()) {
            return Err(format!("theta[{i}] = {} is not finite", self.theta[i]));
        }
        let (lo, hi) = self
            .theta
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &t| {
                (l.min(t), h.max(t))
            });
        if hi - lo > MAX_THETA_SPAN {
            return Err(format!(
                "theta spans {:.1} nats (from {lo} to {hi}); more than {MAX_THETA_SPAN} leaves no finite cost for the least \
                 preferred states: retrain with an L2 penalty",
                hi - lo
            ));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v} must be > 0"))
            }
        };
        positive("slope_scale_rad", self.slope_scale_rad)?;
        positive("roughness_scale", self.roughness_scale)?;
        positive("step_scale_m", self.step_scale_m)?;
        positive("wheel_diameter_m", self.wheel_diameter_m)?;
        if !window_cells_valid(self.window_cells) {
            return Err(format!(
                "window_cells = {} must be odd, 3..=51",
                self.window_cells
            ));
        }
        Ok(())
    }

    pub fn feature_bins(&self) -> FeatureBins {
        FeatureBins {
            bins: self.bins,
            slope_scale_rad: self.slope_scale_rad,
            roughness_scale: self.roughness_scale,
            step_bins: self.step_bins,
            step_scale_m: self.step_scale_m,
        }
    }

    pub fn feature_params(&self) -> FeatureParams {
        FeatureParams {
            window_cells: self.window_cells,
            wheel_diameter_m: self.wheel_diameter_m,
            roughness: self.roughness,
        }
    }
}

/// The feature settings in which a reward differs from the configuration, as `key: reward (config)`.
fn feature_setting_differences(r: &Reward, config: &Config) -> Vec<String> {
    let f = &config.features;
    let mut out = Vec::new();
    let mut differ = |key: &str, reward: String, configured: String| {
        if reward != configured {
            out.push(format!("{key} = {reward} (configuration: {configured})"));
        }
    };
    differ(
        "window_cells",
        r.window_cells.to_string(),
        f.window_cells.to_string(),
    );
    differ("bins", r.bins.to_string(), f.bins.to_string());
    differ(
        "step_bins",
        r.step_bins.to_string(),
        f.step_bins.to_string(),
    );
    if r.step_bins > 1 {
        differ(
            "step_scale_m",
            r.step_scale_m.to_string(),
            f.step_scale_m.to_string(),
        );
    }
    differ(
        "slope_scale_rad",
        r.slope_scale_rad.to_string(),
        f.slope_scale_rad.to_string(),
    );
    differ(
        "roughness_scale",
        r.roughness_scale.to_string(),
        f.roughness_scale.to_string(),
    );
    differ(
        "roughness",
        format!("{:?}", r.roughness),
        format!("{:?}", f.roughness),
    );
    differ(
        "wheel_diameter_m",
        r.wheel_diameter_m.to_string(),
        config.robot.wheel_diameter_m.to_string(),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reward() -> Reward {
        Reward {
            theta: vec![0.0; 4],
            bins: 2,
            slope_scale_rad: 0.8,
            roughness_scale: 0.3,
            step_bins: 1,
            step_scale_m: 0.2,
            window_cells: 5,
            wheel_diameter_m: 0.33,
            roughness: RoughnessKind::Std,
            training: Default::default(),
        }
    }

    /// A reward with a step dimension holds S·k² weights and names its S;
    /// one without the keys (the paper's, older files) has S = 1.
    #[test]
    fn step_intervals_are_part_of_the_reward_and_checked() {
        let mut r = reward();
        r.step_bins = 3;
        assert!(r.validate().unwrap_err().contains("S·k² = 12"));
        r.theta = vec![0.0; 12];
        r.validate().unwrap();
        let mut config = Config::default();
        config.features.bins = 2;
        config.features.slope_scale_rad = 0.8;
        config.features.window_cells = 5;
        config.robot.wheel_diameter_m = 0.33;
        let diffs = feature_setting_differences(&r, &config);
        assert!(
            diffs
                .iter()
                .any(|d| d == "step_bins = 3 (configuration: 1)"),
            "{diffs:?}"
        );
        // Written only with S > 1: an S = 1 file is the format older builds read.
        let three = serde_json::to_value(&r).unwrap();
        assert_eq!(three["step_bins"], 3);
        assert!(three.get("step_scale_m").is_none(), "the default scale");
        r.step_scale_m = 0.3;
        assert_eq!(serde_json::to_value(&r).unwrap()["step_scale_m"], 0.3);
        let v = serde_json::to_value(reward()).unwrap();
        let o = v.as_object().unwrap();
        assert!(
            !o.contains_key("step_bins") && !o.contains_key("step_scale_m"),
            "{v}"
        );
        let old: Reward = serde_json::from_value(v).unwrap();
        assert_eq!(old.step_bins, 1);
        old.validate().unwrap();
    }

    #[test]
    fn file_round_trips_and_bad_files_say_why() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("reward.json");
        std::fs::write(&path, serde_json::to_string(&reward()).unwrap()).unwrap();
        assert_eq!(Reward::load(&path).unwrap(), reward());

        let mut r = reward();
        r.theta.pop();
        std::fs::write(&path, serde_json::to_string(&r).unwrap()).unwrap();
        let err = Reward::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("S·k² = 4") && err.contains("reward.json"),
            "{err}"
        );

        let mut r = reward();
        r.theta[3] = -800.0;
        std::fs::write(&path, serde_json::to_string(&r).unwrap()).unwrap();
        let err = Reward::load(&path).unwrap_err().to_string();
        assert!(err.contains("spans 800.0 nats"), "{err}");

        std::fs::write(&path, "{\"theta\": [1, 2]}").unwrap();
        let err = Reward::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("not a reward file") && err.contains("bins"),
            "{err}"
        );
    }
}
