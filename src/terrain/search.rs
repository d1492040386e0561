//! Best 8-connected grid paths: one Dijkstra from a goal cell gives every
//! cell's cost-to-go. Used by the simulated demonstrator and, with the cost of
//! eq. 17, by the planner's 2-D heuristic.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::{Cell, Grid, GridGeometry, MOVES};

/// A reusable Dijkstra search: its queues keep their capacity from one run
/// to the next, so repeated runs on one map size allocate nothing.
#[derive(Debug, Default)]
pub struct Dijkstra {
    heap: Heap,
    buckets: Buckets,
    padded_rate: Vec<f64>,
    padded_dist: Vec<f64>,
}

/// The queue of a Dijkstra run: pops entries in non-decreasing cost order
/// (within the guarantees of the implementation), stale entries included.
trait MonotoneQueue {
    fn clear(&mut self);
    fn push(&mut self, cost: f64, index: u32);
    fn pop(&mut self) -> Option<(f64, u32)>;
}

/// Binary min-heap on (cost bits, cell index): non-negative `f64`s order
/// like their bit patterns, and equal costs pop in index order.
#[derive(Debug, Default)]
struct Heap(BinaryHeap<Reverse<(u64, u32)>>);

impl MonotoneQueue for Heap {
    fn clear(&mut self) {
        self.0.clear();
    }
    fn push(&mut self, cost: f64, index: u32) {
        self.0.push(Reverse((cost.to_bits(), index)));
    }
    fn pop(&mut self) -> Option<(f64, u32)> {
        self.0
            .pop()
            .map(|Reverse((bits, i))| (f64::from_bits(bits), i))
    }
}

/// Dial's bucket queue: bucket b holds costs in [b·w, (b+1)·w). When every
/// edge costs at least the width w, no entry of a bucket can improve another
/// of the same bucket, so popping a bucket in any order is exact Dijkstra.
/// A ring of ⌈max edge / w⌉ + 2 buckets (rounded up to a power of two) suffices, since pushes never land
/// further ahead than one edge.
#[derive(Debug, Default)]
struct Buckets {
    ring: Vec<Vec<(f64, u32)>>,
    width: f64,
    /// Absolute number of the bucket being popped.
    current: usize,
    len: usize,
}

impl Buckets {
    fn configure(&mut self, width: f64, max_edge: f64) {
        // A power of two, so that the ring index is a mask, not a division.
        let n = ((max_edge / width).ceil() as usize + 2).next_power_of_two();
        if self.ring.len() != n {
            self.ring.resize_with(n, Vec::new);
        }
        self.width = width;
    }
}

impl MonotoneQueue for Buckets {
    fn clear(&mut self) {
        self.ring.iter_mut().for_each(Vec::clear);
        self.current = 0;
        self.len = 0;
    }
    fn push(&mut self, cost: f64, index: u32) {
        let n = self.ring.len();
        // Never behind the bucket being popped, never a full ring ahead
        // (floating-point rounding at the edges at most).
        let b = ((cost / self.width) as usize).clamp(self.current, self.current + n - 1);
        self.ring[b & (n - 1)].push((cost, index));
        self.len += 1;
    }
    fn pop(&mut self) -> Option<(f64, u32)> {
        if self.len == 0 {
            return None;
        }
        let n = self.ring.len();
        loop {
            if let Some(e) = self.ring[self.current & (n - 1)].pop() {
                self.len -= 1;
                return Some(e);
            }
            self.current += 1;
        }
    }
}

/// Largest ring of buckets used; beyond it the binary heap is used.
const MAX_BUCKETS: f64 = 65_536.0;

impl Dijkstra {
    pub fn new() -> Self {
        Self::default()
    }

    /// Cost-to-go to `goal` of every cell of `out`, +∞ where the goal cannot
    /// be reached (everywhere if `goal` is outside the grid).
    ///
    /// `edge_cost(from, to, length_m)` is the cost of moving from `from` to its
    /// 8-neighbour `to` (`length_m` = resolution or √2·resolution); a non-finite
    /// or negative value forbids the move. The search runs backwards from the
    /// goal, so `to` is always the cell whose cost-to-go is already settled.
    pub fn cost_to_go_into(
        &mut self,
        goal: Cell,
        edge_cost: impl FnMut(Cell, Cell, f64) -> f64,
        out: &mut Grid<f64>,
    ) {
        run(&mut self.heap, goal, edge_cost, out);
    }

