//! `ridgeline run`: the firmware, on the robot or on the simulated hardware.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use super::{Context, Report, csr_text, fmt_wrote};
use crate::config::Config;
use crate::domain::ScenarioName;
use crate::files::outputs::FileUse;
use crate::runtime::flight::RecorderSummary;
use crate::runtime::run::{self, RunSummary};
use crate::runtime::stop;

/// The firmware. On the robot: `ridgeline run --config FILE` (its devices
/// per the [runtime] section). `--sim`: the same process on the simulated
/// hardware of a scenario, to its goal; exits 0 when the goal is reached.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The simulated hardware instead of the robot's devices.
    #[arg(long)]
    pub sim: bool,
    /// Scenario of the simulation.
    #[arg(long, value_enum, default_value = "A", requires = "sim")]
    pub scenario: ScenarioName,
    /// Seed of the scenario, the robot's noise and the sensors' noise.
    #[arg(long, default_value_t = 1, requires = "sim")]
    pub seed: u64,
    /// Learned reward; default: one trained on scenario A's simulated demonstrations.
    #[arg(long, value_name = "FILE", requires = "sim")]
    pub reward: Option<PathBuf>,
    /// Plan on the geometric cost (γ + ω) instead of a learned one.
    #[arg(long, conflicts_with = "reward", requires = "sim")]
    pub geometric: bool,
    /// X,Y,YAW of the goal (m, m, rad or e.g. 90deg); default: the scenario's goal region.
    #[arg(long, value_parser = super::values::parse_pose_xyz, allow_hyphen_values = true, requires = "sim")]
    pub goal: Option<[f64; 3]>,
    /// Step every stage in a fixed order on a simulated clock: runs repeat exactly.
    #[arg(long, requires = "sim")]
    pub lockstep: bool,
    /// Put the chassis twin and the firmware on this CAN interface (vcan0, say).
    #[arg(long, value_name = "IFACE", requires = "sim")]
    pub can: Option<String>,
    /// With --lockstep --can: the chassis twin is the separate process
    /// `ridgeline chassis-twin --can IFACE` (same scenario, seed and
    /// --config), started first; it follows the firmware's clock.
    #[arg(long, requires_all = ["lockstep", "can"])]
    pub chassis_process: bool,
    /// Write the run's summary (JSON).
    #[arg(long, value_name = "FILE", requires = "sim")]
    pub summary: Option<PathBuf>,
    /// Draw the final cost map, the routes and the driven trajectory.
    #[arg(long, value_name = "FILE", requires = "sim")]
    pub png: Option<PathBuf>,
    /// Log every wheel command (CSV: tick, t, v, ω, mode).
    #[arg(long, value_name = "FILE", requires = "sim")]
    pub commands: Option<PathBuf>,
    /// Give up after this many seconds (default: [runtime] sim_timeout_s).
    #[arg(long, requires = "sim", allow_negative_numbers = true)]
    pub timeout: Option<f64>,
    /// Demonstration sets go here (overrides [recording] folder).
    #[arg(long, value_name = "DIR", requires = "sim")]
    pub demos: Option<PathBuf>,
    /// No goal: drive by hand with `ridgeline teleop --keyboard --sim` (real
    /// time) until Ctrl-C; exits 0.
    #[arg(long, requires = "sim", conflicts_with_all = ["lockstep", "goal"])]
    pub by_hand: bool,
    /// Record the run into this MCAP file (the flight recorder: every bus
    /// message, Foxglove's views, a decimated LiDAR cloud); on the robot
    /// without it, [recorder] enabled records into its folder.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Stay in standby after a watchdog's safe stop (real time), instead of
    /// resuming once healthy as the simulation's operator does.
    #[arg(long, requires = "sim")]
    pub no_resume: bool,
}

