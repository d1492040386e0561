//! The `ridgeline` command line: one file per command, each with its
//! [`clap`] arguments (`Args`), the files it reads and writes, a `run`
//! that returns a summary value, and that summary's rendering as text
//! ([`std::fmt::Display`]) and as JSON lines (`--json`, [`Report::json`]).
//! `src/main.rs` parses, calls [`execute`], and maps the outcome to an
//! exit status.
//!
//! A new command: a file here with `Args` implementing [`Command`], its
//! summary implementing [`Report`], and one variant in [`Commands`].

pub mod chassis_twin;
pub mod config;
pub mod costmap;
pub mod eval;
pub mod goal;
pub mod inspect;
pub mod log;
pub mod map;
pub mod map_args;
pub mod plan;
pub mod replay;
pub mod run;
pub mod scenario;
pub mod status;
pub mod stop;
pub mod teleop;
pub mod track;
pub mod train;
pub mod values;
pub mod view;

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};
use serde::Serialize;

use crate::config::Config;
use crate::files::outputs::FileUse;

/// The command line: the options every command takes, and the command.
#[derive(Parser)]
#[command(
    name = "ridgeline",
    version,
    about = "Learned risk cost maps, planning and control for a wheeled robot on uneven terrain"
)]
pub struct Cli {
    /// Configuration file (TOML); keys left out take their defaults.
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Replace an existing default output (path.csv, reward.json, xyz.npy)
    /// and a simulated demonstration set in `scenario --out-dir`. Never an
    /// input, never a recorded set.
    #[arg(long, global = true)]
    pub force: bool,
    /// Print the command's summary as JSON (one object per line) instead
    /// of text.
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub command: Commands,
}

/// What every command is given: the configuration, where it came from,
/// and how to report.
#[derive(Debug, Clone)]
pub struct Context {
    pub config: Config,
    /// `--config`, if given (the robot's `run` needs one).
    pub config_path: Option<PathBuf>,
    /// `--json`: a summary for a program, not a person.
    pub json: bool,
    /// `--force`: existing default outputs, and a simulated set in
    /// `scenario --out-dir`, may be replaced.
    pub force: bool,
}

impl Context {
    /// A context with `config`, as a test or a library user makes one.
    pub fn new(config: Config) -> Self {
        Self {
            config,
            config_path: None,
            json: false,
            force: false,
        }
    }
}

/// A command of the command line.
pub trait Command {
    type Summary: Report;

    /// The files the command reads and writes, added to `f`; checked
    /// before it starts ([`FileUse::check`]).
    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(f)
    }

    /// Do the work; the summary says what was done.
    fn run(self, ctx: &Context) -> Result<Self::Summary>;
}

/// A command's summary: for a person (its `Display`, the lines printed)
/// or, with `--json`, for a program.
pub trait Report: std::fmt::Display + Serialize {
    /// The JSON lines printed with `--json`: the summary as one object
    /// (its fields in their order; a NaN or an infinity is `null`),
    /// unless a command says otherwise.
    fn json(&self) -> Result<Vec<String>> {
        Ok(vec![
            serde_json::to_string(self).context("the summary as JSON")?,
        ])
    }

    /// Once the summary is printed: whether the command failed after all
    /// (a plan not found, a goal not reached), exit status 1.
    fn verdict(&self) -> Result<()> {
        Ok(())
    }
}

/// The commands.
#[derive(Subcommand)]
pub enum Commands {
    Scenario(scenario::Args),
    Costmap(costmap::Args),
    Train(train::Args),
    Plan(plan::Args),
    Track(track::Args),
    Eval(eval::Args),
    Map(map::Args),
    #[command(subcommand)]
    Inspect(inspect::Inspect),
    Run(run::Args),
    #[command(subcommand)]
    Log(log::Log),
    Replay(replay::Args),
    ChassisTwin(chassis_twin::Args),
    Teleop(teleop::Args),
    Goal(goal::Args),
    Status(status::Args),
    Stop(stop::Args),
    View(view::Args),
    Config(config::Args),
}

