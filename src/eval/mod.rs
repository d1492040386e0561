//! The paper's comparison (§5, Tables 3–4, Figs. 6–8), made fair and
//! powered: the method, two learned baselines and the plain geometric cost
//! each build cost maps with eq. 15–16, the same Hybrid A* plans on them,
//! the same MPC drives the plans on the simulated robot over the true
//! terrain, and each trial is judged against the ground truth.
//!
//! The protocol: `sets` independent demonstration sets are drawn on
//! scenario A (a demonstrator seed each), and every learning method learns
//! once from each. Per terrain, `trials` fair start/goal pairs, and for each
//! trial fresh sensor noise (a new DEM of the same terrain, hence new
//! features) and fresh robot noise, shared by every set, method and
//! setting: the comparisons are paired. Every method runs in two
//! [`Setting`]s: deployed (the robot's geometric limits lethal in every
//! map) and learned only (the limits off, the paper's setting).
//!
//! Metrics per arm (setting and method): SR over all trials; PT over the
//! trials that planned; TL, CSR and MHD over the successful trials (a
//! method is not credited with the short, smooth paths of runs that
//! failed). CSR is measured on the noise-free surface's features; MHD
//! (eq. 19, on A only) from the planned path to the cells of the set's own
//! demonstrations. Each figure carries a 95 % interval ([`stats`]).
//!
//! Trials run on every core (rayon); each trial is a function of its
//! inputs alone, so the records are those of a serial run, planning times
//! aside. A run can be cut into shards ([`Shard`]) and merged.

pub mod report;
pub mod stats;

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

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
use crate::terrain::{Cell, Grid, GridGeometry};
use ridgeline_hal::Now;

/// The methods compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// The method: MCE IRL over feature states (eq. 11–15), as configured
    /// (by default the paper's k² slope × roughness states).
    Ours,
    /// The method with a step dimension in its feature state: S·k² states,
    /// S = `eval.step_bins` intervals of the largest height change to a
    /// neighbour, so that a curb is not a moderate incline.
    OursStep,
    /// Maximum margin planning over per-cell features.
    Mpl,
    /// Maximum-entropy IOC on the cell grid.
    Ioc,
    /// No learning: the paper's geometric cost γ + ω (eq. 15 with R⁻¹ = 1),
    /// what a user has without demonstrations.
    Geometric,
}

impl Serialize for Method {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Method {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Self::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| serde::de::Error::custom(format!("no method {name:?}")))
    }
}

impl Method {
    pub const ALL: [Method; 5] = [
        Method::Ours,
        Method::OursStep,
        Method::Mpl,
        Method::Ioc,
        Method::Geometric,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Ours => "ours",
            Self::OursStep => "ours+step",
            Self::Mpl => "MPL",
            Self::Ioc => "IOC",
            Self::Geometric => "geometric",
        }
    }

    /// Whether it learns from demonstrations (the geometric cost does not:
    /// one run serves every set).
    pub fn learns(self) -> bool {
        self != Self::Geometric
    }

    /// Its colour in the figures.
    pub fn colour(self) -> crate::render::Rgb {
        crate::render::METHOD_COLOURS[self as usize]
    }

    /// The configuration it learns and builds maps with: the given one, or
    /// for ours+step the same with `eval.step_bins` step intervals.
    pub fn config(self, config: &Config) -> std::borrow::Cow<'_, Config> {
        match self {
            Self::OursStep => {
                let mut c = config.clone();
                c.features.step_bins = config.eval.step_bins;
                std::borrow::Cow::Owned(c)
            }
            _ => std::borrow::Cow::Borrowed(config),
        }
    }
}

/// Where a cost map's safety comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Setting {
    /// As the firmware ships: the robot's geometric limits (slope above its
    /// tip-over limit, a step above its clearance) lethal in every map.
    Deployed,
    /// The limits off (the paper's setting): the learned cost alone keeps
    /// the robot safe.
    LearnedOnly,
}

impl Serialize for Setting {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl Setting {
    pub const ALL: [Setting; 2] = [Setting::Deployed, Setting::LearnedOnly];

    pub fn name(self) -> &'static str {
        match self {
            Self::Deployed => "deployed",
            Self::LearnedOnly => "learned_only",
        }
    }

    /// How the table names it.
    pub fn title(self) -> &'static str {
        match self {
            Self::Deployed => "Deployed (the geometric limits on)",
            Self::LearnedOnly => "Learned only (the geometric limits off)",
        }
    }

    /// The configuration of this setting: `[costmap] lethal_slope` and
    /// `lethal_step` on (deployed) or off (learned only).
    pub fn config(self, config: &Config) -> Config {
        let on = self == Self::Deployed;
        let mut c = config.clone();
        c.costmap.lethal_slope = on;
        c.costmap.lethal_step = on;
        c
    }
}

/// One arm of the comparison: a method in a setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Arm {
    pub setting: Setting,
    pub method: Method,
}

impl Arm {
    /// Every arm, settings outer, in [`Setting::ALL`] × [`Method::ALL`] order.
    pub fn all() -> impl Iterator<Item = Arm> {
        Setting::ALL.into_iter().flat_map(|setting| {
            Method::ALL
                .into_iter()
                .map(move |method| Arm { setting, method })
        })
    }
}

/// What a method learned, applicable to the features of any DEM.
#[derive(Debug, Clone)]
pub enum Learned {
    /// θ per feature state, its R⁻¹ table, and the states' binning.
    Ours {
        theta: Vec<f64>,
        inverse_preference: Vec<f64>,
        bins: crate::terrain::features::FeatureBins,
    },
    /// A baseline's cost weights over [`cell_features`].
    Baseline { w: [f64; N_FEATURES] },
    /// Nothing: the geometric cost.
    Geometric,
}

