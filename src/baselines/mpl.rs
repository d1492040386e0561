//! Maximum margin planning (Ratliff, Bagnell & Zinkevich 2006) over the
//! cells' continuous features: a cost per metre c(s) = wᵀφ(s), learned so
//! that every demonstration is cheaper than any other path by a margin that
//! grows with how far that path strays from it.
//!
//! Each iteration plans, for every demonstration, the loss-augmented best
//! path between its ends: cells off the demonstration cost (1 − margin)·c,
//! so the planner is drawn to the paths the demonstration should beat. The
//! subgradient of the regularised margin objective is then
//! λw + mean_i (F(ζ_i) − F(ζ_i*)) / L̄ (F: feature counts along a path, L̄:
//! the demonstrations' mean length), and w steps against it with a 1/√t
//! step, projected so that every cost stays positive (w ≥ 0, bias ≥ a
//! floor). Training stops when no weight moves by more than `convergence`,
//! or at the cap.

use super::{N_FEATURES, dot, mean_length_m, path_feature_counts, projected_step};
use crate::terrain::search::Dijkstra;
use crate::terrain::{Cell, Grid, MOVES};

/// Settings of MPL training.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MplSettings {
    /// Step size at the first iteration (it decays as 1/√t).
    pub learning_rate: f64,
    /// λ of the L2 regulariser.
    pub l2: f64,
    /// Fraction of a cell's cost taken off the cells a demonstration does not cross.
    pub margin: f64,
    /// Lowest bias weight (cost per metre of flat, smooth ground).
    pub min_bias: f64,
    pub max_iterations: usize,
    /// Stop when the largest |Δw| of an iteration is below this.
    pub convergence: f64,
}

impl Default for MplSettings {
    fn default() -> Self {
        Self {
            learning_rate: 1.0,
            l2: 0.01,
            margin: 0.5,
            min_bias: 0.05,
            max_iterations: 300,
            convergence: 1e-4,
        }
    }
}

/// What training did.
#[derive(Debug, Clone, PartialEq)]
pub struct MplTraining {
    pub w: [f64; N_FEATURES],
    pub iterations: usize,
    pub converged: bool,
    /// log10 of the largest |Δw| per iteration.
    pub trace_log10_max_step: Vec<f64>,
    /// The mean margin violation per iteration: (c(ζ_i) − c_aug(ζ_i*)) / L̄, ≥ 0.
    pub violation: Vec<f64>,
}

/// Learn w from demonstrations given as 8-connected cell paths (start first,
/// goal last; see `irl::trajectory::cell_path`) over the feature grid `phi`.
pub fn train(
    phi: &Grid<[f64; N_FEATURES]>,
    demos: &[Vec<Cell>],
    settings: &MplSettings,
) -> MplTraining {
    let g = *phi.geometry();
    let demos: Vec<&Vec<Cell>> = demos.iter().filter(|d| d.len() >= 2).collect();
    let mut w = [0.0; N_FEATURES];
    w[0] = 1.0;
    let mut training = MplTraining {
        w,
        iterations: 0,
        converged: false,
        trace_log10_max_step: Vec::new(),
        violation: Vec::new(),
    };
    if demos.is_empty() {
        return training;
    }
    let res = g.resolution_m();
    let mean_length = mean_length_m(&demos, res);
    let mut dijkstra = Dijkstra::new();
    let mut rate = Grid::filled(g, 0.0);
    let mut to_go = Grid::filled(g, 0.0);
    let mut on_demo = Grid::filled(g, false);
    let mut best = Vec::new();
    for t in 1..=settings.max_iterations {
        let cost = |w: &[f64; N_FEATURES], c: Cell| dot(w, &phi[c]);
        let mut gradient = [0.0; N_FEATURES];
        let mut violation = 0.0;
        for demo in &demos {
            for &c in demo.iter() {
                on_demo[c] = true;
            }
            for (i, r) in rate.data_mut().iter_mut().enumerate() {
                let c = g.cell_at(i);
                let base = cost(&w, c);
                *r = if on_demo[c] {
                    base
                } else {
                    base * (1.0 - settings.margin)
                };
            }
            let goal = *demo.last().expect("two cells at least");
            dijkstra.cost_to_go_rates(goal, &rate, &mut to_go);
            descend(demo[0], goal, &rate, &to_go, &mut best);
            for &c in demo.iter() {
                on_demo[c] = false;
            }
            let f_demo = path_feature_counts(demo, phi);
            let f_best = path_feature_counts(&best, phi);
            violation += dot(&w, &f_demo) - to_go[demo[0]];
            for k in 0..N_FEATURES {
                gradient[k] += (f_demo[k] - f_best[k]) / mean_length;
            }
        }
        let n = demos.len() as f64;
        let descent = gradient.map(|g| g / n);
        let max_step = projected_step(
            &mut w,
            &descent,
            t,
            settings.learning_rate,
            settings.l2,
            settings.min_bias,
        );
        training.iterations = t;
        training
            .trace_log10_max_step
            .push(max_step.max(1e-300).log10());
        training.violation.push(violation / n / mean_length);
        if max_step < settings.convergence {
            training.converged = true;
            break;
        }
    }
    training.w = w;
    training
}

