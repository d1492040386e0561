//! Maximum-entropy inverse optimal control (Ziebart et al. 2008) on the cell
//! grid itself: every cell a state, the 8 neighbour moves its actions,
//! goal-conditioned per demonstration, with a linear reward over each cell's
//! continuous features: a move of length l into cell s earns
//! −(l / resolution)·wᵀφ(s) nats. The weights are kept a positive cost
//! (w ≥ 0, bias ≥ a floor above ln 8 per cell), which keeps every
//! partition function finite on the loopy grid: from any cell the eight
//! moves together carry less than the mass they receive.
//!
//! Per demonstration and iteration: the soft value V(s) = log Σ_a
//! exp(−l_a c(s'_a) + V(s'_a)), V(goal) = 0, by Gauss-Seidel sweeps started
//! from the hard (Dijkstra) value, which bounds it from below, visiting the
//! cells nearest the goal first (on scenario A: 7.6 → 1.8 s per iteration
//! of 20 demonstrations, the same weights to 1e-4); the policy
//! π(a|s) = exp(−l_a c(s'_a) + V(s'_a) − V(s)); the expected visitation from
//! the demonstration's start by sweeps in order of increasing V (most moves
//! climb V toward the goal, so a sweep carries most of the mass); the
//! expected feature counts. The log-likelihood's gradient is
//! E[F] − F(demo); w climbs it with a 1/√t step, projected.

use super::{N_FEATURES, Schedule, Training, dot, mean_length_m, path_feature_counts};
use crate::config::IocConfig;
use crate::terrain::search::Dijkstra;
use crate::terrain::{Cell, Grid, MOVES, move_length_m};

/// Reused buffers of one demonstration's passes.
struct Work {
    dijkstra: Dijkstra,
    rate: Grid<f64>,
    to_go: Grid<f64>,
    from_start: Grid<f64>,
    v: Vec<f64>,
    order: Vec<u32>,
    /// π of the 8 moves of every cell (0 off the grid or at the goal).
    policy: Vec<[f64; 8]>,
    visits: Vec<f64>,
    incoming: Vec<f64>,
}

impl Work {
    fn new(g: crate::terrain::GridGeometry) -> Self {
        let n = g.len();
        Self {
            dijkstra: Dijkstra::new(),
            rate: Grid::filled(g, 0.0),
            to_go: Grid::filled(g, 0.0),
            from_start: Grid::filled(g, 0.0),
            v: vec![0.0; n],
            order: Vec::with_capacity(n),
            policy: vec![[0.0; 8]; n],
            visits: vec![0.0; n],
            incoming: vec![0.0; n],
        }
    }
}

/// Learn w from demonstrations given as 8-connected cell paths (start first,
/// goal last) over the feature grid `phi`.
pub fn train(phi: &Grid<[f64; N_FEATURES]>, demos: &[Vec<Cell>], settings: &IocConfig) -> Training {
    let g = *phi.geometry();
    let demos: Vec<&Vec<Cell>> = demos.iter().filter(|d| d.len() >= 2).collect();
    let mut w = [0.0; N_FEATURES];
    w[0] = settings.min_bias.max(3.0);
    let mut training = Training::start(w);
    if demos.is_empty() {
        return training;
    }
    let res = g.resolution_m();
    let mean_length = mean_length_m(&demos, res);
    let mut work = Work::new(g);
    let schedule = Schedule::from(settings);
    for _ in 0..settings.max_iterations {
        for (r, p) in work.rate.data_mut().iter_mut().zip(phi.data()) {
            *r = dot(&w, p) / res;
        }
        let mut gradient = [0.0; N_FEATURES];
        let mut nll = 0.0;
        for demo in &demos {
            let expected =
                expected_counts(demo[0], *demo.last().unwrap(), phi, settings, &mut work);
            let f_demo = path_feature_counts(demo, phi);
            // −log P(demo) = cost(demo) + V(start).
            nll += dot(&w, &f_demo) / res + work.v[g.index(demo[0]).unwrap()];
            for k in 0..N_FEATURES {
                gradient[k] += (expected[k] - f_demo[k]) / (res * mean_length);
            }
        }
        let count = demos.len() as f64;
        // Descend the negative log-likelihood: its gradient is F(demo) − E[F].
        let descent = gradient.map(|g| -g / count);
        if training.step(&mut w, &descent, nll / count / mean_length, &schedule) {
            break;
        }
    }
    training
}

