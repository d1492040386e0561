//! From a planned path to commands: the path's time-parameterised reference
//! and the tracker that follows it with the MPC, one control period at a
//! time (the firmware's control loop and `sim::track` run it).

use thiserror::Error;

use super::mpc::{Mpc, MpcOutput, RefPoint};
use crate::config::Config;
use crate::plan::{PathPose, Pose, wrap_angle};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrackError {
    #[error("the path has {0} pose(s); at least 2 are needed")]
    TooShort(usize),
    #[error("pose {index} of the path ({x}, {y}) is not finite")]
    NotFinite { index: usize, x: f64, y: f64 },
}

/// A path with a speed and a time at every pose.
#[derive(Debug, Clone)]
pub struct Reference {
    poses: Vec<PathPose>,
    /// Unsigned speed at each pose (m/s).
    speed: Vec<f64>,
    /// Time of each pose from the start (s).
    time: Vec<f64>,
    /// Distance from the pose before (m).
    ds: Vec<f64>,
    /// Mean distance between consecutive poses (m).
    spacing_m: f64,
}

impl Reference {
    /// The speed profile: the cruise speed, divided by 1 + `cost_slowdown`·C
    /// of the cell under each pose (`cost_at`), from rest at the start to
    /// rest at every change of direction and at the goal, accelerating and
    /// braking at `profile_accel_m_s2`.
    pub fn new(
        path: &[PathPose],
        cost_at: impl Fn(f64, f64) -> f64,
        config: &Config,
    ) -> Result<Self, TrackError> {
        let mut r = Self::with_capacity(path.len());
        r.rebuild(path, |i| cost_at(path[i].x, path[i].y), 0.0, config)?;
        Ok(r)
    }

    /// An empty reference with room for paths of `poses` poses: rebuilt in
    /// place, it allocates nothing for paths that fit (the control loop's).
    pub fn with_capacity(poses: usize) -> Self {
        Self {
            poses: Vec::with_capacity(poses),
            speed: Vec::with_capacity(poses),
            time: Vec::with_capacity(poses),
            ds: Vec::with_capacity(poses),
            spacing_m: 0.0,
        }
    }

