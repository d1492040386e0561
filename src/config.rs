//! Configuration: one typed section per component, loaded from one TOML file.
//!
//! Each key is declared once, in a `config_section!` block, with its doc
//! (which states the unit), its default and its valid range. From that one
//! declaration come the struct, its `Default`, its validation (which names the
//! key) and the documented default file of `ridgeline config --print-default`.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, FRAC_PI_6};
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::terrain::features::{
    BINS_RANGE, FeatureBins, FeatureParams, RoughnessKind, window_cells_valid,
};

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: `{key}` = {value} is out of range: {expected}")]
    OutOfRange {
        path: String,
        key: String,
        value: String,
        expected: String,
    },
}

/// TOML text of one value, as the default file shows it.
fn toml_value<T: Serialize>(value: &T) -> String {
    match toml::Value::try_from(value) {
        Ok(toml::Value::Float(f)) if f.is_finite() => {
            let text = crate::terrain::short(f);
            // TOML needs a decimal point or an exponent in a float.
            if text.contains(['.', 'e']) {
                text
            } else {
                format!("{text}.0")
            }
        }
        Ok(v) => v.to_string(),
        Err(e) => format!("\"<unprintable: {e}>\""),
    }
}

macro_rules! config_section {
    (
        $(#[doc = $sdoc:literal])*
        pub struct $name:ident in $section:literal {
            $(
                $(#[doc = $doc:literal])*
                pub $field:ident : $ty:ty = $default:expr, valid if $check:expr, $expect:expr;
            )*
        }
    ) => {
        $(#[doc = $sdoc])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $( $(#[doc = $doc])* pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $name {
            /// The TOML table this section is read from.
            pub const SECTION: &'static str = $section;

            /// Check every key against its range; the error names the key.
            pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
                $(
                    let check: fn(&$ty) -> bool = $check;
                    if !check(&self.$field) {
                        return Err(ConfigError::OutOfRange {
                            path: path.to_string(),
                            key: concat!($section, ".", stringify!($field)).to_string(),
                            value: toml_value(&self.$field),
                            expected: $expect.to_string(),
                        });
                    }
                )*
                Ok(())
            }

            fn write_documented(&self, out: &mut String) {
                $( out.push_str(concat!("#", $sdoc, "\n")); )*
                out.push_str(concat!("[", $section, "]\n"));
                $(
                    $( out.push_str(concat!("#", $doc, "\n")); )*
                    out.push_str(&format!("# valid: {}\n", $expect));
                    out.push_str(&format!("{} = {}\n\n", stringify!($field), toml_value(&self.$field)));
                )*
            }
        }
    };
}

/// Which Reeds-Shepp heuristic the planner uses (eq. 18).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RsHeuristic {
    /// Eq. 17 summed along the shortest Reeds-Shepp curve (the paper's form).
    Cost,
    /// w1 times the curve's length: admissible, ignores the terrain.
    Length,
}

/// `bytes` as "4.8 GB".
fn gigabytes(bytes: u64) -> String {
    format!("{:.1} GB", bytes as f64 / 1e9)
}

/// What this process may allocate (bytes), and what says so: the
/// physical memory, or less where an rlimit (RLIMIT_AS, RLIMIT_DATA) or
/// the process's cgroup (`memory.max`, systemd's MemoryMax=) limits it.
pub fn memory_budget() -> (u64, String) {
    // SAFETY: sysconf and getrlimit only read the process's limits.
    let pages = unsafe { libc::sysconf(libc::_SC_PHYS_PAGES) };
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    let mut best = (
        u64::try_from(pages)
            .unwrap_or(0)
            .saturating_mul(u64::try_from(page).unwrap_or(0)),
        "the physical memory".to_string(),
    );
    if best.0 == 0 {
        best.0 = u64::MAX;
    }
    for (resource, name) in [
        (libc::RLIMIT_AS, "RLIMIT_AS"),
        (libc::RLIMIT_DATA, "RLIMIT_DATA"),
    ] {
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `r` is a valid rlimit to fill.
        if unsafe { libc::getrlimit(resource, &mut r) } == 0
            && r.rlim_cur != libc::RLIM_INFINITY
            && r.rlim_cur < best.0
        {
            best = (r.rlim_cur, name.to_string());
        }
    }
    let cgroup = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|t| {
            t.lines()
                .find_map(|l| l.strip_prefix("0::").map(str::to_string))
        });
    if let Some(max) = cgroup
        .and_then(|c| std::fs::read_to_string(format!("/sys/fs/cgroup{c}/memory.max")).ok())
        .and_then(|t| t.trim().parse::<u64>().ok())
        && max < best.0
    {
        best = (max, "the cgroup's memory.max".to_string());
    }
    best
}

/// Cells per side of the rolling map at most (`mapping.cells`): its cost map
/// travels in one message of this many squared
/// ([`crate::runtime::messages::COSTMAP_MAX_CELLS`]).
pub const MAPPING_MAX_CELLS: usize = 400;

/// Bytes of one node of the planner's pool, at most (`plan::hybrid_astar`
/// asserts it when it compiles).
pub const PLANNER_NODE_BYTES: usize = 48;
/// Bytes of one entry of the planner's open queue, at most (asserted there too).
pub const PLANNER_QUEUE_ENTRY_BYTES: usize = 16;
/// Entries the planner's open queue reserves at most (it grows beyond if it must).
pub const PLANNER_QUEUE_RESERVE: usize = 1 << 22;

/// Bytes a planner of `max_nodes` (`planner.max_nodes`) reserves for its
/// node pool and its open queue, allocated once when it is made.
pub fn planner_reserved_bytes(max_nodes: usize) -> usize {
    max_nodes.saturating_mul(PLANNER_NODE_BYTES).saturating_add(
        max_nodes
            .min(PLANNER_QUEUE_RESERVE)
            .saturating_mul(PLANNER_QUEUE_ENTRY_BYTES),
    )
}

fn positive(v: &f64) -> bool {
    v.is_finite() && *v > 0.0
}

config_section! {
    /// The robot's geometry and limits (an AgileX Scout 2.0-class skid-steer base).
    pub struct RobotConfig in "robot" {
        /// Wheel diameter d (m): the roughness scale of eq. 4.
        pub wheel_diameter_m: f64 = 0.33, valid if |v| *v > 0.01 && *v < 5.0, "0.01 < d < 5";
        /// Ground clearance (m): a step taller than this is impassable.
        pub ground_clearance_m: f64 = 0.135, valid if |v| *v > 0.0 && *v < 2.0, "0 < clearance < 2";
        /// Steepest slope the robot climbs without tipping (rad; 0.5236 = 30°).
        pub max_slope_rad: f64 = FRAC_PI_6, valid if |v| *v > 0.0 && *v < FRAC_PI_2, "0 < slope < π/2";
        /// Footprint length along the robot's x axis (m).
        pub length_m: f64 = 0.93, valid if |v| *v > 0.0 && *v < 10.0, "0 < length < 10";
        /// Footprint width along the robot's y axis (m).
        pub width_m: f64 = 0.70, valid if |v| *v > 0.0 && *v < 10.0, "0 < width < 10";
    }
}

