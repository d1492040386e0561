//! Risk-aware Hybrid A* (eq. 17, 18) on a cost map.
//!
//! Nodes are continuous poses binned by cell and heading. Every query lays a
//! heading lattice through the start yaw (`yaw0 + i·2π/headings`) and every
//! motion primitive turns by whole lattice steps, so a node's heading is
//! exact and its primitives, samples and footprint cells are tables built
//! once per query. g sums eq. 17 over samples along each primitive (with the
//! reverse, turn and direction-change penalties of the configuration); h is
//! eq. 18, max(h_rs, h_2d). h_2d comes from one Dijkstra from the goal over
//! the cells the robot's centre can occupy, kept for the next query to the
//! same goal cell on the same map. h_rs (the expensive part) is evaluated
//! lazily: a node enters the queue keyed on g + h_2d, a lower bound, and gets
//! its full h only when it first reaches the front; it is expanded when its
//! full key still leads. This expands the same nodes as computing h for every
//! node up front, at a fraction of the Reeds-Shepp evaluations.
//!
//! The goal is reached by an analytic expansion: a Reeds-Shepp shot from an
//! expanded node, tried every `shot_interval` expansions and at every one
//! within `shot_always_within_m` of the goal, accepted only when no footprint
//! along it touches a lethal cell and its cost is at most
//! `shot_cost_ratio · h_2d + w1 · shot_slack_m` (an unchecked shot cuts
//! through costly ground the search would have avoided).
//!
//! Every buffer (node pool, queue, bin table, heuristic grid) is allocated
//! when the planner is made; a query allocates nothing.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::f64::consts::{SQRT_2, TAU};

use ridgeline_hal::Now;
use thiserror::Error;

use super::cost::{CostWeights, heuristic};
use super::footprint::{Contact, Footprint, LethalField, MAX_FOOTPRINT_CELLS};
use super::motion::Piece;
use super::reeds_shepp::{self, RsPath};
use super::{PathPose, Pose, append_piece, wrap_angle};
use crate::config::{
    Config, PLANNER_NODE_BYTES, PLANNER_QUEUE_ENTRY_BYTES, PLANNER_QUEUE_RESERVE, PlannerConfig,
    RsHeuristic,
};
use crate::terrain::search::Dijkstra;
use crate::terrain::{Cell, Grid, GridGeometry, short};

/// Why a plan failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    #[error(
        "the cost map is {got_rows}×{got_cols} cells, the planner was made for {rows}×{cols} (same resolution and origin needed)"
    )]
    GeometryMismatch {
        rows: usize,
        cols: usize,
        got_rows: usize,
        got_cols: usize,
    },
    #[error("the planner cannot be made: {what}")]
    TooLarge { what: String },
    #[error("the {which} ({x}, {y}, yaw {yaw}) is not a finite pose")]
    NotFinite {
        which: &'static str,
        x: f64,
        y: f64,
        yaw: f64,
    },
    #[error(
        "the {which} ({x}, {y}) is outside the map, which spans x {x_min}..{x_max}, y {y_min}..{y_max} (m)"
    )]
    OutsideMap {
        which: &'static str,
        x: f64,
        y: f64,
        x_min: f64,
        x_max: f64,
        y_min: f64,
        y_max: f64,
    },
    #[error(
        "the {which} ({x}, {y}) is in a lethal cell (cost above C_max or a geometric limit); choose a pose on passable ground"
    )]
    InLethalCell { which: &'static str, x: f64, y: f64 },
    #[error(
        "the robot's footprint at the {which} ({x}, {y}, yaw {yaw}) overlaps {contact}; move the pose or turn it"
    )]
    FootprintCollision {
        which: &'static str,
        x: f64,
        y: f64,
        yaw: f64,
        contact: String,
    },
    #[error("the goal is unreachable: {reason}")]
    Unreachable { reason: String, expansions: usize },
    #[error(
        "no path within the time limit of {limit_ms} ms ({expansions} expansions); the best partial path, {partial_length_m} m ending {remaining_m} m from the goal, is returned flagged as partial"
    )]
    TimeLimit {
        limit_ms: f64,
        expansions: usize,
        partial_length_m: f64,
        remaining_m: f64,
    },
    #[error(
        "the node pool of planner.max_nodes = {max_nodes} is full after {expansions} expansions; the best partial path, {partial_length_m} m ending {remaining_m} m from the goal, is returned flagged as partial (raise planner.max_nodes)"
    )]
    NodeLimit {
        max_nodes: usize,
        expansions: usize,
        partial_length_m: f64,
        remaining_m: f64,
    },
}

impl PlanError {
    /// Whether the output holds a partial path.
    pub fn is_partial(&self) -> bool {
        matches!(self, Self::TimeLimit { .. } | Self::NodeLimit { .. })
    }