/// What `ridgeline run` did: nothing to say on the robot (the service
/// logs), a simulated run's summary with `--sim`.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// The simulated run (as in its `--summary` file).
    pub run: Option<RunSummary>,
    /// `--by-hand`: driven by hand, no goal to reach.
    pub by_hand: bool,
    /// `--record`: what the flight recorder kept.
    pub recording: Option<RecorderSummary>,
    pub files: Vec<PathBuf>,
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(f.input_opt("--reward", self.reward.as_deref())
            .output_opt("--summary", self.summary.as_deref())
            .output_opt("--png", self.png.as_deref())
            .output_opt("--commands", self.commands.as_deref())
            .output_opt("--record", self.record.as_deref()))
    }

    fn run(self, ctx: &Context) -> Result<Summary> {
        let mut config = ctx.config.clone();
        if let Some(dir) = &self.demos {
            config.recording.folder = dir.display().to_string();
        }
        // --timeout is runtime.sim_timeout_s, within its range.
        if let Some(t) = self.timeout {
            config.runtime.sim_timeout_s = t;
            config.runtime.validate("--timeout")?;
        }
        let config = &config;
        if !self.sim {
            if ctx.config_path.is_none() {
                anyhow::bail!(
                    "`ridgeline run` drives the robot with the devices of a configuration: \
                     give --config FILE (see systemd/ridgeline.toml), or --sim for the simulation"
                );
            }
            let record = self.record.as_deref().map(|p| (p, ctx.force));
            run::run_robot(config, record)?;
            return Ok(Summary {
                run: None,
                recording: None,
                by_hand: false,
                files: Vec::new(),
            });
        }
        // Until the firmware runs (the default reward's training), a signal
        // ends the process at once; then the run stops itself safely.
        stop::install()?;
        let theta = if self.geometric {
            None
        } else if let Some(path) = &self.reward {
            Some(crate::reward::Reward::load_for(path, config)?.theta)
        } else {
            crate::note!(
                "training a reward on scenario A's {} simulated demonstrations (--reward FILE to use your own)…",
                config.eval.demos
            );
            Some(run::default_reward(config, self.seed)?)
        };
        let options = run::SimOptions {
            scenario: self.scenario,
            seed: self.seed,
            theta,
            goal: self.goal,
            lockstep: self.lockstep,
            can: self.can,
            chassis_process: self.chassis_process,
            domain: if self.lockstep {
                crate::runtime::bus::Domain::private("ls")
            } else {
                run::domain(&config.runtime, true)
            },
            progress: true,
            fault: None,
            timeout_s: if self.by_hand && self.timeout.is_none() {
                f64::INFINITY
            } else {
                config.runtime.sim_timeout_s
            },
            resume: !self.no_resume,
            by_hand: self.by_hand,
            record: self.record.clone(),
            replace_recording: ctx.force,
        };
        crate::note!(
            "scenario {:?}: {} firmware on the simulated Ouster (UDP), SBG (serial) and chassis (CAN){}",
            self.scenario,
            if self.lockstep {
                "lock-step"
            } else {
                "real-time"
            },
            options
                .can
                .as_ref()
                .map_or(String::new(), |i| format!(" on {i}"))
        );
        stop::cooperate();
        let outcome = run::run_sim(&options, config)?;
        let files = run::write_outputs(
            &outcome,
            config,
            self.summary.as_deref(),
            self.png.as_deref(),
            self.commands.as_deref(),
        )?;
        Ok(Summary {
            recording: outcome.recording,
            run: Some(outcome.summary),
            by_hand: self.by_hand,
            files,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Some(s) = &self.run else {
            return Ok(());
        };
        writeln!(
            f,
            "{}: {} in {:.1} s, {:.1} m driven (CSR {}), {} plans; control tick p99 {:.0} µs, wake-up late p99 {:.0} µs, {} deadline misses; cost map {:.1} ms p99 after its frame",
            if s.reached {
                "reached the goal"
            } else if s.interrupted.is_some() {
                "interrupted"
            } else if self.by_hand {
                "drove by hand"
            } else {
                "did not reach the goal"
            },
            s.end,
            s.time_s,
            s.tl_m,
            csr_text(s.csr),
            s.plans,
            s.tick_us.p99,
            s.wake_late_us.p99,
            s.deadline_misses,
            s.costmap_latency_ms.p99,
        )?;
        if let Some(r) = &self.recording {
            writeln!(f, "{r} (`ridgeline log info FILE`)")?;
        }
        fmt_wrote(f, &self.files)
    }
}

impl Report for Summary {
    /// The simulated run's summary; nothing on the robot (the service logs).
    fn json(&self) -> Result<Vec<String>> {
        match &self.run {
            Some(_) => Ok(vec![serde_json::to_string(self)?]),
            None => Ok(Vec::new()),
        }
    }

    /// A run that entered lethal ground, was interrupted (exit 130/143) or
    /// did not reach its goal fails, after its summary.
    fn verdict(&self) -> Result<()> {
        let Some(s) = &self.run else {
            return Ok(());
        };
        if let Some([x, y]) = s.entered_lethal {
            anyhow::bail!("the robot entered ground-truth lethal ground at ({x:.2}, {y:.2}) m");
        }
        if s.interrupted.is_some() {
            stop::check(|| {
                "the run until then is summarised above and in the files written".into()
            })?;
        }
        if !s.reached && !self.by_hand {
            anyhow::bail!("the goal was not reached: {}", s.end);
        }
        Ok(())
    }
}