impl Learned {
    /// The method's cost map (eq. 15, 16 with the configuration's lethal
    /// limits) of these features.
    pub fn cost_map(&self, features: &FeatureMaps, config: &Config) -> Grid<f64> {
        let res = features.slope_rad.geometry().resolution_m();
        match self {
            Self::Ours {
                inverse_preference,
                bins,
                ..
            } => {
                let mut model = CostModel::from_config(config, res, Some(inverse_preference));
                model.bins = *bins;
                model.cost_map(features)
            }
            Self::Baseline { w } => {
                let bins = config.feature_bins();
                CostModel::from_config(config, res, None)
                    .cost_map_with(features, |g, r| cost_factor(w, &cell_features(g, r, &bins)))
            }
            Self::Geometric => CostModel::from_config(config, res, None).cost_map(features),
        }
    }

    /// The learned parameters, for the record: θ, or w (none for the geometric cost).
    pub fn parameters(&self) -> Vec<f64> {
        match self {
            Self::Ours { theta, .. } => theta.clone(),
            Self::Baseline { w } => w.to_vec(),
            Self::Geometric => Vec::new(),
        }
    }
}

/// How a method's training on one demonstration set went.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainingRecord {
    /// The demonstration set (0-based).
    pub set: usize,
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
/// ours through [`crate::irl::learn`], the learning step `ridgeline train`
/// ships. The record's `set` is 0: the caller names it.
pub fn learn(
    method: Method,
    dem: &Grid<f64>,
    drives: &[Vec<DemoPose>],
    config: &Config,
) -> Result<(Learned, TrainingRecord), LearnError> {
    let t0 = Instant::now();
    let (learned, demos, iterations, converged, trace, objective) = match method {
        Method::Ours | Method::OursStep => {
            let config = &*method.config(config);
            let settings = LearnSettings::from_config(config);
            let l = crate::irl::learn(dem, drives, &settings, |_, _| {})?;
            for (i, e) in &l.problem.skipped {
                log::warn!("demonstration {i} left out: {e}");
            }
            let inverse = inverse_preference(&l.theta, config.costmap.max_inverse_preference);
            let t = l.training;
            (
                Learned::Ours {
                    theta: l.theta,
                    inverse_preference: inverse,
                    bins: settings.bins,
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
        Method::Geometric => (Learned::Geometric, 0, 0, true, Vec::new(), Vec::new()),
    };
    let record = TrainingRecord {
        set: 0,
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
    /// Per demonstration set, the cells its demonstrations pass (ζ_E of
    /// eq. 19), where MHD is measured (scenario A).
    pub demonstrations: Option<Vec<Vec<Cell>>>,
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
    /// The judge of the deployed setting (the geometric limits on, whatever
    /// the configuration says: a pair is fair for every arm).
    fn new(truth: &GroundTruth, config: &Config) -> Option<Self> {
        let res = truth.features.slope_rad.geometry().resolution_m();
        let config = &Setting::Deployed.config(config);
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
        demonstrations: Option<Vec<Vec<Cell>>>,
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

/// One trial of one arm, as results.json records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// The demonstration set the method learned from (0-based).
    pub set: usize,
    pub trial: usize,
    /// x, y (m), yaw (rad).
    pub start: [f64; 3],
    pub goal: [f64; 3],
    pub success: bool,
    /// `success`, the planner's status, `untrackable`, the run's failure kind, `entered_lethal`.
    pub outcome: String,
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

/// The first trial of a terrain in one setting (set 0), kept for its picture.
#[derive(Debug, Clone)]
pub struct Example {
    pub setting: Setting,
    /// Ours' cost map of the trial's DEM.
    pub cost: Grid<f64>,
    pub unknown: Grid<bool>,
    pub start: Pose,
    pub goal: Pose,
    pub drawn: Vec<Drawn>,
}

/// Every trial of a terrain, per arm.
pub struct TerrainResult {
    pub name: String,
    /// SHA-256 of the true surface's geometry and elevations: shards of one
    /// run evaluated the same terrain whatever its path.
    pub surface_sha256: String,
    /// Whether MHD applies (the terrain the demonstrations were driven on).
    pub with_demonstrations: bool,
    /// Per arm, in the order the arms ran ([`Arm::all`] for the main
    /// comparison), its records in (set, trial) order.
    pub arms: Vec<(Arm, Vec<TrialRecord>)>,
    /// Trial 0's pictures, one per setting (none in a shard without trial 0).
    pub examples: Vec<Example>,
}

/// A seed for item `index` of what `label` names, mixed from the run's
/// seed (FNV-1a of the label, SplitMix64's finaliser), so that
/// neighbouring items share nothing and a terrain's trials do not depend
/// on which other terrains run.
pub fn mix_seed(seed: u64, label: &str, index: usize) -> u64 {
    let name = label.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    let mut z = seed
        .wrapping_add(name)
        .wrapping_add((index as u64) << 40)
        .wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The demonstrator's seed of demonstration set `set`: set 0 is the run's
/// seed itself (the single set of earlier evaluations), the others mixed from it.
pub fn set_seed(seed: u64, set: usize) -> u64 {
    if set == 0 {
        seed
    } else {
        mix_seed(seed, "demonstration set", set)
    }
}

/// The trial's record from its outcome.
fn record(
    (set, trial): (usize, usize),
    (start, goal): (Pose, Pose),
    outcome: &TrialOutcome,
    demonstrations: Option<&[Cell]>,
    geometry: &GridGeometry,
) -> TrialRecord {
    let mhd_m = demonstrations.and_then(|demos| {
        if outcome.path.is_empty() || outcome.planning_ms.is_none() {
            return None;
        }
        let points = outcome.path.iter().map(|p| [p.x, p.y]);
        mhd(points, demos, geometry).ok().flatten()
    });
    TrialRecord {
        set,
        trial,
        start: [start.x, start.y, start.yaw],
        goal: [goal.x, goal.y, goal.yaw],
        success: outcome.success(),
        outcome: outcome.verdict.kind().to_string(),
        detail: outcome.verdict.to_string(),
        planning_ms: outcome.planning_ms,
        length_m: outcome.length_m,
        csr: outcome.csr,
        mhd_m,
    }
}

/// What runs on each trial of a terrain.
pub struct Runs<'a> {
    /// Per demonstration set, each method's model in [`Method::ALL`] order.
    pub models: &'a [Vec<Learned>],
    /// The settings each method runs in.
    pub settings: &'a [Setting],
    /// False: plan only (the learning curve).
    pub drive: bool,
}

impl Runs<'_> {
    /// Plans (and drives) per trial: one per set of each learning method,
    /// one of the geometric cost, in each setting.
    pub fn per_trial(&self) -> u64 {
        let per_setting: usize = Method::ALL
            .iter()
            .map(|m| if m.learns() { self.models.len() } else { 1 })
            .sum();
        (per_setting * self.settings.len()) as u64
    }
}

/// Run trials `trials` of `terrain`: for each, one sensed DEM and one robot
/// noise, and every set's model of every method in every setting on them.
/// Trials run in parallel on the current rayon pool, each with a planner of
/// its worker's; a trial's records depend on its inputs alone. `tick` is
/// called once per plan.
#[allow(clippy::too_many_arguments)]
pub fn run_trials(
    terrain: &Terrain,
    trials: &[usize],
    runs: &Runs<'_>,
    config: &Config,
    seed: u64,
    clock: &(dyn Now + Sync),
    tick: &(dyn Fn() + Sync),
) -> Result<TerrainResult, crate::plan::hybrid_astar::PlanError> {
    let geometry = *terrain.surface.geometry();
    let configs: Vec<Config> = runs.settings.iter().map(|s| s.config(config)).collect();
    let arms: Vec<Arm> = runs
        .settings
        .iter()
        .flat_map(|&setting| Method::ALL.map(|method| Arm { setting, method }))
        .collect();
    // Planners, one per trial running at once (at most one per worker): a
    // trial takes one from the pool, or makes one, and gives it back.
    let pool: std::sync::Mutex<Vec<Planner>> = std::sync::Mutex::new(Vec::new());
    let take = || {
        pool.lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .pop()
    };
    let per_trial = trials
        .par_iter()
        .map(|&t| {
            let mut planner = match take() {
                Some(p) => p,
                None => Planner::new(geometry, config)?,
            };
            let out = one_trial(terrain, t, runs, &configs, &mut planner, seed, clock, tick);
            pool.lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push(planner);
            Ok(out)
        })
        .collect::<Result<Vec<_>, crate::plan::hybrid_astar::PlanError>>()?;
    let mut records: Vec<Vec<TrialRecord>> = vec![Vec::new(); arms.len()];
    let mut examples = Vec::new();
    for (rows, ex) in per_trial {
        for (arm, r) in rows {
            records[arm].push(r);
        }
        examples.extend(ex);
    }
    for r in &mut records {
        r.sort_by_key(|r| (r.set, r.trial));
    }
    Ok(TerrainResult {
        name: terrain.name.clone(),
        surface_sha256: surface_digest(&terrain.surface),
        with_demonstrations: terrain.demonstrations.is_some(),
        arms: arms.into_iter().zip(records).collect(),
        examples,
    })
}

/// SHA-256 (hex) of a grid's geometry and values.
pub fn surface_digest(g: &Grid<f64>) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    let geo = g.geometry();
    for v in [geo.rows() as f64, geo.cols() as f64, geo.resolution_m()]
        .into_iter()
        .chain(geo.origin_m())
        .chain(g.data().iter().copied())
    {
        h.update(v.to_bits().to_le_bytes());
    }
    format!("{:x}", h.finalize())
}

/// One trial: (arm index, record) rows and, for trial 0, its pictures.
#[allow(clippy::too_many_arguments)]
fn one_trial(
    terrain: &Terrain,
    t: usize,
    runs: &Runs<'_>,
    configs: &[Config],
    planner: &mut Planner,
    seed: u64,
    clock: &(dyn Now + Sync),
    tick: &(dyn Fn() + Sync),
) -> (Vec<(usize, TrialRecord)>, Vec<Example>) {
    let geometry = *terrain.surface.geometry();
    let (start, goal) = terrain.pairs[t];
    let s = mix_seed(seed, &terrain.name, t);
    let dem = sensed(&terrain.surface, s, &configs[0]);
    let features = compute_features(&dem, &configs[0].feature_params());
    let demos_of = |set: usize| {
        terrain
            .demonstrations
            .as_ref()
            .and_then(|d| d.get(set))
            .map(Vec::as_slice)
    };
    let sets = runs.models.len();
    let mut rows = Vec::new();
    let mut examples = Vec::new();
    for (k, (&setting, cfg)) in runs.settings.iter().zip(configs).enumerate() {
        let mut drawn = Vec::new();
        let mut ours_cost = None;
        for (mi, &method) in Method::ALL.iter().enumerate() {
            let arm = k * Method::ALL.len() + mi;
            let learned_sets = if method.learns() { sets } else { 1 };
            for set in 0..learned_sets {
                let cost = runs.models[set][mi].cost_map(&features, cfg);
                let outcome = if runs.drive {
                    run_trial(
                        planner,
                        &cost,
                        &terrain.surface,
                        &terrain.truth,
                        start,
                        goal,
                        cfg,
                        s,
                        clock,
                    )
                } else {
                    crate::sim::trial::plan_only(planner, &cost, &terrain.truth, start, goal, clock)
                };
                // The geometric cost learned nothing: its one run stands for every set.
                let record_sets = if method.learns() {
                    set..set + 1
                } else {
                    0..sets
                };
                for rs in record_sets {
                    let r = record((rs, t), (start, goal), &outcome, demos_of(rs), &geometry);
                    rows.push((arm, r));
                }
                if t == 0 && set == 0 {
                    let driven = outcome.run.is_some();
                    let points = match &outcome.run {
                        Some(run) => run.trace(),
                        None => crate::plan::trace(&outcome.path),
                    };
                    drawn.push(Drawn {
                        method,
                        points,
                        driven,
                    });
                    if method == Method::Ours {
                        ours_cost = Some(cost);
                    }
                }
                tick();
            }
        }
        if let Some(cost) = ours_cost {
            examples.push(Example {
                setting,
                cost,
                unknown: features.slope_rad.map(|v| v.is_nan()),
                start,
                goal,
                drawn,
            });
        }
    }
    (rows, examples)
}

/// The cells the drives pass, each drive on its own (ζ_E of MHD); drives
/// that leave the grid add nothing.
pub fn demonstration_cells(drives: &[Vec<DemoPose>], geometry: &GridGeometry) -> Vec<Cell> {
    let on_grid = drives.iter().filter(|d| cell_path(d, geometry).is_ok());
    cells_of(on_grid.map(|d| d.iter().map(|p| [p.x, p.y])), geometry).unwrap_or_default()
}

/// One of `count` independent parts of an evaluation: it runs the trials
/// whose number is `index − 1` modulo `count` (trial 0, the pictures and
/// the learning curve are shard 1's); every shard learns every set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 1 to `count`.
    pub index: usize,
    pub count: usize,
}

/// Most shards a run is cut into.
pub const MAX_SHARDS: usize = 10_000;
/// Most trials per terrain, demonstration sets, and demonstrations per set.
pub const MAX_TRIALS: usize = 10_000;
pub const MAX_SETS: usize = 1000;
pub const MAX_DEMOS: usize = 1000;

impl Shard {
    /// Shard `index` of `count`, 1 ≤ index ≤ count ≤ [`MAX_SHARDS`].
    pub fn new(index: usize, count: usize) -> Result<Self, String> {
        if (1..=MAX_SHARDS).contains(&count) && (1..=count).contains(&index) {
            Ok(Self { index, count })
        } else {
            Err(format!(
                "{index}/{count} is not a shard: give I/N, 1 ≤ I ≤ N ≤ {MAX_SHARDS}, e.g. 2/3"
            ))
        }
    }

    /// Whether trial `t` is this shard's.
    pub fn holds(&self, t: usize) -> bool {
        t % self.count == self.index - 1
    }

    /// Whether the learning curve and the pictures are this shard's.
    pub fn holds_first(&self) -> bool {
        self.index == 1
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    /// `I/N`, 1 ≤ I ≤ N ≤ [`MAX_SHARDS`].
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?} is not a shard: give I/N, 1 ≤ I ≤ N ≤ {MAX_SHARDS}, e.g. 2/3");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        Self::new(index, count).map_err(|_| bad())
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    pub seed: u64,
    pub scenarios: Vec<crate::domain::ScenarioName>,
    pub trials: usize,
    /// Independent demonstration sets, each learned from by every method.
    pub sets: usize,
    pub demos: usize,
    /// Demonstration counts of the learning curve (empty: no curve).
    pub curve_demos: Vec<usize>,
    pub curve_trials: usize,
    /// Names of the user DEMs evaluated after the scenarios.
    pub test_dems: Vec<String>,
    /// The part of the run this is (`None`: all of it).
    pub shard: Option<Shard>,
}

impl EvalSettings {
    /// Refuse counts out of range (naming the flag) and a shard that is none.
    pub fn check(&self) -> Result<(), String> {
        let range = |flag: &str, v: usize, max: usize| {
            if (1..=max).contains(&v) {
                Ok(())
            } else {
                Err(format!("{flag} {v} is out of range: 1 to {max}"))
            }
        };
        range("--trials", self.trials, MAX_TRIALS)?;
        range("--sets", self.sets, MAX_SETS)?;
        range("--demos", self.demos, MAX_DEMOS)?;
        range("eval.curve_trials", self.curve_trials, MAX_TRIALS)?;
        for &d in &self.curve_demos {
            range("eval.curve_demos", d, MAX_DEMOS)?;
        }
        if let Some(s) = self.shard {
            Shard::new(s.index, s.count)?;
        }
        Ok(())
    }

    /// The trials this run (or shard) runs, of `0..trials`.
    pub fn own_trials(&self) -> Vec<usize> {
        (0..self.trials)
            .filter(|&t| self.shard.is_none_or(|s| s.holds(t)))
            .collect()
    }

    /// Whether this run draws the learning curve.
    pub fn runs_curve(&self) -> bool {
        !self.curve_demos.is_empty() && self.shard.is_none_or(|s| s.holds_first())
    }
}

/// One point of the learning curve (fig6.png).
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    /// The configuration it ran with (as given: the planner's lifted time
    /// limit is the evaluation's own).
    pub config: Config,
    /// Each learning method's training on A, per set (set outer).
    pub training: Vec<TrainingRecord>,
    pub terrains: Vec<TerrainResult>,
    pub curve: Vec<CurvePoint>,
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
    #[error("learning on scenario A, set {set}: {source}")]
    Learn { set: usize, source: LearnError },
    #[error("cannot start {jobs} worker threads: {reason}")]
    Threads { jobs: usize, reason: String },
}

/// Keys of results.json beside the terrains, and the scenarios' names: a
/// user DEM may not take them.
const RESERVED: [&str; 3] = ["A", "B", "C"];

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

/// The terrains' names, in evaluation order: the scenarios', then each
/// user DEM's stem made unique ([`unique_name`]); what names the pictures.
pub fn terrain_names(scenarios: &[crate::domain::ScenarioName], stems: &[String]) -> Vec<String> {
    let mut names: Vec<String> = scenarios.iter().map(|s| format!("{s:?}")).collect();
    for stem in stems {
        let name = unique_name(stem, names.iter().map(String::as_str));
        names.push(name);
    }
    names
}

/// Progress: (work done, work total, what is running); called from any worker.
pub type Progress<'a> = &'a (dyn Fn(u64, u64, &str) + Sync);

/// Work done, shared by the workers.
struct Counter<'a> {
    done: AtomicU64,
    total: u64,
    progress: Progress<'a>,
}

impl Counter<'_> {
    fn step(&self, what: &str) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        (self.progress)(done, self.total, what);
    }
}