/// Run the command of `cli`: check its files, run it, print its summary.
pub fn execute(cli: Cli) -> Result<()> {
    let ctx = Context {
        config: Config::load_or_default(cli.config.as_deref())?,
        config_path: cli.config,
        json: cli.json,
        force: cli.force,
    };
    match cli.command {
        Commands::Scenario(a) => complete(a, &ctx),
        Commands::Costmap(a) => complete(a, &ctx),
        Commands::Train(a) => complete(a, &ctx),
        Commands::Plan(a) => complete(a, &ctx),
        Commands::Track(a) => complete(a, &ctx),
        Commands::Eval(a) => match a.then.clone() {
            Some(eval::Then::Merge(m)) => complete(m, &ctx),
            None => complete(a, &ctx),
        },
        Commands::Map(a) => complete(a, &ctx),
        Commands::Inspect(inspect::Inspect::Can(a)) => complete(a, &ctx),
        Commands::Inspect(inspect::Inspect::Lidar(a)) => complete(a, &ctx),
        Commands::Inspect(inspect::Inspect::Ins(a)) => complete(a, &ctx),
        Commands::Run(a) => complete(a, &ctx),
        Commands::Log(log::Log::Info(a)) => complete(a, &ctx),
        Commands::Log(log::Log::Export(a)) => complete(a, &ctx),
        Commands::Log(log::Log::Recover(a)) => complete(a, &ctx),
        Commands::Replay(a) => complete(a, &ctx),
        Commands::ChassisTwin(a) => complete(a, &ctx),
        Commands::Teleop(a) => complete(a, &ctx),
        Commands::Goal(a) => complete(a, &ctx),
        Commands::Status(a) => complete(a, &ctx),
        Commands::Stop(a) => complete(a, &ctx),
        Commands::View(a) => complete(a, &ctx),
        Commands::Config(a) => complete(a, &ctx),
    }
}

/// One command from its files' check to its verdict.
fn complete<C: Command>(command: C, ctx: &Context) -> Result<()> {
    command
        .files(FileUse::new(), &ctx.config)?
        .input_opt("--config", ctx.config_path.as_deref())
        .check(ctx.force)?;
    let summary = command.run(ctx)?;
    print(&summary, ctx.json)?;
    summary.verdict()
}

/// Print a summary as text or JSON lines.
pub fn print(summary: &impl Report, json: bool) -> Result<()> {
    if json {
        for line in summary.json()? {
            crate::say!("{line}")?;
        }
        Ok(())
    } else {
        crate::runtime::console::print(format_args!("{summary}"))
    }
}

/// The output `out`, or the default; and whether the user named it.
pub fn named_or(out: &Option<PathBuf>, default: &str) -> (PathBuf, bool) {
    match out {
        Some(p) => (p.clone(), true),
        None => (PathBuf::from(default), false),
    }
}

/// Create an output folder (and its parents).
pub fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))
}

/// Create the folder an output file goes into, if it names one.
pub fn create_parent(file: &Path) -> Result<()> {
    match file.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => create_dir(dir),
        None => Ok(()),
    }
}

/// Write pretty JSON ([`crate::files::write_json`]: whole or not at all).
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    crate::files::write_json(path, value)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// The lines `  wrote FILE`, one per file.
pub fn fmt_wrote(f: &mut std::fmt::Formatter<'_>, files: &[PathBuf]) -> std::fmt::Result {
    files
        .iter()
        .try_for_each(|file| writeln!(f, "  wrote {}", file.display()))
}

/// One line naming the files written into `dir`, runs of numbered files shortened.
pub fn fmt_wrote_into(
    f: &mut std::fmt::Formatter<'_>,
    dir: &Path,
    files: &[PathBuf],
) -> std::fmt::Result {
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
    writeln!(f, "  wrote into {}: {}", dir.display(), shown.join(", "))
}

/// A CSR, or `-` for none.
pub fn csr_text(csr: Option<f64>) -> String {
    csr.map_or_else(|| "-".to_string(), |c| format!("{c:.3}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// clap's own checks of every command's arguments (names, groups,
    /// conflicts, defaults), which it otherwise makes only when a command
    /// is parsed.
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
