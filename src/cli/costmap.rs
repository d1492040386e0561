//! `ridgeline costmap`: slope, roughness, feature states and the cost map of a DEM.

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;

use super::map_args::{CostInputs, MapArgs};
use super::{Context, Report, create_dir, fmt_wrote_into};
use crate::config::Config;
use crate::files::dem::{save_grid_npy, save_grid_npy_i32};
use crate::files::outputs::FileUse;
use crate::render::costmap_png;

/// The files `ridgeline costmap` writes into its folder.
pub const FILES: [&str; 9] = [
    "slope.npy",
    "slope.json",
    "roughness.npy",
    "roughness.json",
    "cost.npy",
    "cost.json",
    "state.npy",
    "state.json",
    "costmap.png",
];

/// Slope, roughness, feature states and the cost map of a DEM.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub map: MapArgs,
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// What `ridgeline costmap` computed.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub rows: usize,
    pub cols: usize,
    /// Cells with a finite cost from known features.
    pub traversable: usize,
    /// Cells of infinite cost (eq. 16 or a geometric limit).
    pub lethal: usize,
    /// Cells whose features are unknown and that no limit makes lethal.
    pub unknown: usize,
    /// Lowest and highest cost of the traversable cells, if there are any.
    pub cost_range: Option<(f64, f64)>,
    pub features_ms: f64,
    pub learned: bool,
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(self
            .map
            .inputs(f)
            .outputs_in("--out-dir", &self.out_dir, FILES))
    }

    fn run(self, ctx: &Context) -> Result<Summary> {
        let config = &ctx.config;
        let CostInputs {
            dem,
            features,
            states,
            cost,
            unknown,
            learned,
            features_ms,
        } = self.map.load(config)?;
        let out_dir = &self.out_dir;
        create_dir(out_dir)?;
        let mut files = Vec::new();
        for (name, grid) in [
            ("slope.npy", &features.slope_rad),
            ("roughness.npy", &features.roughness),
            ("cost.npy", &cost),
        ] {
            let path = out_dir.join(name);
            save_grid_npy(&path, grid, true)?;
            files.push(path);
        }
        let state_path = out_dir.join("state.npy");
        save_grid_npy_i32(&state_path, &states)?;
        files.push(state_path);
        let png_path = out_dir.join("costmap.png");
        let title = if learned {
            "Learned risk cost"
        } else {
            "Geometric cost (slope + roughness)"
        };
        costmap_png(&png_path, title, &cost, &unknown, config.costmap.c_max)?;
        files.push(png_path);

        let n_unknown = unknown.data().iter().filter(|&&u| u).count();
        let lethal = cost.data().iter().filter(|c| c.is_infinite()).count();
        let traversable = cost
            .data()
            .iter()
            .zip(states.data())
            .filter(|(c, s)| c.is_finite() && **s >= 0)
            .map(|(c, _)| *c);
        let cost_range = traversable
            .clone()
            .fold(None, |range: Option<(f64, f64)>, c| {
                Some(range.map_or((c, c), |(lo, hi)| (lo.min(c), hi.max(c))))
            });
        Ok(Summary {
            rows: dem.rows(),
            cols: dem.cols(),
            traversable: traversable.count(),
            lethal,
            unknown: n_unknown,
            cost_range,
            features_ms,
            learned,
            out_dir: self.out_dir,
            files,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let share = |n: usize| 100.0 * n as f64 / (self.rows * self.cols) as f64;
        let range = self.cost_range.map_or_else(
            || "none".to_string(),
            |(lo, hi)| format!("cost {lo:.3}–{hi:.3}"),
        );
        writeln!(
            f,
            "{} cost map of {} × {} cells: {:.1}% traversable ({range}), {:.1}% lethal, {:.1}% unknown; features in {:.2} ms (one cold run)",
            if self.learned { "learned" } else { "geometric" },
            self.rows,
            self.cols,
            share(self.traversable),
            share(self.lethal),
            share(self.unknown),
            self.features_ms
        )?;
        fmt_wrote_into(f, &self.out_dir, &self.files)
    }
}

impl Report for Summary {}
