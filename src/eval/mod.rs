//! The paper's comparison (§5, Tables 3–4, Figs. 6–8): the method and two
//! baselines learn from the same demonstrations on scenario A, each builds
//! cost maps with eq. 15–16, the same Hybrid A* plans on them, the same MPC
//! drives the plans on the simulated robot over the true terrain, and each
//! trial is judged against the ground truth.
//!
//! The protocol, per scenario: `eval.trials` start/goal pairs drawn around
//! the scenario's regions (both poses clear on the true terrain), and for
//! each trial fresh sensor noise (a new DEM of the same terrain, hence new
//! features and cost maps for every method) and fresh robot noise. The
//! rewards are learned once, on scenario A, and reused everywhere.
//!
//! Metrics per method: SR over all trials; PT over the trials that
//! planned; TL, CSR and MHD over the successful trials (a method is not
//! credited with the short, smooth paths of runs that failed). CSR is
//! measured on the noise-free surface's features; MHD (eq. 19, on A only)
//! from the planned path to the union of the demonstrations' cells.

pub mod report;

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::baselines::{self, N_FEATURES, cell_features, cost_factor, feature_grid};
use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::domain::DemoPose;
use crate::irl::mce::StopReason;
use crate::irl::trajectory::cell_path;
use crate::irl::{LearnError, LearnSettings};
use crate::metrics::{cells_of, mhd};
use crate::plan::hybrid_astar::Planner;
use crate::plan::{Pose, wrap_angle};
use crate::sim::risk::{GroundTruth, ground_truth};
use crate::sim::scenario::{Scenario, query_pairs, sensed};
use crate::sim::trial::{TrialOutcome, run_trial};
use crate::terrain::features::{FeatureMaps, compute_features};
use crate::terrain::{Cell, Grid};
use ridgeline_hal::Now;

/// The three methods compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// The method: MCE IRL over feature states (eq. 11–15).
    Ours,
    /// Maximum margin planning over per-cell features.
    Mpl,
    /// Maximum-entropy IOC on the cell grid.
    Ioc,
}

impl Serialize for Method {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl Method {
    pub const ALL: [Method; 3] = [Method::Ours, Method::Mpl, Method::Ioc];

    pub fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::Mpl => "MPL",
            Self::Ioc => "IOC",
        }
    }

    /// Its colour in the figures.
    pub fn colour(self) -> crate::render::Rgb {
        crate::render::METHOD_COLOURS[self as usize]
    }
}

/// What a method learned, applicable to the features of any DEM.
#[derive(Debug, Clone)]
pub enum Learned {
    /// θ per feature state and its R⁻¹ table.
    Ours {
        theta: Vec<f64>,
        inverse_preference: Vec<f64>,
    },
    /// A baseline's cost weights over [`cell_features`].
    Baseline { w: [f64; N_FEATURES] },
}

impl Learned {
    /// The method's cost map (eq. 15, 16 with the same lethal limits) of
    /// these features.
    pub fn cost_map(&self, features: &FeatureMaps, config: &Config) -> Grid<f64> {
        let res = features.slope_rad.geometry().resolution_m();
        match self {
            Self::Ours {
                inverse_preference, ..
            } => CostModel::from_config(config, res, Some(inverse_preference)).cost_map(features),
            Self::Baseline { w } => {
                let bins = config.feature_bins();
                CostModel::from_config(config, res, None)
                    .cost_map_with(features, |g, r| cost_factor(w, &cell_features(g, r, &bins)))
            }
        }
    }

    /// The learned parameters, for the record: θ, or w.
    pub fn parameters(&self) -> Vec<f64> {
        match self {
            Self::Ours { theta, .. } => theta.clone(),
            Self::Baseline { w } => w.to_vec(),
        }
    }
}

/// How a method's training went.
#[derive(Debug, Clone, Serialize)]
pub struct TrainingRecord {
    pub method: Method,
    /// Demonstrations learned from (those the training DEM holds).
    pub demos: usize,
    /// Wall time to the convergence criterion or the cap (s).
    pub seconds: f64,
    pub iterations: usize,
    pub converged: bool,
    /// log10 max |Δθ| (or |Δw|) per iteration: fig7.png.
    pub trace_log10_max_step: Vec<f64>,
    /// The baselines' objective per iteration (see `baselines::Training`); empty for ours.
    pub objective: Vec<f64>,
    /// θ (ours) or w (baselines).
    pub parameters: Vec<f64>,
}

