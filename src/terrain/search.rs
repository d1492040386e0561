//! Best 8-connected grid paths: one Dijkstra from a goal cell gives every
//! cell's cost-to-go. Used by the simulated demonstrator and, with the cost of
//! eq. 17, by the planner's 2-D heuristic.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::{Cell, Grid, GridGeometry};

#[derive(PartialEq)]
struct Entry {
    cost: f64,
    index: usize,
}

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on cost; ties broken by index for a deterministic order.
        other
            .cost
            .total_cmp(&self.cost)
            .then_with(|| other.index.cmp(&self.index))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Cost-to-go to `goal` of every cell, +∞ where the goal cannot be reached.
///
/// `edge_cost(from, to, length_m)` is the cost of moving from `from` to its
/// 8-neighbour `to` (`length_m` = resolution or √2·resolution); a non-finite
/// or negative value forbids the move. The search runs backwards from the
/// goal, so `to` is always the cell whose cost-to-go is already settled.
pub fn cost_to_go(
    geometry: &GridGeometry,
    goal: Cell,
    mut edge_cost: impl FnMut(Cell, Cell, f64) -> f64,
) -> Grid<f64> {
    let mut dist = Grid::filled(*geometry, f64::INFINITY);
    let Some(goal_index) = geometry.index(goal) else {
        return dist;
    };
    let res = geometry.resolution_m();
    let mut heap = BinaryHeap::new();
    dist.data_mut()[goal_index] = 0.0;
    heap.push(Entry {
        cost: 0.0,
        index: goal_index,
    });
    while let Some(Entry { cost, index }) = heap.pop() {
        if cost > dist.data()[index] {
            continue;
        }
        let to = geometry.cell_at(index);
        for from in geometry.neighbours8(to) {
            let diagonal = from.row != to.row && from.col != to.col;
            let length = if diagonal {
                res * std::f64::consts::SQRT_2
            } else {
                res
            };
            let step = edge_cost(from, to, length);
            if !(step.is_finite() && step >= 0.0) {
                continue;
            }
            let candidate = cost + step;
            let fi = from.row * geometry.cols() + from.col;
            if candidate < dist.data()[fi] {
                dist.data_mut()[fi] = candidate;
                heap.push(Entry {
                    cost: candidate,
                    index: fi,
                });
            }
        }
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_cost_gives_octile_distance_and_walls_block() {
        let g = GridGeometry::new(5, 6, 1.0, [0.0, 0.0]).unwrap();
        let d = cost_to_go(&g, Cell::new(0, 0), |_, _, l| l);
        assert_eq!(d[Cell::new(0, 5)], 5.0);
        assert!((d[Cell::new(4, 5)] - (4.0 * 2f64.sqrt() + 1.0)).abs() < 1e-12);
        // A wall at col 2 except row 4.
        let wall = |c: Cell| c.col == 2 && c.row < 4;
        let d = cost_to_go(&g, Cell::new(0, 0), |a, b, l| {
            if wall(a) || wall(b) { f64::INFINITY } else { l }
        });
        assert!(d[Cell::new(2, 2)].is_infinite());
        assert!(d[Cell::new(0, 3)] > 7.0, "{}", d[Cell::new(0, 3)]);
        assert!(
            cost_to_go(&g, Cell::new(9, 9), |_, _, l| l)
                .data()
                .iter()
                .all(|v| v.is_infinite())
        );
    }
}
