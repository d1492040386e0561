//! The feature-state MDP of the method (docs/method.md).
//!
//! States are the k² feature states plus one state, number k², for cells
//! whose features are unknown; that state has no feature and a fixed reward
//! of 0. Actions are the 8 neighbour moves of [`crate::terrain::MOVES`].
//! P(s'|s,a) is the frequency, over all cells of state s in the training DEM,
//! of the neighbour reached by a having state s' (moves off the map are not
//! counted). A pair (s, a) never observed falls back to a self-loop, so
//! every row sums to 1.

use crate::terrain::{Grid, MOVES};

/// Number of actions (neighbour moves).
pub const N_ACTIONS: usize = 8;

/// A finite MDP with sparse transitions.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMdp {
    pub n_states: usize,
    /// States that carry a learned reward: 0..n_features (the k² feature states).
    pub n_features: usize,
    /// For each (s, a) at index s·N_ACTIONS + a: the (s', P(s'|s,a)) with P > 0, s' ascending.
    pub transitions: Vec<Vec<(usize, f64)>>,
    /// How many cells of the training DEM have each state.
    pub cells_of_state: Vec<usize>,
}

impl FeatureMdp {
    /// Count transitions on a grid of states (`k²` marks unknown cells).
    /// Counting sorts (s, a, s') triples, so memory follows the map, not k⁴.
    pub fn estimate(states: &Grid<usize>, n_features: usize) -> Self {
        let n_states = n_features + 1;
        let g = *states.geometry();
        let mut triples: Vec<(usize, usize)> = Vec::with_capacity(g.len() * N_ACTIONS);
        let mut cells_of_state = vec![0usize; n_states];
        for i in 0..g.len() {
            let cell = g.cell_at(i);
            let s = states.data()[i];
            cells_of_state[s] += 1;
            for (a, &m) in MOVES.iter().enumerate() {
                if let Some(n) = g.step(cell, m) {
                    triples.push((s * N_ACTIONS + a, states[n]));
                }
            }
        }
        triples.sort_unstable();
        let mut transitions: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n_states * N_ACTIONS];
        let mut i = 0;
        while i < triples.len() {
            let sa = triples[i].0;
            let end = i + triples[i..].iter().take_while(|t| t.0 == sa).count();
            let total = (end - i) as f64;
            let mut j = i;
            while j < end {
                let s2 = triples[j].1;
                let run = triples[j..end].iter().take_while(|t| t.1 == s2).count();
                transitions[sa].push((s2, run as f64 / total));
                j += run;
            }
            i = end;
        }
        for (sa, row) in transitions.iter_mut().enumerate() {
            if row.is_empty() {
                row.push((sa / N_ACTIONS, 1.0));
            }
        }
        Self {
            n_states,
            n_features,
            transitions,
            cells_of_state,
        }
    }

    pub fn successors(&self, s: usize, a: usize) -> &[(usize, f64)] {
        &self.transitions[s * N_ACTIONS + a]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeometry;

    #[test]
    fn rows_sum_to_one_and_unseen_pairs_loop() {
        // Two feature states in stripes: columns 0-1 state 0, column 2 state 1; one unknown cell.
        let g = GridGeometry::new(3, 3, 1.0, [0.0, 0.0]).unwrap();
        let mut states = Grid::from_vec(g, vec![0, 0, 1, 0, 0, 1, 0, 0, 1]).unwrap();
        states.data_mut()[4] = 2; // unknown state k² with k² = 2 here
        let mdp = FeatureMdp::estimate(&states, 2);
        for sa in &mdp.transitions {
            let sum: f64 = sa.iter().map(|t| t.1).sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
        // From state 1 (east column) going east leaves the map: never observed → self-loop.
        assert_eq!(mdp.successors(1, 0), &[(1, 1.0)]);
        // From state 0 going east: cells (0,0)→(0,1)=0, (0,1)→(0,2)=1, (1,0)→(1,1)=unknown,
        // (2,0)→(2,1)=0, (2,1)→(2,2)=1, (1,1) is unknown, not state 0: 2×0, 2×1, 1×unknown.
        assert_eq!(mdp.successors(0, 0), &[(0, 0.4), (1, 0.4), (2, 0.2)]);
        assert_eq!(mdp.cells_of_state, vec![5, 3, 1]);
    }
}
