//! Generated test terrain, laid out like the paper's experiments:
//!
//! * **A** (training): a 2 m hill whose front face (towards the start) is too
//!   steep to climb and whose sides are gentler, with rough patches; start on
//!   one side, goal beyond it.
//! * **B** (generalisation): uneven ground of random mounds, 0–1.5 m, rough
//!   patches, a different layout for every seed.
//! * **C** (urban): nearly flat ground with a small slope and a curb taller
//!   than the ground clearance, crossable only at two ramps.
//!
//! Every scenario is 20 m × 20 m at 0.1 m and is generated from a seed: the
//! same seed gives the same bytes. The noise-free surface is kept as the
//! ground truth; the DEM handed to the learner adds sensor-like noise and
//! dropouts.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::noise::ValueNoise;
use crate::config::Config;
use crate::domain::{Region, ScenarioName};
use crate::plan::{Pose, wrap_angle};
use crate::terrain::{Grid, GridGeometry};

/// Cells per side of every scenario.
pub const SCENARIO_CELLS: usize = 200;
/// Cell side of every scenario (m).
pub const SCENARIO_RESOLUTION_M: f64 = 0.1;

/// A generated scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: ScenarioName,
    pub seed: u64,
    /// The true, noise-free surface (m).
    pub truth: Grid<f64>,
    /// What a LiDAR map would show: truth + noise, with unknown (NaN) gaps.
    pub dem: Grid<f64>,
    pub start: Region,
    pub goal: Region,
}

fn geometry() -> GridGeometry {
    GridGeometry::new(
        SCENARIO_CELLS,
        SCENARIO_CELLS,
        SCENARIO_RESOLUTION_M,
        [0.0, 0.0],
    )
    .expect("constant geometry is valid")
}

/// Generate scenario `name` from `seed`.
pub fn generate(name: ScenarioName, seed: u64, config: &Config) -> Scenario {
    // One stream per purpose so that changing the noise settings does not move the terrain.
    let mut terrain_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7e77_a1e5);
    let g = geometry();
    let extent = g.size_m()[0];
    let (surface, start, goal): Layout = match name {
        ScenarioName::A => hill(&mut terrain_rng, extent),
        ScenarioName::B => mounds(&mut terrain_rng, extent),
        ScenarioName::C => urban(&mut terrain_rng, extent),
    };
    let truth_data = (0..g.len())
        .map(|i| {
            let [x, y] = g.cell_center(g.cell_at(i));
            surface(x, y)
        })
        .collect();
    let truth = Grid::from_vec(g, truth_data).expect("sized by geometry");

    let dem = sensed(&truth, seed, config);
    Scenario {
        name,
        seed,
        truth,
        dem,
        start,
        goal,
    }
}

/// What a LiDAR map of `truth` shows: Gaussian height noise of
/// `scenario.noise_std_m` and `scenario.dropout_fraction` of the cells left
/// unknown (NaN), drawn from `seed`. Unknown cells of `truth` stay unknown.
/// A scenario's DEM is this with the scenario's seed; the evaluation draws
/// fresh noise per trial with other seeds.
pub fn sensed(truth: &Grid<f64>, seed: u64, config: &Config) -> Grid<f64> {
    let mut sensor_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e05_0a15);
    let noise = config.scenario.noise_std_m;
    let dropout = config.scenario.dropout_fraction;
    truth.map(|&z| {
        // Box–Muller; both draws are taken for every cell so the stream stays aligned.
        let (u1, u2): (f64, f64) = (
            sensor_rng.random_range(f64::EPSILON..1.0),
            sensor_rng.random(),
        );
        let gauss = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        let drop = sensor_rng.random_bool(dropout);
        if drop { f64::NAN } else { z + noise * gauss }
    })
}

/// Smooth bump of unit height: a raised cosine of radius 1, zero beyond.
fn bump(r: f64) -> f64 {
    if r >= 1.0 {
        0.0
    } else {
        0.5 * (1.0 + (std::f64::consts::PI * r).cos())
    }
}

/// Fine bumps of amplitude `amp_m` inside a disc, fading out at its edge.
struct RoughPatch {
    fine: ValueNoise,
    center_m: [f64; 2],
    radius_m: f64,
    amp_m: f64,
}