/// The whole comparison on `jobs` worker threads (0: one per core): draw
/// the demonstration sets on A, learn from each, run every terrain's
/// trials in both settings, and the learning curve (set 0). Plans are
/// limited by `planner.max_nodes` only (the wall-clock
/// `planner.time_limit_ms` is lifted), so that the outcome of a trial does
/// not depend on the machine's load. Scenario terrains are those of seed 1
/// (the scenarios `ridgeline scenario` makes); `settings.seed` draws the
/// demonstrations, the trials' poses and every noise. `test_dems` are user
/// DEMs (name, DEM).
pub fn evaluate(
    settings: &EvalSettings,
    test_dems: Vec<(String, Grid<f64>)>,
    config: &Config,
    jobs: usize,
    clock: &(dyn Now + Sync),
    progress: Progress<'_>,
) -> Result<Evaluation, EvalError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| EvalError::Threads {
            jobs,
            reason: e.to_string(),
        })?;
    pool.install(|| evaluate_here(settings, test_dems, config, clock, progress))
}

/// [`evaluate`] on the current rayon pool.
fn evaluate_here(
    settings: &EvalSettings,
    test_dems: Vec<(String, Grid<f64>)>,
    given: &Config,
    clock: &(dyn Now + Sync),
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
            ..given.planner.clone()
        },
        ..given.clone()
    };
    let seed = settings.seed;
    let sets = settings.sets;
    let curve_max = settings.curve_demos.iter().copied().max().unwrap_or(0);
    let a = generate(ScenarioName::A, 1, config);
    // Set 0 also holds the learning curve's demonstrations, drawn in every
    // shard so that its first `demos` are the same everywhere.
    let all_drives: Vec<Vec<Vec<DemoPose>>> = (0..sets)
        .into_par_iter()
        .map(|k| {
            let n = if k == 0 {
                settings.demos.max(curve_max)
            } else {
                settings.demos
            };
            scenario_demonstrations(&a, config, n, set_seed(seed, k))
        })
        .collect::<Result<_, _>>()?;
    let drives: Vec<&[Vec<DemoPose>]> = all_drives.iter().map(|d| &d[..settings.demos]).collect();
    // Every terrain and its pairs first: a bad user DEM fails before any training.
    let mut all: Vec<Terrain> = Vec::new();
    for &name in &settings.scenarios {
        let demos = (name == ScenarioName::A).then(|| {
            drives
                .iter()
                .map(|d| demonstration_cells(d, a.dem.geometry()))
                .collect()
        });
        let s = if name == ScenarioName::A {
            a.clone()
        } else {
            generate(name, 1, config)
        };
        all.push(Terrain::scenario(&s, settings.trials, seed, demos, config));
    }
    let stems: Vec<String> = test_dems.iter().map(|(n, _)| n.clone()).collect();
    let names = terrain_names(&settings.scenarios, &stems);
    for ((_, dem), name) in test_dems
        .into_iter()
        .zip(&names[settings.scenarios.len()..])
    {
        // A DEM the planner cannot take is said as such, not as a lack of pairs.
        Planner::new(*dem.geometry(), config).map_err(|source| EvalError::Planner {
            terrain: name.clone(),
            source,
        })?;
        all.push(Terrain::user_dem(name, dem, settings.trials, seed, config));
    }
    if let Some(t) = all.iter().find(|t| t.pairs.len() < settings.trials) {
        return Err(EvalError::TooFewPairs {
            terrain: t.name.clone(),
            found: t.pairs.len(),
            wanted: settings.trials,
        });
    }
    let learning: Vec<Method> = Method::ALL.into_iter().filter(|m| m.learns()).collect();
    let own = settings.own_trials();
    let main_runs = Runs {
        models: &vec![Vec::new(); sets],
        settings: &Setting::ALL,
        drive: true,
    }
    .per_trial();
    let curve_runs = if settings.runs_curve() {
        settings.curve_demos.len() as u64
            * (learning.len() as u64 + (learning.len() as u64 + 1) * settings.curve_trials as u64)
    } else {
        0
    };
    let counter = Counter {
        done: AtomicU64::new(0),
        total: (sets * learning.len()) as u64
            + own.len() as u64 * all.len() as u64 * main_runs
            + curve_runs,
        progress,
    };
    (counter.progress)(0, counter.total, "training on A");
    // Every (set, method) learns on its own worker.
    let jobs: Vec<(usize, Method)> = (0..sets)
        .flat_map(|k| learning.iter().map(move |&m| (k, m)))
        .collect();
    let trained = jobs
        .par_iter()
        .map(|&(k, m)| {
            let (l, mut r) = learn(m, &a.dem, drives[k], config)
                .map_err(|source| EvalError::Learn { set: k, source })?;
            r.set = k;
            log::info!(
                "{} trained on A, set {k}, in {:.1} s ({} iterations, {})",
                m.name(),
                r.seconds,
                r.iterations,
                if r.converged { "converged" } else { "cap" }
            );
            counter.step(&format!("training {} on A, set {k}", m.name()));
            Ok((l, r))
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    let mut models: Vec<Vec<Learned>> = vec![Vec::new(); sets];
    let mut training = Vec::new();
    for ((k, _), (l, r)) in jobs.iter().zip(trained) {
        models[*k].push(l);
        training.push(r);
    }
    for m in &mut models {
        m.push(Learned::Geometric);
    }
    let runs = Runs {
        models: &models,
        settings: &Setting::ALL,
        drive: true,
    };
    let mut terrains = Vec::new();
    for terrain in &all {
        let label = format!("trials on {}", terrain.name);
        let tick = || counter.step(&label);
        let result =
            run_trials(terrain, &own, &runs, config, seed, clock, &tick).map_err(|source| {
                EvalError::Planner {
                    terrain: terrain.name.clone(),
                    source,
                }
            })?;
        terrains.push(result);
    }
    let curve = if settings.runs_curve() {
        learning_curve(
            settings,
            &a,
            &all_drives[0],
            &training,
            &models[0],
            config,
            clock,
            &counter,
        )?
    } else {
        Vec::new()
    };
    progress(counter.total, counter.total, "done");
    Ok(Evaluation {
        settings: settings.clone(),
        config: given.clone(),
        training,
        terrains,
        curve,
    })
}

/// The learning curve on A (set 0, deployed): for each count, every method
/// learns from that many demonstrations and plans `curve_trials` pairs
/// (planned, not driven); MHD against every demonstration drawn.
#[allow(clippy::too_many_arguments)]
fn learning_curve(
    settings: &EvalSettings,
    a: &Scenario,
    all_drives: &[Vec<DemoPose>],
    training: &[TrainingRecord],
    set0: &[Learned],
    config: &Config,
    clock: &(dyn Now + Sync),
    counter: &Counter<'_>,
) -> Result<Vec<CurvePoint>, EvalError> {
    let seed = settings.seed;
    let reference = demonstration_cells(all_drives, a.dem.geometry());
    let mut a_terrain = Terrain::scenario(
        a,
        settings.curve_trials,
        seed ^ 0xc0de,
        Some(vec![reference]),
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
    let trials: Vec<usize> = (0..settings.curve_trials).collect();
    let mut curve = Vec::new();
    for &n in &settings.curve_demos {
        // Each learning method's model of n demonstrations (the main
        // training's where n is its count), in Method::ALL order.
        let learnt = Method::ALL
            .par_iter()
            .enumerate()
            .map(|(mi, &m)| {
                if !m.learns() {
                    return Ok((set0[mi].clone(), 0.0));
                }
                let r = if n == settings.demos {
                    let t = training.iter().find(|t| t.set == 0 && t.method == m);
                    Ok((set0[mi].clone(), t.map_or(0.0, |t| t.seconds)))
                } else {
                    learn(m, &a.dem, &all_drives[..n], config)
                        .map(|(l, r)| (l, r.seconds))
                        .map_err(|source| EvalError::Learn { set: 0, source })
                };
                counter.step(&format!(
                    "learning curve: {} with {n} demonstrations",
                    m.name()
                ));
                r
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        let (models, seconds): (Vec<Learned>, Vec<f64>) = learnt.into_iter().unzip();
        let label = format!("learning curve: trials with {n} demonstrations");
        let tick = || counter.step(&label);
        let models = [models];
        let runs = Runs {
            models: &models,
            settings: &[Setting::Deployed],
            drive: false,
        };
        let r = run_trials(&a_terrain, &trials, &runs, config, seed, clock, &tick).map_err(
            |source| EvalError::Planner {
                terrain: a_terrain.name.clone(),
                source,
            },
        )?;
        for ((arm, records), s) in r.arms.iter().zip(seconds) {
            let key = format!("curve/{n}/{}", arm.method.name());
            let ok = |f: fn(&TrialRecord) -> Option<f64>| {
                report::Stat::of(
                    records,
                    1,
                    &trials,
                    |r| if r.success { f(r) } else { None },
                    mix_seed(seed, &key, 0),
                )
            };
            curve.push(CurvePoint {
                demos: n,
                method: arm.method,
                csr: ok(|r| r.csr),
                mhd_m: ok(|r| r.mhd_m),
                planned: records.iter().filter(|t| t.success).count(),
                trials: records.len(),
                training_s: s,
            });
        }
    }
    Ok(curve)
}

/// Why shards cannot be merged.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MergeError {
    #[error("{part} is a whole run, not a shard: merge the outputs of `eval --shard I/N`")]
    NotAShard { part: String },
    #[error(
        "{part} is shard {shard} but {first} is of {count} shards: merge the shards of one run"
    )]
    OtherCount {
        part: String,
        shard: Shard,
        first: String,
        count: usize,
    },
    #[error("{part} and {other} are both shard {shard}: give each shard once")]
    Twice {
        part: String,
        other: String,
        shard: Shard,
    },
    #[error("shard {missing} of {count} is missing: give all {count} shards' folders")]
    Missing { missing: usize, count: usize },
    #[error(
        "{part} ran with other {what} than {first}: merge the shards of one run (one command, one configuration, one build)"
    )]
    Differs {
        part: String,
        first: String,
        what: String,
    },
    #[error("{part}: {detail}: not a shard's results as eval writes them; run the shard again")]
    Records { part: String, detail: String },
}