/// Train `method` on demonstrations driven over `dem` (the training DEM);
/// ours through [`crate::irl::learn`], the learning step `ridgeline train` ships.
pub fn learn(
    method: Method,
    dem: &Grid<f64>,
    drives: &[Vec<DemoPose>],
    config: &Config,
) -> Result<(Learned, TrainingRecord), LearnError> {
    let t0 = Instant::now();
    let (learned, demos, iterations, converged, trace, objective) = match method {
        Method::Ours => {
            let l = crate::irl::learn(dem, drives, &LearnSettings::from_config(config), |_, _| {})?;
            for (i, e) in &l.problem.skipped {
                log::warn!("demonstration {i} left out: {e}");
            }
            let inverse = inverse_preference(&l.theta, config.costmap.max_inverse_preference);
            let t = l.training;
            (
                Learned::Ours {
                    theta: l.theta,
                    inverse_preference: inverse,
                },
                l.problem.demos.len(),
                t.iterations,
                t.stop == StopReason::Converged,
                t.trace_log10_max_step,
                Vec::new(),
            )
        }
        Method::Mpl | Method::Ioc => {
            let features = compute_features(dem, &config.feature_params());
            let phi = feature_grid(&features, &config.feature_bins());
            let cells: Vec<Vec<Cell>> = drives
                .iter()
                .filter_map(|d| cell_path(d, dem.geometry()).ok())
                .collect();
            let t = if method == Method::Mpl {
                baselines::mpl::train(&phi, &cells, &config.mpl)
            } else {
                baselines::ioc::train(&phi, &cells, &config.ioc)
            };
            (
                Learned::Baseline { w: t.w },
                cells.len(),
                t.iterations,
                t.converged,
                t.trace_log10_max_step,
                t.objective,
            )
        }
    };
    let record = TrainingRecord {
        method,
        demos,
        seconds: t0.elapsed().as_secs_f64(),
        iterations,
        converged,
        trace_log10_max_step: trace,
        objective,
        parameters: learned.parameters(),
    };
    Ok((learned, record))
}

/// A terrain to evaluate on.
pub struct Terrain {
    /// "A", "B", "C", or a user DEM's file stem.
    pub name: String,
    /// The true surface (m): what the robot drives on, and what each
    /// trial's DEM is sensed from.
    pub surface: Grid<f64>,
    pub truth: GroundTruth,
    pub pairs: Vec<(Pose, Pose)>,
    /// The cells the demonstrations pass (ζ_E of eq. 19), where MHD is
    /// measured (scenario A).
    pub demonstrations: Option<Vec<Cell>>,
}

/// The judge of a fair pair: the true terrain's geometric cost map,
/// unknown ground lethal, in a planner ([`Planner::fits`]: the robot stands
/// clear at both ends) and as its regions ([`TravelRegions::joined`]: the
/// ends are not cut apart).
struct PairJudge {
    planner: Planner,
    regions: TravelRegions,
}

impl PairJudge {
    fn new(truth: &GroundTruth, config: &Config) -> Option<Self> {
        let res = truth.features.slope_rad.geometry().resolution_m();
        let mut model = CostModel::from_config(config, res, None);
        model.unknown_cost = f64::INFINITY;
        let cost = model.cost_map(&truth.features);
        let mut planner = Planner::new(*cost.geometry(), config).ok()?;
        planner.set_map(&cost).ok()?;
        let regions = TravelRegions::new(&cost, &config.robot);
        Some(Self { planner, regions })
    }

    /// A fair pair: the robot fits at both ends, on one region.
    fn fair(&mut self, start: Pose, goal: Pose) -> bool {
        self.regions.joined(start, goal) && self.planner.fits(start, goal)
    }
}

