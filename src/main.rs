//! The `ridgeline` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use ridgeline::commands;
use ridgeline::config::Config;
use ridgeline::files::dem::GeometryOverride;
use ridgeline::sim::scenario::ScenarioName;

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
    #[command(subcommand)]
    command: Command,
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
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
    },
    /// Slope, roughness, feature states and the cost map of a DEM.
    Costmap {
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
        #[arg(long, value_name = "DIR")]
        out_dir: PathBuf,
    },
    /// Learn a reward from a demonstration set by MCE IRL.
    Train {
        /// The demonstration set (meta.json, the DEM, demo-NNN.csv).
        #[arg(long, value_name = "DIR")]
        demos: PathBuf,
        /// Where to write the learned reward.
        #[arg(long, value_name = "FILE", default_value = "reward.json")]
        out: PathBuf,
        /// Also write the exact problem solved (MDP, demonstrations, result) as JSON.
        #[arg(long, value_name = "FILE")]
        dump_mdp: Option<PathBuf>,
        /// Also draw the convergence curve (log10 max |Δθ| per iteration) as PNG.
        #[arg(long, value_name = "FILE")]
        plot: Option<PathBuf>,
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

/// One line naming the files written into `dir`, runs of numbered files shortened.
fn print_written(dir: &std::path::Path, files: &[PathBuf]) {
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
    println!("  wrote into {}: {}", dir.display(), shown.join(", "));
}

fn run(cli: Cli) -> Result<()> {
    let config = Config::load_or_default(cli.config.as_deref())?;
    match cli.command {
        Command::Scenario {
            name,
            seed,
            demos,
            out_dir,
        } => {
            let s = commands::scenario(name, seed, demos, &config, &out_dir)?;
            println!(
                "scenario {name:?}, seed {seed}: 20 m × 20 m at 0.1 m, {} demonstrations (mean length {:.1} m)",
                s.demos, s.mean_length_m
            );
            print_written(&out_dir, &s.files);
        }
        Command::Costmap {
            dem,
            reward,
            resolution,
            origin,
            out_dir,
        } => {
            let overrides = GeometryOverride {
                resolution_m: resolution,
                origin_m: origin,
            };
            let s = commands::costmap(&dem, overrides, reward.as_deref(), &config, &out_dir)?;
            let share = |n: usize| 100.0 * n as f64 / (s.rows * s.cols) as f64;
            let range = s.cost_range.map_or_else(
                || "none".to_string(),
                |(lo, hi)| format!("cost {lo:.3}–{hi:.3}"),
            );
            println!(
                "{} cost map of {} × {} cells: {:.1}% traversable ({range}), {:.1}% lethal, {:.1}% unknown; features in {:.2} ms (one cold run)",
                if s.learned { "learned" } else { "geometric" },
                s.rows,
                s.cols,
                share(s.traversable),
                share(s.lethal),
                share(s.unknown),
                s.features_ms
            );
            print_written(&out_dir, &s.files);
        }
        Command::Train {
            demos,
            out,
            dump_mdp,
            plot,
        } => {
            use std::io::IsTerminal;
            let terminal = std::io::stderr().is_terminal();
            let progress = |k: usize, step: f64| {
                if terminal && k % 10 == 0 {
                    eprint!("\r  iteration {k}: max |Δθ| = {step:.2e}   ");
                }
            };
            let s = commands::train(
                &demos,
                &config,
                &out,
                dump_mdp.as_deref(),
                plot.as_deref(),
                progress,
            )?;
            if terminal {
                eprintln!();
            }
            let t = &s.training;
            let (lo, hi) = t
                .theta
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                    (l.min(v), h.max(v))
                });
            println!(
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
            );
            for f in &s.files {
                println!("  wrote {}", f.display());
            }
        }
        Command::Config {
            print_default,
            check,
        } => match check {
            None => {
                debug_assert!(print_default, "clap requires one of the two");
                print!("{}", Config::documented_default());
            }
            Some(path) => {
                let c = Config::load(&path)?;
                println!("# {}: valid", path.display());
                print!(
                    "{}",
                    toml::to_string(&c).context("printing the configuration")?
                );
            }
        },
    }
    Ok(())
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
