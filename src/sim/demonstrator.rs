//! A simulated human demonstrator. There are no human drives on the machines
//! that build Ridgeline, so the tests make their own, as the paper's operators
//! did: drive from a start region to a goal region preferring low true risk,
//! with human-like variability.
//!
//! Each drive (1) perturbs the true cost with a smooth personal preference
//! field, so different drivers take different but sensible routes; (2) takes
//! the cost-to-go of that field (Dijkstra from the goal) and walks from the
//! start choosing each 8-neighbour move from a Boltzmann policy
//! π(n) ∝ exp(−(step + cost-to-go(n))/T); (3) smooths the walked line over
//! a short distance (never into a hazard) and samples it at the configured
//! rate at the driving speed. Cells where the robot's body would touch a
//! hazard are never entered.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use super::noise::ValueNoise;
use super::risk::GroundTruth;
use crate::config::{DemonstratorConfig, RobotConfig};
use crate::domain::{DemoPose, Region};
use crate::terrain::search::cost_to_go;
use crate::terrain::{Cell, Grid};

#[derive(Debug, Error, PartialEq)]
pub enum DemonstratorError {
    #[error("no passable cell in the {which} region around ({x:.2}, {y:.2}) m")]
    NoPassableCell { which: &'static str, x: f64, y: f64 },
    #[error(
        "demonstration {index}: the goal cannot be reached from the start without crossing a hazard"
    )]
    Unreachable { index: usize },
    #[error(
        "demonstration {index}: the walk did not reach the goal within {moves} moves; \
         lower demonstrator.temperature"
    )]
    Wandered { index: usize, moves: usize },
}

/// Drive `count` demonstrations from `start` to `goal`, seeded.
pub fn demonstrate(
    truth: &GroundTruth,
    start: &Region,
    goal: &Region,
    count: usize,
    config: &DemonstratorConfig,
    robot: &RobotConfig,
    seed: u64,
) -> Result<Vec<Vec<DemoPose>>, DemonstratorError> {
    let body = truth.inflated_hazard(robot.width_m / 2.0);
    // Drivers keep a little more room than their body needs, so the smoothed
    // line rarely has to be pulled back towards the cell path; where that
    // closes the way, they drive with no margin.
    let mut roomy = truth.inflated_hazard(robot.width_m / 2.0 + CLEARANCE_MARGIN_M);
    // Nor do they drive along the edge of the mapped ground, beyond which they know nothing.
    let g = *roomy.geometry();
    let edge = ((robot.width_m / 2.0 + CLEARANCE_MARGIN_M) / g.resolution_m()).ceil() as usize;
    for i in 0..g.len() {
        let c = g.cell_at(i);
        if c.row < edge || c.col < edge || c.row + edge >= g.rows() || c.col + edge >= g.cols() {
            roomy.data_mut()[i] = true;
        }
    }
    (0..count)
        .map(|index| {
            let rng_seed = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ index as u64;
            let mut rng = ChaCha8Rng::seed_from_u64(rng_seed);
            drive(truth, &roomy, &body, start, goal, config, &mut rng, index).or_else(|_| {
                let mut rng = ChaCha8Rng::seed_from_u64(rng_seed);
                drive(truth, &body, &body, start, goal, config, &mut rng, index)
            })
        })
        .collect()
}

