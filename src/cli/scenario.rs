//! `ridgeline scenario`: a terrain scenario with simulated demonstrations.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use serde::Serialize;

use super::{Context, Report, create_dir, fmt_wrote_into};
use crate::config::Config;
use crate::domain::ScenarioName;
use crate::files::dem::save_grid_npy;
use crate::files::demo::{SetMeta, demo_file_name, set_file, write_demo_csv};
use crate::files::outputs::FileUse;
use crate::render::{RegionMark, scenario_png};
use crate::sim::scenario::generate;

/// Generate a terrain scenario with simulated demonstrations.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A: hill (training), B: uneven mounds, C: urban curb with ramps.
    #[arg(long, value_enum)]
    pub name: ScenarioName,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of demonstrations (default: demonstrator.demos of the config).
    #[arg(long)]
    pub demos: Option<usize>,
    /// A new folder, or one without a set (meta.json) unless --force; a
    /// set replaced loses the demonstrations the new one does not write.
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// What `ridgeline scenario` wrote.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub name: ScenarioName,
    pub seed: u64,
    pub demos: usize,
    pub mean_length_m: f64,
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
    /// Demonstrations of the set this one replaced (`--force`) that it
    /// does not write, removed.
    pub removed: Vec<PathBuf>,
    /// Those that could not be removed, with the reason (each also a warning).
    pub kept: Vec<String>,
}

impl Args {
    /// How many demonstrations: `--demos`, or the configuration's, within
    /// `demonstrator.demos`'s range.
    fn demo_count(&self, config: &Config) -> Result<usize> {
        let mut checked = config.demonstrator.clone();
        checked.demos = self.demos.unwrap_or(config.demonstrator.demos);
        checked.validate("--demos")?;
        Ok(checked.demos)
    }

    /// The names of the files written into `--out-dir`.
    pub fn file_names(&self, config: &Config) -> Result<Vec<String>> {
        Ok(["dem.npy", "dem.json", "meta.json", "scenario.png"]
            .into_iter()
            .map(String::from)
            .chain((0..self.demo_count(config)?).map(demo_file_name))
            .collect())
    }
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, config: &Config) -> Result<FileUse> {
        Ok(
            f.outputs_in("--out-dir", &self.out_dir, self.file_names(config)?)
                .new_set("--out-dir", &self.out_dir),
        )
    }

    fn run(self, ctx: &Context) -> Result<Summary> {
        let (config, name, seed, out_dir) = (&ctx.config, self.name, self.seed, &self.out_dir);
        let count = self.demo_count(config)?;
        let replaced = self.replaced(ctx)?;
        create_dir(out_dir)?;
        let s = generate(name, seed, config);
        let drives = crate::sim::learn::scenario_demonstrations(&s, config, count, seed)
            .with_context(|| {
                format!("scenario {name:?} seed {seed}: the simulated demonstrator failed")
            })?;

        let mut files = Vec::new();
        let dem_path = out_dir.join("dem.npy");
        save_grid_npy(&dem_path, &s.dem, true)?;
        files.extend([dem_path.clone(), dem_path.with_extension("json")]);
        let mut names = Vec::new();
        let mut total_length = 0.0;
        for (i, d) in drives.iter().enumerate() {
            let file = demo_file_name(i);
            let path = out_dir.join(&file);
            write_demo_csv(&path, d)?;
            total_length += d
                .windows(2)
                .map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y))
                .sum::<f64>();
            names.push(file);
            files.push(path);
        }
        let meta = SetMeta {
            scenario: Some(name),
            seed: Some(seed),
            dem: "dem.npy".into(),
            demos: names,
            robot: config.robot.clone(),
            start_region: s.start,
            goal_region: s.goal,
            incomplete: Vec::new(),
            datum: None,
        };
        let meta_path = out_dir.join("meta.json");
        meta.save(&meta_path)?;
        files.push(meta_path);

        let lines: Vec<Vec<[f64; 2]>> = drives
            .iter()
            .map(|d| d.iter().map(|p| [p.x, p.y]).collect())
            .collect();
        let png_path = out_dir.join("scenario.png");
        let mark = |r: &crate::domain::Region| RegionMark {
            center_m: r.center_m,
            radius_m: r.radius_m,
        };
        scenario_png(
            &png_path,
            &format!("Scenario {name:?}, seed {seed}"),
            &s.dem,
            &lines,
            "demos",
            Some((&mark(&s.start), &mark(&s.goal))),
        )?;
        files.push(png_path);
        let (removed, kept) = match replaced {
            Some(old) => remove_replaced(out_dir, &old, &files),
            None => Default::default(),
        };
        Ok(Summary {
            name,
            seed,
            demos: count,
            mean_length_m: total_length / count as f64,
            out_dir: self.out_dir,
            files,
            removed,
            kept,
        })
    }
}