/// Expected feature counts of the maximum-entropy path distribution from
/// `start` to `goal` under the costs in `work.rate`; leaves V in `work.v`.
fn expected_counts(
    start: Cell,
    goal: Cell,
    phi: &Grid<[f64; N_FEATURES]>,
    settings: &IocConfig,
    work: &mut Work,
) -> [f64; N_FEATURES] {
    let g = *phi.geometry();
    let (rows, cols) = (g.rows() as isize, g.cols() as isize);
    let res = g.resolution_m();
    let lengths = MOVES.map(|m| move_length_m(m, res));
    let gi = g.index(goal).expect("goal on the grid");
    let si = g.index(start).expect("start on the grid");
    // Hard values first: a lower bound of the soft ones.
    work.dijkstra
        .cost_to_go_rates(goal, &work.rate, &mut work.to_go);
    for (v, c) in work.v.iter_mut().zip(work.to_go.data()) {
        *v = -c;
    }
    // The corridor: cells off it get V = −∞, so no move leads into them.
    // Costs from the start are those of the reversed moves, which differ
    // from the forward ones by the end cells' rates at most: hence the slack.
    work.order.clear();
    if settings.corridor_nats.is_finite() {
        let m = settings.corridor_nats;
        work.dijkstra
            .cost_to_go_rates(start, &work.rate, &mut work.from_start);
        let max_rate = work
            .rate
            .data()
            .iter()
            .copied()
            .filter(|r| r.is_finite())
            .fold(0.0, f64::max);
        let bound = work.to_go.data()[si] + m + 2.0 * std::f64::consts::SQRT_2 * res * max_rate;
        for (i, (v, d)) in work.v.iter_mut().zip(work.from_start.data()).enumerate() {
            if -*v + d <= bound {
                work.order.push(i as u32);
            } else {
                *v = f64::NEG_INFINITY;
            }
        }
    } else {
        work.order.extend(0..g.len() as u32);
    }
    let neighbour = |i: usize, k: usize| -> Option<usize> {
        let (r, c) = (
            (i / cols as usize) as isize + MOVES[k].0,
            (i % cols as usize) as isize + MOVES[k].1,
        );
        (r >= 0 && c >= 0 && r < rows && c < cols).then(|| r as usize * cols as usize + c as usize)
    };
    let rate = work.rate.data();
    // Sweep in order of the hard value, nearest the goal first: a cell's soft
    // value rests mostly on its neighbours nearer the goal, already updated.
    {
        let v = &work.v;
        work.order
            .sort_unstable_by(|&a, &b| v[b as usize].total_cmp(&v[a as usize]));
    }
    let order = std::mem::take(&mut work.order);
    for _ in 0..settings.max_value_sweeps {
        let mut change: f64 = 0.0;
        for &i in &order {
            let i = i as usize;
            if i == gi || !work.v[i].is_finite() {
                continue;
            }
            let mut terms = [f64::NEG_INFINITY; 8];
            let mut top = f64::NEG_INFINITY;
            for k in 0..8 {
                if let Some(j) = neighbour(i, k) {
                    let q = -lengths[k] * rate[j] + work.v[j];
                    terms[k] = q;
                    top = top.max(q);
                }
            }
            if !top.is_finite() {
                continue;
            }
            let v = top + terms.iter().map(|q| (q - top).exp()).sum::<f64>().ln();
            change = change.max((v - work.v[i]).abs());
            work.v[i] = v;
        }
        if change < settings.value_tolerance {
            break;
        }
    }
    work.order = order;
    // The policy, and the visitation by sweeps in order of increasing V.
    for &i in &work.order {
        let i = i as usize;
        let mut p = [0.0; 8];
        if i != gi && work.v[i].is_finite() {
            for (k, pk) in p.iter_mut().enumerate() {
                if let Some(j) = neighbour(i, k) {
                    *pk = (-lengths[k] * rate[j] + work.v[j] - work.v[i]).exp();
                }
            }
        }
        work.policy[i] = p;
    }
    let v = &work.v;
    work.order
        .sort_unstable_by(|&a, &b| v[a as usize].total_cmp(&v[b as usize]));
    work.visits.fill(0.0);
    work.incoming.fill(0.0);
    work.incoming[si] = 1.0;
    let mut expected = [0.0; N_FEATURES];
    for _ in 0..settings.max_visit_sweeps {
        let mut moving = 0.0;
        for &i in &work.order {
            let i = i as usize;
            let mass = std::mem::take(&mut work.incoming[i]);
            if mass == 0.0 {
                continue;
            }
            work.visits[i] += mass;
            if i == gi {
                continue; // absorbed
            }
            let policy = work.policy[i];
            for (k, (&p, &l)) in policy.iter().zip(&lengths).enumerate() {
                if p > 0.0 {
                    let j = neighbour(i, k).expect("a move with probability stays on the grid");
                    let flow = mass * p;
                    work.incoming[j] += flow;
                    for (e, f) in expected.iter_mut().zip(&phi.data()[j]) {
                        *e += flow * l * f;
                    }
                }
            }
            moving += mass;
        }
        let pending: f64 = work.order.iter().map(|&i| work.incoming[i as usize]).sum();
        if pending < settings.mass_tolerance || moving == 0.0 {
            break;
        }
    }
    expected
}

