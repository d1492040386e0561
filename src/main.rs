//! The `ridgeline` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use ridgeline::commands::{self, CostFunction};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::files::dem::GeometryOverride;
use ridgeline::files::outputs::FileUse;
use ridgeline::plan::Pose;
use ridgeline::runtime::stop;
use ridgeline::{note, say};

#[derive(Parser)]
#[command(
    name = "ridgeline",
    version,
    about = "Learned risk cost maps, planning and control for a wheeled robot on uneven terrain"
)]
struct Cli {
    /// Configuration file (TOML); keys left out take their defaults.
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Replace an existing default output (path.csv, reward.json, xyz.npy)
    /// and a demonstration set in `scenario --out-dir`. Never an input.
    #[arg(long, global = true)]
    force: bool,
    #[command(subcommand)]
    command: Command,
}

/// The DEM a cost map is made of, and the reward that prices it.
#[derive(clap::Args)]
struct MapArgs {
    /// DEM: .npy (with a .json sidecar) or .asc.
    #[arg(long, value_name = "FILE")]
    dem: PathBuf,
    /// Learned reward (reward.json); without it the cost is the geometric γ + ω.
    #[arg(long, value_name = "FILE")]
    reward: Option<PathBuf>,
    /// Cell side (m), overriding the DEM's own.
    #[arg(long)]
    resolution: Option<f64>,
    /// World x,y (m) of the outer corner of cell (0, 0), overriding the DEM's own.
    #[arg(long, value_parser = parse_origin, allow_hyphen_values = true)]
    origin: Option<[f64; 2]>,
}

impl MapArgs {
    /// The DEM and the reward, as inputs.
    fn inputs(&self, f: FileUse) -> FileUse {
        f.dem_input("--dem", &self.dem)
            .input_opt("--reward", self.reward.as_deref())
    }