/// The first leaf of `a` and `b` (JSON objects) that differs, as
/// `section.key: a against b`.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value) -> Option<String> {
    let (a, b) = (a.as_object()?, b.as_object()?);
    let (k, v) = a.iter().find(|(k, v)| b.get(*k) != Some(v))?;
    let other = b.get(k).unwrap_or(&serde_json::Value::Null);
    Some(match first_difference(v, other) {
        Some(inner) => format!("{k}.{inner}"),
        None => format!("{k}: {v} against {other}"),
    })
}

/// Check a part's records: each of its shard, of a set and a trial in range.
fn check_part(name: &str, e: &Evaluation, shard: Shard) -> Result<(), MergeError> {
    let bad = |detail: String| MergeError::Records {
        part: name.to_string(),
        detail,
    };
    if !shard.holds_first() && !e.curve.is_empty() {
        return Err(bad(format!(
            "shard {shard} holds a learning curve, which is shard 1's"
        )));
    }
    for t in &e.terrains {
        for (arm, records) in &t.arms {
            if let Some(r) = records.iter().find(|r| {
                r.set >= e.settings.sets || r.trial >= e.settings.trials || !shard.holds(r.trial)
            }) {
                return Err(bad(format!(
                    "terrain {}, {} {}: a record of set {} trial {}, not of shard {shard} of {} sets × {} trials",
                    t.name,
                    arm.setting.name(),
                    arm.method.name(),
                    r.set,
                    r.trial,
                    e.settings.sets,
                    e.settings.trials
                )));
            }
        }
    }
    Ok(())
}

