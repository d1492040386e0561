//! Maximum margin planning (Ratliff, Bagnell & Zinkevich 2006) over the
//! cells' continuous features: a cost per metre c(s) = wᵀφ(s), learned so
//! that every demonstration is cheaper than any other path by a margin that
//! grows with how far that path strays from it.
//!
//! Each iteration plans, for every demonstration, the loss-augmented best
//! path between its ends: cells off the demonstration cost (1 − margin)·c,
//! so the planner is drawn to the paths the demonstration should beat. The
//! subgradient of the regularised margin objective is then
//! λw + mean_i (F(ζ_i) − F_aug(ζ_i*)) / L̄ (F: feature counts along a path,
//! F_aug: the same with off-demonstration cells weighed by 1 − margin, L̄:
//! the demonstrations' mean length), and w steps against it with a 1/√t
//! step, projected so that every cost stays positive (w ≥ 0, bias ≥ a
//! floor). Training stops when no weight moves by more than `convergence`,
//! when the objective (mean violation + λ/2·|w|²) has stopped improving, or
//! at the cap.

use super::{
    N_FEATURES, Schedule, Training, dot, mean_length_m, path_feature_counts,
    weighted_feature_counts,
};
use crate::config::MplConfig;
use crate::terrain::search::Dijkstra;
use crate::terrain::{Cell, Grid, MOVES, move_length_m};

/// Learn w from demonstrations given as 8-connected cell paths (start first,
/// goal last; see `irl::trajectory::cell_path`) over the feature grid `phi`.
pub fn train(phi: &Grid<[f64; N_FEATURES]>, demos: &[Vec<Cell>], settings: &MplConfig) -> Training {
    let g = *phi.geometry();
    let demos: Vec<&Vec<Cell>> = demos.iter().filter(|d| d.len() >= 2).collect();
    let mut w = [0.0; N_FEATURES];
    w[0] = 1.0;
    let mut training = Training::start(w);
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
    let schedule = Schedule::from(settings);
    for _ in 0..settings.max_iterations {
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
            let f_demo = path_feature_counts(demo, phi);
            // The loss-augmented cost is linear in w too: its counts weigh
            // the cells off the demonstration by 1 − margin.
            let off = 1.0 - settings.margin;
            let f_best =
                weighted_feature_counts(&best, phi, |c| if on_demo[c] { 1.0 } else { off });
            for &c in demo.iter() {
                on_demo[c] = false;
            }
            violation += dot(&w, &f_demo) - to_go[demo[0]];
            for k in 0..N_FEATURES {
                gradient[k] += (f_demo[k] - f_best[k]) / mean_length;
            }
        }
        let n = demos.len() as f64;
        let descent = gradient.map(|g| g / n);
        if training.step(&mut w, &descent, violation / n / mean_length, &schedule) {
            break;
        }
    }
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
            let l = move_length_m((dr, dc), res);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::domain::ScenarioName;
    use crate::irl::trajectory::cell_path;
    use crate::sim::demonstrator::demonstrate;
    use crate::sim::risk::ground_truth;
    use crate::sim::scenario::generate;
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
        let settings = MplConfig {
            max_iterations: 60,
            plateau_iterations: 1000,
            ..MplConfig::default()
        };
        let t = train(&phi, &demos, &settings);
        assert!(
            t.w.iter().all(|w| *w >= 0.0) && t.w[0] >= settings.min_bias,
            "{:?}",
            t.w
        );
        // The margin violation falls as it learns.
        let (first, last) = (t.objective[0], *t.objective.last().unwrap());
        assert!(last < 0.7 * first, "objective {first} -> {last}");
        // Cells the drivers crossed cost less on average than the hill they avoided.
        let factors = phi.map(|p| super::super::cost_factor(&t.w, p));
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
