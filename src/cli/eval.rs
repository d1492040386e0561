//! `ridgeline eval`: the comparison of the method, MPL, IOC and the
//! geometric cost; `ridgeline eval merge`: shards of one run into one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use serde::Serialize;

use super::{Context, Report, create_dir, fmt_wrote, write_json};
use crate::config::Config;
use crate::domain::ScenarioName;
use crate::eval::{Evaluation, Setting, Shard, report};
use crate::files::dem::{GeometryOverride, load_dem};
use crate::files::outputs::FileUse;

/// The comparison: the method, MPL and IOC learn from the same
/// demonstration sets on A; they and the geometric cost plan with the same
/// Hybrid A* and drive with the same MPC on every terrain, with the
/// geometric limits on and off; writes table.md, results.json and figures.
#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    pub then: Option<Then>,
    /// Scenarios to run trials on (the rewards are always learned on A).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "A,B,C")]
    pub scenarios: Vec<ScenarioName>,
    /// Trials per terrain (default: eval.trials of the configuration, 3 with --quick).
    #[arg(long)]
    pub trials: Option<usize>,
    /// Independent demonstration sets (default: eval.sets, 2 with --quick).
    #[arg(long)]
    pub sets: Option<usize>,
    /// Demonstrations per set (default: eval.demos, 5 with --quick).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Seed of the demonstrations, the trials' poses and every noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also evaluate on these DEMs (.npy with .json sidecar, or .asc), start/goal drawn on each.
    #[arg(long = "test-dem", value_name = "FILE", num_args = 1..)]
    pub test_dems: Vec<PathBuf>,
    /// A quick check (2 sets of 5 demonstrations, 3 trials, a two-point learning curve).
    #[arg(long)]
    pub quick: bool,
    /// Worker threads (default: one per core); the records do not depend on it.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only part I of N of the trials (1 ≤ I ≤ N); `eval merge` joins the parts.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Where to write table.md, results.json, fig6.png, fig7.png, scenario_X.png.
    #[arg(long, value_name = "DIR", required = true)]
    pub out_dir: Option<PathBuf>,
}

/// What follows `eval`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Then {
    Merge(MergeArgs),
}

/// Merge the folders of `eval --shard 1/N` … `--shard N/N` of one run into
/// the table, results and figures of the whole run.
#[derive(Debug, Clone, clap::Args)]
pub struct MergeArgs {
    /// The shards' output folders (each with its results.json).
    #[arg(value_name = "DIR", required = true, num_args = 1..)]
    pub dirs: Vec<PathBuf>,
    /// Where to write the merged table.md, results.json and figures.
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// Most worker threads `--jobs` takes.
const MAX_JOBS: usize = 1024;

/// The worker threads: `--jobs`, or one per core, and no more planners
/// (each worker holds one, for the largest of `geometries`) than half the
/// memory this process may allocate holds.
fn workers(
    asked: Option<usize>,
    config: &Config,
    geometries: impl Iterator<Item = crate::terrain::GridGeometry>,
) -> Result<usize> {
    let (budget, source) = crate::config::memory_budget();
    let per = geometries
        .map(|g| crate::plan::hybrid_astar::Planner::bytes_for(&g, config))
        .max()
        .unwrap_or(0)
        .max(1);
    let fit = usize::try_from(budget / 2 / per)
        .unwrap_or(usize::MAX)
        .max(1);
    match asked {
        Some(j) if j == 0 || j > MAX_JOBS => {
            bail!("--jobs {j} is out of range: 1 to {MAX_JOBS} (leave it out for one per core)")
        }
        Some(j) if j > fit => bail!(
            "--jobs {j}: each worker's planner takes about {} MB (planner.max_nodes = {}, the largest terrain), and half of the {} MB this process may allocate ({source}) holds {fit}: give --jobs {fit} or fewer, or lower planner.max_nodes",
            per >> 20,
            config.planner.max_nodes,
            budget >> 20
        ),
        Some(j) => Ok(j),
        None => Ok(std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(fit)),
    }
}

/// What `ridgeline eval` (or `eval merge`) produced.
#[derive(Serialize)]
pub struct Summary {
    #[serde(skip)]
    pub evaluation: Evaluation,
    #[serde(skip)]
    pub table: String,
    pub files: Vec<PathBuf>,
    pub wall_s: f64,
}

/// The files of an evaluation of these terrains.
fn output_names(terrains: impl Iterator<Item = String>) -> Vec<String> {
    let mut names: Vec<String> = ["table.md", "results.json", "fig6.png", "fig7.png"]
        .into_iter()
        .map(String::from)
        .collect();
    for t in terrains {
        for s in Setting::ALL {
            names.push(report::picture_name(&t, s));
        }
    }
    names
}

/// Write the evaluation's table, results and figures into `dir`; the
/// pictures of trial 0 where the evaluation holds them.
fn write_outputs(evaluation: &Evaluation, dir: &Path) -> Result<(String, Vec<PathBuf>)> {
    create_dir(dir)?;
    let mut files = Vec::new();
    let table = report::table_md(evaluation);
    let table_path = dir.join("table.md");
    crate::files::write_atomically(&table_path, table.as_bytes())
        .with_context(|| format!("{}: cannot write", table_path.display()))?;
    files.push(table_path);
    let json_path = dir.join("results.json");
    write_json(&json_path, &report::results_json(evaluation))?;
    files.push(json_path);
    let fig6 = dir.join("fig6.png");
    report::fig6(&fig6, evaluation)?;
    files.push(fig6);
    let fig7 = dir.join("fig7.png");
    report::fig7(&fig7, evaluation, evaluation.config.irl.convergence)?;
    files.push(fig7);
    for t in &evaluation.terrains {
        for x in &t.examples {
            let png = dir.join(report::picture_name(&t.name, x.setting));
            report::scenario_png(&png, t, x, evaluation.config.costmap.c_max)?;
            files.push(png);
        }
    }
    Ok((table, files))
}

impl Args {
    fn out_dir(&self) -> &Path {
        self.out_dir
            .as_deref()
            .expect("clap requires --out-dir without a subcommand")
    }