config_section! {
    /// Terrain features (eq. 3, 4) and their binning into the k² feature states.
    pub struct FeatureConfig in "features" {
        /// Window side N in cells for the plane fit (odd).
        pub window_cells: usize = 5, valid if |n| window_cells_valid(*n), "odd, 3 ≤ N ≤ 51";
        /// Roughness form: "std" (the paper's eq. 4, std about the window mean) or
        /// "plane_residual" (RMS residual about the fitted plane, zero on smooth inclines).
        pub roughness: RoughnessKind = RoughnessKind::Std, valid if |_| true, "\"std\" or \"plane_residual\"";
        /// Number of intervals k per feature; there are k² feature states.
        pub bins: usize = 10, valid if |k| BINS_RANGE.contains(k), "2 ≤ k ≤ 64";
        /// Slope that maps to 1 on the [0, 1] feature scale (rad; 0.7854 = 45°); steeper saturates.
        pub slope_scale_rad: f64 = FRAC_PI_4, valid if positive, "> 0";
        /// Roughness that maps to 1 on the [0, 1] feature scale (dimensionless); rougher saturates.
        pub roughness_scale: f64 = 0.3, valid if positive, "> 0";
        /// Intervals S of the step height (the largest height change to a neighbour) in the
        /// feature state: S·k² states. 1 is the paper's method (no step dimension).
        pub step_bins: usize = 1, valid if |s| (1..=crate::terrain::features::MAX_STEP_BINS).contains(s), "1 ≤ S ≤ 8";
        /// Step height that maps to 1 on the step's [0, 1] scale (m); taller saturates.
        pub step_scale_m: f64 = 0.2, valid if positive, "> 0";
    }
}

config_section! {
    /// The risk cost map (eq. 15, 16) and the hard limits from robot geometry.
    pub struct CostmapConfig in "costmap" {
        /// C_max: cells with cost above it are lethal (eq. 16).
        /// The default is R_max × 1: at the least preferred state a cell is lethal when
        /// γ + ω > 1; at preferred states, and on a geometric map, only the robot's
        /// limits below make cells lethal.
        pub c_max: f64 = 10.0, valid if positive, "> 0";
        /// R_max: the cost factor R⁻¹ of the least preferred feature state, the most
        /// preferred having 1 (eq. 15; see costmap::inverse_preference). inf: exp(max θ − θ).
        /// 10 gave the plans closest to the demonstrations on scenario A, seed 2 (see docs/method.md, cost map).
        pub max_inverse_preference: f64 = 10.0, valid if |v| *v >= 1.0, "≥ 1 (inf allowed)";
        /// Cost of cells whose features are unknown (NaN); inf makes them lethal.
        pub unknown_cost: f64 = 1.0, valid if |v| *v >= 0.0, "≥ 0 (inf allowed)";
        /// Lethal where the slope exceeds robot.max_slope_rad, whatever the reward says.
        pub lethal_slope: bool = true, valid if |_| true, "true or false";
        /// Lethal where the step to a neighbour exceeds robot.ground_clearance_m.
        pub lethal_step: bool = true, valid if |_| true, "true or false";
    }
}

config_section! {
    /// The risk-aware Hybrid A* planner (eq. 17, 18).
    pub struct PlannerConfig in "planner" {
        /// w1 of eq. 17: cost per metre driven.
        pub length_weight: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < w1 ≤ 1e6";
        /// w2 of eq. 17: cost per metre driven per unit of cell cost C (0: distance only,
        /// the "standard" planner of the paper's Table 3).
        pub risk_weight: f64 = 10.0, valid if |v| (0.0..=1e6).contains(v), "0 ≤ w2 ≤ 1e6";
        /// Minimum turning radius of the motion primitives and Reeds-Shepp curves (m).
        pub min_turning_radius_m: f64 = 1.0, valid if |v| *v >= 0.05 && *v <= 100.0, "0.05 ≤ R ≤ 100";
        /// Heading bins of the search (72: 5° each).
        pub headings: usize = 72, valid if |n| (8..=720).contains(n), "8 ≤ n ≤ 720";
        /// Allow reverse motion primitives.
        pub allow_reverse: bool = true, valid if |_| true, "true or false";
        /// Cost of reversing, as a multiple of the same motion forward.
        pub reverse_penalty: f64 = 2.0, valid if |v| *v >= 1.0 && *v <= 100.0, "1 ≤ p ≤ 100";
        /// Cost added at every change between forward and reverse (same unit as w1·m).
        pub direction_change_penalty: f64 = 2.0, valid if |v| (0.0..=1e6).contains(v), "0 ≤ p ≤ 1e6";
        /// Extra cost factor on turning primitives (0: a turn costs what a straight of the
        /// same length costs).
        pub turn_penalty: f64 = 0.05, valid if |v| (0.0..=10.0).contains(v), "0 ≤ p ≤ 10";
        /// Add in-place turn primitives (a skid-steer base can; the paper's planner does not).
        pub in_place_turns: bool = false, valid if |_| true, "true or false";
        /// Cost of an in-place turn per radian of heading change (same unit as w1·m).
        pub in_place_turn_cost_per_rad: f64 = 1.0, valid if |v| (0.0..=1e6).contains(v), "0 ≤ c ≤ 1e6";
        /// Reeds-Shepp heuristic h_rs of eq. 18: "length" (w1 · the shortest curve's
        /// length: admissible) or "cost" (eq. 17 summed along that curve, lethal cells at
        /// C_max: the paper's form, which on the test scenarios expands 4–120× more nodes
        /// and finds 15–28% costlier paths; see docs/performance.md).
        pub rs_heuristic: RsHeuristic = RsHeuristic::Length, valid if |_| true, "\"cost\" or \"length\"";
        /// ε of weighted A*: the search orders nodes by g + ε·h. 1 is plain A* (the
        /// paper's); 1.3 expands 5–50× fewer nodes on the test scenarios' noisy cost maps
        /// for paths 1–6% costlier (at most ε times the best for an admissible h).
        pub heuristic_weight: f64 = 1.3, valid if |v| *v >= 1.0 && *v <= 10.0, "1 ≤ ε ≤ 10";
        /// Analytic expansion: a Reeds-Shepp shot to the goal is accepted when its eq. 17
        /// cost is at most this factor times the node's 2-D heuristic plus the slack below.
        pub shot_cost_ratio: f64 = 1.05, valid if |v| *v >= 1.0 && *v <= 100.0, "1 ≤ r ≤ 100";
        /// Slack of the shot's cost bound, in metres of flat ground (× w1): room for the
        /// manoeuvre a heading change near the goal needs.
        pub shot_slack_m: f64 = 0.5, valid if |v| (0.0..=1e3).contains(v), "0 ≤ s ≤ 1000";
        /// A shot is tried every this many expansions far from the goal, every expansion
        /// within shot_always_within_m of it.
        pub shot_interval: usize = 20, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// Distance to the goal (m) within which a shot is tried at every expansion.
        pub shot_always_within_m: f64 = 3.0, valid if |v| (0.0..=1e3).contains(v), "0 ≤ d ≤ 1000";
        /// The search gives up after this long (ms) and returns its best partial path, flagged.
        pub time_limit_ms: f64 = 1000.0, valid if |v| *v > 0.0 && *v <= 3.6e6, "0 < t ≤ 3.6e6";
        /// Largest number of search nodes (the pool is allocated once at this size).
        pub max_nodes: usize = 1_000_000, valid if |n| (1000..=100_000_000).contains(n), "1e3 ≤ n ≤ 1e8";
        /// Spacing of the poses of a planned path (m).
        pub path_step_m: f64 = 0.1, valid if |v| *v >= 0.005 && *v <= 10.0, "0.005 ≤ s ≤ 10";
        /// Extra margin around the footprint rectangle for collision checks (m).
        pub footprint_margin_m: f64 = 0.05, valid if |v| (0.0..=5.0).contains(v), "0 ≤ m ≤ 5";
    }
}

