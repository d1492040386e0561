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

/// wᵀφ.
pub(crate) fn dot(a: &[f64; N_FEATURES], b: &[f64; N_FEATURES]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Mean length of the demonstrations' cell paths (m).
pub(crate) fn mean_length_m(demos: &[&Vec<Cell>], resolution_m: f64) -> f64 {
    demos
        .iter()
        .map(|d| d.len() as f64 * resolution_m)
        .sum::<f64>()
        / demos.len() as f64
}

/// One projected (sub)gradient step of both baselines at iteration `t`:
/// w ← max(floor, w − (η/√t)·(λw + gradient)), the floor `min_bias` for the
/// bias and 0 for the rest, so every cost stays positive. Returns the
/// largest |Δw|.
pub(crate) fn projected_step(
    w: &mut [f64; N_FEATURES],
    gradient: &[f64; N_FEATURES],
    t: usize,
    learning_rate: f64,
    l2: f64,
    min_bias: f64,
) -> f64 {
    let step = learning_rate / (t as f64).sqrt();
    let mut max_step: f64 = 0.0;
    for k in 0..N_FEATURES {
        let floor = if k == 0 { min_bias } else { 0.0 };
        let next = (w[k] - step * (l2 * w[k] + gradient[k])).max(floor);
        max_step = max_step.max((next - w[k]).abs());
        w[k] = next;
    }
    max_step
}