    /// The names of the files written into `--out-dir`: those of the
    /// terrains as the evaluation names them.
    pub fn file_names(&self) -> Vec<String> {
        let stems: Vec<String> = self.test_dems.iter().map(|p| test_dem_name(p)).collect();
        output_names(crate::eval::terrain_names(&self.scenarios, &stems).into_iter())
    }

    /// The evaluation into `--out-dir` (table.md, results.json, fig6.png,
    /// fig7.png, scenario_X.png), telling `progress` how far it is.
    pub fn evaluate(
        &self,
        config: &Config,
        progress: crate::eval::Progress<'_>,
    ) -> Result<Summary> {
        let request = self;
        use crate::eval::{EvalSettings, evaluate};
        let started = Instant::now();
        let e = &config.eval;
        let quick = request.quick;
        let settings = EvalSettings {
            seed: request.seed,
            scenarios: request.scenarios.clone(),
            trials: request.trials.unwrap_or(if quick { 3 } else { e.trials }),
            sets: request.sets.unwrap_or(if quick { 2 } else { e.sets }),
            demos: request.demos.unwrap_or(if quick { 5 } else { e.demos }),
            curve_demos: if quick {
                vec![1, 5]
            } else {
                e.curve_demos.clone()
            },
            curve_trials: if quick { 2 } else { e.curve_trials },
            test_dems: request
                .test_dems
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
            shard: request.shard,
        };
        settings.check().map_err(anyhow::Error::msg)?;
        if let Some(s) = settings.shard
            && s.index > settings.trials
        {
            log::warn!(
                "shard {s} holds none of the {} trials: it only learns",
                settings.trials
            );
        }
        if settings.sets < 5 && !quick {
            log::warn!(
                "{} demonstration sets: the intervals' resampling of sets has few outcomes; 5 or more make them trustworthy",
                settings.sets
            );
        }
        let mut dems = Vec::new();
        for path in &request.test_dems {
            let dem = load_dem(path, GeometryOverride::default())
                .with_context(|| format!("--test-dem {}", path.display()))?;
            dems.push((test_dem_name(path), dem));
        }
        let scenario = crate::terrain::GridGeometry::new(
            crate::sim::scenario::SCENARIO_CELLS,
            crate::sim::scenario::SCENARIO_CELLS,
            crate::sim::scenario::SCENARIO_RESOLUTION_M,
            [0.0, 0.0],
        )
        .ok();
        let geometries = dems.iter().map(|(_, d)| *d.geometry()).chain(scenario);
        let jobs = workers(request.jobs, config, geometries)?;
        if config.features.step_bins > 1 {
            log::warn!(
                "[features] step_bins = {}: \"ours\" already has a step dimension, so ours+step (eval.step_bins = {}) is no ablation of the paper's method",
                config.features.step_bins,
                config.eval.step_bins
            );
        }
        create_dir(request.out_dir())?;
        let clock = ridgeline_hal::Monotonic;
        let evaluation = evaluate(&settings, dems, config, jobs, &clock, progress)?;
        let (table, files) = write_outputs(&evaluation, request.out_dir())?;
        Ok(Summary {
            evaluation,
            table,
            files,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }
}

/// A `--test-dem`'s name in the evaluation: its file stem.
fn test_dem_name(path: &Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// A progress bar on the terminal, fed from any worker.
fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(1);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(self
            .test_dems
            .iter()
            .fold(f, |f, d| f.dem_input("--test-dem", d))
            .outputs_in("--out-dir", self.out_dir(), self.file_names()))
    }

    fn run(self, ctx: &Context) -> Result<Summary> {
        crate::runtime::stop::install()?;
        let bar = progress_bar();
        let progress = |done: u64, total: u64, what: &str| {
            bar.set_length(total);
            bar.set_position(done);
            bar.set_message(what.to_string());
        };
        let summary = self.evaluate(&ctx.config, &progress);
        bar.finish_and_clear();
        summary
    }
}

/// Largest results.json `eval merge` reads (bytes), at most: also no more
/// than a twentieth of the memory this process may allocate, since parsed
/// JSON takes many times its text.
const MAX_RESULTS_BYTES: u64 = 4 << 30;

/// A shard's results.json, read back: a regular file, read no further
/// than the limit.
fn read_shard(dir: &Path) -> Result<Evaluation> {
    use std::io::Read as _;
    let path = dir.join("results.json");
    let file = std::fs::File::open(&path).with_context(|| {
        format!(
            "{}: cannot read (is {} the --out-dir of an `eval --shard`?)",
            path.display(),
            dir.display()
        )
    })?;
    let meta = file
        .metadata()
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if !meta.is_file() {
        bail!("{}: not a regular file", path.display());
    }
    let limit = MAX_RESULTS_BYTES.min(crate::config::memory_budget().0 / 20);
    let mut text = String::new();
    file.take(limit + 1)
        .read_to_string(&mut text)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if text.len() as u64 > limit {
        bail!(
            "{}: more than {limit} bytes, more than eval merge reads on this machine",
            path.display()
        );
    }
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    report::from_results_json(&value).map_err(|e| {
        anyhow::anyhow!(
            "{}: not the results of `ridgeline eval` (of this version): {e}",
            path.display()
        )
    })
}

impl MergeArgs {
    /// The terrains the shards name, from the first folder's results.json
    /// (to name the pictures before any work; the merge checks the rest).
    fn terrains(&self) -> Result<Vec<String>> {
        let first = read_shard(&self.dirs[0])?;
        Ok(first.terrains.iter().map(|t| t.name.clone()).collect())
    }
}

impl super::Command for MergeArgs {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        let f = self
            .dirs
            .iter()
            .fold(f, |f, d| f.input("DIR", &d.join("results.json")));
        Ok(f.outputs_in(
            "--out-dir",
            &self.out_dir,
            output_names(self.terrains()?.into_iter()),
        ))
    }