config_section! {
    /// The MPC path tracker (linear time-varying, ADMM with a cached Riccati step).
    pub struct MpcConfig in "mpc" {
        /// Horizon N (control periods).
        pub horizon: usize = 20, valid if |n| (2..=200).contains(n), "2 ≤ N ≤ 200";
        /// Control period (s).
        pub period_s: f64 = 0.02, valid if |v| *v >= 0.001 && *v <= 1.0, "0.001 ≤ Δt ≤ 1";
        /// Weight on the along-track error (1/m²).
        pub q_along: f64 = 10.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < q ≤ 1e6";
        /// Weight on the cross-track error (1/m²).
        pub q_cross: f64 = 50.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < q ≤ 1e6";
        /// Weight on the heading error (1/rad²).
        pub q_heading: f64 = 10.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < q ≤ 1e6";
        /// Weight on the speed's distance from the reference speed (s²/m²).
        pub r_v: f64 = 0.5, valid if |v| *v > 0.0 && *v <= 1e6, "0 < r ≤ 1e6";
        /// Weight on the turn rate's distance from the reference turn rate (s²/rad²).
        pub r_omega: f64 = 0.2, valid if |v| *v > 0.0 && *v <= 1e6, "0 < r ≤ 1e6";
        /// Weight on the speed's change per control period (s²/m²).
        pub r_dv: f64 = 5.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < r ≤ 1e6";
        /// Weight on the turn rate's change per control period (s²/rad²).
        pub r_domega: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < r ≤ 1e6";
        /// Factor on the state weights at the end of the horizon.
        pub terminal_weight: f64 = 5.0, valid if |v| *v >= 1.0 && *v <= 1e3, "1 ≤ w ≤ 1000";
        /// Speed limit |v| (m/s; the paper's robot: 2).
        pub v_max_m_s: f64 = 2.0, valid if |v| *v > 0.0 && *v <= 20.0, "0 < v ≤ 20";
        /// Turn-rate limit |ω| (rad/s).
        pub omega_max_rad_s: f64 = 1.5, valid if |v| *v > 0.0 && *v <= 20.0, "0 < ω ≤ 20";
        /// Acceleration limit (m/s²): |Δv| ≤ this × period per step.
        pub accel_max_m_s2: f64 = 1.5, valid if |v| *v > 0.0 && *v <= 50.0, "0 < a ≤ 50";
        /// Angular acceleration limit (rad/s²): |Δω| ≤ this × period per step.
        pub angular_accel_max_rad_s2: f64 = 4.0, valid if |v| *v > 0.0 && *v <= 100.0, "0 < α ≤ 100";
        /// ADMM penalty ρ.
        pub rho: f64 = 3.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < ρ ≤ 1e6";
        /// ADMM over-relaxation α (1: none; 1.5–1.8 usually converges faster).
        pub relaxation: f64 = 1.6, valid if |v| *v > 0.0 && *v < 2.0, "0 < α < 2";
        /// Cap on ADMM iterations per solve; reaching it is reported.
        pub max_iterations: usize = 100, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// ADMM stops when primal and dual residuals are below this.
        pub tolerance: f64 = 1e-3, valid if |v| *v > 0.0 && *v <= 1.0, "0 < tol ≤ 1";
    }
}

config_section! {
    /// Path tracking: the reference's speed profile and the run's end.
    pub struct TrackerConfig in "tracker" {
        /// Cruise speed along the path (m/s).
        pub cruise_speed_m_s: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 20.0, "0 < v ≤ 20";
        /// Slow-down on costly ground: the speed is divided by 1 + this × C of the cell.
        pub cost_slowdown: f64 = 1.0, valid if |v| (0.0..=100.0).contains(v), "0 ≤ k ≤ 100";
        /// Acceleration and deceleration of the reference profile (m/s²); it stops at
        /// every change of direction and at the goal.
        pub profile_accel_m_s2: f64 = 0.5, valid if |v| *v > 0.0 && *v <= 20.0, "0 < a ≤ 20";
        /// The reference waits for the robot when the robot's place on the path is more than
        /// this far behind it in time (s) and the robot is farther than goal_tolerance_m
        /// from the reference point.
        pub max_lag_s: f64 = 0.5, valid if |v| *v > 0.0 && *v <= 60.0, "0 < t ≤ 60";
        /// Reached: within this distance of the goal (m) and slower than goal_speed_m_s.
        pub goal_tolerance_m: f64 = 0.1, valid if |v| *v > 0.0 && *v <= 10.0, "0 < d ≤ 10";
        /// Reached also needs the heading within this of the goal's (rad).
        pub goal_heading_tolerance_rad: f64 = 0.15, valid if |v| *v > 0.0 && *v <= 3.2, "0 < θ ≤ 3.2";
        /// Turn rate of the reference through a turn in place (rad/s).
        pub turn_in_place_rate_rad_s: f64 = 0.5, valid if |v| *v > 0.0 && *v <= 20.0, "0 < ω ≤ 20";
        /// Speed below which the robot counts as stopped (m/s).
        pub goal_speed_m_s: f64 = 0.05, valid if |v| *v > 0.0 && *v <= 1.0, "0 < v ≤ 1";
        /// A run fails when it takes longer than the reference's duration plus this (s).
        pub timeout_margin_s: f64 = 15.0, valid if |v| *v > 0.0 && *v <= 3600.0, "0 < t ≤ 3600";
    }
}