    /// A short machine-readable name.
    pub fn status(&self) -> &'static str {
        match self {
            Self::GeometryMismatch { .. } | Self::NotFinite { .. } | Self::TooLarge { .. } => {
                "bad_request"
            }
            Self::OutsideMap { .. } => "outside_map",
            Self::InLethalCell { .. } | Self::FootprintCollision { .. } => "in_collision",
            Self::Unreachable { .. } => "unreachable",
            Self::TimeLimit { .. } => "partial_time_limit",
            Self::NodeLimit { .. } => "partial_node_limit",
        }
    }
}

/// What a successful query did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanReport {
    /// Σ |arc length| of the path (m).
    pub length_m: f64,
    /// Its eq. 17 cost with the configured penalties.
    pub cost: f64,
    pub expansions: usize,
    /// Nodes created (pool entries used).
    pub nodes: usize,
    /// Reeds-Shepp heuristic evaluations.
    pub rs_evaluations: usize,
    /// Wall time of the query by the given clock (ms).
    pub planning_ms: f64,
    /// Whether h_2d was kept from the previous query (same goal cell, same map).
    pub h2d_reused: bool,
    /// Whether the path ends with a Reeds-Shepp shot (always, on success).
    pub analytic: bool,
}

/// A motion primitive, the same for every heading up to rotation.
#[derive(Debug, Clone, Copy)]
struct Primitive {
    piece: Piece,
    /// Lattice steps of heading change.
    turn_steps: i32,
    dir: i8,
    /// Multiplier on its eq. 17 cost (reverse and turn penalties).
    factor: f64,
    /// Added cost (in-place turns).
    fixed_cost: f64,
}

/// A sample along a primitive, relative to its start, for one lattice heading.
#[derive(Debug, Clone, Copy, Default)]
struct Sample {
    dx: f64,
    dy: f64,
    heading: u16,
    length_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    x: f64,
    y: f64,
    g: f64,
    /// h_2d until refined, then the full eq. 18 h.
    h: f64,
    parent: u32,
    heading: u16,
    primitive: u8,
    /// Direction of the motion that reached the node (0 at the start).
    dir: i8,
    closed: bool,
    refined: bool,
}

const NO_PARENT: u32 = u32::MAX;

/// Largest bin table (cells × headings): 8 bytes each, touched lazily.
const MAX_BINS: usize = 1 << 27;
/// Largest primitive sample table (headings × primitives × samples).
const MAX_SAMPLES: usize = 1 << 21;
// What config::planner_reserved_bytes counts per node and queue entry.
const _: () = assert!(std::mem::size_of::<Node>() <= PLANNER_NODE_BYTES);
const _: () = assert!(std::mem::size_of::<Reverse<(u64, u32)>>() <= PLANNER_QUEUE_ENTRY_BYTES);

/// The planner and all its memory.
pub struct Planner {
    geometry: GridGeometry,
    config: PlannerConfig,
    weights: CostWeights,
    /// Cost of lethal cells in h_rs, which ignores obstacles (C_max).
    c_max: f64,
    radius_m: f64,
    headings: usize,
    bin_rad: f64,

    /// The map of the last query, kept to tell whether it changed.
    cost: Grid<f64>,
    map_loaded: bool,
    field: LethalField,
    dijkstra: Dijkstra,
    h2d: Grid<f64>,
    h2d_goal: Option<Cell>,
    footprint: Footprint,

    primitives: Vec<Primitive>,
    samples_per_primitive: usize,
    samples: Vec<Sample>,
    nodes: Vec<Node>,
    queue: BinaryHeap<Reverse<(u64, u32)>>,
    bin_stamp: Vec<u32>,
    bin_node: Vec<u32>,
    generation: u32,
    chain: Vec<u32>,
    /// Yaw of lattice heading 0 (the start's yaw) for the current query.
    yaw0: f64,
    lattice_laid: bool,
    expansions: usize,
    /// Cost per metre of entering each cell for h_2d (+∞: blocked).
    h2d_rate: Grid<f64>,
    /// How far the footprint's corner is from its centre (m): sets the
    /// collision sampling step on arcs.
    sweep_m: f64,
}

/// Where the search ended.
enum Outcome {
    Shot { node: u32, path: RsPath, cost: f64 },
    Failed(PlanError),
}

impl Planner {
    /// About the bytes a planner on `geometry` allocates when made: its
    /// node pool and queue ([`crate::config::planner_reserved_bytes`]),
    /// two u32 per cell and heading (the search's bins), and its per-cell
    /// grids (cost, the two heuristic tables, the lethal field, the
    /// Dijkstra's): what several planners at once cost.
    pub fn bytes_for(geometry: &GridGeometry, config: &Config) -> u64 {
        const PER_CELL: u64 = 64;
        let cells = geometry.len() as u64;
        let nodes = crate::config::planner_reserved_bytes(config.planner.max_nodes) as u64;
        nodes
            .saturating_add(cells.saturating_mul(config.planner.headings as u64 * 8))
            .saturating_add(cells.saturating_mul(PER_CELL))
    }