/// The shards of one run (each named by where it came from), merged into
/// the evaluation the run would have been unsharded.
pub fn merge(mut parts: Vec<(String, Evaluation)>) -> Result<Evaluation, MergeError> {
    if parts.is_empty() {
        return Err(MergeError::Missing {
            missing: 1,
            count: 1,
        });
    }
    let shard = |p: &(String, Evaluation)| {
        p.1.settings
            .shard
            .ok_or_else(|| MergeError::NotAShard { part: p.0.clone() })
    };
    for p in &parts {
        shard(p)?;
    }
    parts.sort_by_key(|p| p.1.settings.shard.map(|s| s.index));
    let count = shard(&parts[0])?.count;
    for w in parts.windows(2) {
        if shard(&w[0])? == shard(&w[1])? {
            return Err(MergeError::Twice {
                part: w[1].0.clone(),
                other: w[0].0.clone(),
                shard: shard(&w[1])?,
            });
        }
    }
    for p in &parts {
        let s = shard(p)?;
        if s.count != count {
            return Err(MergeError::OtherCount {
                part: p.0.clone(),
                shard: s,
                first: parts[0].0.clone(),
                count,
            });
        }
    }
    if let Some(missing) = (1..=count).find(|&i| {
        parts
            .iter()
            .all(|p| p.1.settings.shard.map(|s| s.index) != Some(i))
    }) {
        return Err(MergeError::Missing { missing, count });
    }
    for p in &parts {
        check_part(&p.0, &p.1, shard(p)?)?;
    }
    let mut parts = parts.into_iter();
    let (first_name, mut merged) = parts.next().expect("shard 1 is there");
    for (name, p) in parts {
        let differs = |what: &str| MergeError::Differs {
            part: name.clone(),
            first: first_name.clone(),
            what: what.to_string(),
        };
        // The DEMs' paths may differ between machines; their digests may not.
        let unsharded = |s: &EvalSettings| {
            serde_json::to_value(EvalSettings {
                shard: None,
                test_dems: Vec::new(),
                ..s.clone()
            })
            .unwrap_or_default()
        };
        if let Some(d) = first_difference(&unsharded(&p.settings), &unsharded(&merged.settings)) {
            return Err(differs(&format!("settings ({d})")));
        }
        if p.config != merged.config {
            let (a, b) = (
                serde_json::to_value(&p.config).unwrap_or_default(),
                serde_json::to_value(&merged.config).unwrap_or_default(),
            );
            let d = first_difference(&a, &b).unwrap_or_default();
            return Err(differs(&format!("configuration ({d})")));
        }
        let learned = |t: &[TrainingRecord]| -> Vec<(usize, Method, Vec<f64>)> {
            t.iter()
                .map(|r| (r.set, r.method, r.parameters.clone()))
                .collect()
        };
        if learned(&p.training) != learned(&merged.training) {
            return Err(differs("learned parameters"));
        }
        let names = |e: &Evaluation| -> Vec<(String, String)> {
            e.terrains
                .iter()
                .map(|t| (t.name.clone(), t.surface_sha256.clone()))
                .collect()
        };
        if names(&p) != names(&merged) {
            return Err(differs("terrains (names or DEMs)"));
        }
        for (into, from) in merged.terrains.iter_mut().zip(p.terrains) {
            let arms = |t: &TerrainResult| -> Vec<Arm> { t.arms.iter().map(|a| a.0).collect() };
            if arms(into) != arms(&from) {
                return Err(differs("methods or settings"));
            }
            for ((_, records), (_, more)) in into.arms.iter_mut().zip(from.arms) {
                records.extend(more);
            }
            into.examples.extend(from.examples);
        }
        merged.curve.extend(p.curve);
    }
    // Every arm now holds each set × trial once.
    let (sets, trials) = (merged.settings.sets, merged.settings.trials);
    for t in &mut merged.terrains {
        for (_, records) in &mut t.arms {
            records.sort_by_key(|r| (r.set, r.trial));
        }
    }
    for t in &merged.terrains {
        for (arm, records) in &t.arms {
            let ids = records.iter().map(|r| (r.set, r.trial));
            let whole = (0..sets).flat_map(|s| (0..trials).map(move |t| (s, t)));
            if !ids.eq(whole) {
                return Err(MergeError::Records {
                    part: first_name,
                    detail: format!(
                        "terrain {}, {} {}: the merged records are not each of {sets} sets × {trials} trials once",
                        t.name,
                        arm.setting.name(),
                        arm.method.name()
                    ),
                });
            }
        }
    }
    merged.settings.shard = None;
    Ok(merged)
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
        assert_eq!(
            name("training"),
            "training",
            "results.json keeps terrains apart"
        );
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
    fn shards_parse_and_cut_the_trials_apart() {
        let s: Shard = "2/3".parse().unwrap();
        assert_eq!(s.to_string(), "2/3");
        assert!(s.holds(1) && s.holds(4) && !s.holds(0) && !s.holds(2));
        for bad in ["0/3", "4/3", "1/0", "a/3", "3", "1/10001", "-1/3", "1/3/4"] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("give I/N"), "{bad}: {e}");
        }
        // Every trial in exactly one shard.
        for t in 0..20 {
            let holders = (1..=3).filter(|&index| Shard { index, count: 3 }.holds(t));
            assert_eq!(holders.count(), 1, "trial {t}");
        }
    }

    fn part(shard: Option<&str>, seed: u64) -> (String, Evaluation) {
        let settings = EvalSettings {
            seed,
            scenarios: vec![crate::domain::ScenarioName::A],
            trials: 3,
            sets: 1,
            demos: 1,
            curve_demos: Vec::new(),
            curve_trials: 1,
            test_dems: Vec::new(),
            shard: shard.map(|s| s.parse().unwrap()),
        };
        let name = format!("{shard:?}");
        let e = Evaluation {
            settings,
            config: Config::default(),
            training: Vec::new(),
            terrains: Vec::new(),
            curve: Vec::new(),
        };
        (name, e)
    }

    #[test]
    fn merge_takes_only_every_shard_of_one_run_once() {
        let err = |parts| {
            merge(parts)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        let whole = err(vec![part(None, 1)]);
        assert!(whole.contains("a whole run, not a shard"), "{whole}");
        let missing = err(vec![part(Some("1/3"), 1), part(Some("3/3"), 1)]);
        assert!(missing.contains("shard 2 of 3 is missing"), "{missing}");
        let twice = err(vec![part(Some("1/2"), 1), part(Some("1/2"), 1)]);
        assert!(twice.contains("both shard 1/2"), "{twice}");
        let count = err(vec![part(Some("1/2"), 1), part(Some("2/3"), 1)]);
        assert!(count.contains("of 2 shards"), "{count}");
        let other = err(vec![part(Some("1/2"), 1), part(Some("2/2"), 2)]);
        assert!(other.contains("other settings"), "{other}");
        let (name, mut e) = part(Some("2/2"), 1);
        e.config.costmap.c_max += 1.0;
        let config = err(vec![part(Some("1/2"), 1), (name, e)]);
        assert!(config.contains("other configuration"), "{config}");
        let merged = merge(vec![part(Some("2/2"), 1), part(Some("1/2"), 1)]).unwrap();
        assert_eq!(merged.settings.shard, None);
        // A record of another shard's trial, or of a set the run has not.
        let record = |set, trial| TrialRecord {
            set,
            trial,
            start: [0.0; 3],
            goal: [0.0; 3],
            success: true,
            outcome: "success".into(),
            detail: String::new(),
            planning_ms: None,
            length_m: None,
            csr: None,
            mhd_m: None,
        };
        let with = |shard, r: TrialRecord| {
            let (name, mut e) = part(Some(shard), 1);
            let arm = Arm {
                setting: Setting::Deployed,
                method: Method::Ours,
            };
            e.terrains.push(TerrainResult {
                name: "A".into(),
                surface_sha256: String::new(),
                with_demonstrations: false,
                arms: vec![(arm, vec![r])],
                examples: Vec::new(),
            });
            (name, e)
        };
        let foreign = err(vec![with("1/2", record(0, 0)), with("2/2", record(0, 0))]);
        assert!(foreign.contains("not of shard 2/2"), "{foreign}");
        let set = err(vec![with("1/2", record(0, 0)), with("2/2", record(1, 1))]);
        assert!(set.contains("set 1 trial 1"), "{set}");
        // Trial 2 of 3 is nowhere: the merged records are not whole.
        let short = err(vec![with("1/2", record(0, 0)), with("2/2", record(0, 1))]);
        assert!(
            short.contains("not each of 1 sets × 3 trials once"),
            "{short}"
        );
    }

    #[test]
    fn mix_seeds_follow_the_terrain_not_its_position() {
        assert_eq!(mix_seed(1, "B", 3), mix_seed(1, "B", 3));
        assert_ne!(mix_seed(1, "B", 3), mix_seed(1, "C", 3));
        assert_ne!(mix_seed(1, "B", 3), mix_seed(1, "B", 4));
        assert_ne!(mix_seed(1, "B", 3), mix_seed(2, "B", 3));
    }
}