config_section! {
    /// The simulated robot: a skid-steer base on the DEM.
    pub struct SimRobotConfig in "sim_robot" {
        /// Integration rate (Hz).
        pub rate_hz: f64 = 200.0, valid if |v| *v >= 100.0 && *v <= 10_000.0, "100 ≤ f ≤ 10000";
        /// First-order lag of the wheel drives (s).
        pub actuator_time_constant_s: f64 = 0.05, valid if |v| *v > 0.0 && *v <= 5.0, "0 < τ ≤ 5";
        /// Physical speed limit (m/s).
        pub max_speed_m_s: f64 = 2.0, valid if |v| *v > 0.0 && *v <= 20.0, "0 < v ≤ 20";
        /// Physical acceleration limit (m/s²).
        pub max_accel_m_s2: f64 = 2.0, valid if |v| *v > 0.0 && *v <= 50.0, "0 < a ≤ 50";
        /// Physical turn-rate limit (rad/s).
        pub max_yaw_rate_rad_s: f64 = 2.0, valid if |v| *v > 0.0 && *v <= 20.0, "0 < ω ≤ 20";
        /// Physical angular acceleration limit (rad/s²).
        pub max_yaw_accel_rad_s2: f64 = 6.0, valid if |v| *v > 0.0 && *v <= 100.0, "0 < α ≤ 100";
        /// Speed lost to slip per radian of ground slope (fraction; 0 = no slip).
        pub slip_per_rad: f64 = 0.2, valid if |v| (0.0..=2.0).contains(v), "0 ≤ s ≤ 2";
        /// Standard deviation of the speed noise, relative to the speed.
        pub speed_noise: f64 = 0.01, valid if |v| (0.0..=1.0).contains(v), "0 ≤ σ ≤ 1";
        /// Standard deviation of the turn-rate noise (rad/s).
        pub yaw_rate_noise_rad_s: f64 = 0.01, valid if |v| (0.0..=1.0).contains(v), "0 ≤ σ ≤ 1";
        /// Distance between front and rear axles (m).
        pub wheelbase_m: f64 = 0.5, valid if |v| *v > 0.0 && *v <= 10.0, "0 < b ≤ 10";
        /// Distance between left and right wheels (m).
        pub track_m: f64 = 0.58, valid if |v| *v > 0.0 && *v <= 10.0, "0 < t ≤ 10";
    }
}

config_section! {
    /// Learning the reward by MCE IRL (eq. 11–14).
    pub struct IrlConfig in "irl" {
        /// Discount λ of the soft value iteration (eq. 14).
        pub discount: f64 = 0.95, valid if |v| *v > 0.0 && *v < 1.0, "0 < λ < 1";
        /// Soft value iteration stops when no log Z(s) changes by more than this.
        pub value_tolerance: f64 = 1e-9, valid if |v| *v > 0.0 && *v <= 1e-3, "0 < tol ≤ 1e-3";
        /// Cap on soft value iteration sweeps per gradient step.
        pub max_value_iterations: usize = 5000, valid if |n| (1..=1_000_000).contains(n), "1 ≤ n ≤ 1e6";
        /// L2 penalty on θ, per visit fraction (keeps unvisited states from drifting to −∞).
        pub l2: f64 = 0.01, valid if |v| (0.0..=100.0).contains(v), "0 ≤ l2 ≤ 100";
        /// Adam step size (nats of θ per step).
        pub learning_rate: f64 = 0.2, valid if |v| *v > 0.0 && *v <= 10.0, "0 < η ≤ 10";
        /// Training stops when the largest |Δθ| of a step is below this (the paper: 1e-4).
        pub convergence: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 1e-2, "0 < ε ≤ 0.01";
        /// Cap on gradient steps; reaching it is reported.
        pub max_iterations: usize = 5000, valid if |n| (1..=1_000_000).contains(n), "1 ≤ n ≤ 1e6";
    }
}

config_section! {
    /// The simulated world's ground-truth risk, used only to judge and to
    /// demonstrate, never given to the learner.
    pub struct GroundTruthConfig in "ground_truth" {
        /// Cost per metre on flat, smooth ground.
        pub base_cost_per_m: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 1e6, "0 < c ≤ 1e6";
        /// Weight of tip-over risk, (slope / robot.max_slope_rad)², per metre.
        pub tip_weight: f64 = 12.0, valid if |v| (0.0..=1e6).contains(v), "0 ≤ w ≤ 1e6";
        /// Weight of wheel-scale roughness, (plane-residual std / wheel diameter) / 0.1, per metre.
        pub roughness_weight: f64 = 6.0, valid if |v| (0.0..=1e6).contains(v), "0 ≤ w ≤ 1e6";
    }
}

config_section! {
    /// The simulated human demonstrator of the test scenarios.
    pub struct DemonstratorConfig in "demonstrator" {
        /// Number of demonstrations per scenario.
        pub demos: usize = 20, valid if |n| (1..=1000).contains(n), "1 ≤ n ≤ 1000";
        /// Boltzmann temperature of each move's choice, in units of true cost
        /// (a 0.1 m move on flat ground costs 0.1; higher: more wandering).
        pub temperature: f64 = 0.03, valid if |v| *v > 0.0 && *v <= 10.0, "0 < T ≤ 10";
        /// Amplitude of each demonstrator's personal cost perturbation (relative, 0 = none).
        pub preference_noise: f64 = 0.3, valid if |v| (0.0..=2.0).contains(v), "0 ≤ a ≤ 2";
        /// Length over which the driven line is smoothed (m).
        pub smoothing_m: f64 = 0.6, valid if |v| (0.0..=5.0).contains(v), "0 ≤ s ≤ 5";
        /// Driving speed (m/s).
        pub speed_m_s: f64 = 1.0, valid if |v| *v > 0.05 && *v <= 5.0, "0.05 < v ≤ 5";
        /// Pose sample rate of the recorded demonstrations (Hz).
        pub sample_rate_hz: f64 = 10.0, valid if |v| (10.0..=1000.0).contains(v), "10 ≤ f ≤ 1000";
    }
}

config_section! {
    /// Sensor-like noise added to generated scenario DEMs.
    pub struct ScenarioConfig in "scenario" {
        /// Standard deviation of the height noise (m).
        pub noise_std_m: f64 = 0.01, valid if |v| (0.0..=0.5).contains(v), "0 ≤ σ ≤ 0.5";
        /// Fraction of cells left unknown (NaN), as a LiDAR leaves gaps.
        pub dropout_fraction: f64 = 0.002, valid if |v| (0.0..0.5).contains(v), "0 ≤ f < 0.5";
    }
}

config_section! {
    /// The MPL baseline of the evaluation (maximum margin planning, Ratliff et al. 2006).
    pub struct MplConfig in "mpl" {
        /// Subgradient step at the first iteration; it decays as 1/√t.
        pub learning_rate: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 100.0, "0 < η ≤ 100";
        /// L2 penalty λ on the weights.
        pub l2: f64 = 0.01, valid if |v| (0.0..=100.0).contains(v), "0 ≤ λ ≤ 100";
        /// Fraction of a cell's cost taken off the cells a demonstration does not cross.
        pub margin: f64 = 0.5, valid if |v| *v > 0.0 && *v < 1.0, "0 < m < 1";
        /// Lowest bias weight (cost per metre of flat, smooth ground).
        pub min_bias: f64 = 0.05, valid if |v| *v > 0.0 && *v <= 100.0, "0 < b ≤ 100";
        /// Converged when the largest |Δw| of an iteration is below this.
        pub convergence: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 1e-2, "0 < ε ≤ 0.01";
        /// Converged also when the objective has improved by less than plateau_tolerance
        /// (relative) over this many iterations: subgradient steps never vanish.
        pub plateau_iterations: usize = 20, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// See plateau_iterations.
        pub plateau_tolerance: f64 = 5e-3, valid if |v| *v > 0.0 && *v <= 0.1, "0 < ε ≤ 0.1";
        /// Cap on iterations; reaching it is reported.
        pub max_iterations: usize = 300, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
    }
}