fn passable_point(
    truth: &GroundTruth,
    body: &Grid<bool>,
    region: &Region,
    which: &'static str,
    rng: &mut ChaCha8Rng,
) -> Result<[f64; 2], DemonstratorError> {
    for _ in 0..2000 {
        let (r, a) = (
            region.radius_m * rng.random::<f64>().sqrt(),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        let (x, y) = (
            region.center_m[0] + r * a.cos(),
            region.center_m[1] + r * a.sin(),
        );
        if let Some(c) = truth.cost_per_m.geometry().cell_of(x, y)
            && !body[c]
            && truth.cost_per_m[c].is_finite()
        {
            return Ok([x, y]);
        }
    }
    Err(DemonstratorError::NoPassableCell {
        which,
        x: region.center_m[0],
        y: region.center_m[1],
    })
}

/// Extra room a driver keeps from hazards beyond the robot's half-width (m).
const CLEARANCE_MARGIN_M: f64 = 0.2;

#[allow(clippy::too_many_arguments)]
fn drive(
    truth: &GroundTruth,
    route_body: &Grid<bool>,
    body: &Grid<bool>,
    start: &Region,
    goal: &Region,
    config: &DemonstratorConfig,
    rng: &mut ChaCha8Rng,
    index: usize,
) -> Result<Vec<DemoPose>, DemonstratorError> {
    let geometry = *truth.cost_per_m.geometry();
    let p0 = passable_point(truth, route_body, start, "start", rng)?;
    let p1 = passable_point(truth, route_body, goal, "goal", rng)?;
    let start_cell = geometry.cell_of(p0[0], p0[1]).expect("sampled inside");
    let goal_cell = geometry.cell_of(p1[0], p1[1]).expect("sampled inside");

    let taste = ValueNoise::new(rng, geometry.size_m()[0].max(geometry.size_m()[1]), 3.0);
    let personal = Grid::from_vec(
        geometry,
        (0..geometry.len())
            .map(|i| {
                let c = geometry.cell_at(i);
                let [x, y] = geometry.cell_center(c);
                if route_body[c] {
                    f64::INFINITY
                } else {
                    truth.cost_per_m.data()[i] * (config.preference_noise * taste.at(x, y)).exp()
                }
            })
            .collect(),
    )
    .expect("sized by geometry");
    // A diagonal move may not cut the corner of a cell the body must avoid, so
    // the straight line between cell centres stays on passable cells.
    let step_cost = |a: Cell, b: Cell, length: f64| {
        if a.row != b.row
            && a.col != b.col
            && (route_body[Cell::new(a.row, b.col)] || route_body[Cell::new(b.row, a.col)])
        {
            return f64::INFINITY;
        }
        length * 0.5 * (personal[a] + personal[b])
    };
    let to_go = cost_to_go(&geometry, goal_cell, step_cost);
    if !to_go[start_cell].is_finite() {
        return Err(DemonstratorError::Unreachable { index });
    }

    // Boltzmann walk over cells, never revisiting one.
    let mut visited = Grid::filled(geometry, false);
    let mut cells = vec![start_cell];
    visited[start_cell] = true;
    let mut here = start_cell;
    let mut weights = Vec::with_capacity(8);
    while here != goal_cell && cells.len() < 50 * geometry.rows().max(geometry.cols()) {
        weights.clear();
        for n in geometry.neighbours8(here) {
            let length = if n.row != here.row && n.col != here.col {
                geometry.resolution_m() * std::f64::consts::SQRT_2
            } else {
                geometry.resolution_m()
            };
            let q = step_cost(here, n, length) + to_go[n];
            if q.is_finite() {
                weights.push((n, q, visited[n]));
            }
        }
        // Never go back over the line already driven, unless boxed in.
        if weights.iter().any(|w| !w.2) {
            weights.retain(|w| !w.2);
        }
        let Some(q_min) = weights.iter().map(|w| w.1).min_by(f64::total_cmp) else {
            return Err(DemonstratorError::Unreachable { index });
        };
        let total: f64 = weights
            .iter()
            .map(|w| (-(w.1 - q_min) / config.temperature).exp())
            .sum();
        let mut pick = rng.random::<f64>() * total;
        let mut next = weights[0].0;
        for &(n, q, _) in &weights {
            pick -= (-(q - q_min) / config.temperature).exp();
            next = n;
            if pick <= 0.0 {
                break;
            }
        }
        visited[next] = true;
        cells.push(next);
        here = next;
    }
    if here != goal_cell {
        return Err(DemonstratorError::Wandered {
            index,
            moves: cells.len(),
        });
    }

    let mut line: Vec<[f64; 2]> = cells.iter().map(|&c| geometry.cell_center(c)).collect();
    line[0] = p0;
    *line.last_mut().expect("at least the start") = p1;
    let safe_point = |p: &[f64; 2]| geometry.cell_of(p[0], p[1]).is_some_and(|c| !body[c]);
    let safe = |poses: &[DemoPose]| poses.iter().all(|p| safe_point(&[p.x, p.y]));
    // Smooth as much as configured (two passes of a moving average, nearly a
    // Gaussian), less at the points where that would cut into a hazard.
    let mut window = (config.smoothing_m / geometry.resolution_m()).round() as usize;
    let levels: Vec<Vec<[f64; 2]>> =
        std::iter::successors(Some(window), |&w| (w > 0).then_some(w / 2))
            .map(|w| moving_average(&moving_average(&line, w), w))
            .collect();
    let blended: Vec<[f64; 2]> = (0..line.len())
        .map(|i| {
            levels
                .iter()
                .map(|l| l[i])
                .find(|p| safe_point(p))
                .unwrap_or(line[i])
        })
        .collect();
    let poses = sample_at_speed(&blended, config.speed_m_s, config.sample_rate_hz);
    if safe(&poses) {
        return Ok(poses);
    }
    loop {
        let poses = sample_at_speed(
            &moving_average(&line, window),
            config.speed_m_s,
            config.sample_rate_hz,
        );
        if window == 0 || safe(&poses) {
            return Ok(poses);
        }
        window /= 2;
    }
}

/// Centred moving average over `window` points either side. Beyond the ends
/// the line is continued by point reflection (p₋ₖ = 2p₀ − pₖ), which keeps
/// the endpoints fixed and straightens the line into them.
fn moving_average(points: &[[f64; 2]], window: usize) -> Vec<[f64; 2]> {
    let n = points.len() as isize;
    let at = |k: isize| -> [f64; 2] {
        let reflect = |end: [f64; 2], p: [f64; 2]| [2.0 * end[0] - p[0], 2.0 * end[1] - p[1]];
        if k < 0 {
            reflect(points[0], points[(-k).min(n - 1) as usize])
        } else if k >= n {
            reflect(
                points[n as usize - 1],
                points[(2 * (n - 1) - k).max(0) as usize],
            )
        } else {
            points[k as usize]
        }
    };
    let w = window as isize;
    let k = (2 * w + 1) as f64;
    (0..n)
        .map(|i| {
            let (mut x, mut y) = (0.0, 0.0);
            for j in i - w..=i + w {
                let p = at(j);
                x += p[0];
                y += p[1];
            }
            [x / k, y / k]
        })
        .collect()
}

/// Poses along a polyline at `speed`, one every 1/`rate_hz` s, the end
/// included; heading from the neighbouring samples, as an INS would see it.
fn sample_at_speed(points: &[[f64; 2]], speed: f64, rate_hz: f64) -> Vec<DemoPose> {
    let mut arc = vec![0.0];
    for w in points.windows(2) {
        arc.push(arc.last().expect("non-empty") + (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]));
    }
    let total = *arc.last().expect("non-empty");
    let ds = speed / rate_hz;
    let count = (total / ds).floor() as usize;
    let mut stations: Vec<f64> = (0..=count).map(|k| k as f64 * ds).collect();
    if total - stations.last().copied().unwrap_or(0.0) > 1e-9 {
        stations.push(total);
    }
    let mut seg = 0;
    let positions: Vec<[f64; 2]> = stations
        .iter()
        .map(|&s| {
            while seg + 2 < arc.len() && arc[seg + 1] < s {
                seg += 1;
            }
            if points.len() < 2 {
                return points[0];
            }
            let len = arc[seg + 1] - arc[seg];
            let f = if len > 0.0 {
                ((s - arc[seg]) / len).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (a, b) = (points[seg], points[seg + 1]);
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
        })
        .collect();
    let n = positions.len();
    (0..n)
        .map(|i| {
            let (a, b) = (
                positions[i.saturating_sub(1)],
                positions[(i + 1).min(n - 1)],
            );
            let yaw = if n > 1 {
                (b[1] - a[1]).atan2(b[0] - a[0])
            } else {
                0.0
            };
            DemoPose {
                t: stations[i] / speed,
                x: positions[i][0],
                y: positions[i][1],
                yaw,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::domain::ScenarioName;
    use crate::sim::risk::ground_truth;
    use crate::sim::scenario::generate;

    #[test]
    fn demos_reach_the_goal_avoid_hazards_and_vary() {
        let config = Config::default();
        for name in [ScenarioName::A, ScenarioName::C] {
            let s = generate(name, 5, &config);
            let truth = ground_truth(&s.truth, &config);
            let drive_six = || {
                demonstrate(
                    &truth,
                    &s.start,
                    &s.goal,
                    6,
                    &config.demonstrator,
                    &config.robot,
                    5,
                )
                .unwrap()
            };
            let demos = drive_six();
            let body = truth.inflated_hazard(config.robot.width_m / 2.0);
            for d in &demos {
                let (first, last) = (d[0], *d.last().unwrap());
                assert!(s.start.contains(first.x, first.y) && s.goal.contains(last.x, last.y));
                for w in d.windows(2) {
                    let dt = w[1].t - w[0].t;
                    assert!(dt > 0.0 && dt <= 0.1 + 1e-9, "≥ 10 Hz: {dt}");
                    assert!((w[1].x - w[0].x).hypot(w[1].y - w[0].y) <= 0.1 + 1e-9);
                }
                // Drivable: the heading turns no faster than a skid-steer base can.
                let yaw_rate = d
                    .windows(3)
                    .map(|w| {
                        let dyaw = (w[2].yaw - w[0].yaw + std::f64::consts::PI)
                            .rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                        dyaw.abs() / (w[2].t - w[0].t)
                    })
                    .fold(0.0, f64::max);
                assert!(yaw_rate < 3.0, "{name:?}: yaw rate {yaw_rate:.2} rad/s");
                for p in d {
                    let c = truth.cost_per_m.geometry().cell_of(p.x, p.y).unwrap();
                    assert!(
                        !body[c],
                        "{name:?}: pose ({:.2}, {:.2}) touches a hazard",
                        p.x, p.y
                    );
                }
            }
            // Not all drives are the same line.
            let ends: Vec<_> = demos.iter().map(|d| d[d.len() / 2]).collect();
            assert!(
                ends.windows(2)
                    .any(|w| (w[0].x - w[1].x).hypot(w[0].y - w[1].y) > 0.3)
            );
            // Same seed, same drives.
            assert_eq!(demos, drive_six());
        }
    }

    #[test]
    fn sampling_keeps_speed_and_endpoints() {
        let poses = sample_at_speed(&[[0.0, 0.0], [1.0, 0.0], [1.0, 0.55]], 1.0, 10.0);
        assert_eq!(poses.len(), 17);
        assert_eq!(poses[0].t, 0.0);
        let last = poses.last().unwrap();
        assert!((last.t - 1.55).abs() < 1e-12 && (last.y - 0.55).abs() < 1e-12);
        assert!((poses[13].yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(poses[3].yaw.abs() < 1e-12);
    }
}
