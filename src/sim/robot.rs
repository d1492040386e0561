//! The simulated robot: a four-wheel skid-steer base on a DEM, driven by
//! (v, ω) commands, for tracking tests, the evaluation and the firmware's
//! simulation mode.
//!
//! Each command is held for one control period and integrated at
//! `sim_robot.rate_hz`: the wheel drives follow the command with a
//! first-order lag inside the physical speed and acceleration limits, the
//! speed loses `slip_per_rad` per radian of ground slope and carries seeded
//! noise, and the pose moves along the exact arc. Height, roll and pitch
//! come from the DEM under the four wheels (bilinear). A roll or pitch beyond
//! `robot.max_slope_rad` is a tip-over (REP-103 signs: pitch positive nose
//! down, roll positive left side up), a wheel whose cell's height differs
//! from the cell it was on by more than the cost map's step threshold (the
//! ground clearance, on maps fine enough to tell a step from a slope) is a
//! strike, and a wheel off the map ends the run too: each is a [`Failure`]
//! naming where. Gaps of unknown height in the DEM are bridged from the
//! known cells around them (and are never a step).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use thiserror::Error;

use crate::config::{Config, SimRobotConfig};
use crate::costmap::LethalLimits;
use crate::plan::Pose;
use crate::plan::motion::Piece;
use crate::terrain::Grid;

/// Why a simulated run ended badly.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum Failure {
    #[error(
        "tip-over at ({x:.2}, {y:.2}): roll {roll_rad:.3} rad, pitch {pitch_rad:.3} rad beyond the limit {limit_rad:.3} rad"
    )]
    TipOver {
        x: f64,
        y: f64,
        roll_rad: f64,
        pitch_rad: f64,
        limit_rad: f64,
    },
    #[error(
        "strike at ({x:.2}, {y:.2}): a wheel met a step of {step_m:.3} m, taller than the {clearance_m:.3} m ground clearance"
    )]
    Strike {
        x: f64,
        y: f64,
        step_m: f64,
        clearance_m: f64,
    },
    #[error("a wheel left the map at ({x:.2}, {y:.2})")]
    OffMap { x: f64, y: f64 },
    #[error("no known ground height near ({x:.2}, {y:.2}): the robot cannot be placed there")]
    NoKnownGround { x: f64, y: f64 },
}

impl Failure {
    /// A short machine-readable name.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::TipOver { .. } => "tip_over",
            Self::Strike { .. } => "strike",
            Self::OffMap { .. } => "off_map",
            Self::NoKnownGround { .. } => "no_known_ground",
        }
    }
}

/// The simulated robot's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    pub t: f64,
    pub pose: Pose,
    /// Wheel speed (m/s, signed; the ground speed adds slip and noise) and
    /// turn rate (rad/s).
    pub v: f64,
    pub omega: f64,
    pub z: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
}

pub struct SimRobot<'a> {
    dem: &'a Grid<f64>,
    config: SimRobotConfig,
    max_slope_rad: f64,
    clearance_m: f64,
    state: RobotState,
    /// Ground height under each wheel at the last step (FL, FR, RL, RR):
    /// bilinear for the attitude, of the wheel's own cell for steps.
    wheel_z: [f64; 4],
    wheel_cell_z: [f64; 4],
    rng: ChaCha8Rng,
}