config_section! {
    /// The IOC baseline of the evaluation (maximum-entropy IOC on the cell grid, Ziebart et al. 2008).
    pub struct IocConfig in "ioc" {
        /// Gradient step at the first iteration; it decays as 1/√t.
        pub learning_rate: f64 = 1.0, valid if |v| *v > 0.0 && *v <= 100.0, "0 < η ≤ 100";
        /// L2 penalty λ on the weights.
        pub l2: f64 = 0.01, valid if |v| (0.0..=100.0).contains(v), "0 ≤ λ ≤ 100";
        /// Lowest bias weight (nats per cell of flat, smooth ground); above ln 8 so that
        /// every partition function on the 8-connected grid is finite.
        pub min_bias: f64 = 2.5, valid if |v| *v > 8f64.ln() && *v <= 100.0, "ln 8 < b ≤ 100";
        /// Converged when the largest |Δw| of an iteration is below this.
        pub convergence: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 1e-2, "0 < ε ≤ 0.01";
        /// Converged also when the objective has improved by less than plateau_tolerance
        /// (relative) over this many iterations.
        pub plateau_iterations: usize = 10, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// See plateau_iterations.
        pub plateau_tolerance: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 0.1, "0 < ε ≤ 0.1";
        /// Cap on iterations; reaching it is reported.
        pub max_iterations: usize = 200, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// Soft value sweeps stop when no value changes by more than this (nats).
        pub value_tolerance: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 1.0, "0 < tol ≤ 1";
        /// Cap on soft value sweeps per demonstration and iteration.
        pub max_value_sweeps: usize = 200, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// Visitation sweeps stop when less than this much probability mass still moves.
        pub mass_tolerance: f64 = 1e-4, valid if |v| *v > 0.0 && *v <= 1.0, "0 < tol ≤ 1";
        /// Cap on visitation sweeps per demonstration and iteration.
        pub max_visit_sweeps: usize = 200, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 1e5";
        /// Each demonstration's passes cover only the cells whose best path through them
        /// costs at most this many nats more than the best path (inf: every cell).
        pub corridor_nats: f64 = 15.0, valid if |v| *v >= 0.0, "0 ≤ m (inf allowed)";
    }
}

config_section! {
    /// `ridgeline eval`: the paper's comparison of the method with the baselines.
    pub struct EvalConfig in "eval" {
        /// Trials (start/goal pairs, each with fresh sensor and robot noise) per scenario.
        pub trials: usize = 30, valid if |n| (1..=10_000).contains(n), "1 ≤ n ≤ 10000";
        /// Demonstrations on scenario A that every method learns from, per set.
        pub demos: usize = 20, valid if |n| (1..=1000).contains(n), "1 ≤ n ≤ 1000";
        /// Independent demonstration sets (demonstrator seeds); every learning method
        /// learns from each, and every trial runs with each set's model.
        pub sets: usize = 10, valid if |n| (1..=1000).contains(n), "1 ≤ n ≤ 1000";
        /// Numbers of demonstrations of the learning curve (fig6.png).
        pub curve_demos: Vec<usize> = vec![1, 5, 10, 15, 20, 25, 30],
            valid if |v| !v.is_empty() && v.iter().all(|n| (1..=1000).contains(n)), "1 to 1000 each, at least one";
        /// Trials per point of the learning curve.
        pub curve_trials: usize = 10, valid if |n| (1..=10_000).contains(n), "1 ≤ n ≤ 10000";
        /// Step intervals S of the "ours+step" variant's feature states (S·k² states;
        /// `[features] step_bins` is the method's own, 1 by default: the paper's).
        pub step_bins: usize = 3, valid if |s| (2..=crate::terrain::features::MAX_STEP_BINS).contains(s), "2 ≤ S ≤ 8";
        /// Start and goal of a user DEM's trials are at least this far apart (m).
        pub test_dem_min_distance_m: f64 = 8.0, valid if |v| *v > 0.0 && *v <= 1e4, "0 < d ≤ 1e4";
    }
}

config_section! {
    /// Elevation mapping (the cost-map updater): LiDAR frames and poses → the
    /// robot-centred DEM, fused per cell in the manner of ANYbotics'
    /// elevation_mapping, then features and cost over what changed.
    pub struct MappingConfig in "mapping" {
        /// Cells per side of the rolling map (square); its cost map travels in one
        /// message of at most MAPPING_MAX_CELLS² cells.
        pub cells: usize = 200, valid if |n| (16..=MAPPING_MAX_CELLS).contains(n), format!("16 ≤ n ≤ {MAPPING_MAX_CELLS}");
        /// Cell side (m).
        pub resolution_m: f64 = 0.1, valid if |v| *v >= 0.01 && *v <= 10.0, "0.01 ≤ r ≤ 10";
        /// The map recentres on the robot (by whole cells) when the robot is this far
        /// from its centre (m); at most a quarter of the map's side.
        pub recenter_distance_m: f64 = 2.0, valid if positive, "> 0";
        /// The LiDAR's position in the base frame: x forward, y left, z up (m).
        pub sensor_position_m: [f64; 3] = [0.2, 0.0, 0.6], valid if |v| v.iter().all(|x| x.abs() <= 10.0), "each within ±10";
        /// The LiDAR's orientation in the base frame: roll, pitch, yaw (rad).
        pub sensor_rpy_rad: [f64; 3] = [0.0, 0.0, 0.0], valid if |v| v.iter().all(|x| x.abs() <= 7.0), "each within ±7";
        /// Returns nearer than this are dropped (m).
        pub min_range_m: f64 = 0.5, valid if |v| *v >= 0.0, "≥ 0";
        /// Returns farther than this are dropped (m).
        pub max_range_m: f64 = 30.0, valid if positive, "> 0";
        /// The robot's own body, a box in the base frame: its lower corner (m).
        pub body_min_m: [f64; 3] = [-0.6, -0.45, -0.2], valid if |v| v.iter().all(|x| x.abs() <= 10.0), "each within ±10";
        /// …and its upper corner (m).
        pub body_max_m: [f64; 3] = [0.6, 0.45, 1.0], valid if |v| v.iter().all(|x| x.abs() <= 10.0), "each within ±10";
        /// Points higher than this above the base (the base frame's z, which tilts with
        /// the robot) are dropped: overhangs and branches the robot passes under are not
        /// ground (the paper's rule; m).
        pub max_height_above_base_m: f64 = 1.0, valid if positive, "> 0";
        /// Range noise σ = range_noise_m + range_noise_per_m × range, taken wholly as
        /// height noise (m, m per m).
        pub range_noise_m: f64 = 0.02, valid if |v| v.is_finite() && *v > 0.0, "finite, > 0";
        pub range_noise_per_m: f64 = 0.001, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// Add the pose's position variance (from the INS) to each measurement's.
        pub use_pose_variance: bool = true, valid if |_| true, "true or false";
        /// A measurement farther from the cell's estimate than this many standard
        /// deviations (of both together) is not fused: above, it replaces the estimate
        /// (something new is there); below, see below_gate_variance_m2.
        pub mahalanobis_gate: f64 = 3.0, valid if positive, "> 0";
        /// A measurement below the gate from a later frame than the cell's last update
        /// adds this to the cell's variance (m²), so that ground under something that
        /// left is taken after a few frames; within one frame it is ignored.
        pub below_gate_variance_m2: f64 = 0.0025, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// Variance growth of every estimate per second (m²/s): the map forgets.
        pub variance_growth_m2_s: f64 = 1e-4, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// Poses older or newer than the nearest INS pose by more than this are not
        /// extrapolated: such points are dropped (ms).
        pub pose_tolerance_ms: f64 = 50.0, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// Nor is a pose interpolated between two INS poses further apart than this (ms):
        /// across a dropout the robot's motion is unknown.
        pub pose_max_gap_ms: f64 = 500.0, valid if |v| v.is_finite() && *v > 0.0, "finite, > 0";
    }
}

