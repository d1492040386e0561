//! The paper's baselines (§5), learning from the same demonstrations as the
//! method but over each cell's continuous features, without feature states:
//! maximum margin planning (MPL, Ratliff, Bagnell & Zinkevich 2006) here;
//! maximum-entropy IOC (Ziebart et al. 2008) follows with the evaluation.

pub mod ioc;
pub mod mpl;

use crate::terrain::features::{FeatureBins, FeatureMaps};
use crate::terrain::{Cell, Grid};

/// Length of a cell's feature vector.
pub const N_FEATURES: usize = 6;

/// The baselines' features of one cell: 1 (a bias), slope and roughness on
/// the method's [0, 1] feature scales (saturating), their squares, and 1
/// where the features are unknown (the others then 0). All non-negative, so
/// a cost wᵀφ with w ≥ 0 and a positive bias is positive everywhere.
pub fn cell_features(slope_rad: f64, roughness: f64, bins: &FeatureBins) -> [f64; N_FEATURES] {
    if slope_rad.is_nan() || roughness.is_nan() {
        return [1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    }
    let g = (slope_rad / bins.slope_scale_rad).clamp(0.0, 1.0);
    let w = (roughness / bins.roughness_scale).clamp(0.0, 1.0);
    [1.0, g, w, g * g, w * w, 0.0]
}

/// The feature vector of every cell, row-major.
pub fn feature_grid(features: &FeatureMaps, bins: &FeatureBins) -> Grid<[f64; N_FEATURES]> {
    let g = *features.slope_rad.geometry();
    let data = features
        .slope_rad
        .data()
        .iter()
        .zip(features.roughness.data())
        .map(|(&s, &r)| cell_features(s, r, bins))
        .collect();
    Grid::from_vec(g, data).expect("same geometry")
}

/// Σ over the moves of a cell path of (move length) × φ(cell entered): the
/// feature counts the baselines' path costs are linear in.
pub fn path_feature_counts(cells: &[Cell], phi: &Grid<[f64; N_FEATURES]>) -> [f64; N_FEATURES] {
    let res = phi.geometry().resolution_m();
    let mut f = [0.0; N_FEATURES];
    for w in cells.windows(2) {
        let diagonal = w[0].row != w[1].row && w[0].col != w[1].col;
        let l = if diagonal {
            res * std::f64::consts::SQRT_2
        } else {
            res
        };
        for (fi, p) in f.iter_mut().zip(&phi[w[1]]) {
            *fi += l * p;
        }
    }
    f
}
