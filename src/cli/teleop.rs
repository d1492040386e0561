//! `ridgeline teleop`: drive the robot by hand.

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report};

/// Drive the robot by hand: a terminal UI publishing teleop commands at
/// 50 Hz (↑/w ↓/s speed, ←/a →/d turn, space stop, q quit) and showing
/// the firmware's mode, commanded and measured speed, battery and faults.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The keyboard (the default; its UI holds the dead-man while it runs).
    #[arg(long, conflicts_with = "gamepad")]
    pub keyboard: bool,
    /// A gamepad: left shoulder the dead-man, left stick speed, right stick
    /// turn; Start records, Select quits (built with `--features gamepad`).
    #[arg(long)]
    pub gamepad: bool,
    /// The demonstration set `r` records into (default: [recording] set).
    #[arg(long, value_name = "NAME", default_value = "")]
    pub set: String,
    /// The real-time simulation's firmware (`run --sim`), not the robot's.
    #[arg(long)]
    pub sim: bool,
}

/// Teleop ends when its operator quits; its screen said the rest.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub device: &'static str,
}

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        let config = &ctx.config;
        if self.gamepad {
            crate::runtime::teleop::gamepad(config, self.sim, &self.set)?;
        } else {
            crate::runtime::teleop::keyboard(config, self.sim, &self.set)?;
        }
        Ok(Summary {
            device: if self.gamepad { "gamepad" } else { "keyboard" },
        })
    }
}

impl std::fmt::Display for Summary {
    /// Nothing: the terminal UI was the report.
    fn fmt(&self, _f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        Ok(())
    }
}

impl Report for Summary {
    /// Nothing: the terminal UI was the report.
    fn json(&self) -> Result<Vec<String>> {
        Ok(Vec::new())
    }
}
