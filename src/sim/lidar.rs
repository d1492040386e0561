//! A simulated drive for the mapping: the base along a trajectory on a true
//! DEM, its poses as the INS gives them, and the Ouster twin's packets of
//! each sweep decoded by the real driver into the frames the updater takes.

use anyhow::{Context, Result, bail};
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{Frame, FrameAssembler, Metadata};
use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};

use super::robot::SimRobot;
use crate::config::Config;
use crate::domain::DemoPose;
use crate::mapping::pose::{PoseTrack, StampedPose};
use crate::mapping::updater::{MapUpdater, UpdateStats};
use crate::plan::Pose;
use crate::terrain::Grid;

/// The twin's view of a DEM.
pub fn height_field(truth: &Grid<f64>) -> Result<HeightField> {
    let g = truth.geometry();
    Ok(HeightField::new(
        truth.data().to_vec(),
        g.rows(),
        g.cols(),
        g.origin_m(),
        g.resolution_m(),
    )?)
}

/// The base of the robot standing at `pose` on `truth`: its position and
/// roll, pitch, yaw, the height and attitude by the simulated robot's own
/// rule (its wheels on the ground). `None` where it cannot stand (off the
/// map, no ground).
pub fn base_on_terrain(
    truth: &Grid<f64>,
    config: &Config,
    pose: Pose,
) -> Option<([f64; 3], [f64; 3])> {
    let robot = SimRobot::new(truth, config, pose, 0).ok()?;
    let s = robot.state();
    Some(([pose.x, pose.y, s.z], [s.roll_rad, s.pitch_rad, pose.yaw]))
}

/// The trajectory's pose at `t` (s): linear between its poses, yaw the
/// shorter way; held at its ends.
pub fn pose_at(trajectory: &[DemoPose], t: f64) -> Option<Pose> {
    let (first, last) = (trajectory.first()?, trajectory.last()?);
    if t <= first.t {
        return Some(Pose::new(first.x, first.y, first.yaw));
    }
    if t >= last.t {
        return Some(Pose::new(last.x, last.y, last.yaw));
    }
    let k = trajectory.partition_point(|p| p.t <= t);
    let (a, b) = (&trajectory[k - 1], &trajectory[k]);
    let s = if b.t > a.t {
        (t - a.t) / (b.t - a.t)
    } else {
        0.0
    };
    let dyaw = (b.yaw - a.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    Some(Pose::new(
        a.x + s * (b.x - a.x),
        a.y + s * (b.y - a.y),
        a.yaw + s * dyaw,
    ))
}

/// The simulated LiDAR on a world.
pub struct SimLidar {
    field: HeightField,
    twin: OusterTwin,
    assembler: FrameAssembler,
    frame_id: u16,
}

impl SimLidar {
    pub fn new(truth: &Grid<f64>, meta: Metadata, twin: TwinConfig) -> Result<Self> {
        Ok(Self {
            field: height_field(truth)?,
            twin: OusterTwin::new(meta.clone(), twin),
            assembler: FrameAssembler::new(meta),
            frame_id: 0,
        })
    }

    /// Change the world (a box put down after the robot passed).
    pub fn set_world(&mut self, truth: &Grid<f64>) -> Result<()> {
        self.field = height_field(truth)?;
        Ok(())
    }

    pub fn frame_period_ns(&self) -> u64 {
        self.twin.frame_period_ns()
    }

    /// One sweep starting at `t0_ns` with the sensor at `sensor_at(t)`
    /// (world ← sensor), through the packets and the driver.
    pub fn frame(&mut self, t0_ns: u64, sensor_at: &mut dyn FnMut(u64) -> Transform) -> &Frame {
        self.frame_id = self.frame_id.wrapping_add(1);
        let id = self.frame_id;
        self.twin.cast(&self.field, t0_ns, id, sensor_at);
        let assembler = &mut self.assembler;
        self.twin
            .packets(id, |p| assembler.push(p).map(drop))
            .expect("the twin's packets are well formed");
        self.assembler
            .finish()
            .expect("the sweep's packets make a frame")
    }
}

/// How a simulated drive went.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DriveReport {
    pub frames: usize,
    pub points_kept: u64,
    /// Wall time of each update (ms).
    pub update_ms: Vec<f64>,
}

/// Drive `trajectory` over `truth` sensing with `lidar`, INS poses at
/// `pose_rate_hz`, every frame into `updater`; `each` sees every update
/// and the updater after it.
pub fn drive(
    truth: &Grid<f64>,
    trajectory: &[DemoPose],
    config: &Config,
    lidar: &mut SimLidar,
    updater: &mut MapUpdater,
    pose_rate_hz: f64,
    mut each: impl FnMut(usize, &UpdateStats, &MapUpdater),
) -> Result<DriveReport> {
    let (Some(first), Some(last)) = (trajectory.first(), trajectory.last()) else {
        bail!("the trajectory is empty");
    };
    let base = |t_s: f64| -> Result<([f64; 3], [f64; 3])> {
        let p = pose_at(trajectory, t_s).expect("a trajectory");
        base_on_terrain(truth, config, p).with_context(|| {
            format!(
                "the robot cannot stand at ({:.2}, {:.2}) m at t = {t_s:.2} s: off the map or no ground",
                p.x, p.y
            )
        })
    };
    let mounting = *updater.mounting();
    let period = lidar.frame_period_ns();
    let pose_step_ns = (1e9 / pose_rate_hz) as u64;
    let mut poses = PoseTrack::from_config(1024, &config.mapping);
    let mut next_pose_ns = 0u64;
    let t0 = first.t;
    let duration_ns = ((last.t - t0) * 1e9) as u64;
    let mut report = DriveReport::default();
    let mut k = 0usize;
    while k as u64 * period <= duration_ns {
        let start = k as u64 * period;
        // The INS has reported through the end of the sweep.
        while next_pose_ns <= start + period {
            let ts = t0 + next_pose_ns as f64 * 1e-9;
            let (position_m, rpy_rad) = base(ts.min(last.t))?;
            poses.push(StampedPose {
                t_ns: next_pose_ns,
                position_m,
                rpy_rad,
                position_std_m: 0.0,
            })?;
            next_pose_ns += pose_step_ns;
        }
        // The poses of the sweep were all checked at the INS's rate; between
        // them a pose the robot cannot take keeps the last one.
        let mut held = Transform::IDENTITY;
        let frame = lidar.frame(start, &mut |t_ns| {
            let ts = (t0 + t_ns as f64 * 1e-9).min(last.t);
            if let Ok((p, rpy)) = base(ts) {
                held = Transform::from_rpy(p, rpy);
            }
            held.compose(&mounting)
        });
        let clock = std::time::Instant::now();
        let stats = updater.update(frame, &poses);
        report.update_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        report.points_kept += stats.points.kept;
        each(k, &stats, updater);
        k += 1;
    }
    report.frames = k;
    Ok(report)
}