config_section! {
    /// The supervisor of the control loop: watchdogs and the safe stop.
    pub struct SupervisorConfig in "supervisor" {
        /// A pose older than this stops autonomy (ms).
        pub pose_timeout_ms: f64 = 100.0, valid if positive, "> 0";
        /// A LiDAR frame older than this stops autonomy (ms).
        pub lidar_timeout_ms: f64 = 300.0, valid if positive, "> 0";
        /// A cost map older than this stops autonomy (ms).
        pub costmap_timeout_ms: f64 = 1000.0, valid if positive, "> 0";
        /// A path older than this stops autonomy (ms).
        pub path_timeout_ms: f64 = 2000.0, valid if positive, "> 0";
        /// Deceleration of the safe stop (m/s²).
        pub stop_decel_m_s2: f64 = 1.0, valid if positive, "> 0";
        /// Turn-rate deceleration of the safe stop (rad/s²).
        pub stop_yaw_decel_rad_s2: f64 = 2.0, valid if positive, "> 0";
        /// A new goal starts autonomy if the watchdogs allow it within this long of
        /// its first path (s); refused for longer, it needs a resume (a goal never
        /// starts the robot by itself much later).
        pub goal_offer_s: f64 = 2.0, valid if |v| v.is_finite() && *v >= 0.0 && *v <= 60.0, "0 ≤ t ≤ 60";
        /// Healthy ticks in a row after a CAN write failure before the fault clears
        /// to standby.
        pub fault_clear_ticks: u32 = 50, valid if |n| (1..=100_000).contains(n), "1 ≤ n ≤ 100000";
        /// Teleop input older than this, or its dead-man released, is a safe stop (ms).
        pub teleop_timeout_ms: f64 = 200.0, valid if |v| v.is_finite() && *v > 0.0 && *v <= 1000.0, "0 < t ≤ 1000";
        /// Teleop speed limit (m/s).
        pub teleop_v_max_m_s: f64 = 1.0, valid if |v| v.is_finite() && *v > 0.0 && *v <= 3.0, "0 < v ≤ 3";
        /// Teleop turn-rate limit (rad/s).
        pub teleop_omega_max_rad_s: f64 = 1.0, valid if |v| v.is_finite() && *v > 0.0 && *v <= 5.0, "0 < ω ≤ 5";
        /// Teleop acceleration limit (m/s²).
        pub teleop_accel_m_s2: f64 = 0.5, valid if |v| v.is_finite() && *v > 0.0 && *v <= 10.0, "0 < a ≤ 10";
        /// Teleop turn-rate acceleration limit (rad/s²).
        pub teleop_yaw_accel_rad_s2: f64 = 1.5, valid if |v| v.is_finite() && *v > 0.0 && *v <= 20.0, "0 < α ≤ 20";
    }
}

config_section! {
    /// The planner thread of the firmware: when to plan again, and goals beyond
    /// the rolling map.
    pub struct ReplanConfig in "replan" {
        /// Plan again when the robot is farther than this from its path (m).
        pub stray_m: f64 = 0.5, valid if |v| v.is_finite() && *v > 0.0, "finite, > 0";
        /// Plan again when the rest of the path costs this many times what it cost
        /// when planned, on a newer cost map (or crosses a lethal cell).
        pub costlier_ratio: f64 = 1.3, valid if |v| v.is_finite() && *v > 1.0, "finite, > 1";
        /// Hysteresis: a new route replaces the current one only if it costs at most
        /// this fraction of the current route's rest, both on the same map (a lethal
        /// current route is always replaced).
        pub adopt_fraction: f64 = 0.85, valid if |v| *v > 0.0 && *v <= 1.0, "0 < f ≤ 1";
        /// At least this long between two plans for the same goal (s).
        pub min_interval_s: f64 = 1.0, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// A goal beyond the rolling map is approached through an intermediate goal
        /// this far inside the map's edge, on the line toward the goal (m).
        pub edge_margin_m: f64 = 1.5, valid if |v| v.is_finite() && *v >= 0.0, "finite, ≥ 0";
        /// …planned again toward the goal when the robot is this close to the
        /// intermediate goal (m).
        pub intermediate_replan_m: f64 = 3.0, valid if |v| v.is_finite() && *v > 0.0, "finite, > 0";
    }
}

config_section! {
    /// The firmware process on the robot (`ridgeline run --config`): its devices,
    /// its bus, and the control thread's real-time settings.
    pub struct RuntimeConfig in "runtime" {
        /// The Ouster's sensor metadata (JSON from its HTTP API, `/api/v1/sensor/metadata`).
        pub lidar_metadata: String = "/etc/ridgeline/lidar-metadata.json".into(), valid if |s| !s.is_empty(), "a path";
        /// Address the LiDAR's UDP packets arrive on (the sensor's udp_dest and udp_port_lidar).
        pub lidar_udp: String = "0.0.0.0:7502".into(), valid if |s| s.parse::<std::net::SocketAddr>().is_ok(), "an address:port";
        /// Receive buffer asked of the kernel for the LiDAR socket (bytes).
        pub lidar_socket_buffer_bytes: usize = 8 << 20, valid if |n| (1 << 16..=1 << 30).contains(n), "64 KiB to 1 GiB";
        /// The INS's serial port and baud rate.
        pub ins_port: String = "/dev/ttyUSB0".into(), valid if |s| !s.is_empty(), "a path";
        pub ins_baud: u32 = 115_200, valid if |n| (9600..=4_000_000).contains(n), "9600 to 4000000";
        /// The ENU frame's datum: latitude, longitude (deg), ellipsoidal height (m);
        /// empty: the INS's first valid fix.
        pub ins_datum: Vec<f64> = Vec::new(), valid if |v| v.is_empty() || (v.len() == 3 && v.iter().all(|x| x.is_finite()) && v[0].abs() <= 90.0 && v[1].abs() <= 180.0), "empty or [lat°, lon°, h m]";
        /// The chassis's CAN interface (500 kbit/s, set up by systemd-networkd).
        pub can_interface: String = "can0".into(), valid if |s| !s.is_empty() && s.len() < 16, "an interface name";
        /// The learned reward (from `ridgeline train`); empty: the geometric cost.
        pub reward: String = String::new(), valid if |_| true, "a path or empty";
        /// Prefix of the bus's shared-memory objects, and where iceoryx2 keeps its
        /// records (empty: its default; the unit sets its RuntimeDirectory).
        pub bus_prefix: String = "ridgeline_".into(), valid if |s| !s.is_empty() && s.len() <= 32 && !s.starts_with("rl") && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_'), "1 to 32 of [A-Za-z0-9_], not starting with rl (the simulations' own)";
        pub bus_root: String = String::new(), valid if |_| true, "a directory or empty";
        /// SCHED_FIFO priority of the control thread, 1 to 99; 0: the normal scheduler.
        pub rt_priority: u32 = 0, valid if |n| *n <= 99, "0 to 99";
        /// Lock the process's memory (mlockall) so that no page fault stalls the loop.
        pub lock_memory: bool = false, valid if |_| true, "true or false";
        /// Pin the control thread to this CPU; -1: not pinned.
        pub control_cpu: i32 = -1, valid if |n| *n >= -1 && *n < 1024, "-1 to 1023";
        /// Give up on a run whose goal is not reached in this long (s; `run --sim`).
        pub sim_timeout_s: f64 = 180.0, valid if |v| v.is_finite() && *v > 0.0, "finite, > 0";
    }
}