impl<'a> SimRobot<'a> {
    /// A robot standing still at `pose` on `dem`; `seed` drives its noise.
    /// The strike threshold is the cost map's step rule
    /// ([`LethalLimits::from_config`]): the clearance, or on a map so coarse
    /// that a climbable slope rises more than that from cell to cell, that rise.
    pub fn new(
        dem: &'a Grid<f64>,
        config: &Config,
        pose: Pose,
        seed: u64,
    ) -> Result<Self, Failure> {
        let robot = &config.robot;
        let limits =
            LethalLimits::from_config(robot, &config.costmap, dem.geometry().resolution_m());
        let climbable =
            std::f64::consts::SQRT_2 * dem.geometry().resolution_m() * robot.max_slope_rad.tan();
        let mut sim = Self {
            dem,
            config: config.sim_robot.clone(),
            max_slope_rad: robot.max_slope_rad,
            clearance_m: limits
                .max_step_m
                .unwrap_or(robot.ground_clearance_m.max(climbable)),
            state: RobotState {
                t: 0.0,
                pose,
                v: 0.0,
                omega: 0.0,
                z: 0.0,
                roll_rad: 0.0,
                pitch_rad: 0.0,
            },
            wheel_z: [0.0; 4],
            wheel_cell_z: [f64::NAN; 4],
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0b07),
        };
        // Wheels that start over unknown ground take the nearest known height.
        for i in 0..4 {
            let [x, y] = sim.wheel_position(pose, i);
            sim.dem.at_world(x, y).ok_or(Failure::OffMap { x, y })?;
            sim.wheel_z[i] = ground_height(dem, x, y, START_REACH_CELLS)
                .ok_or(Failure::NoKnownGround { x, y })?;
        }
        (sim.wheel_z, sim.wheel_cell_z) = sim.wheel_heights(pose)?;
        sim.update_attitude();
        sim.check_attitude()?;
        Ok(sim)
    }

    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// Hold the command (v, ω) for `duration_s`, integrating at the
    /// configured rate; a failure ends the run where it happened.
    pub fn step(&mut self, command: [f64; 2], duration_s: f64) -> Result<(), Failure> {
        let c = &self.config;
        let n = (duration_s * c.rate_hz).round().max(1.0) as usize;
        let h = duration_s / n as f64;
        let lag = 1.0 - (-h / c.actuator_time_constant_s).exp();
        let target_v = command[0].clamp(-c.max_speed_m_s, c.max_speed_m_s);
        let target_w = command[1].clamp(-c.max_yaw_rate_rad_s, c.max_yaw_rate_rad_s);
        for _ in 0..n {
            let c = &self.config;
            let s = &mut self.state;
            let dv = ((target_v - s.v) * lag).clamp(-c.max_accel_m_s2 * h, c.max_accel_m_s2 * h);
            let dw = ((target_w - s.omega) * lag)
                .clamp(-c.max_yaw_accel_rad_s2 * h, c.max_yaw_accel_rad_s2 * h);
            s.v += dv;
            s.omega += dw;
            let slope = s.roll_rad.abs().max(s.pitch_rad.abs());
            let slip = (1.0 - c.slip_per_rad * slope).max(0.0);
            let (nv, nw) = (normal(&mut self.rng), normal(&mut self.rng));
            let v = s.v * slip * (1.0 + c.speed_noise * nv);
            let w = s.omega + c.yaw_rate_noise_rad_s * nw;
            let piece = if v.abs() < 1e-12 {
                Piece::turn_in_place(w * h)
            } else {
                Piece::arc(w / v, v * h)
            };
            s.pose = piece.end(s.pose);
            s.t += h;
            let (wheels, cells) = self.wheel_heights(self.state.pose)?;
            for (i, (&now, &before)) in cells.iter().zip(&self.wheel_cell_z).enumerate() {
                // NaN on either side (a gap in the map) is no step: a wheel's
                // first known cell after a gap starts afresh.
                let step = (now - before).abs();
                if step > self.clearance_m {
                    let [x, y] = self.wheel_position(self.state.pose, i);
                    return Err(Failure::Strike {
                        x,
                        y,
                        step_m: step,
                        clearance_m: self.clearance_m,
                    });
                }
            }
            (self.wheel_z, self.wheel_cell_z) = (wheels, cells);
            self.update_attitude();
            self.check_attitude()?;
        }
        Ok(())
    }

    fn check_attitude(&self) -> Result<(), Failure> {
        let s = &self.state;
        if s.roll_rad.abs() > self.max_slope_rad || s.pitch_rad.abs() > self.max_slope_rad {
            return Err(Failure::TipOver {
                x: s.pose.x,
                y: s.pose.y,
                roll_rad: s.roll_rad,
                pitch_rad: s.pitch_rad,
                limit_rad: self.max_slope_rad,
            });
        }
        Ok(())
    }

    fn update_attitude(&mut self) {
        let [fl, fr, rl, rr] = self.wheel_z;
        let c = &self.config;
        let s = &mut self.state;
        s.z = 0.25 * (fl + fr + rl + rr);
        // REP-103 signs: pitch positive nose down, roll positive left side up.
        s.pitch_rad = (0.5 * (rl + rr) - 0.5 * (fl + fr)).atan2(c.wheelbase_m);
        s.roll_rad = (0.5 * (fl + rl) - 0.5 * (fr + rr)).atan2(c.track_m);
    }

    /// World (x, y) of wheel `i` (FL, FR, RL, RR) at `pose`.
    fn wheel_position(&self, pose: Pose, i: usize) -> [f64; 2] {
        let (hx, hy) = (self.config.wheelbase_m / 2.0, self.config.track_m / 2.0);
        let (bx, by) = [(hx, hy), (hx, -hy), (-hx, hy), (-hx, -hy)][i];
        let (s, c) = pose.yaw.sin_cos();
        [pose.x + bx * c - by * s, pose.y + bx * s + by * c]
    }

    /// Ground under each wheel: bilinear height, and the height of its cell
    /// (a step between cells shows whole there; NaN where unknown). Gaps in
    /// a LiDAR map are bridged: the known corners are interpolated, and a
    /// wheel over unknown ground keeps the height it had.
    fn wheel_heights(&self, pose: Pose) -> Result<([f64; 4], [f64; 4]), Failure> {
        let (mut z, mut cell_z) = (self.wheel_z, self.wheel_cell_z);
        for i in 0..4 {
            let [x, y] = self.wheel_position(pose, i);
            let cell = self.dem.at_world(x, y).ok_or(Failure::OffMap { x, y })?;
            if let Some(h) = ground_height(self.dem, x, y, GAP_REACH_CELLS) {
                z[i] = h;
            }
            cell_z[i] = *cell;
        }
        Ok((z, cell_z))
    }
}