    /// A planner for maps of `geometry` with the configuration's planner,
    /// robot and cost-map sections; all its memory is allocated here.
    pub fn new(geometry: GridGeometry, config: &Config) -> Result<Self, PlanError> {
        let pc = config.planner.clone();
        let res = geometry.resolution_m();
        let headings = pc.headings;
        let bin_rad = TAU / headings as f64;
        let radius_m = pc.min_turning_radius_m;
        // Primitives turn by whole lattice steps, at most an eighth of a turn,
        // and are long enough to leave the cell they start in (the arcs, if
        // an eighth of a turn allows it; straights always).
        let turn_steps = ((SQRT_2 * res) / (bin_rad * radius_m))
            .ceil()
            .clamp(1.0, (headings / 8).max(1) as f64) as i32;
        let arc_m = turn_steps as f64 * bin_rad * radius_m;
        let straight_m = arc_m.max(SQRT_2 * res * 1.01);
        let Some(footprint) = Footprint::new(
            config.robot.length_m,
            config.robot.width_m,
            pc.footprint_margin_m,
            res,
            headings,
        ) else {
            return Err(PlanError::TooLarge {
                what: format!(
                    "the footprint covers too many cells of {res} m at {headings} headings \
                     (at most {MAX_FOOTPRINT_CELLS} in all); plan on a coarser map or lower planner.headings"
                ),
            });
        };
        let sweep_m = footprint.circumscribed_m();
        let mut primitives = Vec::new();
        let directions: &[i8] = if pc.allow_reverse { &[1, -1] } else { &[1] };
        for &dir in directions {
            for turn in [1i32, 0, -1] {
                let curvature = turn as f64 / radius_m;
                let mut factor = if dir < 0 { pc.reverse_penalty } else { 1.0 };
                if turn != 0 {
                    factor *= 1.0 + pc.turn_penalty;
                }
                let length = if turn == 0 { straight_m } else { arc_m };
                primitives.push(Primitive {
                    piece: Piece::arc(curvature, dir as f64 * length),
                    // Heading change κ·s: reverse on a left arc turns clockwise.
                    turn_steps: turn * dir as i32 * turn_steps,
                    dir,
                    factor,
                    fixed_cost: 0.0,
                });
            }
        }
        if pc.in_place_turns {
            for turn in [1i32, -1] {
                let angle = turn as f64 * turn_steps as f64 * bin_rad;
                primitives.push(Primitive {
                    piece: Piece::turn_in_place(angle),
                    turn_steps: turn * turn_steps,
                    dir: 1,
                    factor: 0.0,
                    fixed_cost: pc.in_place_turn_cost_per_rad * angle.abs(),
                });
            }
        }
        let samples_per_primitive = primitives
            .iter()
            .map(|p| {
                if p.piece.length_m == 0.0 {
                    p.turn_steps.unsigned_abs() as usize
                } else {
                    let step = sample_step(res, sweep_m, p.piece.curvature_per_m);
                    (p.piece.length_m.abs() / step).ceil() as usize
                }
            })
            .max()
            .unwrap_or(1);
        let cells = geometry.len();
        let bins = cells.saturating_mul(headings);
        if bins > MAX_BINS {
            return Err(PlanError::TooLarge {
                what: format!(
                    "{} × {} cells × {headings} headings is {bins} search bins (at most {MAX_BINS}); \
                     plan on a smaller or coarser map, or lower planner.headings",
                    geometry.rows(),
                    geometry.cols()
                ),
            });
        }
        let samples = headings * primitives.len() * samples_per_primitive;
        if samples > MAX_SAMPLES {
            return Err(PlanError::TooLarge {
                what: format!(
                    "primitives {arc_m:.3} m long sampled every {:.4} m at {headings} headings need \
                     {samples} samples (at most {MAX_SAMPLES}); the turning radius \
                     (planner.min_turning_radius_m = {radius_m}) is very large for cells of {res} m",
                    res / 2.0
                ),
            });
        }
        Ok(Self {
            geometry,
            weights: CostWeights::from_config(&pc),
            c_max: config.costmap.c_max,
            radius_m,
            headings,
            bin_rad,
            cost: Grid::filled(geometry, 0.0),
            map_loaded: false,
            field: LethalField::new(geometry),
            dijkstra: Dijkstra::new(),
            h2d: Grid::filled(geometry, f64::INFINITY),
            h2d_goal: None,
            footprint,
            sweep_m,
            samples: vec![Sample::default(); headings * primitives.len() * samples_per_primitive],
            primitives,
            samples_per_primitive,
            nodes: Vec::with_capacity(pc.max_nodes),
            queue: BinaryHeap::with_capacity(pc.max_nodes.min(PLANNER_QUEUE_RESERVE)),
            bin_stamp: vec![0; bins],
            bin_node: vec![0; bins],
            generation: 0,
            chain: Vec::with_capacity(4096),
            yaw0: 0.0,
            lattice_laid: false,
            expansions: 0,
            h2d_rate: Grid::filled(geometry, f64::INFINITY),
            config: pc,
        })
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// Plan on maps of `geometry` from now on: the rolling map moved. It
    /// must have the shape and cell size the planner was made for (its
    /// memory is sized by them); the next query loads its map afresh.
    pub fn move_to(&mut self, geometry: GridGeometry) -> Result<(), PlanError> {
        let g = &self.geometry;
        if geometry.rows() != g.rows()
            || geometry.cols() != g.cols()
            || geometry.resolution_m() != g.resolution_m()
        {
            return Err(PlanError::GeometryMismatch {
                rows: g.rows(),
                cols: g.cols(),
                got_rows: geometry.rows(),
                got_cols: geometry.cols(),
            });
        }
        if geometry == self.geometry {
            return Ok(());
        }
        self.geometry = geometry;
        for grid in [&mut self.cost, &mut self.h2d, &mut self.h2d_rate] {
            grid.move_to(geometry).expect("same shape");
        }
        self.field.move_to(geometry);
        self.map_loaded = false;
        self.h2d_goal = None;
        Ok(())
    }

    /// Plan from `start` to `goal` on `cost` (+∞ lethal). The path's poses,
    /// about `planner.path_step_m` apart, go into `out` (cleared first). On a
    /// time or node limit the best partial path is in `out` and the error
    /// says so ([`PlanError::is_partial`]).
    pub fn plan(
        &mut self,
        cost: &Grid<f64>,
        start: Pose,
        goal: Pose,
        clock: &dyn Now,
        out: &mut Vec<PathPose>,
    ) -> Result<PlanReport, PlanError> {
        let t0 = clock.now_ns();
        out.clear();
        self.set_map(cost)?;
        for (which, p) in [("start", start), ("goal", goal)] {
            if !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
                return Err(PlanError::NotFinite {
                    which,
                    x: p.x,
                    y: p.y,
                    yaw: p.yaw,
                });
            }
        }
        let start = Pose::new(start.x, start.y, wrap_angle(start.yaw));
        let goal = Pose::new(goal.x, goal.y, wrap_angle(goal.yaw));
        self.set_lattice(start.yaw);
        let start_cell = self.check_pose("start", start)?;
        let goal_cell = self.check_pose("goal", goal)?;
        let h2d_reused = self.h2d_goal == Some(goal_cell);
        if !h2d_reused {
            self.compute_h2d(goal_cell);
        }
        if self.h2d[start_cell].is_infinite() {
            return Err(PlanError::Unreachable {
                reason: "no lethal-free route on the grid joins the start's cell to the goal's, \
                         even ignoring the robot's turning radius"
                    .to_string(),
                expansions: 0,
            });
        }
        let mut rs_evaluations = 0;
        let outcome = self.search(start, start_cell, goal, clock, t0, &mut rs_evaluations, out);
        let planning_ms = |clock: &dyn Now| clock.now_ns().saturating_sub(t0) as f64 * 1e-6;
        match outcome {
            Outcome::Shot { node, path, cost } => {
                let length_m = self.write_path(node, Some((&path, goal)), out);
                Ok(PlanReport {
                    length_m,
                    cost: self.nodes[node as usize].g + cost,
                    expansions: self.expansions,
                    nodes: self.nodes.len(),
                    rs_evaluations,
                    planning_ms: planning_ms(clock),
                    h2d_reused,
                    analytic: true,
                })
            }
            Outcome::Failed(e) => Err(e),
        }
    }

