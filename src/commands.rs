//! The offline commands of the `ridgeline` binary, as library functions over
//! typed arguments so tests can run them without a shell.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use log::warn;

use crate::config::Config;
use crate::costmap::{CostModel, LethalLimits, inverse_preference};
use crate::files::dem::{GeometryOverride, load_dem, save_grid_npy, save_grid_npy_i32};
use crate::files::demo::{SetMeta, demo_file_name, write_demo_csv};
use crate::render::{RegionMark, costmap_png, scenario_png};
use crate::reward::Reward;
use crate::sim::demonstrator::demonstrate;
use crate::sim::risk::ground_truth;
use crate::sim::scenario::{ScenarioName, generate};
use crate::terrain::Grid;
use crate::terrain::features::compute_features;

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))
}

/// What `ridgeline scenario` wrote.
#[derive(Debug)]
pub struct ScenarioSummary {
    pub demos: usize,
    pub mean_length_m: f64,
    pub files: Vec<PathBuf>,
}

/// `ridgeline scenario`: generate a terrain scenario with demonstrations into `out_dir`.
pub fn scenario(
    name: ScenarioName,
    seed: u64,
    demos: Option<usize>,
    config: &Config,
    out_dir: &Path,
) -> Result<ScenarioSummary> {
    let count = demos.unwrap_or(config.demonstrator.demos);
    let mut checked = config.demonstrator.clone();
    checked.demos = count;
    checked.validate("--demos")?;
    create_dir(out_dir)?;
    let s = generate(name, seed, config);
    let truth = ground_truth(&s.truth, config);
    let drives = demonstrate(
        &truth,
        &s.start,
        &s.goal,
        count,
        &config.demonstrator,
        &config.robot,
        seed,
    )
    .with_context(|| format!("scenario {name:?} seed {seed}: the simulated demonstrator failed"))?;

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
    };
    let meta_path = out_dir.join("meta.json");
    meta.save(&meta_path)?;
    files.push(meta_path);

    let lines: Vec<Vec<[f64; 2]>> = drives
        .iter()
        .map(|d| d.iter().map(|p| [p.x, p.y]).collect())
        .collect();
    let png_path = out_dir.join("scenario.png");
    let mark = |r: &crate::sim::scenario::Region| RegionMark {
        center_m: r.center_m,
        radius_m: r.radius_m,
    };
    scenario_png(
        &png_path,
        &format!("Scenario {name:?}, seed {seed}"),
        &s.dem,
        &lines,
        &mark(&s.start),
        &mark(&s.goal),
    )?;
    files.push(png_path);
    Ok(ScenarioSummary {
        demos: count,
        mean_length_m: total_length / count as f64,
        files,
    })
}

/// The feature settings in which a reward differs from the configuration, as `key: reward (config)`.
fn feature_setting_differences(r: &Reward, config: &Config) -> Vec<String> {
    let f = &config.features;
    let mut out = Vec::new();
    let mut differ = |key: &str, reward: String, configured: String| {
        if reward != configured {
            out.push(format!("{key} = {reward} (configuration: {configured})"));
        }
    };
    differ(
        "window_cells",
        r.window_cells.to_string(),
        f.window_cells.to_string(),
    );
    differ("bins", r.bins.to_string(), f.bins.to_string());
    differ(
        "slope_scale_rad",
        r.slope_scale_rad.to_string(),
        f.slope_scale_rad.to_string(),
    );
    differ(
        "roughness_scale",
        r.roughness_scale.to_string(),
        f.roughness_scale.to_string(),
    );
    differ(
        "roughness",
        format!("{:?}", r.roughness),
        format!("{:?}", f.roughness),
    );
    differ(
        "wheel_diameter_m",
        r.wheel_diameter_m.to_string(),
        config.robot.wheel_diameter_m.to_string(),
    );
    out
}

/// What `ridgeline costmap` computed.
#[derive(Debug)]
pub struct CostmapSummary {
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
    pub files: Vec<PathBuf>,
}

/// `ridgeline costmap`: features, feature states and cost map of a DEM into `out_dir`.
pub fn costmap(
    dem_path: &Path,
    overrides: GeometryOverride,
    reward_path: Option<&Path>,
    config: &Config,
    out_dir: &Path,
) -> Result<CostmapSummary> {
    let dem = load_dem(dem_path, overrides)?;
    let reward = reward_path.map(Reward::load).transpose()?;
    let (params, bins) = match &reward {
        Some(r) => {
            let differences = feature_setting_differences(r, config);
            if !differences.is_empty() {
                warn!(
                    "the reward was learned with other feature settings than the configuration's; \
                     using the reward's: {}",
                    differences.join(", ")
                );
            }
            (r.feature_params(), r.feature_bins())
        }
        None => (config.feature_params(), config.feature_bins()),
    };
    create_dir(out_dir)?;
    let t0 = Instant::now();
    let features = compute_features(&dem, &params);
    let features_ms = t0.elapsed().as_secs_f64() * 1e3;
    let states = bins.state_map(&features);
    let factors = reward.as_ref().map(|r| inverse_preference(&r.theta));
    let model = CostModel {
        bins,
        inverse_preference: factors.as_deref(),
        c_max: config.costmap.c_max,
        unknown_cost: config.costmap.unknown_cost,
        limits: LethalLimits::from_config(
            &config.robot,
            &config.costmap,
            dem.geometry().resolution_m(),
        ),
    };
    let cost = model.cost_map(&features);
    // Lethal wins over unknown: a cell whose window is too sparse for a plane
    // but whose step to a neighbour is too tall is lethal, and drawn so.
    let unknown: Grid<bool> = Grid::from_vec(
        *cost.geometry(),
        states
            .data()
            .iter()
            .zip(cost.data())
            .map(|(&s, c)| s < 0 && c.is_finite())
            .collect(),
    )
    .expect("same geometry");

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
    let title = if reward.is_some() {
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
    Ok(CostmapSummary {
        rows: dem.rows(),
        cols: dem.cols(),
        traversable: traversable.count(),
        lethal,
        unknown: n_unknown,
        cost_range,
        features_ms,
        learned: reward.is_some(),
        files,
    })
}