    fn overrides(&self) -> GeometryOverride {
        GeometryOverride {
            resolution_m: self.resolution,
            origin_m: self.origin,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Generate a terrain scenario with simulated demonstrations.
    Scenario {
        /// A: hill (training), B: uneven mounds, C: urban curb with ramps.
        #[arg(long, value_enum)]
        name: ScenarioName,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Number of demonstrations (default: demonstrator.demos of the config).
        #[arg(long)]
        demos: Option<usize>,
        /// A new folder, or one without a set (meta.json) unless --force.
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
    },
    /// Slope, roughness, feature states and the cost map of a DEM.
    Costmap {
        #[command(flatten)]
        map: MapArgs,
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
    },
    /// Learn a reward from a demonstration set by MCE IRL.
    Train {
        /// The demonstration set (meta.json, the DEM, demo-NNN.csv).
        #[arg(long, value_name = "DIR")]
        demos: PathBuf,
        /// Where to write the learned reward [default: reward.json, not
        /// replaced without --force].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Also write the exact problem solved (MDP, demonstrations, result) as JSON.
        #[arg(long, value_name = "FILE")]
        dump_mdp: Option<PathBuf>,
        /// Also draw the convergence curve (log10 max |Δθ| per iteration) as PNG.
        #[arg(long, value_name = "FILE")]
        plot: Option<PathBuf>,
    },
    /// Plan a path on a DEM's cost map with the risk-aware Hybrid A*.
    Plan {
        #[command(flatten)]
        map: MapArgs,
        /// Start pose x,y,yaw (m, m, rad; or the yaw in degrees as 90deg).
        #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
        start: Pose,
        /// Goal pose x,y,yaw (m, m, rad; or the yaw in degrees as 90deg).
        #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
        goal: Pose,
        /// Where to write the path (CSV x,y,yaw,dir) [default: path.csv,
        /// not replaced without --force].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Also draw the cost map with the path(s) as PNG.
        #[arg(long, value_name = "FILE")]
        png: Option<PathBuf>,
        /// Print one JSON line per plan instead of text.
        #[arg(long)]
        json: bool,
        /// risk: eq. 17; standard: distance only; both: the two compared (the paper's Table 3).
        #[arg(long, value_enum, default_value_t = CostFunction::Risk)]
        cost_function: CostFunction,
    },
    /// Drive a planned path with the MPC on the simulated robot over the DEM.
    Track {
        #[command(flatten)]
        map: MapArgs,
        /// The path (CSV x,y,yaw,dir, as `plan` writes it).
        #[arg(long, value_name = "FILE")]
        path: PathBuf,
        /// Seed of the robot's noise; the same seed gives the same run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also write the driven trajectory (CSV t,x,y,yaw,v,omega).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Also draw the path and the driven trajectory over the cost map as PNG.
        #[arg(long, value_name = "FILE")]
        png: Option<PathBuf>,
        /// Print one JSON line instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The paper's comparison: the method, MPL and IOC learn from the same
    /// demonstrations on A, plan with the same Hybrid A* and drive with the same
    /// MPC on every scenario; writes table.md, results.json and figures.
    Eval(commands::EvalRequest),
    /// Build the DEM of a drive from LiDAR frames and poses by elevation
    /// mapping: a recording (pcap + poses CSV), or the Ouster twin over a
    /// scenario (--sim), with its error against the truth.
    Map(commands::MapRequest),
    /// Field tools: decode what a device sends, one JSON line per message.
    #[command(subcommand)]
    Inspect(Inspect),
    /// The firmware. On the robot: `ridgeline run --config FILE` (its devices
    /// per the [runtime] section). `--sim`: the same process on the simulated
    /// hardware of a scenario, to its goal; exits 0 when the goal is reached.
    Run(RunArgs),
    /// The simulated chassis as a process of its own on a CAN interface: it
    /// takes the firmware's 0x111 commands, drives the simulated robot over
    /// the scenario's true surface in real time, answers with the chassis's
    /// frames, and publishes the robot's true base for
    /// `run --sim --lockstep --can IFACE --chassis-process`. Runs until
    /// SIGTERM or Ctrl-C.
    ChassisTwin {
        /// The CAN interface (vcan0, say).
        #[arg(long, value_name = "IFACE")]
        can: String,
        /// The scenario whose surface the robot drives on.
        #[arg(long, value_enum, default_value = "A")]
        scenario: ScenarioName,
        /// Seed of the scenario and the robot's noise (as the firmware's run).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Drive the robot by hand: a terminal UI publishing teleop commands at
    /// 50 Hz (↑/w ↓/s speed, ←/a →/d turn, space stop, q quit) and showing
    /// the firmware's mode, commanded and measured speed, battery and faults.
    Teleop {
        /// The keyboard (the default; its UI holds the dead-man while it runs).
        #[arg(long, conflicts_with = "gamepad")]
        keyboard: bool,
        /// A gamepad: left shoulder the dead-man, left stick speed, right stick
        /// turn; Start records, Select quits (built with `--features gamepad`).
        #[arg(long)]
        gamepad: bool,
        /// The demonstration set `r` records into (default: [recording] set).
        #[arg(long, value_name = "NAME", default_value = "")]
        set: String,
        /// The real-time simulation's firmware (`run --sim`), not the robot's.
        #[arg(long)]
        sim: bool,
    },
    /// Send the running firmware a goal (world frame); autonomy starts on it.
    Goal {
        /// X,Y,YAW: metres, metres, radians (or degrees as 90deg).
        #[arg(value_parser = parse_pose_xyz, allow_hyphen_values = true)]
        goal: [f64; 3],
        /// The real-time simulation's firmware (`run --sim`), not the robot's.
        #[arg(long)]
        sim: bool,
    },
    /// The running firmware's state: mode, rates, sensor ages, loop figures, faults.
    Status {
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// The real-time simulation's firmware (`run --sim`), not the robot's.
        #[arg(long)]
        sim: bool,
    },
    /// Stop the robot: a safe stop, then standby (a new goal or resume restarts it).
    Stop {
        /// The real-time simulation's firmware (`run --sim`), not the robot's.
        #[arg(long)]
        sim: bool,
    },
    /// Show or check the configuration.
    #[command(group(clap::ArgGroup::new("what").required(true).args(["print_default", "check"])))]
    Config {
        /// Print the full documented default configuration.
        #[arg(long)]
        print_default: bool,
        /// Check a configuration file and print it with every default filled in.
        #[arg(long, value_name = "FILE")]
        check: Option<PathBuf>,
    },
}

/// `ridgeline run`.
#[derive(clap::Args)]
struct RunArgs {
    /// The simulated hardware instead of the robot's devices.
    #[arg(long)]
    sim: bool,
    /// Scenario of the simulation.
    #[arg(long, value_enum, default_value = "A", requires = "sim")]
    scenario: ScenarioName,
    /// Seed of the scenario, the robot's noise and the sensors' noise.
    #[arg(long, default_value_t = 1, requires = "sim")]
    seed: u64,
    /// Learned reward; default: one trained on scenario A's simulated demonstrations.
    #[arg(long, value_name = "FILE", requires = "sim")]
    reward: Option<PathBuf>,
    /// Plan on the geometric cost (γ + ω) instead of a learned one.
    #[arg(long, conflicts_with = "reward", requires = "sim")]
    geometric: bool,
    /// X,Y,YAW of the goal (m, m, rad or e.g. 90deg); default: the scenario's goal region.
    #[arg(long, value_parser = parse_pose_xyz, allow_hyphen_values = true, requires = "sim")]
    goal: Option<[f64; 3]>,
    /// Step every stage in a fixed order on a simulated clock: runs repeat exactly.
    #[arg(long, requires = "sim")]
    lockstep: bool,
    /// Put the chassis twin and the firmware on this CAN interface (vcan0, say).
    #[arg(long, value_name = "IFACE", requires = "sim")]
    can: Option<String>,
    /// With --lockstep --can: the chassis twin is the separate process
    /// `ridgeline chassis-twin --can IFACE` (same scenario, seed and
    /// --config), started first; the ticks keep to the wall clock.
    #[arg(long, requires_all = ["lockstep", "can"])]
    chassis_process: bool,
    /// Write the run's summary (JSON).
    #[arg(long, value_name = "FILE", requires = "sim")]
    summary: Option<PathBuf>,
    /// Draw the final cost map, the routes and the driven trajectory.
    #[arg(long, value_name = "FILE", requires = "sim")]
    png: Option<PathBuf>,
    /// Log every wheel command (CSV: tick, t, v, ω, mode).
    #[arg(long, value_name = "FILE", requires = "sim")]
    commands: Option<PathBuf>,
    /// Give up after this many seconds (default: [runtime] sim_timeout_s).
    #[arg(long, requires = "sim", allow_negative_numbers = true)]
    timeout: Option<f64>,
    /// Demonstration sets go here (overrides [recording] folder).
    #[arg(long, value_name = "DIR", requires = "sim")]
    demos: Option<PathBuf>,
    /// No goal: drive by hand with `ridgeline teleop --keyboard --sim` (real
    /// time) until Ctrl-C; exits 0.
    #[arg(long, requires = "sim", conflicts_with_all = ["lockstep", "goal"])]
    by_hand: bool,
    /// Stay in standby after a watchdog's safe stop (real time), instead of
    /// resuming once healthy as the simulation's operator does.
    #[arg(long, requires = "sim")]
    no_resume: bool,
}

/// The default outputs, written in the current folder.
const PLAN_OUT: &str = "path.csv";
const TRAIN_OUT: &str = "reward.json";
const LIDAR_OUT: &str = "xyz.npy";

/// The output `out`, or the default; and whether the user named it.
fn named_or(out: &Option<PathBuf>, default: &str) -> (PathBuf, bool) {
    match out {
        Some(p) => (p.clone(), true),
        None => (PathBuf::from(default), false),
    }
}

impl Command {
    /// The files the command reads and writes, checked before it starts
    /// ([`FileUse::check`]); `--config` is added by the caller.
    fn files(&self, config: &Config) -> Result<FileUse> {
        let f = FileUse::new();
        Ok(match self {
            Command::Scenario { demos, out_dir, .. } => f
                .outputs_in(
                    "--out-dir",
                    out_dir,
                    commands::scenario_files(*demos, config)?,
                )
                .new_set("--out-dir", out_dir),
            Command::Costmap { map, out_dir } => {
                map.inputs(f)
                    .outputs_in("--out-dir", out_dir, commands::COSTMAP_FILES)
            }
            Command::Train {
                demos,
                out,
                dump_mdp,
                plot,
            } => {
                let (out, named) = named_or(out, TRAIN_OUT);
                f.set_input("--demos", demos)
                    .output_named("--out", &out, named)
                    .output_opt("--dump-mdp", dump_mdp.as_deref())
                    .output_opt("--plot", plot.as_deref())
            }
            Command::Plan {
                map,
                out,
                png,
                cost_function,
                ..
            } => {
                let (out, named) = named_or(out, PLAN_OUT);
                let mut f = map.inputs(f).output_named("--out", &out, named);
                if *cost_function == CostFunction::Both {
                    f = f.output_named(
                        "--out (its standard path)",
                        &commands::standard_path(&out),
                        named,
                    );
                }
                f.output_opt("--png", png.as_deref())
            }
            Command::Track {
                map,
                path,
                out,
                png,
                ..
            } => map
                .inputs(f)
                .input("--path", path)
                .output_opt("--out", out.as_deref())
                .output_opt("--png", png.as_deref()),
            Command::Eval(request) => request
                .test_dems
                .iter()
                .fold(f, |f, d| f.dem_input("--test-dem", d))
                .outputs_in("--out-dir", &request.out_dir, commands::eval_files(request)),
            Command::Map(request) => f
                .input_opt("--metadata", request.metadata.as_deref())
                .input_opt("--pcap", request.pcap.as_deref())
                .input_opt("--poses", request.poses.as_deref())
                .input_opt("--trajectory", request.trajectory.as_deref())
                .outputs_in("--out-dir", &request.out_dir, commands::MAP_FILES),
            Command::Inspect(Inspect::Can { candump, .. }) => {
                f.input_opt("--candump", candump.as_deref())
            }
            Command::Inspect(Inspect::Ins { file, .. }) => f.input_opt("--file", file.as_deref()),
            Command::Inspect(Inspect::Lidar {
                metadata,
                pcap,
                out,
                ..
            }) => {
                let (out, named) = named_or(out, LIDAR_OUT);
                f.input("--metadata", metadata)
                    .input_opt("--pcap", pcap.as_deref())
                    .output_named("--out", &out, named)
            }
            Command::Run(args) => f
                .input_opt("--reward", args.reward.as_deref())
                .output_opt("--summary", args.summary.as_deref())
                .output_opt("--png", args.png.as_deref())
                .output_opt("--commands", args.commands.as_deref()),
            Command::Config { check, .. } => f.input_opt("--check", check.as_deref()),
            Command::ChassisTwin { .. }
            | Command::Teleop { .. }
            | Command::Goal { .. }
            | Command::Status { .. }
            | Command::Stop { .. } => f,
        })
    }
}

fn parse_origin(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let parse = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
    match parts.as_slice() {
        [x, y] => match (parse(x), parse(y)) {
            (Some(x), Some(y)) => Ok([x, y]),
            _ => Err(format!("'{text}' is not two finite numbers x,y (m)")),
        },
        _ => Err(format!(
            "'{text}' is not of the form x,y (m), for example --origin=-10,-10"
        )),
    }
}

/// The largest yaw taken (rad, either sign: two turns); beyond it a yaw
/// is a mistake, most likely degrees without their `deg`.
const MAX_YAW_RAD: f64 = 4.0 * std::f64::consts::PI;

/// A pose `x,y,yaw` (m, m, and the yaw in radians or, suffixed `deg`,
/// degrees), as every command takes one: `--start`, `--goal`, `goal`.
fn parse_pose_xyz(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let number = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite());
    let yaw = |s: &str| match s.strip_suffix("deg") {
        Some(d) => number(d.trim()).map(f64::to_radians),
        None => number(s),
    };
    match parts.as_slice() {
        [x, y, a] => match (number(x), number(y), yaw(a)) {
            (Some(_), Some(_), Some(rad)) if rad.abs() > MAX_YAW_RAD => Err(format!(
                "'{text}': the yaw {a} is more than two turns (±{MAX_YAW_RAD:.4} rad); \
                 give radians, or degrees as e.g. 90deg"
            )),
            (Some(x), Some(y), Some(a)) => Ok([x, y, a]),
            _ => Err(format!(
                "'{text}' is not three finite numbers x,y,yaw (m, m, rad or e.g. 90deg)"
            )),
        },
        _ => Err(format!(
            "'{text}' is not of the form x,y,yaw (m, m, rad), for example --start=2,10,0 or --goal=18,10,90deg"
        )),
    }
}

/// [`parse_pose_xyz`] as a planner's [`Pose`].
fn parse_pose(text: &str) -> Result<Pose, String> {
    parse_pose_xyz(text).map(|[x, y, yaw]| Pose::new(x, y, yaw))
}

/// One line naming the files written into `dir`, runs of numbered files shortened.
fn print_written(dir: &std::path::Path, files: &[PathBuf]) -> Result<()> {
    let names: Vec<String> = files
        .iter()
        .map(|f| {
            f.file_name().map_or_else(
                || f.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        })
        .collect();
    let demos: Vec<&String> = names.iter().filter(|n| n.starts_with("demo-")).collect();
    let mut shown: Vec<String> = names
        .iter()
        .filter(|n| !n.starts_with("demo-"))
        .cloned()
        .collect();
    match demos.as_slice() {
        [] => {}
        [one] => shown.push((*one).clone()),
        [first, .., last] => shown.push(format!("{first} … {last}")),
    }
    say!("  wrote into {}: {}", dir.display(), shown.join(", "))
}

/// The plans as text (a TL/CSR table when there are two) or JSON lines.
fn print_plans(outcomes: &[commands::PlanOutcome], json: bool) -> Result<()> {
    for o in outcomes {
        let report = o.result.as_ref().ok();
        if json {
            let line = serde_json::json!({
                "cost_function": o.cost_function,
                "status": o.result.as_ref().map_or_else(|e| e.status(), |_| "reached"),
                "planning_ms": report.map(|r| r.planning_ms),
                "length_m": o.length_m,
                "cost": report.map(|r| r.cost),
                "csr": o.csr,
                "expansions": report.map(|r| r.expansions),
                "error": o.result.as_ref().err().map(|e| e.to_string()),
            });
            say!("{line}")?;
            continue;
        }
        match &o.result {
            Ok(r) => say!(
                "{} cost: planned {:.2} m (cost {:.2}, CSR {}) in {:.2} ms, {} expansions{}",
                o.cost_function,
                o.length_m,
                r.cost,
                o.csr.map_or_else(|| "-".to_string(), |c| format!("{c:.3}")),
                r.planning_ms,
                r.expansions,
                if r.h2d_reused { " (h_2d reused)" } else { "" }
            )?,
            Err(e) => say!("{} cost: {}", o.cost_function, e.status())?,
        }
        if let Some(f) = &o.file {
            say!(
                "  wrote {} ({} poses{})",
                f.display(),
                o.poses,
                if o.result.is_err() { ", partial" } else { "" }
            )?;
        }
    }
    if outcomes.len() > 1 && !json {
        say!("cost function   TL (m)   CSR")?;
        for o in outcomes {
            say!(
                "{:<15} {:>6.2}   {}",
                o.cost_function,
                o.length_m,
                o.csr.map_or_else(|| "-".to_string(), |c| format!("{c:.3}"))
            )?;
        }
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    let config = Config::load_or_default(cli.config.as_deref())?;
    cli.command
        .files(&config)?
        .input_opt("--config", cli.config.as_deref())
        .check(cli.force)?;
    match cli.command {
        Command::Scenario {
            name,
            seed,
            demos,
            out_dir,
        } => {
            let s = commands::scenario(name, seed, demos, &config, &out_dir)?;
            say!(
                "scenario {name:?}, seed {seed}: 20 m × 20 m at 0.1 m, {} demonstrations (mean length {:.1} m)",
                s.demos,
                s.mean_length_m
            )?;
            print_written(&out_dir, &s.files)?;
        }
        Command::Costmap { map, out_dir } => {
            let s = commands::costmap(
                &map.dem,
                map.overrides(),
                map.reward.as_deref(),
                &config,
                &out_dir,
            )?;
            let share = |n: usize| 100.0 * n as f64 / (s.rows * s.cols) as f64;
            let range = s.cost_range.map_or_else(
                || "none".to_string(),
                |(lo, hi)| format!("cost {lo:.3}–{hi:.3}"),
            );
            say!(
                "{} cost map of {} × {} cells: {:.1}% traversable ({range}), {:.1}% lethal, {:.1}% unknown; features in {:.2} ms (one cold run)",
                if s.learned { "learned" } else { "geometric" },
                s.rows,
                s.cols,
                share(s.traversable),
                share(s.lethal),
                share(s.unknown),
                s.features_ms
            )?;
            print_written(&out_dir, &s.files)?;
        }
        Command::Train {
            demos,
            out,
            dump_mdp,
            plot,
        } => {
            use std::io::IsTerminal;
            stop::install()?;
            let terminal = std::io::stderr().is_terminal();
            let progress = |k: usize, step: f64| {
                if terminal && k.is_multiple_of(10) {
                    use std::io::Write as _;
                    let _ = write!(
                        std::io::stderr(),
                        "\r  iteration {k}: max |Δθ| = {step:.2e}   "
                    );
                }
            };
            let (out, _) = named_or(&out, TRAIN_OUT);
            let s = commands::train(
                &demos,
                &config,
                &out,
                dump_mdp.as_deref(),
                plot.as_deref(),
                progress,
            )?;
            if terminal {
                note!("");
            }
            let t = &s.training;
            let (lo, hi) = t
                .theta
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                    (l.min(v), h.max(v))
                });
            say!(
                "trained on {} demonstrations{}: {} iterations, {} (final max |Δθ| {:.1e}), gradient norm {:.1e}, θ in [{lo:.2}, {hi:.2}]; optimisation {:.3} s, whole command {:.3} s",
                s.demos_used,
                if s.skipped.is_empty() {
                    String::new()
                } else {
                    format!(" ({} skipped, see the warnings)", s.skipped.len())
                },
                t.iterations,
                match t.stop {
                    ridgeline::irl::mce::StopReason::Converged => "converged",
                    ridgeline::irl::mce::StopReason::IterationCap => "stopped at the iteration cap",
                },
                t.trace_log10_max_step
                    .last()
                    .map_or(f64::NAN, |l| 10f64.powf(*l)),
                t.gradient.iter().map(|g| g * g).sum::<f64>().sqrt(),
                s.optimisation_s,
                s.wall_s
            )?;
            for f in &s.files {
                say!("  wrote {}", f.display())?;
            }
        }
        Command::Plan {
            map,
            start,
            goal,
            out,
            png,
            json,
            cost_function,
        } => {
            let (out, _) = named_or(&out, PLAN_OUT);
            let outcomes = commands::plan(
                &map.dem,
                map.overrides(),
                map.reward.as_deref(),
                &config,
                start,
                goal,
                cost_function,
                &out,
                png.as_deref(),
            )?;
            print_plans(&outcomes, json)?;
            if let Some(png) = &png
                && !json
            {
                say!("  wrote {}", png.display())?;
            }
            if let Some(failed) = outcomes.iter().find_map(|o| o.result.as_ref().err()) {
                anyhow::bail!("{failed}");
            }
        }
        Command::Track {
            map,
            path,
            seed,
            out,
            png,
            json,
        } => {
            let s = commands::track(
                &map.dem,
                map.overrides(),
                map.reward.as_deref(),
                &config,
                &path,
                seed,
                out.as_deref(),
                png.as_deref(),
            )?;
            let run = &s.run;
            let (rms, max) = run.cross_track_m();
            let (heading_rms, _) = run.heading_error_rad();
            let (p50, p99) = run.solve_us_percentiles();
            let (roll, pitch) = run.max_roll_pitch_rad();
            let (iterations_max, capped) = run.mpc_iterations();
            if json {
                let line = serde_json::json!({
                    "reached": run.reached,
                    "time_s": run.time_s(),
                    "cross_track_rms_m": rms,
                    "cross_track_max_m": max,
                    "heading_rms_rad": heading_rms,
                    "solve_us_p50": p50,
                    "solve_us_p99": p99,
                    "max_roll_rad": roll,
                    "max_pitch_rad": pitch,
                    "goal_distance_m": run.goal_distance_m,
                    "mpc_iterations_max": iterations_max,
                    "mpc_solves_at_cap": capped,
                    "solves": run.samples.len(),
                    "failure": run.failure.as_ref().map(|f| f.to_string()),
                    "failure_kind": run.failure.as_ref().map(|f| f.kind()),
                });
                say!("{line}")?;
            } else {
                say!(
                    "{} after {:.2} s: cross-track RMS {rms:.3} m (max {max:.3} m), heading RMS {heading_rms:.3} rad, \
                     MPC solve p50 {p50:.1} µs / p99 {p99:.1} µs, max roll {roll:.3} rad, max pitch {pitch:.3} rad",
                    if run.reached {
                        format!("reached the goal ({:.3} m from it)", run.goal_distance_m)
                    } else {
                        "did not reach the goal".to_string()
                    },
                    run.time_s()
                )?;
                say!(
                    "  {} MPC solves, at most {iterations_max} ADMM iterations, {capped} stopped at mpc.max_iterations",
                    run.samples.len()
                )?;
                for f in &s.files {
                    say!("  wrote {}", f.display())?;
                }
            }
            if let Some(f) = &run.failure {
                anyhow::bail!("the run failed: {f}");
            }
        }
        Command::Eval(request) => {
            stop::install()?;
            let bar = indicatif::ProgressBar::new(1);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:40}] {pos}/{len} {msg}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            let mut progress = |done: u64, total: u64, what: &str| {
                bar.set_length(total);
                bar.set_position(done);
                bar.set_message(what.to_string());
            };
            let summary = commands::eval(&request, &config, &mut progress);
            bar.finish_and_clear();
            let summary = summary?;
            ridgeline::runtime::console::print(format_args!("{}", summary.table))?;
            say!("\nevaluated in {:.1} s", summary.wall_s)?;
            for f in &summary.files {
                say!("  wrote {}", f.display())?;
            }
        }
        Command::Map(request) => {
            stop::install()?;
            let s = commands::map(&request, &config)?;
            say!(
                "mapped {} frames: {} points kept, {} of {} cells observed ({:.1}%); update {:.2} ms median, {:.2} ms max",
                s.frames,
                s.points_kept,
                s.cells_observed,
                s.cells,
                100.0 * s.cells_observed as f64 / s.cells.max(1) as f64,
                s.update_ms[0],
                s.update_ms[1]
            )?;
            if let Some((rms, cells)) = s.reconstruction {
                say!(
                    "against the true DEM: RMS height error {:.1} mm over the {cells} cells seen at least 5 times",
                    rms * 1e3
                )?;
            }
            for f in &s.files {
                say!("  wrote {}", f.display())?;
            }
        }
        Command::Inspect(what) => inspect(what)?,
        Command::Run(args) => run_command(args, cli.config.as_deref(), &config)?,
        Command::ChassisTwin {
            can,
            scenario,
            seed,
        } => {
            let s = ridgeline::runtime::run::chassis_twin(&config, &can, scenario, seed)?;
            say!(
                "chassis twin on {can} ended: {} motion commands taken, {:.1} m driven, {} command timeouts{}",
                s.commands,
                s.driven_m,
                s.timeouts,
                s.failure
                    .map_or(String::new(), |f| format!("; the robot stopped: {f}"))
            )?;
        }
        Command::Teleop {
            keyboard: _,
            gamepad,
            sim,
            set,
        } => {
            if gamepad {
                ridgeline::runtime::teleop::gamepad(&config, sim, &set)?
            } else {
                ridgeline::runtime::teleop::keyboard(&config, sim, &set)?
            }
        }
        Command::Goal { goal, sim } => ridgeline::runtime::ops::goal(&config, sim, goal)?,
        Command::Status { json, sim } => ridgeline::runtime::ops::status(&config, sim, json)?,
        Command::Stop { sim } => ridgeline::runtime::ops::stop(&config, sim)?,
        Command::Config {
            print_default,
            check,
        } => match check {
            None => {
                debug_assert!(print_default, "clap requires one of the two");
                ridgeline::runtime::console::print(format_args!(
                    "{}",
                    Config::documented_default()
                ))?;
            }
            Some(path) => {
                let c = Config::load(&path)?;
                say!("# {}: valid", path.display())?;
                ridgeline::runtime::console::print(format_args!(
                    "{}",
                    toml::to_string(&c).context("printing the configuration")?
                ))?;
            }
        },
    }
    Ok(())
}

fn run_command(
    args: RunArgs,
    config_path: Option<&std::path::Path>,
    config: &Config,
) -> Result<()> {
    use ridgeline::runtime::run;
    let mut config = config.clone();
    if let Some(dir) = &args.demos {
        config.recording.folder = dir.display().to_string();
    }
    // --timeout is runtime.sim_timeout_s, within its range.
    if let Some(t) = args.timeout {
        config.runtime.sim_timeout_s = t;
        config.runtime.validate("--timeout")?;
    }
    let config = &config;
    if !args.sim {
        if config_path.is_none() {
            anyhow::bail!(
                "`ridgeline run` drives the robot with the devices of a configuration: \
                 give --config FILE (see systemd/ridgeline.toml), or --sim for the simulation"
            );
        }
        return run::run_robot(config);
    }
    // Until the firmware runs (the default reward's training), a signal
    // ends the process at once; then the run stops itself safely.
    stop::install()?;
    let theta = if args.geometric {
        None
    } else if let Some(path) = &args.reward {
        Some(ridgeline::reward::Reward::load_for(path, config)?.theta)
    } else {
        note!(
            "training a reward on scenario A's {} simulated demonstrations (--reward FILE to use your own)…",
            config.eval.demos
        );
        Some(run::default_reward(config, args.seed)?)
    };
    let options = run::SimOptions {
        scenario: args.scenario,
        seed: args.seed,
        theta,
        goal: args.goal,
        lockstep: args.lockstep,
        can: args.can,
        chassis_process: args.chassis_process,
        domain: if args.lockstep {
            ridgeline::runtime::bus::Domain::private("ls")
        } else {
            run::domain(&config.runtime, true)
        },
        progress: true,
        fault: None,
        timeout_s: if args.by_hand && args.timeout.is_none() {
            f64::INFINITY
        } else {
            config.runtime.sim_timeout_s
        },
        resume: !args.no_resume,
        by_hand: args.by_hand,
    };
    note!(
        "scenario {:?}: {} firmware on the simulated Ouster (UDP), SBG (serial) and chassis (CAN){}",
        args.scenario,
        if args.lockstep {
            "lock-step"
        } else {
            "real-time"
        },
        options
            .can
            .as_ref()
            .map_or(String::new(), |i| format!(" on {i}"))
    );
    let args_by_hand = options.by_hand;
    stop::cooperate();
    let outcome = run::run_sim(&options, config)?;
    let files = run::write_outputs(
        &outcome,
        config,
        args.summary.as_deref(),
        args.png.as_deref(),
        args.commands.as_deref(),
    )?;
    let s = &outcome.summary;
    say!(
        "{}: {} in {:.1} s, {:.1} m driven (CSR {}), {} plans; control tick p99 {:.0} µs, wake-up late p99 {:.0} µs, {} deadline misses; cost map {:.1} ms p99 after its frame",
        if s.reached {
            "reached the goal"
        } else if s.interrupted.is_some() {
            "interrupted"
        } else if args_by_hand {
            "drove by hand"
        } else {
            "did not reach the goal"
        },
        s.end,
        s.time_s,
        s.tl_m,
        s.csr.map_or_else(|| "-".to_string(), |c| format!("{c:.3}")),
        s.plans,
        s.tick_us.p99,
        s.wake_late_us.p99,
        s.deadline_misses,
        s.costmap_latency_ms.p99,
    )?;
    for f in files {
        say!("  wrote {}", f.display())?;
    }
    if let Some([x, y]) = s.entered_lethal {
        anyhow::bail!("the robot entered ground-truth lethal ground at ({x:.2}, {y:.2}) m");
    }
    if s.interrupted.is_some() {
        stop::check(|| "the run until then is summarised above and in the files written".into())?;
    }
    if !s.reached && !args_by_hand {
        anyhow::bail!("the goal was not reached: {}", s.end);
    }
    Ok(())
}

#[derive(Subcommand)]
enum Inspect {
    /// Chassis CAN frames (AgileX protocol V2), from a `candump -L` log or a live interface.
    #[command(group(clap::ArgGroup::new("source").required(true).args(["candump", "iface"])))]
    Can {
        /// A `candump -L` log (lines with or without the trailing R/T token).
        #[arg(long, value_name = "LOG")]
        candump: Option<PathBuf>,
        /// A SocketCAN interface (can0, vcan0).
        #[arg(long, value_name = "IF")]
        iface: Option<String>,
        /// Stop after this many frames.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
        frames: Option<u64>,
        /// Stop after this many seconds (live interface only).
        #[arg(long, value_parser = ridgeline::inspect::parse_seconds, allow_negative_numbers = true)]
        seconds: Option<std::time::Duration>,
    },
    /// Lidar frames (Ouster), from a capture (pcap or pcapng) or live UDP, to XYZ in an .npy.
    #[command(group(clap::ArgGroup::new("source").required(true).args(["pcap", "udp"])))]
    Lidar {
        /// The sensor's metadata JSON (GET http://SENSOR/api/v1/sensor/metadata).
        #[arg(long, value_name = "FILE")]
        metadata: PathBuf,
        /// A capture, pcap or pcapng (UDP to the metadata's lidar port).
        #[arg(long, value_name = "FILE")]
        pcap: Option<PathBuf>,
        /// Listen on this address, say 0.0.0.0:7502.
        #[arg(long, value_name = "ADDR:PORT")]
        udp: Option<std::net::SocketAddr>,
        /// Complete frames to write (more than the input holds: until it ends).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
        frames: u64,
        /// Shift each row by its pixel_shift_by_row (an image-like frame).
        #[arg(long)]
        destagger: bool,
        /// Where to write the float32 array (frames, rows, columns, 3), metres
        /// [default: xyz.npy, not replaced without --force].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// INS logs (SBG sbgECom), from a recording of the serial line or a live port.
    #[command(group(clap::ArgGroup::new("source").required(true).args(["file", "serial"])))]
    Ins {
        /// A file of raw bytes from the INS's serial line.
        #[arg(long, value_name = "FILE")]
        file: Option<PathBuf>,
        /// A serial port (say /dev/ttyUSB0).
        #[arg(long, value_name = "DEV")]
        serial: Option<String>,
        /// Baud rate of the serial port (the Ellipse's default).
        #[arg(long, default_value_t = 115_200, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(
            i64::from(*ridgeline_hal::stream::BAUD_RATES.start())..=i64::from(*ridgeline_hal::stream::BAUD_RATES.end())
        ))]
        baud: u32,
        /// Stop after this many logs.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
        logs: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_parser = ridgeline::inspect::parse_seconds, allow_negative_numbers = true)]
        seconds: Option<std::time::Duration>,
    },
}