    /// Load a cost map (+∞ lethal) for the next queries; a map equal to the
    /// loaded one costs a comparison and keeps h_2d. Returns whether it changed.
    pub fn set_map(&mut self, cost: &Grid<f64>) -> Result<bool, PlanError> {
        if cost.geometry() != &self.geometry {
            return Err(PlanError::GeometryMismatch {
                rows: self.geometry.rows(),
                cols: self.geometry.cols(),
                got_rows: cost.rows(),
                got_cols: cost.cols(),
            });
        }
        let changed = !self.map_loaded || self.cost.data() != cost.data();
        if changed {
            self.cost.data_mut().copy_from_slice(cost.data());
            // The footprint stays on the map: the ground beyond it is not
            // known at all, not even as unknown cells are (and on the robot
            // the map rolls along; a goal beyond it is the runtime's matter).
            self.field.update(cost, true);
            // Cost per metre of entering each cell (eq. 17), +∞ where the
            // robot's centre cannot be.
            let blocked_within = self.footprint.inscribed_cells();
            for (i, r) in self.h2d_rate.data_mut().iter_mut().enumerate() {
                *r = if self.field.distance_cells(i) <= blocked_within {
                    f64::INFINITY
                } else {
                    self.weights.step_cost(1.0, cost.data()[i])
                };
            }
            self.map_loaded = true;
            self.h2d_goal = None;
        }
        Ok(changed)
    }

