//! `ridgeline status`: the running firmware's state.

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report};
use crate::runtime::ops::StatusReport;

/// The running firmware's state: mode, rates, sensor ages, loop figures, faults.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The real-time simulation's firmware (`run --sim`), not the robot's.
    #[arg(long)]
    pub sim: bool,
}

/// The firmware's status, with rates over a second.
#[derive(Debug, Serialize)]
#[serde(transparent)]
pub struct Summary(pub StatusReport);

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        crate::runtime::ops::status(&ctx.config, self.sim).map(Summary)
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = &self.0;
        let age = |a: Option<f32>| a.map_or_else(|| "never".to_string(), |v| format!("{v:.0} ms"));
        writeln!(
            f,
            "mode      {}{}",
            r.mode,
            r.reason.map_or(String::new(), |x| format!(" ({x})"))
        )?;
        writeln!(
            f,
            "pose      ({:.2}, {:.2}) m, yaw {:.2} rad; command {:.2} m/s, {:.2} rad/s; battery {}",
            r.pose[0],
            r.pose[1],
            r.pose[2],
            r.command[0],
            r.command[1],
            r.battery_v
                .map_or_else(|| "-".to_string(), |v| format!("{v:.1} V"))
        )?;
        writeln!(
            f,
            "rates     LiDAR {:.1} Hz, INS {:.0} Hz, cost map {:.1} Hz, control {:.0} Hz",
            r.lidar_hz, r.pose_hz, r.costmap_hz, r.control_hz
        )?;
        writeln!(
            f,
            "ages      pose {}, LiDAR {}, cost map {}, path {}",
            age(r.pose_age_ms),
            age(r.lidar_age_ms),
            age(r.costmap_age_ms),
            age(r.path_age_ms)
        )?;
        writeln!(
            f,
            "loop      {} ticks, {} deadline misses; tick p99 {:.0} µs (max {:.0}), wake-up late p99 {:.0} µs (max {:.0})",
            r.ticks,
            r.deadline_misses,
            r.tick_us_p99,
            r.tick_us_max,
            r.wake_late_us_p99,
            r.wake_late_us_max
        )?;
        writeln!(
            f,
            "faults    {} CAN write errors; plans {}{}",
            r.can_write_errors,
            r.plans,
            r.plan_error
                .as_deref()
                .map_or(String::new(), |e| format!("; last plan failed: {e}"))
        )?;
        writeln!(
            f,
            "recording {}; {} demonstrations in the set{}",
            if r.recording {
                format!("on, {} poses", r.recorded_poses)
            } else {
                "off".into()
            },
            r.demos,
            r.record_error
                .as_deref()
                .map_or(String::new(), |e| format!("; {e}"))
        )?;
        match &r.recorder {
            None => writeln!(f, "flight recorder: off")?,
            Some(k) => writeln!(
                f,
                "flight recorder: {} {} ({} messages, {} dropped, {:.1} MiB){}",
                if k.recording {
                    "recording into"
                } else {
                    "stopped;"
                },
                k.file,
                k.received - k.dropped.min(k.received),
                k.dropped,
                k.bytes as f64 / (1 << 20) as f64,
                k.error
                    .as_deref()
                    .map_or(String::new(), |e| format!("; failed: {e}"))
            )?,
        }
        Ok(())
    }
}

impl Report for Summary {}