/// `ridgeline inspect`: until its count, its time, the end of its file,
/// or a signal (then the summary of what came, exit 130 or 143).
fn inspect(what: Inspect) -> Result<()> {
    if !matches!(
        what,
        Inspect::Can {
            candump: Some(_),
            ..
        }
    ) {
        stop::install()?;
        stop::cooperate();
    }
    inspect_until_done(what)?;
    stop::check(|| "the summary is of what came before".into())?;
    Ok(())
}

fn inspect_until_done(what: Inspect) -> Result<()> {
    match what {
        Inspect::Can {
            candump,
            iface,
            frames,
            seconds,
        } => {
            let stdout = ridgeline::runtime::console::Stdout::lock;
            // A log is read as fast as it can be written: buffered (a
            // live bus is printed line by line, as it comes).
            let mut out: Box<dyn std::io::Write> = if candump.is_some() {
                Box::new(std::io::BufWriter::with_capacity(1 << 16, stdout()))
            } else {
                Box::new(stdout())
            };
            let summary = match (candump, iface) {
                (Some(log), _) => ridgeline::inspect::inspect_candump(&log, frames, &mut out)?,
                (None, Some(iface)) => {
                    let mut bus = ridgeline_hal::socketcan_bus::SocketCanBus::open(&iface)?;
                    ridgeline::inspect::inspect_bus(&mut bus, frames, seconds, &mut out)?
                }
                (None, None) => unreachable!("clap requires a source"),
            };
            let line = serde_json::json!({
                "summary": {
                    "frames": summary.frames,
                    "unknown_ids": summary.unknown,
                    "malformed": summary.malformed,
                    "bad_lines": summary.bad_lines,
                }
            });
            use std::io::Write;
            writeln!(out, "{line}")?;
            out.flush()?;
            Ok(())
        }
        Inspect::Lidar {
            metadata,
            pcap,
            udp,
            frames,
            destagger,
            out,
        } => {
            use std::io::Write;
            let (out, _) = named_or(&out, LIDAR_OUT);
            let text = std::fs::read_to_string(&metadata)
                .with_context(|| format!("{}: cannot read", metadata.display()))?;
            let meta = ridgeline_hal::ouster::Metadata::parse(&text)
                .with_context(|| format!("{}", metadata.display()))?;
            let port = meta.udp_port_lidar;
            let mut lines = ridgeline::runtime::console::Stdout::lock();
            let summary = match (pcap, udp) {
                (Some(path), _) => {
                    let f = std::fs::File::open(&path)
                        .with_context(|| format!("{}: cannot open", path.display()))?;
                    let reader = ridgeline_hal::pcap::PcapReader::new(
                        &path.display().to_string(),
                        std::io::BufReader::new(f),
                        port,
                    )?;
                    let mut source = ridgeline_hal::udp::CaptureSource::new(reader);
                    ridgeline::inspect::inspect_lidar(
                        meta,
                        &mut source,
                        frames,
                        destagger,
                        &out,
                        &mut lines,
                    )?
                }
                (None, Some(addr)) => {
                    let mut source = ridgeline_hal::udp::UdpSource::bind(addr, 16 << 20)?;
                    ridgeline::inspect::inspect_lidar(
                        meta,
                        &mut source,
                        frames,
                        destagger,
                        &out,
                        &mut lines,
                    )?
                }
                (None, None) => unreachable!("clap requires a source"),
            };
            writeln!(lines, "{summary}")?;
            Ok(())
        }
        Inspect::Ins {
            file,
            serial,
            baud,
            logs,
            seconds,
        } => {
            use std::io::Write;
            let mut out = ridgeline::runtime::console::Stdout::lock();
            let summary = match (file, serial) {
                (Some(path), _) => {
                    let file = ridgeline_hal::stream::FileStream::open(&path)?;
                    ridgeline::inspect::inspect_ins(file, logs, seconds, &mut out)?
                }
                (None, Some(dev)) => {
                    let port = ridgeline_hal::stream::SerialStream::open(&dev, baud)?;
                    ridgeline::inspect::inspect_ins(port, logs, seconds, &mut out)?
                }
                (None, None) => unreachable!("clap requires a source"),
            };
            writeln!(out, "{summary}")?;
            Ok(())
        }
    }
}

/// Exit status 1 for an error; 128 + the signal for a command a signal
/// stopped (130 SIGINT, 143 SIGTERM); 141 (128 + SIGPIPE) for one whose
/// stdout was closed by its reader, quietly.
fn main() -> ExitCode {
    ridgeline::runtime::service::init_logging();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // Help, the version, or a usage error: clap's text and status,
        // or quietly 141 if stdout is closed.
        Err(e) => {
            return match e.print() {
                Err(io) if io.kind() == std::io::ErrorKind::BrokenPipe => {
                    ExitCode::from(ridgeline::runtime::console::STDOUT_CLOSED_EXIT)
                }
                _ => ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(2)),
            };
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if ridgeline::runtime::console::is_stdout_closed(&e) => {
            ExitCode::from(ridgeline::runtime::console::STDOUT_CLOSED_EXIT)
        }
        Err(e) => match e.downcast_ref::<stop::Interrupted>() {
            Some(i) => {
                note!("{i}");
                ExitCode::from(i.signal.exit_code())
            }
            None => {
                note!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}