/// The regions of a cost map the robot can travel within: 8-connected
/// cells farther than half the robot's width from every lethal cell (and
/// from the map's edge, beyond which is lethal). At a cell nearer, the
/// robot covers a lethal cell whatever its heading, so two poses in
/// different regions are joined by no path: a necessary condition of a
/// fair pair (one region may still hold a passage wide enough for the
/// robot's width and too tight for its length).
pub struct TravelRegions {
    geometry: crate::terrain::GridGeometry,
    /// Each cell's region (0: the robot cannot stand there).
    label: Vec<u32>,
}

impl TravelRegions {
    pub fn new(cost: &Grid<f64>, robot: &crate::config::RobotConfig) -> Self {
        let g = *cost.geometry();
        let mut field = crate::plan::footprint::LethalField::new(g);
        field.update(cost, true);
        let clear = (0.5 * robot.width_m / g.resolution_m()) as f32;
        let (rows, cols) = (g.rows(), g.cols());
        // A cell's distance to the edge (the outside is lethal), in cells.
        let edge = |i: usize| {
            let (r, c) = (i / cols, i % cols);
            (r.min(rows - 1 - r).min(c).min(cols - 1 - c) + 1) as f32
        };
        let open = |i: usize| field.distance_cells(i) >= clear && edge(i) >= clear;
        let mut label = vec![0u32; g.len()];
        let mut stack = Vec::new();
        let mut next = 0u32;
        for seed in 0..g.len() {
            if label[seed] != 0 || !open(seed) {
                continue;
            }
            next += 1;
            label[seed] = next;
            stack.push(seed);
            while let Some(i) = stack.pop() {
                for n in g.neighbours8(g.cell_at(i)) {
                    let j = g.index(n).expect("a neighbour is on the grid");
                    if label[j] == 0 && open(j) {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
        Self { geometry: g, label }
    }

    /// Whether `a` and `b` lie on one region.
    pub fn joined(&self, a: Pose, b: Pose) -> bool {
        let region = |p: Pose| {
            self.geometry
                .cell_of(p.x, p.y)
                .and_then(|c| self.geometry.index(c))
                .map_or(0, |i| self.label[i])
        };
        let r = region(a);
        r != 0 && r == region(b)
    }
}

impl Terrain {
    /// A generated scenario with `trials` pairs drawn around its regions.
    pub fn scenario(
        s: &Scenario,
        trials: usize,
        seed: u64,
        demonstrations: Option<Vec<Cell>>,
        config: &Config,
    ) -> Self {
        let truth = ground_truth(&s.truth, config);
        let pairs = match PairJudge::new(&truth, config) {
            Some(mut judge) => query_pairs(s, trials, seed, |a, b| judge.fair(a, b)),
            None => Vec::new(),
        };
        Self {
            name: format!("{:?}", s.name),
            surface: s.truth.clone(),
            truth,
            pairs,
            demonstrations,
        }
    }

    /// A user's DEM, taken as the true surface, with `trials` fair pairs
    /// ([`PairJudge`]: the robot fits at both ends, on one region it can
    /// travel) drawn uniformly, at least `eval.test_dem_min_distance_m`
    /// apart, headings uniform.
    pub fn user_dem(name: &str, dem: Grid<f64>, trials: usize, seed: u64, config: &Config) -> Self {
        let truth = ground_truth(&dem, config);
        let g = *dem.geometry();
        let mut pairs = Vec::new();
        if let Some(mut judge) = PairJudge::new(&truth, config) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0de5_7de3);
            let [w, h] = g.size_m();
            let [x0, y0] = g.origin_m();
            let min_d = config.eval.test_dem_min_distance_m;
            let pose = |rng: &mut ChaCha8Rng| {
                Pose::new(
                    x0 + rng.random::<f64>() * w,
                    y0 + rng.random::<f64>() * h,
                    wrap_angle(rng.random_range(0.0..std::f64::consts::TAU)),
                )
            };
            for _ in 0..trials.saturating_mul(2000) {
                if pairs.len() == trials {
                    break;
                }
                let (a, b) = (pose(&mut rng), pose(&mut rng));
                if (a.x - b.x).hypot(a.y - b.y) >= min_d && judge.fair(a, b) {
                    pairs.push((a, b));
                }
            }
        }
        Self {
            name: name.to_string(),
            surface: dem,
            truth,
            pairs,
            demonstrations: None,
        }
    }
}

/// One trial of one method, as results.json records it.
#[derive(Debug, Clone, Serialize)]
pub struct TrialRecord {
    pub trial: usize,
    /// x, y (m), yaw (rad).
    pub start: [f64; 3],
    pub goal: [f64; 3],
    pub success: bool,
    /// `success`, the planner's status, `untrackable`, the run's failure kind, `entered_lethal`.
    pub outcome: &'static str,
    pub detail: String,
    pub planning_ms: Option<f64>,
    pub length_m: Option<f64>,
    pub csr: Option<f64>,
    pub mhd_m: Option<f64>,
}

/// A planned path and what was driven, for the scenario picture.
#[derive(Debug, Clone)]
pub struct Drawn {
    pub method: Method,
    /// The driven trajectory if the plan was driven, else the planned path;
    /// with the driving direction.
    pub points: Vec<([f64; 2], i8)>,
    pub driven: bool,
}

/// The first trial of a terrain, kept for its picture.
#[derive(Debug, Clone)]
pub struct Example {
    /// Ours' cost map of the trial's DEM.
    pub cost: Grid<f64>,
    pub unknown: Grid<bool>,
    pub start: Pose,
    pub goal: Pose,
    pub drawn: Vec<Drawn>,
}

/// Every trial of a terrain, per method (in [`Method::ALL`] order).
pub struct TerrainResult {
    pub name: String,
    pub trials: Vec<(Method, Vec<TrialRecord>)>,
    pub example: Option<Example>,
}

/// A seed for trial `trial` of the terrain named `terrain`, mixed from the
/// run's seed (FNV-1a of the name, SplitMix64's finaliser), so that
/// neighbouring trials share nothing and a terrain's trials do not depend
/// on which other terrains run.
pub fn trial_seed(seed: u64, terrain: &str, trial: usize) -> u64 {
    let name = terrain.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    let mut z = seed
        .wrapping_add(name)
        .wrapping_add((trial as u64) << 40)
        .wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The trial's record from its outcome.
fn record(
    trial: usize,
    (start, goal): (Pose, Pose),
    outcome: &TrialOutcome,
    demonstrations: Option<&[Cell]>,
    geometry: &crate::terrain::GridGeometry,
) -> TrialRecord {
    let mhd_m = demonstrations.and_then(|demos| {
        if outcome.path.is_empty() || outcome.planning_ms.is_none() {
            return None;
        }
        let points = outcome.path.iter().map(|p| [p.x, p.y]);
        mhd(points, demos, geometry).ok().flatten()
    });
    TrialRecord {
        trial,
        start: [start.x, start.y, start.yaw],
        goal: [goal.x, goal.y, goal.yaw],
        success: outcome.success(),
        outcome: outcome.verdict.kind(),
        detail: outcome.verdict.to_string(),
        planning_ms: outcome.planning_ms,
        length_m: outcome.length_m,
        csr: outcome.csr,
        mhd_m,
    }
}

/// Run every trial of `terrain` for every learned method, each method with
/// its own planner (so that none pays another's set-up); `drive` false
/// plans only (the learning curve). `progress` is called once per trial
/// and method.
#[allow(clippy::too_many_arguments)]
pub fn run_terrain(
    terrain: &Terrain,
    learned: &[(Method, Learned)],
    trials: usize,
    drive: bool,
    config: &Config,
    seed: u64,
    clock: &dyn Now,
    progress: &mut dyn FnMut(),
) -> Result<TerrainResult, crate::plan::hybrid_astar::PlanError> {
    let geometry = *terrain.surface.geometry();
    let mut planners = learned
        .iter()
        .map(|_| Planner::new(geometry, config))
        .collect::<Result<Vec<_>, _>>()?;
    let mut per_method: Vec<(Method, Vec<TrialRecord>)> =
        learned.iter().map(|(m, _)| (*m, Vec::new())).collect();
    let mut example = None;
    for (t, &(start, goal)) in terrain.pairs.iter().take(trials).enumerate() {
        let s = trial_seed(seed, &terrain.name, t);
        let dem = sensed(&terrain.surface, s, config);
        let features = compute_features(&dem, &config.feature_params());
        let mut drawn = Vec::new();
        let mut ours_cost = None;
        let runs = learned.iter().zip(per_method.iter_mut()).zip(&mut planners);
        for (((method, model), (_, records)), planner) in runs {
            let cost = model.cost_map(&features, config);
            let outcome = if drive {
                run_trial(
                    planner,
                    &cost,
                    &terrain.surface,
                    &terrain.truth,
                    start,
                    goal,
                    config,
                    s,
                    clock,
                )
            } else {
                crate::sim::trial::plan_only(planner, &cost, &terrain.truth, start, goal, clock)
            };
            records.push(record(
                t,
                (start, goal),
                &outcome,
                terrain.demonstrations.as_deref(),
                &geometry,
            ));
            if t == 0 {
                let driven = outcome.run.is_some();
                let points = match &outcome.run {
                    Some(run) => run.trace(),
                    None => crate::plan::trace(&outcome.path),
                };
                drawn.push(Drawn {
                    method: *method,
                    points,
                    driven,
                });
                if *method == Method::Ours {
                    ours_cost = Some(cost);
                }
            }
            progress();
        }
        if let Some(cost) = ours_cost {
            example = Some(Example {
                cost,
                unknown: features.slope_rad.map(|v| v.is_nan()),
                start,
                goal,
                drawn,
            });
        }
    }
    Ok(TerrainResult {
        name: terrain.name.clone(),
        trials: per_method,
        example,
    })
}

/// The cells the drives pass, each drive on its own (ζ_E of MHD); drives
/// that leave the grid add nothing.
pub fn demonstration_cells(
    drives: &[Vec<DemoPose>],
    geometry: &crate::terrain::GridGeometry,
) -> Vec<Cell> {
    let on_grid = drives.iter().filter(|d| cell_path(d, geometry).is_ok());
    cells_of(on_grid.map(|d| d.iter().map(|p| [p.x, p.y])), geometry).unwrap_or_default()
}

/// What to evaluate.
#[derive(Debug, Clone, Serialize)]
pub struct EvalSettings {
    pub seed: u64,
    pub scenarios: Vec<crate::domain::ScenarioName>,
    pub trials: usize,
    pub demos: usize,
    /// Demonstration counts of the learning curve (empty: no curve).
    pub curve_demos: Vec<usize>,
    pub curve_trials: usize,
    /// Names of the user DEMs evaluated after the scenarios.
    pub test_dems: Vec<String>,
}

/// One point of the learning curve (fig6.png).
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    pub demos: usize,
    pub method: Method,
    pub csr: report::Stat,
    pub mhd_m: report::Stat,
    pub planned: usize,
    pub trials: usize,
    pub training_s: f64,
}

/// Everything an evaluation produced.
pub struct Evaluation {
    pub settings: EvalSettings,
    /// Each method's training on A with `demos` demonstrations.
    pub training: Vec<TrainingRecord>,
    pub terrains: Vec<TerrainResult>,
    pub curve: Vec<CurvePoint>,
    /// Names of the terrains with demonstrations (where MHD applies).
    pub with_demonstrations: Vec<String>,
}

impl Evaluation {
    pub fn has_demonstrations(&self, terrain: &str) -> bool {
        self.with_demonstrations.iter().any(|t| t == terrain)
    }
}

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("scenario A's demonstrations: {0}")]
    Demonstrations(#[from] crate::sim::demonstrator::DemonstratorError),
    #[error("planner for terrain {terrain}: {source}")]
    Planner {
        terrain: String,
        source: crate::plan::hybrid_astar::PlanError,
    },
    #[error(
        "terrain {terrain}: {found} fair start/goal pairs of the {wanted} asked for (a pair is fair where the robot fits at both ends, on known, passable ground that joins them, at least eval.test_dem_min_distance_m apart): is the DEM mostly lethal or unknown, or cut apart by ridges? Ask for fewer --trials, a smaller [eval] test_dem_min_distance_m, or give another DEM"
    )]
    TooFewPairs {
        terrain: String,
        found: usize,
        wanted: usize,
    },
    #[error("learning on scenario A: {0}")]
    Learn(#[from] LearnError),
}

