//! `ridgeline goal`: send the running firmware a goal.

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report};

/// Send the running firmware a goal (world frame); autonomy starts on it.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// X,Y,YAW: metres, metres, radians (or degrees as 90deg).
    #[arg(value_parser = super::values::parse_pose_xyz, allow_hyphen_values = true)]
    pub goal: [f64; 3],
    /// The real-time simulation's firmware (`run --sim`), not the robot's.
    #[arg(long)]
    pub sim: bool,
}

/// The goal the firmware took, and its mode then.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub goal: [f64; 3],
    pub mode: &'static str,
}

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        let mode = crate::runtime::ops::goal(&ctx.config, self.sim, self.goal)?;
        Ok(Summary {
            goal: self.goal,
            mode,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, yaw] = self.goal;
        writeln!(f, "goal ({x}, {y}, {yaw}) taken: {}", self.mode)
    }
}

impl Report for Summary {}