/// Whether `name` may name a demonstration set: a plain folder name of 1 to
/// 64 letters, digits, `-` and `_` (`recording.set`, teleop's set).
pub fn valid_set_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Cells a recording set's merged DEM may have (a 400 m square at 0.1 m):
/// bounds `recording.extent_m` here and every merge of a drive into a set.
pub const RECORDING_MAX_CELLS: usize = 4000 * 4000;

config_section! {
    /// Demonstrations recorded while driving by hand (`r` in `ridgeline teleop`).
    pub struct RecordingConfig in "recording" {
        /// Where the demonstration sets are: one folder per set.
        pub folder: String = "/var/lib/ridgeline/demos".into(), valid if |s| !s.is_empty(), "a path";
        /// The set recordings go into when teleop names none.
        pub set: String = "demos".into(), valid if |s| valid_set_name(s), "letters, digits, - and _";
        /// Poses closer together than this are not written (s; 0.1 or less: at least 10 Hz).
        pub min_interval_s: f64 = 0.05, valid if |v| v.is_finite() && *v >= 0.0 && *v <= 0.1, "0 to 0.1";
        /// Side of the square around the robot a recording's map may cover (m).
        pub extent_m: f64 = 200.0, valid if |v| v.is_finite() && *v >= 20.0 && *v <= 1000.0, "20 to 1000";
    }
}

config_section! {
    /// The flight recorder (docs/runtime.md): every bus message and the
    /// decimated LiDAR cloud into MCAP files. `ridgeline run --record FILE`
    /// records one run whatever this says.
    pub struct RecorderConfig in "recorder" {
        /// Record every run of the firmware on the robot (`ridgeline run --config`)
        /// into `folder` (the shipped systemd/ridgeline.toml turns it on).
        pub enabled: bool = false, valid if |_| true, "true or false";
        /// Where the service's recordings go: `flight-<UTC time>.mcap`, one per
        /// rotation.
        pub folder: String = "/var/lib/ridgeline/flight".into(), valid if |s| !s.is_empty(), "a path";
        /// A new file when the current one holds this many MiB of messages (before
        /// compression)…
        pub max_file_mb: u64 = 1024, valid if |n| (1..=1_000_000).contains(n), "1 to 1000000";
        /// …or is this old (s).
        pub max_file_s: f64 = 3600.0, valid if |v| v.is_finite() && *v >= 10.0 && *v <= 86_400.0, "10 to 86400";
        /// The folder's recordings are kept under this many MiB: the oldest of
        /// the recorder's own files (`flight-*.mcap`) are removed first.
        pub max_total_mb: u64 = 20_480, valid if |n| (1..=100_000_000).contains(n), "1 to 1e8";
        /// LiDAR clouds recorded per second (0: none; the frames come at 10 Hz).
        pub lidar_cloud_hz: f64 = 2.0, valid if |v| v.is_finite() && (0.0..=20.0).contains(v), "0 to 20";
        /// Every this many points of a recorded cloud are kept.
        pub lidar_cloud_stride: usize = 4, valid if |n| (1..=64).contains(n), "1 to 64";
        /// Messages waiting for the writer hold at most this many MiB; what does
        /// not fit is dropped and counted (the firmware never waits for it).
        pub queue_mb: usize = 64, valid if |n| (1..=4096).contains(n), "1 to 4096";
    }
}