    /// Why the robot cannot stand at `pose` on the loaded map, if it cannot:
    /// off the map, in a lethal cell, or its footprint overlapping one.
    pub fn pose_error(&mut self, which: &'static str, pose: Pose) -> Option<PlanError> {
        self.set_lattice(pose.yaw);
        self.check_pose(which, pose).err()
    }

    /// Whether the robot stands clear at both `start` and `goal` on the loaded map.
    pub fn fits(&mut self, start: Pose, goal: Pose) -> bool {
        self.pose_error("start", start).is_none() && self.pose_error("goal", goal).is_none()
    }

    /// h_2d to `goal`'s cell on `cost`, computed afresh (for benchmarks and
    /// pictures; `plan` computes and keeps it itself).
    pub fn heuristic_2d(&mut self, cost: &Grid<f64>, goal: Pose) -> Result<&Grid<f64>, PlanError> {
        self.set_map(cost)?;
        self.set_lattice(goal.yaw);
        let cell = self.check_pose("goal", goal)?;
        self.compute_h2d(cell);
        Ok(&self.h2d)
    }

    /// Lay the heading lattice through `yaw0`: primitive samples and footprint cells.
    fn set_lattice(&mut self, yaw0: f64) {
        if self.lattice_laid && yaw0 == self.yaw0 {
            return; // a replan from the same heading
        }
        self.lattice_laid = true;
        self.yaw0 = yaw0;
        self.footprint.set_headings(yaw0, self.headings);
        let per = self.samples_per_primitive;
        let res = self.geometry.resolution_m();
        let (headings, bin) = (self.headings, self.bin_rad);
        let lattice = |turns: i64| turns.rem_euclid(headings as i64) as u16;
        for h in 0..headings {
            let yaw = yaw0 + h as f64 * bin;
            for (p, prim) in self.primitives.iter().enumerate() {
                let base = (h * self.primitives.len() + p) * per;
                let slots = &mut self.samples[base..base + per];
                let mut k = 0;
                if prim.piece.length_m == 0.0 {
                    // A turn in place: every lattice heading it sweeps through.
                    let sign = prim.turn_steps.signum() as i64;
                    for i in 1..=prim.turn_steps.unsigned_abs() as i64 {
                        slots[k] = Sample {
                            dx: 0.0,
                            dy: 0.0,
                            heading: lattice(h as i64 + sign * i),
                            length_m: 0.0,
                        };
                        k += 1;
                    }
                } else {
                    let step = sample_step(res, self.sweep_m, prim.piece.curvature_per_m);
                    prim.piece.for_each_sample(
                        Pose::new(0.0, 0.0, yaw),
                        step,
                        |pose, travelled| {
                            if k < per {
                                let turned = (wrap_angle(pose.yaw - yaw0) / bin).round() as i64;
                                slots[k] = Sample {
                                    dx: pose.x,
                                    dy: pose.y,
                                    heading: lattice(turned),
                                    length_m: travelled,
                                };
                                k += 1;
                            }
                        },
                    );
                    // The end sample's heading is exactly the primitive's.
                    slots[k - 1].heading = lattice(h as i64 + prim.turn_steps as i64);
                }
                for s in &mut slots[k..] {
                    s.length_m = -1.0;
                }
            }
        }
    }

    /// The pose's cell, or why the pose cannot be planned from or to.
    fn check_pose(&self, which: &'static str, pose: Pose) -> Result<Cell, PlanError> {
        let g = &self.geometry;
        let Some(cell) = g.cell_of(pose.x, pose.y) else {
            let [x0, y0] = g.origin_m();
            let [w, h] = g.size_m();
            return Err(PlanError::OutsideMap {
                which,
                x: pose.x,
                y: pose.y,
                x_min: x0,
                x_max: x0 + w,
                y_min: y0,
                y_max: y0 + h,
            });
        };
        if self.cost[cell].is_infinite() {
            return Err(PlanError::InLethalCell {
                which,
                x: pose.x,
                y: pose.y,
            });
        }
        // The exact footprint at the pose's own yaw, the same check whatever
        // lattice a query lays (the goal's yaw need not be on it).
        if let Some(contact) = self.footprint.exact_contact(&self.field, pose) {
            let contact = match contact {
                Contact::Lethal(c) => {
                    let [x, y] = g.cell_center(c);
                    format!("a lethal cell at ({x:.2}, {y:.2})")
                }
                Contact::OffMap => {
                    "the map's edge (unknown ground is lethal in this configuration)".to_string()
                }
            };
            return Err(PlanError::FootprintCollision {
                which,
                x: pose.x,
                y: pose.y,
                yaw: pose.yaw,
                contact,
            });
        }
        Ok(cell)
    }

