//! `ridgeline stop`: stop the robot.

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report};

/// Stop the robot: a safe stop, then standby (a new goal or resume restarts it).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The real-time simulation's firmware (`run --sim`), not the robot's.
    #[arg(long)]
    pub sim: bool,
}

/// The firmware's mode once it stops.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub mode: &'static str,
}

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        let mode = crate::runtime::ops::stop(&ctx.config, self.sim)?;
        Ok(Summary { mode })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "stopping: {}", self.mode)
    }
}

impl Report for Summary {}