/// Keys of results.json beside the terrains, and the scenarios' names: a
/// user DEM may not take them.
const RESERVED: [&str; 6] = ["A", "B", "C", "training", "learning_curve", "settings"];

/// `stem`, or `stem-2`, `stem-3`, … if a terrain already has it or it is
/// reserved: every terrain's column, JSON key and picture are its own.
fn unique_name<'a>(stem: &str, taken: impl Iterator<Item = &'a str> + Clone) -> String {
    let free = |n: &str| !RESERVED.contains(&n) && taken.clone().all(|t| t != n);
    if free(stem) {
        return stem.to_string();
    }
    (2..)
        .map(|k| format!("{stem}-{k}"))
        .find(|n| free(n))
        .expect("some suffix is free")
}

/// Progress: (work done, work total, what is running).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64, &str);

/// The whole comparison: learn on A, run every terrain's trials, and the
/// learning curve. Plans are limited by `planner.max_nodes` only (the
/// wall-clock `planner.time_limit_ms` is lifted), so that the outcome of a
/// trial does not depend on the machine's load. Scenario terrains are those of seed 1 (the scenarios
/// `ridgeline scenario` makes); `settings.seed` draws the demonstrations,
/// the trials' poses and every noise. `test_dems` are user DEMs (name, DEM).
pub fn evaluate(
    settings: &EvalSettings,
    test_dems: Vec<(String, Grid<f64>)>,
    config: &Config,
    clock: &dyn Now,
    progress: Progress<'_>,
) -> Result<Evaluation, EvalError> {
    use crate::domain::ScenarioName;
    use crate::sim::learn::scenario_demonstrations;
    use crate::sim::scenario::generate;
    // Plans end at the node limit, not the wall-clock one, so that a loaded
    // machine cannot change a trial's outcome; PT is still the wall time.
    let config = &Config {
        planner: crate::config::PlannerConfig {
            time_limit_ms: 3.6e6,
            ..config.planner.clone()
        },
        ..config.clone()
    };
    let seed = settings.seed;
    let curve_max = settings.curve_demos.iter().copied().max().unwrap_or(0);
    let a = generate(ScenarioName::A, 1, config);
    let all_drives = scenario_demonstrations(&a, config, settings.demos.max(curve_max), seed)?;
    let drives = &all_drives[..settings.demos];
    // Every terrain and its pairs first: a bad user DEM fails before any training.
    let mut all: Vec<Terrain> = Vec::new();
    for &name in &settings.scenarios {
        let demos =
            (name == ScenarioName::A).then(|| demonstration_cells(drives, a.dem.geometry()));
        let s = if name == ScenarioName::A {
            a.clone()
        } else {
            generate(name, 1, config)
        };
        all.push(Terrain::scenario(&s, settings.trials, seed, demos, config));
    }
    for (name, dem) in test_dems {
        let name = unique_name(&name, all.iter().map(|t| t.name.as_str()));
        all.push(Terrain::user_dem(&name, dem, settings.trials, seed, config));
    }
    if let Some(t) = all.iter().find(|t| t.pairs.len() < settings.trials) {
        return Err(EvalError::TooFewPairs {
            terrain: t.name.clone(),
            found: t.pairs.len(),
            wanted: settings.trials,
        });
    }
    let methods = Method::ALL.len() as u64;
    let pairs_run: usize = all.iter().map(|t| t.pairs.len().min(settings.trials)).sum();
    let total = methods // main training
        + pairs_run as u64 * methods
        + settings.curve_demos.len() as u64 * methods * (1 + settings.curve_trials as u64);
    let mut done = 0u64;
    let mut training = Vec::new();
    let mut learned = Vec::new();
    for m in Method::ALL {
        progress(done, total, &format!("training {} on A", m.name()));
        let (l, r) = learn(m, &a.dem, drives, config)?;
        log::info!(
            "{} trained on A in {:.1} s ({} iterations, {})",
            m.name(),
            r.seconds,
            r.iterations,
            if r.converged { "converged" } else { "cap" }
        );
        training.push(r);
        learned.push((m, l));
        done += 1;
    }
    let mut terrains = Vec::new();
    let mut with_demonstrations = Vec::new();
    for terrain in &all {
        if terrain.pairs.len() < settings.trials {
            log::warn!(
                "terrain {}: only {} of {} start/goal pairs found where the robot fits",
                terrain.name,
                terrain.pairs.len(),
                settings.trials
            );
        }
        if terrain.demonstrations.is_some() {
            with_demonstrations.push(terrain.name.clone());
        }
        let label = format!("trials on {}", terrain.name);
        let mut step = || {
            done += 1;
            progress(done, total, &label);
        };
        let result = run_terrain(
            terrain,
            &learned,
            settings.trials,
            true,
            config,
            seed,
            clock,
            &mut step,
        )
        .map_err(|source| EvalError::Planner {
            terrain: terrain.name.clone(),
            source,
        })?;
        terrains.push(result);
    }
    // The learning curve on A: plan only, MHD against every demonstration drawn.
    let mut curve = Vec::new();
    if !settings.curve_demos.is_empty() {
        let reference = demonstration_cells(&all_drives, a.dem.geometry());
        let mut a_terrain = Terrain::scenario(
            &a,
            settings.curve_trials,
            seed ^ 0xc0de,
            Some(reference),
            config,
        );
        a_terrain.name = "A (curve)".to_string();
        if a_terrain.pairs.len() < settings.curve_trials {
            return Err(EvalError::TooFewPairs {
                terrain: a_terrain.name,
                found: a_terrain.pairs.len(),
                wanted: settings.curve_trials,
            });
        }
        for &n in &settings.curve_demos {
            let mut models = Vec::new();
            let mut seconds = Vec::new();
            for m in Method::ALL {
                progress(
                    done,
                    total,
                    &format!("learning curve: {} with {n} demonstrations", m.name()),
                );
                let (l, r) = if n == settings.demos {
                    let i = training
                        .iter()
                        .position(|t| t.method == m)
                        .expect("trained");
                    (learned[i].1.clone(), training[i].clone())
                } else {
                    learn(m, &a.dem, &all_drives[..n], config)?
                };
                seconds.push(r.seconds);
                models.push((m, l));
                done += 1;
            }
            let label = format!("learning curve: trials with {n} demonstrations");
            let mut step = || {
                done += 1;
                progress(done, total, &label);
            };
            let r = run_terrain(
                &a_terrain,
                &models,
                settings.curve_trials,
                false,
                config,
                seed,
                clock,
                &mut step,
            )
            .map_err(|source| EvalError::Planner {
                terrain: a_terrain.name.clone(),
                source,
            })?;
            for ((m, records), s) in r.trials.iter().zip(seconds) {
                let ok = || records.iter().filter(|t| t.success);
                curve.push(CurvePoint {
                    demos: n,
                    method: *m,
                    csr: report::Stat::of(ok().filter_map(|t| t.csr)),
                    mhd_m: report::Stat::of(ok().filter_map(|t| t.mhd_m)),
                    planned: ok().count(),
                    trials: records.len(),
                    training_s: s,
                });
            }
        }
    }
    progress(total, total, "done");
    Ok(Evaluation {
        settings: settings.clone(),
        training,
        terrains,
        curve,
        with_demonstrations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 × 6 m map cut at x = 5 m by a lethal wall with a gap at
    /// y ∈ [2, 2 + gap_m).
    fn walled(gap_m: f64) -> Grid<f64> {
        let g = crate::terrain::GridGeometry::new(60, 100, 0.1, [0.0, 0.0]).unwrap();
        let mut cost = Grid::filled(g, 1.0);
        for r in 0..60 {
            let y = (r as f64 + 0.5) * 0.1;
            if !(2.0..2.0 + gap_m).contains(&y) {
                cost[Cell::new(r, 50)] = f64::INFINITY;
            }
        }
        cost
    }

    #[test]
    fn travel_regions_part_what_a_wall_cuts_and_join_through_a_gap_the_robot_clears() {
        let robot = Config::default().robot; // 0.70 m wide
        let (west, east) = (Pose::new(2.0, 3.0, 0.0), Pose::new(8.0, 3.0, 0.0));
        let north = Pose::new(2.0, 5.0, 1.0);
        let shut = TravelRegions::new(&walled(0.0), &robot);
        assert!(!shut.joined(west, east), "a whole wall");
        assert!(shut.joined(west, north), "one side");
        // A gap narrower than the robot is no passage; a wide one is.
        assert!(!TravelRegions::new(&walled(0.5), &robot).joined(west, east));
        assert!(TravelRegions::new(&walled(1.5), &robot).joined(west, east));
        // Beside a lethal cell, or off the map, the robot stands nowhere.
        assert!(!shut.joined(Pose::new(5.1, 3.0, 0.0), west));
        assert!(!shut.joined(Pose::new(-1.0, 3.0, 0.0), west));
        assert!(!shut.joined(Pose::new(0.1, 3.0, 0.0), west), "by the edge");
    }

    #[test]
    fn a_user_dems_pairs_are_joined_and_too_few_are_refused_with_the_count() {
        // Two plateaus parted by a 1 m-high ridge along x = 10 m: every
        // pair (8 m apart at least) stays on one side.
        let config = Config::default();
        let g = crate::terrain::GridGeometry::new(150, 200, 0.1, [0.0, 0.0]).unwrap();
        let mut dem = Grid::filled(g, 0.0);
        for r in 0..150 {
            for c in 98..103 {
                dem[Cell::new(r, c)] = 1.0;
            }
        }
        let t = Terrain::user_dem("ridge", dem, 6, 3, &config);
        assert_eq!(t.pairs.len(), 6, "fair pairs on each side");
        for (a, b) in &t.pairs {
            assert_eq!(a.x < 10.0, b.x < 10.0, "{a:?} and {b:?} across the ridge");
        }
        let e = EvalError::TooFewPairs {
            terrain: "ridge".into(),
            found: 2,
            wanted: 6,
        }
        .to_string();
        assert!(e.contains("2 fair start/goal pairs of the 6"), "{e}");
    }

    #[test]
    fn user_dems_get_names_of_their_own() {
        let taken = ["A", "B", "flat", "flat-2"];
        let name = |stem| unique_name(stem, taken.iter().copied());
        assert_eq!(name("hill"), "hill");
        assert_eq!(name("flat"), "flat-3");
        assert_eq!(name("A"), "A-2");
        assert_eq!(name("C"), "C-2", "a scenario's name, though C is not run");
        assert_eq!(name("training"), "training-2");
    }

    /// Before the one learning step, the evaluation learned θ = NaN
    /// ("converged" after one iteration) from demonstrations the DEM does not hold.
    #[test]
    fn ours_refuses_demonstrations_the_dem_does_not_hold() {
        let config = Config::default();
        let g = crate::terrain::GridGeometry::new(20, 20, 0.1, [0.0, 0.0]).unwrap();
        let dem = Grid::filled(g, 0.0);
        let off: Vec<DemoPose> = (0..2)
            .map(|i| DemoPose {
                t: i as f64,
                x: 100.0 + i as f64,
                y: 100.0,
                yaw: 0.0,
            })
            .collect();
        let e = learn(Method::Ours, &dem, &[off], &config).unwrap_err();
        assert!(
            matches!(e, LearnError::NoDemonstration { given: 1, .. }),
            "{e}"
        );
    }

    #[test]
    fn trial_seeds_follow_the_terrain_not_its_position() {
        assert_eq!(trial_seed(1, "B", 3), trial_seed(1, "B", 3));
        assert_ne!(trial_seed(1, "B", 3), trial_seed(1, "C", 3));
        assert_ne!(trial_seed(1, "B", 3), trial_seed(1, "B", 4));
        assert_ne!(trial_seed(1, "B", 3), trial_seed(2, "B", 3));
    }
}
