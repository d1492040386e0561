//! `ridgeline chassis-twin`: the simulated chassis as a process of its own.

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report};
use crate::domain::ScenarioName;
use crate::runtime::world::ChassisTwinSummary;

/// The simulated chassis as a process of its own on a CAN interface: it
/// takes the firmware's 0x111 commands, drives the simulated robot over
/// the scenario's true surface (on the lock-step firmware's clock while one
/// publishes it, else in real time), answers with the chassis's
/// frames, and publishes the robot's true base for
/// `run --sim --lockstep --can IFACE --chassis-process`. Runs until
/// SIGTERM or Ctrl-C.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The CAN interface (vcan0, say).
    #[arg(long, value_name = "IFACE")]
    pub can: String,
    /// The scenario whose surface the robot drives on.
    #[arg(long, value_enum, default_value = "A")]
    pub scenario: ScenarioName,
    /// Seed of the scenario and the robot's noise (as the firmware's run).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// What the twin did, on which interface.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub can: String,
    #[serde(flatten)]
    pub twin: ChassisTwinSummary,
}

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        let twin =
            crate::runtime::run::chassis_twin(&ctx.config, &self.can, self.scenario, self.seed)?;
        Ok(Summary {
            can: self.can,
            twin,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.twin;
        writeln!(
            f,
            "chassis twin on {} ended: {} motion commands taken, {:.1} m driven, {} command timeouts{}",
            self.can,
            s.commands,
            s.driven_m,
            s.timeouts,
            s.failure
                .as_ref()
                .map_or(String::new(), |f| format!("; the robot stopped: {f}"))
        )
    }
}

impl Report for Summary {}
