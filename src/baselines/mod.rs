//! The paper's baselines (§5), learning from the same demonstrations as the
//! method but over each cell's continuous features, without feature states:
//! maximum margin planning (MPL, Ratliff, Bagnell & Zinkevich 2006) and
//! maximum-entropy IOC (Ziebart et al. 2008). Both learn a cost per metre
//! c(s) = wᵀφ(s) over the features of [`cell_features`]; the evaluation
//! turns it into eq. 15's factor with [`cost_factor`].

pub mod ioc;
pub mod mpl;

use crate::terrain::features::{FeatureBins, FeatureMaps};
use crate::terrain::{Cell, Grid, move_length_m};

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
/// feature counts the baselines' path costs are linear in. (The bias
/// feature is 1, so the first count is the path's length.)
pub fn path_feature_counts(cells: &[Cell], phi: &Grid<[f64; N_FEATURES]>) -> [f64; N_FEATURES] {
    weighted_feature_counts(cells, phi, |_| 1.0)
}

/// [`path_feature_counts`] with each move's term weighted by
/// `weight(cell entered)`.
pub(crate) fn weighted_feature_counts(
    cells: &[Cell],
    phi: &Grid<[f64; N_FEATURES]>,
    weight: impl Fn(Cell) -> f64,
) -> [f64; N_FEATURES] {
    let res = phi.geometry().resolution_m();
    let mut f = [0.0; N_FEATURES];
    for w in cells.windows(2) {
        let dr = w[1].row as isize - w[0].row as isize;
        let dc = w[1].col as isize - w[0].col as isize;
        let l = move_length_m((dr, dc), res) * weight(w[1]);
        for (fi, p) in f.iter_mut().zip(&phi[w[1]]) {
            *fi += l * p;
        }
    }
    f
}

/// What a baseline's training did.
#[derive(Debug, Clone, PartialEq)]
pub struct Training {
    pub w: [f64; N_FEATURES],
    pub iterations: usize,
    /// Whether a convergence rule (step or plateau) stopped it, not the cap.
    pub converged: bool,
    /// log10 of the largest |Δw| per iteration (the paper's Fig. 7).
    pub trace_log10_max_step: Vec<f64>,
    /// The objective minimised, per iteration: MPL the mean margin
    /// violation per metre, IOC the mean negative log-likelihood per metre;
    /// both plus λ/2·|w|².
    pub objective: Vec<f64>,
}

impl Training {
    fn start(w: [f64; N_FEATURES]) -> Self {
        Self {
            w,
            iterations: 0,
            converged: false,
            trace_log10_max_step: Vec::new(),
            objective: Vec::new(),
        }
    }

    /// One iteration: record the objective at the current `w` (its data
    /// term plus λ/2·|w|²), take the projected step against `gradient`
    /// (the data term's), and say whether training has converged: the
    /// largest step below `s.convergence`, or the best objective of the
    /// last `s.plateau_iterations` not better than the best before them by
    /// `s.plateau_tolerance` (relative).
    fn step(
        &mut self,
        w: &mut [f64; N_FEATURES],
        gradient: &[f64; N_FEATURES],
        data_objective: f64,
        s: &Schedule,
    ) -> bool {
        self.iterations += 1;
        self.objective.push(data_objective + 0.5 * s.l2 * dot(w, w));
        let max_step = projected_step(w, gradient, self.iterations, s);
        self.trace_log10_max_step.push(max_step.max(1e-300).log10());
        self.w = *w;
        let o = &self.objective;
        let plateau = s.plateau_iterations;
        let plateaued = o.len() > plateau && {
            let (before, recent) = o.split_at(o.len() - plateau);
            let best_before = before.iter().copied().fold(f64::INFINITY, f64::min);
            let best_recent = recent.iter().copied().fold(f64::INFINITY, f64::min);
            best_recent > best_before - s.plateau_tolerance * best_before.abs()
        };
        self.converged = max_step < s.convergence || plateaued;
        self.converged
    }
}

/// The step schedule and stopping rules both baselines share (from their
/// configuration sections).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Schedule {
    pub learning_rate: f64,
    pub l2: f64,
    pub min_bias: f64,
    pub convergence: f64,
    pub plateau_iterations: usize,
    pub plateau_tolerance: f64,
}