    /// The profile of [`new`](Self::new) for `path`, the cost of pose `i`
    /// being `cost_of(i)`, in this reference's buffers, starting at
    /// `initial_speed_m_s` (a path taken over while moving) rather than at
    /// rest. On an error the reference is unchanged.
    pub fn rebuild(
        &mut self,
        path: &[PathPose],
        cost_of: impl Fn(usize) -> f64,
        initial_speed_m_s: f64,
        config: &Config,
    ) -> Result<(), TrackError> {
        if path.len() < 2 {
            return Err(TrackError::TooShort(path.len()));
        }
        if let Some((index, p)) = path
            .iter()
            .enumerate()
            .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()))
        {
            return Err(TrackError::NotFinite {
                index,
                x: p.x,
                y: p.y,
            });
        }
        let t = &config.tracker;
        let n = path.len();
        self.poses.clear();
        self.poses.extend_from_slice(path);
        let ds = &mut self.ds;
        ds.clear();
        ds.extend((0..n).map(|i| {
            if i == 0 {
                0.0
            } else {
                (path[i].x - path[i - 1].x).hypot(path[i].y - path[i - 1].y)
            }
        }));
        let speed = &mut self.speed;
        speed.clear();
        // The cruise speed slowed by the cost under pose i.
        let limit = |i: usize| {
            let c = cost_of(i);
            let c = if c.is_finite() { c.max(0.0) } else { 0.0 };
            t.cruise_speed_m_s / (1.0 + t.cost_slowdown * c)
        };
        speed.extend((0..n).map(&limit));
        let v0 = if initial_speed_m_s.is_finite() {
            initial_speed_m_s.abs()
        } else {
            0.0
        };
        speed[0] = speed[0].min(v0);
        speed[n - 1] = 0.0;
        let turn_in_place =
            |i: usize| ds[i] == 0.0 && wrap_angle(path[i].yaw - path[i - 1].yaw) != 0.0;
        for i in 1..n {
            if i + 1 < n && path[i + 1].dir != path[i].dir {
                speed[i] = 0.0; // a cusp
            }
            if turn_in_place(i) {
                // At rest before and after a turn on the spot.
                speed[i - 1] = 0.0;
                speed[i] = 0.0;
            }
        }
        let a = t.profile_accel_m_s2;
        for i in 1..n {
            speed[i] = speed[i].min((speed[i - 1].powi(2) + 2.0 * a * ds[i]).sqrt());
        }
        for i in (0..n - 1).rev() {
            speed[i] = speed[i].min((speed[i + 1].powi(2) + 2.0 * a * ds[i + 1]).sqrt());
        }
        let time = &mut self.time;
        time.clear();
        time.resize(n, 0.0);
        for i in 1..n {
            let mean = 0.5 * (speed[i - 1] + speed[i]);
            time[i] = time[i - 1]
                + if turn_in_place(i) {
                    wrap_angle(path[i].yaw - path[i - 1].yaw).abs() / t.turn_in_place_rate_rad_s
                } else if ds[i] == 0.0 {
                    0.0
                } else if speed[i - 1] == 0.0 && speed[i] == 0.0 {
                    // Between two rests (a reverse of one pose between two
                    // cusps): speed up and brake at `a`, peaking at the
                    // pose's own limit at most, not at the ends' mean of 0.
                    let peak = (a * ds[i]).sqrt().min(limit(i)).max(1e-3);
                    ds[i] / peak + peak / a
                } else {
                    ds[i] / mean.max(1e-3)
                };
        }
        self.spacing_m = ds.iter().sum::<f64>() / (n - 1) as f64;
        Ok(())
    }

    /// Duration of the reference (s).
    pub fn duration_s(&self) -> f64 {
        self.time[self.time.len() - 1]
    }

    pub fn goal(&self) -> Pose {
        let p = self.poses[self.poses.len() - 1];
        Pose::new(p.x, p.y, p.yaw)
    }

    /// The reference at time `t`: pose interpolated between the path's poses,
    /// signed speed, turn rate; at rest on the goal after the end.
    pub fn at(&self, t: f64) -> RefPoint {
        let n = self.poses.len();
        let i = self.time.partition_point(|&ti| ti <= t);
        if i >= n {
            let p = self.poses[n - 1];
            return RefPoint {
                x: p.x,
                y: p.y,
                yaw: p.yaw,
                v: 0.0,
                omega: 0.0,
            };
        }
        let i = i.max(1);
        let (a, b) = (self.poses[i - 1], self.poses[i]);
        let span = self.time[i] - self.time[i - 1];
        let f = if span > 0.0 {
            ((t - self.time[i - 1]) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let turn = wrap_angle(b.yaw - a.yaw);
        let speed = self.speed[i - 1] + f * (self.speed[i] - self.speed[i - 1]);
        RefPoint {
            x: a.x + f * (b.x - a.x),
            y: a.y + f * (b.y - a.y),
            yaw: wrap_angle(a.yaw + f * turn),
            v: b.dir as f64 * speed,
            omega: if span > 0.0 { turn / span } else { 0.0 },
        }
    }

    /// The pose index whose time is at or after `t`.
    fn index_at(&self, t: f64) -> usize {
        self.time
            .partition_point(|&ti| ti < t)
            .min(self.poses.len() - 1)
    }

    /// Nearest point of the path to (x, y) among the segments whose poses
    /// are within `back` before and `ahead` after `around`, not across a
    /// change of direction: (distance, index of the segment's end, yaw there).
    fn nearest(
        &self,
        x: f64,
        y: f64,
        around: usize,
        back: usize,
        ahead: usize,
    ) -> (f64, usize, f64) {
        let n = self.poses.len();
        let around = around.max(1);
        let dir = self.poses[around].dir;
        let mut lo = around.saturating_sub(back).max(1);
        while lo < around && self.poses[lo].dir != dir {
            lo += 1;
        }
        let mut hi = (around + ahead.max(1)).min(n - 1);
        while hi > around && self.poses[hi].dir != dir {
            hi -= 1;
        }
        let mut best = (f64::INFINITY, around, self.poses[around].yaw);
        for i in lo.min(hi)..=hi {
            let (a, b) = (self.poses[i - 1], self.poses[i]);
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = dx * dx + dy * dy;
            let f = if len2 > 0.0 {
                (((x - a.x) * dx + (y - a.y) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = (a.x + f * dx - x).hypot(a.y + f * dy - y);
            // Ties (a turn on the spot: segments of no length) go to the
            // later pose, so the reference is never held back by them.
            if d <= best.0 + 1e-9 {
                best = (d, i, wrap_angle(a.yaw + f * wrap_angle(b.yaw - a.yaw)));
            }
        }
        best
    }
}

/// What one control period of the tracker decided.
#[derive(Debug, Clone, Copy)]
pub struct TrackerStep {
    pub mpc: MpcOutput,
    /// Distance from the path (m) and the heading error against it (rad).
    pub cross_track_m: f64,
    pub heading_error_rad: f64,
}

/// The path tracker, one control period at a time: the reference time
/// waits for a robot that lags, the MPC's reference is the next horizon of
/// it, and the MPC solves from the robot's pose. Allocates at creation
/// only; `sim::track` and the firmware's control loop both run it.
pub struct Tracker {
    reference: Reference,
    mpc: Mpc,
    refs: Vec<RefPoint>,
    t_ref: f64,
    u_prev: [f64; 2],
    /// Path poses looked at behind and ahead of the reference's place.
    window: usize,
    dt: f64,
    config: crate::config::TrackerConfig,
}

impl Tracker {
    pub fn new(reference: Reference, config: &Config) -> Self {
        let mpc = Mpc::new(&config.mpc);
        let refs = vec![RefPoint::default(); mpc.horizon() + 1];
        // Look 2 m back and 0.5 m ahead along the path for the robot's place.
        let window = Self::window_for(&reference);
        Self {
            reference,
            mpc,
            refs,
            t_ref: 0.0,
            u_prev: [0.0; 2],
            window,
            dt: config.mpc.period_s,
            config: config.tracker.clone(),
        }
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Follow `path` from now on, taken over at the robot's speed
    /// `speed_m_s` (a replan while moving) by the robot at `pose`: the
    /// reference starts at the path's pose nearest the robot (the robot
    /// moved on while the plan was made), never behind it. Allocates
    /// nothing for a path within the capacity the tracker's reference was
    /// made with; on an error the tracker keeps its path.
    pub fn set_path(
        &mut self,
        path: &[PathPose],
        cost_of: impl Fn(usize) -> f64,
        speed_m_s: f64,
        pose: Pose,
        config: &Config,
    ) -> Result<(), TrackError> {
        let nearest = path
            .iter()
            .enumerate()
            .map(|(i, p)| (i, (p.x - pose.x).hypot(p.y - pose.y)))
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a })
            .0;
        self.reference.rebuild(path, cost_of, speed_m_s, config)?;
        self.window = Self::window_for(&self.reference);
        self.t_ref = self.reference.time[nearest];
        self.mpc.reset();
        Ok(())
    }

    /// The period is over without the tracker: `command` was written (a
    /// stop, say); the next solve starts from it.
    pub fn hold(&mut self, command: [f64; 2]) {
        if self.u_prev != command {
            self.u_prev = command;
            self.mpc.reset();
        }
    }

    /// Path poses within 2 m of the reference's place.
    fn window_for(reference: &Reference) -> usize {
        (2.0 / reference.spacing_m.max(1e-3)).ceil().min(1e6) as usize
    }

    /// The command for the robot at `pose` this period.
    pub fn step(&mut self, pose: Pose) -> TrackerStep {
        let r = &self.reference;
        let around = r.index_at(self.t_ref);
        let (cross, index, path_yaw) =
            r.nearest(pose.x, pose.y, around, self.window, self.window / 4);
        // The reference waits for a robot that lags, in time and in space
        // (a reference at rest, turning on the spot, is not run away from).
        let here = r.at(self.t_ref);
        if (here.x - pose.x).hypot(here.y - pose.y) > self.config.goal_tolerance_m {
            self.t_ref = self.t_ref.min(r.time[index] + self.config.max_lag_s);
        }
        for (k, p) in self.refs.iter_mut().enumerate() {
            *p = r.at(self.t_ref + k as f64 * self.dt);
        }
        let mpc = self.mpc.solve(pose, self.u_prev, &self.refs);
        TrackerStep {
            mpc,
            cross_track_m: cross,
            heading_error_rad: wrap_angle(pose.yaw - path_yaw),
        }
    }

    /// At the goal: the reference has ended and the robot is there, facing
    /// its way, (nearly) stopped at speed `v`.
    pub fn reached(&self, pose: Pose, v: f64) -> bool {
        let goal = self.reference.goal();
        let c = &self.config;
        self.t_ref >= self.reference.duration_s()
            && (pose.x - goal.x).hypot(pose.y - goal.y) <= c.goal_tolerance_m
            && wrap_angle(pose.yaw - goal.yaw).abs() <= c.goal_heading_tolerance_rad
            && v.abs() < c.goal_speed_m_s
    }

    /// The period is over: `command` was written.
    pub fn advance(&mut self, command: [f64; 2]) {
        self.u_prev = command;
        self.t_ref += self.dt;
    }
}