/// The best path from `start` to `goal` by descending the cost-to-go
/// (ties to the first move of MOVES), into `out`; stops early if stuck.
fn descend(start: Cell, goal: Cell, rate: &Grid<f64>, to_go: &Grid<f64>, out: &mut Vec<Cell>) {
    let g = *rate.geometry();
    let res = g.resolution_m();
    out.clear();
    out.push(start);
    let mut here = start;
    while here != goal && out.len() <= g.len() {
        let mut next = None;
        let mut best = f64::INFINITY;
        for &(dr, dc) in &MOVES {
            let Some(n) = g.step(here, (dr, dc)) else {
                continue;
            };
            let l = if dr != 0 && dc != 0 {
                res * std::f64::consts::SQRT_2
            } else {
                res
            };
            let v = l * rate[n] + to_go[n];
            if v < best {
                best = v;
                next = Some(n);
            }
        }
        match next {
            Some(n) if best.is_finite() => {
                out.push(n);
                here = n;
            }
            _ => break,
        }
    }
}

/// R⁻¹ of every cell for eq. 15: the cell's learned cost over the cheapest
/// cell's, ≥ 1 (the preference c_min / c(s) in (0, 1], as the method's).
pub fn cost_factors(w: &[f64; N_FEATURES], phi: &Grid<[f64; N_FEATURES]>) -> Grid<f64> {
    let costs = phi.map(|p| dot(w, p));
    let min = costs
        .data()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
        .max(1e-12);
    costs.map(|c| c / min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::irl::trajectory::cell_path;
    use crate::sim::demonstrator::demonstrate;
    use crate::sim::risk::ground_truth;
    use crate::sim::scenario::{ScenarioName, generate};
    use crate::terrain::features::compute_features;

    #[test]
    fn mpl_on_scenario_a_prices_what_the_drivers_avoided_above_what_they_drove() {
        let config = Config::default();
        let s = generate(ScenarioName::A, 1, &config);
        let truth = ground_truth(&s.truth, &config);
        let drives = demonstrate(
            &truth,
            &s.start,
            &s.goal,
            10,
            &config.demonstrator,
            &config.robot,
            1,
        )
        .unwrap();
        let demos: Vec<Vec<Cell>> = drives
            .iter()
            .map(|d| cell_path(d, s.dem.geometry()).unwrap())
            .collect();
        let features = compute_features(&s.dem, &config.feature_params());
        let phi = super::super::feature_grid(&features, &config.feature_bins());
        let settings = MplSettings {
            max_iterations: 60,
            ..MplSettings::default()
        };
        let t = train(&phi, &demos, &settings);
        assert!(
            t.w.iter().all(|w| *w >= 0.0) && t.w[0] >= settings.min_bias,
            "{:?}",
            t.w
        );
        // The margin violation falls as it learns.
        let (first, last) = (t.violation[0], *t.violation.last().unwrap());
        assert!(last < 0.7 * first, "violation {first} -> {last}");
        // Cells the drivers crossed cost less on average than the hill they avoided.
        let factors = cost_factors(&t.w, &phi);
        let driven: Vec<f64> = demos.iter().flatten().map(|&c| factors[c]).collect();
        let driven = driven.iter().sum::<f64>() / driven.len() as f64;
        let hazard: Vec<f64> = (0..factors.data().len())
            .filter(|&i| truth.hazard.data()[i].is_some())
            .map(|i| factors.data()[i])
            .collect();
        let hazard = hazard.iter().sum::<f64>() / hazard.len() as f64;
        assert!(
            hazard > 1.5 * driven,
            "hazard {hazard}, driven {driven}, w {:?}",
            t.w
        );
    }
}