    /// Cost-to-go to `goal` where moving `l` metres into a cell costs
    /// `l · rate` of that cell, and a cell of infinite (or NaN, or negative)
    /// rate can be neither entered nor left: the form of eq. 17. Equal to
    /// [`Self::cost_to_go_into`] with that edge cost, several times faster:
    /// the grid is padded with a blocked border (no bounds checks, neighbours
    /// by index offsets), and when the rates are bounded away from zero the
    /// queue is Dial's buckets (exact Dijkstra in O(1) per operation).
    pub fn cost_to_go_rates(&mut self, goal: Cell, rate: &Grid<f64>, out: &mut Grid<f64>) {
        let geometry = *rate.geometry();
        assert_eq!(
            &geometry,
            out.geometry(),
            "rate and cost-to-go grids differ"
        );
        let (rows, cols) = (geometry.rows(), geometry.cols());
        let pc = cols + 2;
        let n = (rows + 2) * pc;
        self.padded_rate.clear();
        self.padded_rate.resize(n, f64::INFINITY);
        self.padded_dist.clear();
        self.padded_dist.resize(n, f64::INFINITY);
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for r in 0..rows {
            let row = &rate.data()[r * cols..(r + 1) * cols];
            let padded = &mut self.padded_rate[(r + 1) * pc + 1..(r + 1) * pc + 1 + cols];
            for (p, &v) in padded.iter_mut().zip(row) {
                if v >= 0.0 && v.is_finite() {
                    *p = v;
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        if let Some(g) = geometry
            .index(goal)
            .map(|_| (goal.row + 1) * pc + goal.col + 1)
        {
            let res = geometry.resolution_m();
            let ratio = std::f64::consts::SQRT_2 * hi / lo;
            if lo > 0.0 && ratio <= MAX_BUCKETS {
                self.buckets
                    .configure(res * lo, std::f64::consts::SQRT_2 * res * hi);
                run_padded(
                    &mut self.buckets,
                    g,
                    pc,
                    res,
                    &self.padded_rate,
                    &mut self.padded_dist,
                );
            } else {
                run_padded(
                    &mut self.heap,
                    g,
                    pc,
                    res,
                    &self.padded_rate,
                    &mut self.padded_dist,
                );
            }
        }
        for r in 0..rows {
            out.data_mut()[r * cols..(r + 1) * cols]
                .copy_from_slice(&self.padded_dist[(r + 1) * pc + 1..(r + 1) * pc + 1 + cols]);
        }
    }
}

/// Dijkstra on a padded rate grid (see [`Dijkstra::cost_to_go_rates`]).
fn run_padded(
    queue: &mut impl MonotoneQueue,
    goal: usize,
    pc: usize,
    res: f64,
    rate: &[f64],
    dist: &mut [f64],
) {
    let pc = pc as isize;
    // The moves of MOVES as index offsets, with their length factors.
    let offsets = MOVES.map(|(dr, dc)| dr * pc + dc);
    let diagonal = MOVES.map(|(dr, dc)| dr != 0 && dc != 0);
    queue.clear();
    dist[goal] = 0.0;
    queue.push(0.0, goal as u32);
    while let Some((cost, index)) = queue.pop() {
        let i = index as usize;
        if cost > dist[i] {
            continue;
        }
        let straight = res * rate[i];
        let diag = std::f64::consts::SQRT_2 * straight;
        for k in 0..8 {
            let j = (i as isize + offsets[k]) as usize;
            // Blocked cells have an infinite rate; their `dist` stays +∞ but
            // `candidate` is compared against it only when they may be left.
            let candidate = cost + if diagonal[k] { diag } else { straight };
            let better = candidate < dist[j];
            if better & rate[j].is_finite() {
                dist[j] = candidate;
                queue.push(candidate, j as u32);
            }
        }
    }
}

/// The one Dijkstra loop, over either queue.
fn run(
    queue: &mut impl MonotoneQueue,
    goal: Cell,
    mut edge_cost: impl FnMut(Cell, Cell, f64) -> f64,
    out: &mut Grid<f64>,
) {
    let geometry = *out.geometry();
    let (rows, cols) = (geometry.rows() as isize, geometry.cols() as isize);
    let res = geometry.resolution_m();
    let lengths = MOVES.map(|m| super::move_length_m(m, res));
    let dist = out.data_mut();
    dist.fill(f64::INFINITY);
    let Some(goal_index) = geometry.index(goal) else {
        return;
    };
    queue.clear();
    dist[goal_index] = 0.0;
    queue.push(0.0, goal_index as u32);
    while let Some((cost, index)) = queue.pop() {
        let index = index as usize;
        if cost > dist[index] {
            continue;
        }
        let to = geometry.cell_at(index);
        for (&(dr, dc), &length) in MOVES.iter().zip(&lengths) {
            let (r, c) = (to.row as isize + dr, to.col as isize + dc);
            if r < 0 || c < 0 || r >= rows || c >= cols {
                continue;
            }
            let from = Cell::new(r as usize, c as usize);
            let step = edge_cost(from, to, length);
            if !(step.is_finite() && step >= 0.0) {
                continue;
            }
            let candidate = cost + step;
            let fi = from.row * geometry.cols() + from.col;
            if candidate < dist[fi] {
                dist[fi] = candidate;
                queue.push(candidate, fi as u32);
            }
        }
    }
}

/// Cost-to-go to `goal` of every cell (see [`Dijkstra::cost_to_go_into`]).
pub fn cost_to_go(
    geometry: &GridGeometry,
    goal: Cell,
    edge_cost: impl FnMut(Cell, Cell, f64) -> f64,
) -> Grid<f64> {
    let mut dist = Grid::filled(*geometry, f64::INFINITY);
    Dijkstra::new().cost_to_go_into(goal, edge_cost, &mut dist);
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_grid_search_gives_the_general_searchs_result() {
        let g = GridGeometry::new(60, 70, 0.1, [0.0, 0.0]).unwrap();
        let rate = |c: Cell| {
            let v = ((c.row * 31 + c.col * 17) % 23) as f64 / 23.0;
            if (c.row * 7 + c.col * 3).is_multiple_of(41) {
                f64::INFINITY
            } else {
                1.0 + 10.0 * v
            }
        };
        let rates = Grid::from_vec(g, (0..g.len()).map(|i| rate(g.cell_at(i))).collect()).unwrap();
        // Blocked cells can be neither entered nor left.
        let edge = |from: Cell, to: Cell, l: f64| {
            if rate(from).is_infinite() {
                f64::INFINITY
            } else {
                l * rate(to)
            }
        };
        let mut d = Dijkstra::new();
        for (goal, zero_rate) in [
            (Cell::new(0, 1), false),
            (Cell::new(30, 40), false),
            (Cell::new(59, 69), true),
        ] {
            assert!(rate(goal).is_finite());
            let mut rates = rates.clone();
            if zero_rate {
                // A zero rate somewhere: no bucket width, the heap is used.
                rates[Cell::new(5, 5)] = 0.0;
            }
            let edge = |from: Cell, to: Cell, l: f64| {
                if to == Cell::new(5, 5) && zero_rate {
                    0.0
                } else {
                    edge(from, to, l)
                }
            };
            let mut a = Grid::filled(g, 0.0);
            let mut b = Grid::filled(g, 0.0);
            d.cost_to_go_into(goal, edge, &mut a);
            d.cost_to_go_rates(goal, &rates, &mut b);
            for (x, y) in a.data().iter().zip(b.data()) {
                assert!(x == y || (x - y).abs() <= 1e-12 * x.abs(), "{x} vs {y}");
            }
            assert!(a.data().iter().any(|v| v.is_infinite()));
            assert!(a.data().iter().filter(|v| v.is_finite()).count() > 3000);
        }
    }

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