config_section! {
    /// `ridgeline view`: the firmware's bus served to Foxglove over its
    /// WebSocket protocol, from a process of its own that only subscribes.
    pub struct ViewConfig in "view" {
        /// The address it listens on (`--bind`): this machine only by default.
        /// Another (0.0.0.0: every interface) shows the robot's map, plan, pose
        /// and state to whoever reaches the port; it never takes commands.
        pub bind: String = "127.0.0.1".into(), valid if |s| s.parse::<std::net::IpAddr>().is_ok(), "an IP address";
        /// Its TCP port (`--port`; Foxglove's default; 0: any free one, said at
        /// start).
        pub port: u16 = 8765, valid if |_| true, "0 to 65535";
        /// LiDAR clouds served per second (0: none; the frames come at 10 Hz).
        pub lidar_cloud_hz: f64 = 2.0, valid if |v| v.is_finite() && (0.0..=10.0).contains(v), "0 to 10";
        /// Every this many points of a served cloud are kept.
        pub lidar_cloud_stride: usize = 4, valid if |n| (1..=64).contains(n), "1 to 64";
        /// Messages queued for one client; beyond, its oldest are dropped, so a
        /// client that never reads costs the viewer this many messages at most.
        pub client_queue: usize = 64, valid if |n| (8..=65_536).contains(n), "8 to 65536";
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub robot: RobotConfig,
    pub features: FeatureConfig,
    pub costmap: CostmapConfig,
    pub planner: PlannerConfig,
    pub mpc: MpcConfig,
    pub tracker: TrackerConfig,
    pub sim_robot: SimRobotConfig,
    pub irl: IrlConfig,
    pub ground_truth: GroundTruthConfig,
    pub demonstrator: DemonstratorConfig,
    pub scenario: ScenarioConfig,
    pub mpl: MplConfig,
    pub ioc: IocConfig,
    pub eval: EvalConfig,
    pub mapping: MappingConfig,
    pub supervisor: SupervisorConfig,
    pub replan: ReplanConfig,
    pub runtime: RuntimeConfig,
    pub recording: RecordingConfig,
    pub recorder: RecorderConfig,
    pub view: ViewConfig,
}

impl Config {
    /// Load and validate a TOML file; keys left out take their defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|cause| ConfigError::Read {
            path: p.clone(),
            cause,
        })?;
        Self::parse(&text, &p)
    }

    /// Parse and validate TOML text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate(path)?;
        Ok(config)
    }

    /// Load `path` if given, else the defaults.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ConfigError> {
        path.map_or_else(|| Ok(Self::default()), Self::load)
    }

    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        self.robot.validate(path)?;
        self.features.validate(path)?;
        self.costmap.validate(path)?;
        self.planner.validate(path)?;
        self.mpc.validate(path)?;
        self.tracker.validate(path)?;
        self.sim_robot.validate(path)?;
        self.irl.validate(path)?;
        self.ground_truth.validate(path)?;
        self.demonstrator.validate(path)?;
        self.scenario.validate(path)?;
        self.mpl.validate(path)?;
        self.ioc.validate(path)?;
        self.eval.validate(path)?;
        self.mapping.validate(path)?;
        self.supervisor.validate(path)?;
        self.replan.validate(path)?;
        self.runtime.validate(path)?;
        self.recording.validate(path)?;
        self.recorder.validate(path)?;
        self.view.validate(path)?;
        let m = &self.mapping;
        let side = m.cells as f64 * m.resolution_m;
        let out_of_range = |key: &str, value: String, expected: String| ConfigError::OutOfRange {
            path: path.to_string(),
            key: format!("mapping.{key}"),
            value,
            expected,
        };
        let r = &self.recording;
        let cells = (r.extent_m / m.resolution_m).ceil();
        if cells * cells > RECORDING_MAX_CELLS as f64 {
            return Err(ConfigError::OutOfRange {
                path: path.to_string(),
                key: "recording.extent_m".into(),
                value: r.extent_m.to_string(),
                expected: format!(
                    "at most {} m at mapping.resolution_m = {} (a recording's map of at most {} cells)",
                    (RECORDING_MAX_CELLS as f64).sqrt() * m.resolution_m,
                    m.resolution_m,
                    RECORDING_MAX_CELLS
                ),
            });
        }
        self.check_memory(path, memory_budget())?;
        if m.recenter_distance_m > side / 4.0 {
            return Err(out_of_range(
                "recenter_distance_m",
                m.recenter_distance_m.to_string(),
                format!("at most a quarter of the map's side ({side} m / 4)"),
            ));
        }
        if m.min_range_m >= m.max_range_m {
            return Err(out_of_range(
                "min_range_m",
                m.min_range_m.to_string(),
                format!("below mapping.max_range_m = {}", m.max_range_m),
            ));
        }
        if (0..3).any(|k| m.body_min_m[k] >= m.body_max_m[k]) {
            return Err(out_of_range(
                "body_min_m",
                format!("{:?}", m.body_min_m),
                format!(
                    "below mapping.body_max_m = {:?} on every axis",
                    m.body_max_m
                ),
            ));
        }
        Ok(())
    }

    /// Refuse what the configuration makes a process allocate at once
    /// beyond half of `budget` (bytes this process may allocate, and what
    /// says so: [`memory_budget`]), naming the key and the memory it takes.
    pub fn check_memory(&self, path: &str, budget: (u64, String)) -> Result<(), ConfigError> {
        let (limit, source) = budget;
        let share = limit / 2;
        let bytes = |n: usize| planner_reserved_bytes(n) as u64;
        let n = self.planner.max_nodes;
        if bytes(n) <= share {
            return Ok(());
        }
        // The most nodes within the share.
        let (mut lo, mut hi) = (0usize, n);
        while lo < hi {
            let mid = lo + (hi - lo).div_ceil(2);
            if bytes(mid) <= share {
                lo = mid
            } else {
                hi = mid - 1
            }
        }
        Err(ConfigError::OutOfRange {
            path: path.to_string(),
            key: "planner.max_nodes".into(),
            value: n.to_string(),
            expected: format!(
                "its node pool would take {}, more than half of the {} this process may allocate ({source}); at most {lo}",
                gigabytes(bytes(n)),
                gigabytes(limit)
            ),
        })
    }

    /// The documented default configuration file.
    pub fn documented_default() -> String {
        let d = Self::default();
        let mut out = String::from(
            "# Ridgeline configuration (/etc/ridgeline/ridgeline.toml on the robot).\n\
             # Every key is optional; a key left out takes the value shown here.\n\
             # Units are SI and part of each key's name or doc.\n\n",
        );
        d.robot.write_documented(&mut out);
        d.features.write_documented(&mut out);
        d.costmap.write_documented(&mut out);
        d.planner.write_documented(&mut out);
        d.mpc.write_documented(&mut out);
        d.tracker.write_documented(&mut out);
        d.sim_robot.write_documented(&mut out);
        d.irl.write_documented(&mut out);
        d.ground_truth.write_documented(&mut out);
        d.demonstrator.write_documented(&mut out);
        d.scenario.write_documented(&mut out);
        d.mpl.write_documented(&mut out);
        d.ioc.write_documented(&mut out);
        d.eval.write_documented(&mut out);
        d.mapping.write_documented(&mut out);
        d.supervisor.write_documented(&mut out);
        d.replan.write_documented(&mut out);
        d.runtime.write_documented(&mut out);
        d.recording.write_documented(&mut out);
        d.recorder.write_documented(&mut out);
        d.view.write_documented(&mut out);
        out
    }

    /// What the feature computation needs from the configuration.
    pub fn feature_params(&self) -> FeatureParams {
        FeatureParams {
            window_cells: self.features.window_cells,
            wheel_diameter_m: self.robot.wheel_diameter_m,
            roughness: self.features.roughness,
        }
    }

    /// How features are cut into feature states.
    pub fn feature_bins(&self) -> FeatureBins {
        FeatureBins {
            bins: self.features.bins,
            slope_scale_rad: self.features.slope_scale_rad,
            roughness_scale: self.features.roughness_scale,
            step_bins: self.features.step_bins,
            step_scale_m: self.features.step_scale_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_default_parses_back_to_the_default() {
        let text = Config::documented_default();
        assert!(text.contains("wheel_diameter_m = 0.33"));
        assert!(text.contains("# Wheel diameter d (m)"));
        assert!(text.contains("roughness = \"std\""));
        assert_eq!(
            Config::parse(&text, "default.toml").unwrap(),
            Config::default()
        );
    }

    #[test]
    fn partial_file_keeps_other_defaults() {
        let c = Config::parse("[features]\nwindow_cells = 7\n", "x.toml").unwrap();
        assert_eq!(c.features.window_cells, 7);
        assert_eq!(c.features.bins, 10);
        assert_eq!(c.robot, RobotConfig::default());
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_key() {
        let err = Config::parse("[features]\nwindow_size = 7\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("window_size") && err.contains("x.toml"),
            "{err}"
        );
        let err = Config::parse("[robots]\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("robots"), "{err}");
        let err = Config::parse("[features]\nwindow_cells = 4\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("features.window_cells") && err.contains("odd"),
            "{err}"
        );
        let err = Config::parse("[robot]\nmax_slope_rad = nan\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("robot.max_slope_rad"), "{err}");
        let err = Config::parse("[features]\nroughness = \"rms\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("rms") && err.contains("plane_residual"),
            "{err}"
        );
        let err = Config::parse("[costmap]\nc_max = \"one\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("c_max"), "{err}");
        let c = Config::parse("[costmap]\nunknown_cost = inf\n", "x.toml").unwrap();
        assert!(c.costmap.unknown_cost.is_infinite());
    }
}