impl Args {
    /// The set in `--out-dir` this one replaces, if any: a simulated set,
    /// and only with `--force` (the files check refuses it before; this
    /// guards a caller of the library too). Recorded drives are never
    /// replaced: they cannot be made again.
    fn replaced(&self, ctx: &Context) -> Result<Option<SetMeta>> {
        let meta_path = self.out_dir.join("meta.json");
        if !meta_path.exists() {
            return Ok(None);
        }
        let dir = self.out_dir.display();
        if !ctx.force {
            bail!(
                "--out-dir {dir} already holds a demonstration set: give another folder, or --force"
            );
        }
        let old = SetMeta::load(&meta_path).with_context(|| {
            format!("--out-dir {dir} holds a meta.json that is not a demonstration set's: give another folder")
        })?;
        if old.scenario.is_none() {
            bail!(
                "--out-dir {dir} holds a recorded demonstration set ({} drives): recorded drives are \
                 never replaced, even with --force; give another folder",
                old.demos.len() + old.incomplete.len()
            );
        }
        Ok(Some(old))
    }
}

/// Remove the demonstrations (complete and incomplete) of the set `old`
/// in `dir` that are none of the files just `written` (compared as the
/// files they resolve to, so no spelling of a name reaches a new file): a
/// set replaced is replaced whole. Only files inside the set's folder are
/// touched. A file that cannot be removed is kept, with a warning.
fn remove_replaced(dir: &Path, old: &SetMeta, written: &[PathBuf]) -> (Vec<PathBuf>, Vec<String>) {
    let new: Vec<PathBuf> = written
        .iter()
        .filter_map(|p| std::fs::canonicalize(p).ok())
        .collect();
    let (mut removed, mut kept) = (Vec::new(), Vec::new());
    for name in old.demos.iter().chain(&old.incomplete) {
        let Ok(path) = set_file(dir, name) else {
            continue;
        };
        match std::fs::canonicalize(&path) {
            Ok(resolved) if new.contains(&resolved) => continue,
            Ok(_) => {}
            // Gone already.
            Err(_) => continue,
        }
        match std::fs::remove_file(&path) {
            Ok(()) => removed.push(path),
            Err(e) => {
                let why = format!(
                    "{}: a demonstration of the set replaced, not removed: {e}",
                    path.display()
                );
                log::warn!("{why}");
                kept.push(why);
            }
        }
    }
    (removed, kept)
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "scenario {:?}, seed {}: 20 m × 20 m at 0.1 m, {} demonstrations (mean length {:.1} m)",
            self.name, self.seed, self.demos, self.mean_length_m
        )?;
        fmt_wrote_into(f, &self.out_dir, &self.files)?;
        if !self.removed.is_empty() {
            writeln!(
                f,
                "  removed {} demonstration(s) of the set replaced",
                self.removed.len()
            )?;
        }
        if !self.kept.is_empty() {
            writeln!(
                f,
                "  kept {} file(s) of the set replaced that could not be removed (see the warnings)",
                self.kept.len()
            )?;
        }
        Ok(())
    }
}

impl Report for Summary {}