impl RoughPatch {
    fn new(
        rng: &mut ChaCha8Rng,
        extent: f64,
        center_m: [f64; 2],
        radius_m: f64,
        amp_m: f64,
    ) -> Self {
        Self {
            fine: ValueNoise::new(rng, extent, 0.25),
            center_m,
            radius_m,
            amp_m,
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let r = (x - self.center_m[0]).hypot(y - self.center_m[1]) / self.radius_m;
        let fade = (1.0 - r).clamp(0.0, 0.2) / 0.2;
        self.amp_m * fade * self.fine.at(x, y)
    }
}

type Layout = (Box<dyn Fn(f64, f64) -> f64>, Region, Region);

fn hill(rng: &mut ChaCha8Rng, extent: f64) -> Layout {
    let undulation = ValueNoise::new(rng, extent, 4.0);
    let cx = 10.0 + rng.random_range(-0.5..0.5);
    let cy = 10.0 + rng.random_range(-0.5..0.5);
    let height = 1.75;
    // Radii of the raised cosine: short towards the start (steep front face,
    // ≈ 45°), long behind and to the sides (≈ 15–20°).
    let (front, back, side) = (2.2, 5.5, 5.5);
    let patches: Vec<_> = [
        [cx - 1.0, cy + 6.8],
        [cx + 4.5, cy - 6.0],
        [4.5, cy - 5.5 + rng.random_range(-1.0..1.0)],
    ]
    .into_iter()
    .map(|c| RoughPatch::new(rng, extent, c, 2.0, 0.07))
    .collect();
    let surface = move |x: f64, y: f64| {
        let dx = x - cx;
        let dy = y - cy;
        let rx = if dx < 0.0 { dx / front } else { dx / back };
        let r = rx.hypot(dy / side);
        let rough: f64 = patches.iter().map(|p| p.at(x, y)).sum();
        0.15 + height * bump(r) + 0.05 * undulation.at(x, y) + rough
    };
    let start = Region {
        center_m: [2.5, cy],
        radius_m: 1.0,
    };
    let goal = Region {
        center_m: [17.5, cy],
        radius_m: 1.0,
    };
    (Box::new(surface), start, goal)
}

fn mounds(rng: &mut ChaCha8Rng, extent: f64) -> Layout {
    let undulation = ValueNoise::new(rng, extent, 3.0);
    let mounds: Vec<([f64; 2], f64, f64)> = (0..9)
        .map(|_| {
            (
                [rng.random_range(3.0..17.0), rng.random_range(3.0..17.0)],
                rng.random_range(1.5..3.5),
                rng.random_range(0.4..1.0),
            )
        })
        .collect();
    let patches: Vec<_> = (0..4)
        .map(|_| {
            let c = [rng.random_range(4.0..16.0), rng.random_range(4.0..16.0)];
            let radius = rng.random_range(1.2..2.2);
            RoughPatch::new(rng, extent, c, radius, 0.06)
        })
        .collect();
    let raw = move |x: f64, y: f64| {
        let m: f64 = mounds
            .iter()
            .map(|(c, r, h)| h * bump((x - c[0]).hypot(y - c[1]) / r))
            .sum();
        let rough: f64 = patches.iter().map(|p| p.at(x, y)).sum();
        m + 0.15 * undulation.at(x, y) + rough
    };
    // Scale into 0–1.5 m over the map.
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let g = geometry();
    for i in 0..g.len() {
        let [x, y] = g.cell_center(g.cell_at(i));
        let z = raw(x, y);
        lo = lo.min(z);
        hi = hi.max(z);
    }
    let scale = if hi > lo { 1.5 / (hi - lo) } else { 1.0 };
    let surface = move |x: f64, y: f64| (raw(x, y) - lo) * scale;
    let start = Region {
        center_m: [2.0, 2.0],
        radius_m: 1.0,
    };
    let goal = Region {
        center_m: [18.0, 18.0],
        radius_m: 1.0,
    };
    (Box::new(surface), start, goal)
}

/// Height of the curb above the road (m), taller than the default ground clearance.
pub const CURB_HEIGHT_M: f64 = 0.18;

fn urban(rng: &mut ChaCha8Rng, extent: f64) -> Layout {
    let texture = ValueNoise::new(rng, extent, 1.0);
    let curb_y = 10.0 + rng.random_range(-1.0..1.0);
    // Two ramps, each 1.6 m wide, where the curb is lowered over 1.2 m of run (≈ 8.5°).
    let ramps = [rng.random_range(2.5..6.0), rng.random_range(13.0..16.5)];
    let (ramp_width, ramp_run) = (1.6, 1.2);
    let planter = [rng.random_range(8.0..12.0), curb_y + 4.0];
    let surface = move |x: f64, y: f64| {
        let road = 0.01 + 0.02 * x + 0.004 * texture.at(x, y);
        let on_ramp = ramps.iter().any(|&rx| (x - rx).abs() <= ramp_width / 2.0);
        let curb = if on_ramp {
            CURB_HEIGHT_M * ((y - (curb_y - ramp_run)) / ramp_run).clamp(0.0, 1.0)
        } else if y >= curb_y {
            CURB_HEIGHT_M
        } else {
            0.0
        };
        let box_h = if (x - planter[0]).abs() < 1.0 && (y - planter[1]).abs() < 0.6 {
            0.45
        } else {
            0.0
        };
        road + curb + box_h
    };
    let start = Region {
        center_m: [10.0, curb_y - 6.0],
        radius_m: 1.0,
    };
    let goal = Region {
        center_m: [10.0, curb_y + 6.5],
        radius_m: 1.0,
    };
    (Box::new(surface), start, goal)
}

/// `n` start/goal pose pairs drawn around the scenario's start and goal
/// regions (uniform in each disc, headings toward the goal ± 45°), keeping
/// only pairs `valid` accepts (say, both poses collision-free). Deterministic
/// for a seed; fewer than `n` if 1000·n draws do not find them.
pub fn query_pairs(
    scenario: &Scenario,
    n: usize,
    seed: u64,
    mut valid: impl FnMut(Pose, Pose) -> bool,
) -> Vec<(Pose, Pose)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9a1e_5eed);
    let in_disc = |rng: &mut ChaCha8Rng, r: &Region| {
        let radius = r.radius_m * rng.random::<f64>().sqrt();
        let angle = rng.random_range(0.0..std::f64::consts::TAU);
        [
            r.center_m[0] + radius * angle.cos(),
            r.center_m[1] + radius * angle.sin(),
        ]
    };
    let mut pairs = Vec::with_capacity(n);
    for _ in 0..n.saturating_mul(1000) {
        if pairs.len() == n {
            break;
        }
        let a = in_disc(&mut rng, &scenario.start);
        let b = in_disc(&mut rng, &scenario.goal);
        let bearing = (b[1] - a[1]).atan2(b[0] - a[0]);
        let spread = std::f64::consts::FRAC_PI_4;
        let start = Pose::new(
            a[0],
            a[1],
            wrap_angle(bearing + rng.random_range(-spread..spread)),
        );
        let goal = Pose::new(
            b[0],
            b[1],
            wrap_angle(bearing + rng.random_range(-spread..spread)),
        );
        if valid(start, goal) {
            pairs.push((start, goal));
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_bytes_other_seed_other_terrain() {
        let c = Config::default();
        for name in [ScenarioName::A, ScenarioName::B, ScenarioName::C] {
            let a = generate(name, 3, &c);
            let b = generate(name, 3, &c);
            let bits = |g: &Grid<f64>| g.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.dem), bits(&b.dem));
            assert_ne!(bits(&a.dem), bits(&generate(name, 4, &c).dem));
        }
    }

    #[test]
    fn elevations_are_in_the_stated_ranges() {
        let c = Config::default();
        let range = |g: &Grid<f64>| {
            g.data()
                .iter()
                .filter(|v| !v.is_nan())
                .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)))
        };
        for seed in 0..4 {
            let (lo, hi) = range(&generate(ScenarioName::A, seed, &c).truth);
            assert!(lo >= 0.0 && hi <= 2.0 && hi > 1.7, "A: {lo}..{hi}");
            let (lo, hi) = range(&generate(ScenarioName::B, seed, &c).truth);
            assert!(lo >= 0.0 && hi <= 1.5 + 1e-9 && hi > 1.0, "B: {lo}..{hi}");
            let (lo, hi) = range(&generate(ScenarioName::C, seed, &c).truth);
            assert!(lo >= 0.0 && hi < 1.0, "C: {lo}..{hi}");
        }
    }
}