/// Height of the DEM at (x, y), bilinear between cell centres, unknown
/// corners left out; `None` off the map or where all four are unknown. The
/// one implementation is the hal's, shared with the Ouster twin, so the
/// robot drives on the surface the twin's LiDAR sees.
pub fn bilinear(dem: &Grid<f64>, x: f64, y: f64) -> Option<f64> {
    let g = dem.geometry();
    ridgeline_hal::ouster_twin::bilinear_height(
        dem.data(),
        g.rows(),
        g.cols(),
        g.origin_m(),
        g.resolution_m(),
        x,
        y,
    )
}

/// How far (cells) a wheel over unknown ground looks for known heights.
const GAP_REACH_CELLS: isize = 5;
/// The same when the robot is placed at the start.
const START_REACH_CELLS: isize = 20;

/// Ground height at (x, y): bilinear where the cells are known; over a gap,
/// the inverse-square-distance mean of the known cells within `reach`
/// cells (across a gap this interpolates between its sides); `None` off the
/// map or with no known cell in reach.
fn ground_height(dem: &Grid<f64>, x: f64, y: f64, reach: isize) -> Option<f64> {
    if let Some(z) = bilinear(dem, x, y) {
        return Some(z);
    }
    let g = dem.geometry();
    let cell = g.cell_of(x, y)?;
    let (mut sum, mut weight) = (0.0, 0.0);
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            let (r, c) = (cell.row as isize + dr, cell.col as isize + dc);
            if r < 0 || c < 0 || r >= g.rows() as isize || c >= g.cols() as isize {
                continue;
            }
            let z = dem.data()[r as usize * g.cols() + c as usize];
            if z.is_finite() {
                let [cx, cy] = g.cell_center(crate::terrain::Cell::new(r as usize, c as usize));
                let w = 1.0 / ((cx - x).powi(2) + (cy - y).powi(2)).max(1e-12);
                sum += w * z;
                weight += w;
            }
        }
    }
    (weight > 0.0).then(|| sum / weight)
}

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