#[cfg(test)]
mod tests {
    use super::super::cell_features;
    use super::*;
    use crate::terrain::GridGeometry;
    use crate::terrain::features::FeatureBins;

    /// Features on [0, 1] scales of 1 rad and 1.
    fn unit_bins() -> FeatureBins {
        FeatureBins {
            bins: 10,
            slope_scale_rad: 1.0,
            roughness_scale: 1.0,
            step_bins: 1,
            step_scale_m: 0.2,
        }
    }

    #[test]
    fn the_corridor_changes_nothing_measurable() {
        // Rough ground varying from cell to cell, a long diagonal query.
        let g = GridGeometry::new(60, 60, 0.1, [0.0, 0.0]).unwrap();
        let bins = unit_bins();
        let phi = Grid::from_vec(
            g,
            (0..g.len())
                .map(|i| {
                    let wobble = ((i * 7919) % 101) as f64 / 101.0;
                    cell_features(0.3 * wobble, 0.5 * (1.0 - wobble), &bins)
                })
                .collect(),
        )
        .unwrap();
        let w = [2.6, 1.0, 2.0, 0.5, 0.5, 1.0];
        let n = g.len();
        let mut work = Work::new(g);
        work.rate = phi.map(|p| dot(&w, p) / 0.1);
        let (start, goal) = (Cell::new(3, 4), Cell::new(55, 50));
        let mut counts = |corridor_nats: Option<f64>| {
            let settings = IocConfig {
                corridor_nats: corridor_nats.unwrap_or(f64::INFINITY),
                value_tolerance: 1e-10,
                mass_tolerance: 1e-10,
                max_value_sweeps: 2000,
                max_visit_sweeps: 2000,
                ..IocConfig::default()
            };
            let e = expected_counts(start, goal, &phi, &settings, &mut work);
            (e, work.order.len())
        };
        let (full, all_cells) = counts(None);
        let (narrow, narrow_cells) = counts(Some(15.0));
        let (tight, _) = counts(Some(0.0));
        let rel = |a: &[f64; N_FEATURES], b: &[f64; N_FEATURES]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs() / y.abs().max(1e-9))
                .fold(0.0, f64::max)
        };
        assert_eq!(all_cells, n);
        assert!(
            narrow_cells < n * 6 / 10,
            "the corridor holds {narrow_cells} of {n} cells"
        );
        assert!(rel(&narrow, &full) < 1e-6, "{narrow:?} vs {full:?}");
        // A corridor too tight to hold the distribution is seen.
        assert!(rel(&tight, &full) > 1e-5, "{tight:?} vs {full:?}");
    }

    #[test]
    fn demonstrations_around_a_rough_patch_teach_that_roughness_costs() {
        // 50 × 50 at 0.1 m; a rough square in the middle; demonstrations go
        // round it, from the west edge to the east edge.
        let g = GridGeometry::new(50, 50, 0.1, [0.0, 0.0]).unwrap();
        let bins = unit_bins();
        let rough = |c: Cell| (15..35).contains(&c.row) && (15..35).contains(&c.col);
        let phi = Grid::from_vec(
            g,
            (0..g.len())
                .map(|i| {
                    let c = g.cell_at(i);
                    cell_features(0.05, if rough(c) { 0.8 } else { 0.02 }, &bins)
                })
                .collect(),
        )
        .unwrap();
        let demo = |row: usize| -> Vec<Cell> {
            let mut cells: Vec<Cell> = (0..=10).map(|c| Cell::new(25, c)).collect();
            let mut r = 25;
            while r != row {
                r = if row > r { r + 1 } else { r - 1 };
                cells.push(Cell::new(r, 10));
            }
            cells.extend((11..40).map(|c| Cell::new(row, c)));
            while r != 25 {
                r = if r > 25 { r - 1 } else { r + 1 };
                cells.push(Cell::new(r, 39));
            }
            cells.extend((40..50).map(|c| Cell::new(25, c)));
            cells
        };
        let demos = vec![demo(40), demo(10), demo(42), demo(8)];
        let settings = IocConfig {
            max_iterations: 25,
            ..IocConfig::default()
        };
        let t = train(&phi, &demos, &settings);
        assert!(
            t.objective.last().unwrap() < &t.objective[0],
            "likelihood improves: {:?}",
            t.objective
        );
        let cost = |c: Cell| dot(&t.w, &phi[c]);
        assert!(
            cost(Cell::new(25, 25)) > 2.0 * cost(Cell::new(5, 5)),
            "rough {} vs smooth {}: w {:?}",
            cost(Cell::new(25, 25)),
            cost(Cell::new(5, 5)),
            t.w
        );
    }
}