    fn run(self, _ctx: &Context) -> Result<Summary> {
        crate::runtime::stop::install()?;
        let started = Instant::now();
        let mut parts = Vec::new();
        for dir in &self.dirs {
            parts.push((dir.display().to_string(), read_shard(dir)?));
        }
        // Trial 0's pictures are the first shard's files: no cost map is in results.json.
        let first = self
            .dirs
            .iter()
            .zip(&parts)
            .find(|(_, p)| p.1.settings.shard.is_some_and(|s| s.holds_first()))
            .map(|(d, _)| d.clone());
        let evaluation = crate::eval::merge(parts)?;
        let (table, mut files) = write_outputs(&evaluation, &self.out_dir)?;
        if let Some(first) = first {
            for t in &evaluation.terrains {
                for s in Setting::ALL {
                    let name = report::picture_name(&t.name, s);
                    let (from, to) = (first.join(&name), self.out_dir.join(&name));
                    match std::fs::read(&from) {
                        Ok(bytes) => {
                            crate::files::write_atomically(&to, &bytes)
                                .with_context(|| format!("{}: cannot write", to.display()))?;
                            files.push(to);
                        }
                        Err(e) => log::warn!("{}: not copied: {e}", from.display()),
                    }
                }
            }
        }
        Ok(Summary {
            evaluation,
            table,
            files,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.table)?;
        writeln!(f, "\nevaluated in {:.1} s", self.wall_s)?;
        fmt_wrote(f, &self.files)
    }
}

impl Report for Summary {
    /// results.json's content, with the time taken and the files written.
    fn json(&self) -> Result<Vec<String>> {
        let mut results = crate::eval::report::results_json(&self.evaluation);
        if let serde_json::Value::Object(map) = &mut results {
            map.insert("wall_s".into(), self.wall_s.into());
            map.insert("files".into(), serde_json::to_value(&self.files)?);
        }
        Ok(vec![results.to_string()])
    }
}