    /// The yaw of lattice heading `h`.
    fn lattice_yaw(&self, h: usize) -> f64 {
        wrap_angle(self.yaw0 + h as f64 * self.bin_rad)
    }

    /// h_2d: eq. 17 of the best 8-connected route to the goal cell over the
    /// cells the robot's centre can occupy at some heading (those farther
    /// from every lethal cell than the footprint's inscribed radius).
    fn compute_h2d(&mut self, goal: Cell) {
        self.dijkstra
            .cost_to_go_rates(goal, &self.h2d_rate, &mut self.h2d);
        self.h2d_goal = Some(goal);
    }

    fn push(&mut self, id: u32) {
        let n = &self.nodes[id as usize];
        self.queue.push(Reverse(((n.g + n.h).to_bits(), id)));
    }

    fn node_pose(&self, n: &Node) -> Pose {
        Pose::new(n.x, n.y, self.lattice_yaw(n.heading as usize))
    }

    /// The search proper; `out` receives a partial path on a limit.
    #[allow(clippy::too_many_arguments)]
    fn search(
        &mut self,
        start: Pose,
        start_cell: Cell,
        goal: Pose,
        clock: &dyn Now,
        t0: u64,
        rs_evaluations: &mut usize,
        out: &mut Vec<PathPose>,
    ) -> Outcome {
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.bin_stamp.fill(0);
            self.generation = 1;
        }
        self.nodes.clear();
        self.queue.clear();
        self.expansions = 0;
        let limit_ns = (self.config.time_limit_ms * 1e6) as u64;
        let root_bin = self.bin_of(start_cell, 0);
        self.bin_stamp[root_bin] = self.generation;
        self.bin_node[root_bin] = 0;
        self.nodes.push(Node {
            x: start.x,
            y: start.y,
            g: 0.0,
            h: self.config.heuristic_weight * self.h2d[start_cell],
            parent: NO_PARENT,
            heading: 0,
            primitive: 0,
            dir: 0,
            closed: false,
            refined: false,
        });
        self.push(0);
        // The expanded node nearest the goal by h_2d, for a partial path.
        let mut best = (f64::INFINITY, 0u32);
        while let Some(Reverse((key, id))) = self.queue.pop() {
            let n = self.nodes[id as usize];
            if n.closed || key != (n.g + n.h).to_bits() {
                continue; // expanded already, or superseded by a cheaper way in
            }
            if !n.refined {
                *rs_evaluations += 1;
                let h_rs = self.config.heuristic_weight * self.h_rs(self.node_pose(&n), goal);
                let h = heuristic(h_rs, n.h);
                let node = &mut self.nodes[id as usize];
                node.refined = true;
                if h > n.h {
                    node.h = h;
                    self.push(id);
                    continue;
                }
            }
            self.nodes[id as usize].closed = true;
            self.expansions += 1;
            let pose = self.node_pose(&n);
            let cell = self
                .geometry
                .cell_of(n.x, n.y)
                .expect("nodes lie on the map");
            let h2d = self.h2d[cell];
            if h2d < best.0 {
                best = (h2d, id);
            }
            let near = (n.x - goal.x).hypot(n.y - goal.y) <= self.config.shot_always_within_m;
            if (near
                || self.expansions == 1
                || self.expansions.is_multiple_of(self.config.shot_interval))
                && let Some((path, cost)) = self.try_shot(pose, n.dir, h2d, goal)
            {
                return Outcome::Shot {
                    node: id,
                    path,
                    cost,
                };
            }
            if self.expansions.is_multiple_of(64) && clock.now_ns().saturating_sub(t0) > limit_ns {
                let partial_length_m = self.write_path(best.1, None, out);
                return Outcome::Failed(PlanError::TimeLimit {
                    limit_ms: self.config.time_limit_ms,
                    expansions: self.expansions,
                    partial_length_m,
                    remaining_m: self.remaining_m(best.1, goal),
                });
            }
            if !self.expand(id) {
                let partial_length_m = self.write_path(best.1, None, out);
                return Outcome::Failed(PlanError::NodeLimit {
                    max_nodes: self.config.max_nodes,
                    expansions: self.expansions,
                    partial_length_m,
                    remaining_m: self.remaining_m(best.1, goal),
                });
            }
        }
        Outcome::Failed(PlanError::Unreachable {
            reason: format!(
                "the search tried every pose reachable from the start ({} expansions) and none \
                 connects to the goal pose: the footprint or the turning radius ({} m) does not fit \
                 through the passable ground",
                self.expansions,
                short(self.radius_m)
            ),
            expansions: self.expansions,
        })
    }

    fn remaining_m(&self, id: u32, goal: Pose) -> f64 {
        let n = &self.nodes[id as usize];
        (n.x - goal.x).hypot(n.y - goal.y)
    }

    #[inline(always)]
    fn bin_of(&self, cell: Cell, heading: usize) -> usize {
        (cell.row * self.geometry.cols() + cell.col) * self.headings + heading
    }

    /// Generate the successors of node `id`; false when the pool is full.
    fn expand(&mut self, id: u32) -> bool {
        let n = self.nodes[id as usize];
        let (h, n_prims, per) = (
            n.heading as usize,
            self.primitives.len(),
            self.samples_per_primitive,
        );
        for p in 0..n_prims {
            let prim = self.primitives[p];
            let base = (h * n_prims + p) * per;
            let mut sum = 0.0;
            let mut end = None;
            for s in &self.samples[base..base + per] {
                if s.length_m < 0.0 {
                    break;
                }
                let (x, y) = (n.x + s.dx, n.y + s.dy);
                let Some(cell) = self.geometry.cell_of(x, y) else {
                    end = None;
                    break;
                };
                if self
                    .footprint
                    .collides(&self.field, cell, s.heading as usize)
                {
                    end = None;
                    break;
                }
                sum += self.weights.step_cost(s.length_m, self.cost[cell]);
                end = Some((x, y, cell));
            }
            let Some((x, y, cell)) = end else { continue };
            let h2d = self.h2d[cell];
            if h2d.is_infinite() {
                continue;
            }
            let mut g = n.g + sum * prim.factor + prim.fixed_cost;
            if n.dir != 0 && n.dir != prim.dir {
                g += self.config.direction_change_penalty;
            }
            let heading =
                (h as i64 + prim.turn_steps as i64).rem_euclid(self.headings as i64) as usize;
            let bin = self.bin_of(cell, heading);
            let node = Node {
                x,
                y,
                g,
                h: self.config.heuristic_weight * h2d,
                parent: id,
                heading: heading as u16,
                primitive: p as u8,
                dir: prim.dir,
                closed: false,
                refined: false,
            };
            if self.bin_stamp[bin] == self.generation {
                let m = self.bin_node[bin];
                let old = &mut self.nodes[m as usize];
                if old.closed || old.g <= g {
                    continue;
                }
                *old = node;
                self.push(m);
            } else {
                if self.nodes.len() >= self.config.max_nodes {
                    return false;
                }
                let m = self.nodes.len() as u32;
                self.nodes.push(node);
                self.bin_stamp[bin] = self.generation;
                self.bin_node[bin] = m;
                self.push(m);
            }
        }
        true
    }

    /// h_rs of eq. 18: eq. 17 along the shortest Reeds-Shepp curve ignoring
    /// obstacles (lethal cells priced at C_max, off the map at 0), or w1
    /// times its length, per `planner.rs_heuristic`.
    fn h_rs(&self, from: Pose, goal: Pose) -> f64 {
        let Some(path) = reeds_shepp::shortest(from, goal, self.radius_m) else {
            return 0.0;
        };
        match self.config.rs_heuristic {
            RsHeuristic::Length => self.weights.length * path.length_m(),
            RsHeuristic::Cost => {
                let step = self.geometry.resolution_m();
                let mut total = 0.0;
                let mut pose = from;
                for piece in rs_pieces(&path, self.radius_m) {
                    piece.for_each_sample(pose, step, |p, travelled| {
                        let c = self.geometry.cell_of(p.x, p.y).map_or(0.0, |cell| {
                            let c = self.cost[cell];
                            if c.is_infinite() { self.c_max } else { c }
                        });
                        total += self.weights.step_cost(travelled, c);
                    });
                    pose = piece.end(pose);
                }
                total
            }
        }
    }

    /// The analytic expansion from `from`: the shortest Reeds-Shepp curve to
    /// the goal with its eq. 17 cost (penalties included), if no footprint
    /// along it touches a lethal cell, it stays on the map, and its cost
    /// without penalties is within the bound
    /// `shot_cost_ratio · max(h_2d, rate · L) + w1 · shot_slack_m`, where L
    /// is the curve's length and rate the cost per metre of the best grid
    /// route from here (h_2d over the straight distance; near the goal, the
    /// cost per metre of the node's own cell). A straight shot is held to
    /// h_2d, so it cannot cut through ground the grid route avoids; a shot
    /// that must manoeuvre may spend its extra length at the route's rate.
    fn try_shot(&self, from: Pose, dir: i8, h2d: f64, goal: Pose) -> Option<(RsPath, f64)> {
        let path = reeds_shepp::shortest(from, goal, self.radius_m)?;
        let res = self.geometry.resolution_m();
        let distance = (goal.x - from.x).hypot(goal.y - from.y);
        let rate = if distance > 2.0 * res {
            (h2d / distance).max(self.weights.length)
        } else {
            let cell = self.geometry.cell_of(from.x, from.y)?;
            self.weights.step_cost(1.0, self.cost[cell])
        };
        let bound = self.config.shot_cost_ratio * h2d.max(rate * path.length_m())
            + self.weights.length * self.config.shot_slack_m;
        let (mut plain, mut total) = (0.0, 0.0);
        let mut pose = from;
        let mut last_dir = dir;
        for piece in rs_pieces(&path, self.radius_m) {
            if last_dir != 0 && piece.direction() != last_dir {
                total += self.config.direction_change_penalty;
            }
            last_dir = piece.direction();
            let mut factor = if piece.length_m < 0.0 {
                self.config.reverse_penalty
            } else {
                1.0
            };
            if piece.curvature_per_m != 0.0 {
                factor *= 1.0 + self.config.turn_penalty;
            }
            let mut ok = true;
            let mut piece_cost = 0.0;
            let step = sample_step(res, self.sweep_m, piece.curvature_per_m);
            piece.for_each_sample(pose, step, |p, travelled| {
                if !ok {
                    return;
                }
                match self.geometry.cell_of(p.x, p.y) {
                    Some(cell) if self.footprint.exact_contact(&self.field, p).is_none() => {
                        piece_cost += self.weights.step_cost(travelled, self.cost[cell]);
                    }
                    _ => ok = false,
                }
            });
            plain += piece_cost;
            total += factor * piece_cost;
            if !ok || plain > bound {
                return None;
            }
            pose = piece.end(pose);
        }
        Some((path, total))
    }

    /// Write the path to node `id` (and the shot after it) into `out`;
    /// returns its length (m).
    fn write_path(
        &mut self,
        id: u32,
        shot: Option<(&RsPath, Pose)>,
        out: &mut Vec<PathPose>,
    ) -> f64 {
        out.clear();
        self.chain.clear();
        let mut at = id;
        while at != NO_PARENT {
            self.chain.push(at);
            at = self.nodes[at as usize].parent;
        }
        let step = self.config.path_step_m;
        let mut length = 0.0;
        let root = self.nodes[*self.chain.last().expect("the chain holds the root") as usize];
        let root_pose = self.node_pose(&root);
        out.push(PathPose {
            x: root_pose.x,
            y: root_pose.y,
            yaw: root_pose.yaw,
            dir: 1,
        });
        let mut emit = |piece: Piece, from: Pose, out: &mut Vec<PathPose>| {
            append_piece(out, from, piece, step);
            length += piece.length_m.abs();
        };
        for w in (0..self.chain.len() - 1).rev() {
            let parent = self.nodes[self.chain[w + 1] as usize];
            let node = self.nodes[self.chain[w] as usize];
            let piece = self.primitives[node.primitive as usize].piece;
            emit(piece, self.node_pose(&parent), out);
        }
        if let Some((path, goal)) = shot {
            let mut pose = self.node_pose(&self.nodes[id as usize]);
            let pieces: [Option<Piece>; 5] = {
                let mut it = rs_pieces(path, self.radius_m);
                std::array::from_fn(|_| it.next())
            };
            for piece in pieces.into_iter().flatten() {
                emit(piece, pose, out);
                pose = piece.end(pose);
            }
            if let Some(last) = out.last_mut() {
                (last.x, last.y, last.yaw) = (goal.x, goal.y, goal.yaw);
            }
        }
        if out.len() > 1 {
            out[0].dir = out[1].dir;
        }
        length
    }
}

/// The pieces of a Reeds-Shepp path of turning radius `radius_m`.
fn rs_pieces(path: &RsPath, radius_m: f64) -> impl Iterator<Item = Piece> + '_ {
    path.segments()
        .iter()
        .filter(|s| s.length_m != 0.0)
        .map(move |s| s.piece(radius_m))
}

/// Collision sampling step along a piece of `curvature_per_m`: half a cell
/// for the centre, shortened on arcs so that the footprint's corner, `sweep_m`
/// from the centre, also moves at most half a cell between samples.
fn sample_step(resolution_m: f64, sweep_m: f64, curvature_per_m: f64) -> f64 {
    resolution_m / 2.0 / (1.0 + sweep_m * curvature_per_m.abs())
}