/// Both baselines' sections carry the schedule's keys under the same names.
macro_rules! schedule_from {
    ($($section:ty),*) => {$(
        impl From<&$section> for Schedule {
            fn from(c: &$section) -> Self {
                Self {
                    learning_rate: c.learning_rate,
                    l2: c.l2,
                    min_bias: c.min_bias,
                    convergence: c.convergence,
                    plateau_iterations: c.plateau_iterations,
                    plateau_tolerance: c.plateau_tolerance,
                }
            }
        }
    )*};
}
schedule_from!(crate::config::MplConfig, crate::config::IocConfig);

/// Eq. 15's R⁻¹ of a cell for a baseline: its learned cost per metre over
/// that of flat, smooth ground (the bias), ≥ 1 since every weight is ≥ 0.
/// The preference w₀ / wᵀφ lies in (0, 1] and falls as the cost rises, as
/// the method's does.
pub fn cost_factor(w: &[f64; N_FEATURES], phi: &[f64; N_FEATURES]) -> f64 {
    dot(w, phi) / w[0]
}

/// wᵀφ.
pub(crate) fn dot(a: &[f64; N_FEATURES], b: &[f64; N_FEATURES]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Mean length of the demonstrations' cell paths (m), diagonal moves √2 long.
pub(crate) fn mean_length_m(demos: &[&Vec<Cell>], resolution_m: f64) -> f64 {
    let length = |d: &Vec<Cell>| -> f64 {
        d.windows(2)
            .map(|w| {
                let dr = w[1].row as isize - w[0].row as isize;
                let dc = w[1].col as isize - w[0].col as isize;
                move_length_m((dr, dc), resolution_m)
            })
            .sum()
    };
    demos.iter().map(|d| length(d)).sum::<f64>() / demos.len() as f64
}

/// One projected (sub)gradient step at iteration `t`:
/// w ← max(floor, w − (η/√t)·(λw + gradient)), the floor `min_bias` for the
/// bias and 0 for the rest, so every cost stays positive. Returns the
/// largest |Δw|.
fn projected_step(
    w: &mut [f64; N_FEATURES],
    gradient: &[f64; N_FEATURES],
    t: usize,
    s: &Schedule,
) -> f64 {
    let step = s.learning_rate / (t as f64).sqrt();
    let mut max_step: f64 = 0.0;
    for k in 0..N_FEATURES {
        let floor = if k == 0 { s.min_bias } else { 0.0 };
        let next = (w[k] - step * (s.l2 * w[k] + gradient[k])).max(floor);
        max_step = max_step.max((next - w[k]).abs());
        w[k] = next;
    }
    max_step
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plateau_converges_and_progress_does_not() {
        let schedule = Schedule {
            learning_rate: 1.0,
            l2: 0.0,
            min_bias: 0.1,
            convergence: 1e-4,
            plateau_iterations: 3,
            plateau_tolerance: 1e-3,
        };
        let mut w = [1.0; N_FEATURES];
        let push = [0.01; N_FEATURES];
        let mut t = Training::start(w);
        // Falling by 1 % per iteration: never a plateau at 0.1 % over 3.
        for k in 0..10 {
            assert!(!t.step(&mut w, &push, 100.0 * 0.99f64.powi(k), &schedule));
        }
        // Flat for three iterations: converged.
        let flat = *t.objective.last().unwrap();
        assert!(!t.step(&mut w, &push, flat, &schedule));
        assert!(!t.step(&mut w, &push, flat, &schedule));
        assert!(t.step(&mut w, &push, flat, &schedule));
        assert_eq!(t.iterations, 13);
        assert_eq!(t.w, w);
        // A small step converges at once; the projection keeps w ≥ 0 and the bias floor.
        let mut w = [0.2, 1e-6, 0.0, 0.0, 0.0, 0.0];
        let mut t = Training::start(w);
        assert!(t.step(&mut w, &[0.0, 1e-5, 0.0, 0.0, 0.0, 0.0], 1.0, &schedule));
        assert!(
            (t.trace_log10_max_step[0] + 6.0).abs() < 1e-9,
            "{:?}",
            t.trace_log10_max_step
        );
        assert_eq!(w[1], 0.0);
        let mut t = Training::start(w);
        t.step(&mut w, &[5.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, &schedule);
        assert_eq!(w[0], schedule.min_bias);
    }
}
