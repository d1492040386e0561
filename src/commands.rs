//! The offline commands of the `ridgeline` binary, as library functions over
//! typed arguments so tests can run them without a shell.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use log::warn;

use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::domain::ScenarioName;
use crate::files::csv::write_table;
use crate::files::dem::{GeometryOverride, load_dem, save_grid_npy, save_grid_npy_i32};
use crate::files::demo::{SetMeta, demo_file_name, write_demo_csv};
use crate::files::path::{read_path_csv, write_path_csv};
use crate::metrics::{csr, trajectory_length};
use crate::plan::Pose;
use crate::plan::hybrid_astar::{PlanError, PlanReport, Planner};
use crate::render::{PATH_COLOURS, PathMark, RegionMark, costmap_png, plan_png, scenario_png};
use crate::reward::Reward;
use crate::sim::scenario::generate;
use crate::sim::track::Run;
use crate::terrain::Grid;
use crate::terrain::features::{FeatureMaps, compute_features};

/// The files `ridgeline costmap` writes into its folder.
pub const COSTMAP_FILES: [&str; 9] = [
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

/// The files `ridgeline map` writes into its folder.
pub const MAP_FILES: [&str; 5] = [
    "dem.npy",
    "dem.json",
    "variance.npy",
    "variance.json",
    "map.png",
];

/// How many demonstrations `ridgeline scenario` makes: `--demos`, or the
/// configuration's, within `demonstrator.demos`'s range.
fn scenario_demos(demos: Option<usize>, config: &Config) -> Result<usize> {
    let mut checked = config.demonstrator.clone();
    checked.demos = demos.unwrap_or(config.demonstrator.demos);
    checked.validate("--demos")?;
    Ok(checked.demos)
}

/// The files `ridgeline scenario --demos DEMOS` writes into its folder.
pub fn scenario_files(demos: Option<usize>, config: &Config) -> Result<Vec<String>> {
    Ok(["dem.npy", "dem.json", "meta.json", "scenario.png"]
        .into_iter()
        .map(String::from)
        .chain((0..scenario_demos(demos, config)?).map(demo_file_name))
        .collect())
}

/// The files `ridgeline eval` writes into its folder.
pub fn eval_files(request: &EvalRequest) -> Vec<String> {
    let terrains = request
        .scenarios
        .iter()
        .map(|s| format!("{s:?}"))
        .chain(request.test_dems.iter().map(|p| test_dem_name(p)));
    ["table.md", "results.json", "fig6.png", "fig7.png"]
        .into_iter()
        .map(String::from)
        .chain(terrains.map(|t| format!("scenario_{t}.png")))
        .collect()
}

/// A `--test-dem`'s name in the evaluation: its file stem.
fn test_dem_name(path: &Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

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
    let count = scenario_demos(demos, config)?;
    create_dir(out_dir)?;
    let s = generate(name, seed, config);
    let drives =
        crate::sim::learn::scenario_demonstrations(&s, config, count, seed).with_context(|| {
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
    Ok(ScenarioSummary {
        demos: count,
        mean_length_m: total_length / count as f64,
        files,
    })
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

/// A DEM with its features and cost map, as `costmap` and `plan` build them.
pub struct CostInputs {
    pub dem: Grid<f64>,
    pub features: FeatureMaps,
    /// Feature state per cell, −1 unknown.
    pub states: Grid<i32>,
    /// +∞ lethal, `costmap.unknown_cost` where features are unknown.
    pub cost: Grid<f64>,
    /// Cells whose features are unknown and that no limit makes lethal.
    pub unknown: Grid<bool>,
    pub learned: bool,
    pub features_ms: f64,
}

/// Load a DEM (and a learned reward, checked against the configuration's
/// feature settings) and compute its features and cost map.
pub fn cost_inputs(
    dem_path: &Path,
    overrides: GeometryOverride,
    reward_path: Option<&Path>,
    config: &Config,
) -> Result<CostInputs> {
    let dem = load_dem(dem_path, overrides)?;
    let reward = reward_path
        .map(|p| Reward::load_for(p, config))
        .transpose()?;
    let (params, bins) = (config.feature_params(), config.feature_bins());
    let t0 = Instant::now();
    let features = compute_features(&dem, &params);
    let features_ms = t0.elapsed().as_secs_f64() * 1e3;
    let states = bins.state_map(&features);
    let factors = reward
        .as_ref()
        .map(|r| inverse_preference(&r.theta, config.costmap.max_inverse_preference));
    let model = CostModel::from_config(config, dem.geometry().resolution_m(), factors.as_deref());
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
    Ok(CostInputs {
        dem,
        features,
        states,
        cost,
        unknown,
        learned: reward.is_some(),
        features_ms,
    })
}

/// `ridgeline costmap`: features, feature states and cost map of a DEM into `out_dir`.
pub fn costmap(
    dem_path: &Path,
    overrides: GeometryOverride,
    reward_path: Option<&Path>,
    config: &Config,
    out_dir: &Path,
) -> Result<CostmapSummary> {
    let CostInputs {
        dem,
        features,
        states,
        cost,
        unknown,
        learned,
        features_ms,
    } = cost_inputs(dem_path, overrides, reward_path, config)?;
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
    Ok(CostmapSummary {
        rows: dem.rows(),
        cols: dem.cols(),
        traversable: traversable.count(),
        lethal,
        unknown: n_unknown,
        cost_range,
        features_ms,
        learned,
        files,
    })
}

/// The cost function of `ridgeline plan` (the paper's Table 3 compares them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CostFunction {
    /// Eq. 17 with the configured risk weight w2.
    Risk,
    /// Distance only (w2 = 0); lethal cells still blocked.
    Standard,
    /// Both, one after the other: the comparison of the paper's Table 3.
    Both,
}

/// One plan of `ridgeline plan`.
#[derive(Debug)]
pub struct PlanOutcome {
    /// "risk" or "standard".
    pub cost_function: &'static str,
    pub result: Result<PlanReport, PlanError>,
    /// TL of the written path (m), 0 if none.
    pub length_m: f64,
    /// CSR of the written path (docs/method.md, metrics), if it has a length.
    pub csr: Option<f64>,
    /// The path file, if a path (complete or partial) was written.
    pub file: Option<PathBuf>,
    pub poses: usize,
}

/// `ridgeline plan`: plan on a DEM's cost map from `start` to `goal`; write
/// the path (for `Both`, the standard one beside it as `<stem>-standard.csv`)
/// and optionally a picture.
#[allow(clippy::too_many_arguments)]
pub fn plan(
    dem_path: &Path,
    overrides: GeometryOverride,
    reward_path: Option<&Path>,
    config: &Config,
    start: Pose,
    goal: Pose,
    cost_function: CostFunction,
    out: &Path,
    png: Option<&Path>,
) -> Result<Vec<PlanOutcome>> {
    let inputs = cost_inputs(dem_path, overrides, reward_path, config)?;
    let functions: &[(&'static str, bool)] = match cost_function {
        CostFunction::Risk => &[("risk", true)],
        CostFunction::Standard => &[("standard", false)],
        CostFunction::Both => &[("risk", true), ("standard", false)],
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        create_dir(dir)?;
    }
    let clock = ridgeline_hal::MonotonicClock::new();
    let mut outcomes = Vec::new();
    // (legend label, (x, y) and direction of every pose) per path drawn.
    type Drawn = (String, Vec<([f64; 2], i8)>);
    let mut drawn: Vec<Drawn> = Vec::new();
    for &(name, risk) in functions {
        let mut c = config.clone();
        if !risk {
            c.planner.risk_weight = 0.0;
        }
        let mut planner = Planner::new(*inputs.cost.geometry(), &c)?;
        let mut path = Vec::new();
        let result = planner.plan(&inputs.cost, start, goal, &clock, &mut path);
        let mut outcome = PlanOutcome {
            cost_function: name,
            result,
            length_m: 0.0,
            csr: None,
            file: None,
            poses: path.len(),
        };
        if !path.is_empty() {
            let file = if functions.len() > 1 && !risk {
                standard_path(out)
            } else {
                out.to_path_buf()
            };
            write_path_csv(&file, &path)?;
            let points = path.iter().map(|p| [p.x, p.y]);
            outcome.length_m = trajectory_length(points.clone());
            outcome.csr = csr(
                points,
                &inputs.features.slope_rad,
                &inputs.features.roughness,
            )
            .context("the planned path leaves the map")?;
            outcome.file = Some(file);
            drawn.push((
                format!("{name} ({:.1} m)", outcome.length_m),
                crate::plan::trace(&path),
            ));
        }
        outcomes.push(outcome);
    }
    if let Some(png) = png {
        let marks: Vec<PathMark> = drawn
            .iter()
            .zip(PATH_COLOURS)
            .map(|((label, points), colour)| PathMark {
                label,
                points,
                colour,
            })
            .collect();
        let title = if inputs.learned {
            "Plan on the learned risk cost"
        } else {
            "Plan on the geometric cost"
        };
        plan_png(
            png,
            title,
            &inputs.cost,
            &inputs.unknown,
            config.costmap.c_max,
            &marks,
            [start.x, start.y, start.yaw],
            [goal.x, goal.y, goal.yaw],
        )?;
    }
    Ok(outcomes)
}

/// What `ridgeline track` did.
#[derive(Debug)]
pub struct TrackSummary {
    pub run: Run,
    pub files: Vec<PathBuf>,
}

/// `ridgeline track`: drive a planned path with the MPC on the simulated
/// robot over the DEM; the speed profile slows on costly cells (the learned
/// cost with a reward, the geometric one without).
#[allow(clippy::too_many_arguments)]
pub fn track(
    dem_path: &Path,
    overrides: GeometryOverride,
    reward_path: Option<&Path>,
    config: &Config,
    path_file: &Path,
    seed: u64,
    out: Option<&Path>,
    png: Option<&Path>,
) -> Result<TrackSummary> {
    let inputs = cost_inputs(dem_path, overrides, reward_path, config)?;
    let path = read_path_csv(path_file)?;
    let c_max = config.costmap.c_max;
    let cost = &inputs.cost;
    let cost_at = |x: f64, y: f64| {
        cost.at_world(x, y)
            .map_or(c_max, |&c| if c.is_finite() { c } else { c_max })
    };
    let run = crate::sim::track::track(
        &inputs.dem,
        &path,
        cost_at,
        config,
        seed,
        &ridgeline_hal::MonotonicClock::new(),
    )
    .with_context(|| format!("{}: cannot track this path", path_file.display()))?;
    let mut files = Vec::new();
    if let Some(out) = out {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            create_dir(dir)?;
        }
        write_table(
            out,
            ["t", "x", "y", "yaw", "v", "omega"],
            run.samples
                .iter()
                .map(|s| [s.t, s.pose.x, s.pose.y, s.pose.yaw, s.v, s.omega]),
        )?;
        files.push(out.to_path_buf());
    }
    if let Some(png) = png {
        let planned = crate::plan::trace(&path);
        let driven = run.trace();
        let marks = [
            PathMark {
                label: "planned",
                points: &planned,
                colour: PATH_COLOURS[0],
            },
            PathMark {
                label: "driven",
                points: &driven,
                colour: PATH_COLOURS[1],
            },
        ];
        let (first, last) = (path[0], path[path.len() - 1]);
        plan_png(
            png,
            if run.reached {
                "Tracked: reached the goal"
            } else {
                "Tracked: failed"
            },
            &inputs.cost,
            &inputs.unknown,
            c_max,
            &marks,
            [first.x, first.y, first.yaw],
            [last.x, last.y, last.yaw],
        )?;
        files.push(png.to_path_buf());
    }
    Ok(TrackSummary { run, files })
}

/// Where `plan --cost-function both` writes the standard cost's path
/// beside `out` (`<stem>-standard.csv`).
pub fn standard_path(out: &Path) -> PathBuf {
    sibling(out, "-standard")
}

/// `dir/stem<suffix>.ext` beside `path`.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(ext) => format!("{stem}{suffix}.{}", ext.to_string_lossy()),
        None => format!("{stem}{suffix}"),
    };
    path.with_file_name(name)
}

/// What `ridgeline train` did.
#[derive(Debug)]
pub struct TrainSummary {
    pub demos_used: usize,
    /// Demonstrations left out, with the reason.
    pub skipped: Vec<String>,
    pub training: crate::irl::mce::Training,
    pub optimisation_s: f64,
    pub wall_s: f64,
    pub files: Vec<PathBuf>,
}

/// `ridgeline train`: learn a reward from the demonstration set in `set_dir`.
pub fn train(
    set_dir: &Path,
    config: &Config,
    out: &Path,
    dump_mdp: Option<&Path>,
    plot: Option<&Path>,
    progress: impl FnMut(usize, f64),
) -> Result<TrainSummary> {
    use crate::files::demo::read_demo_csv_lines;
    use crate::irl::mce::mean_demo_length;
    use crate::irl::trajectory::TrajectoryError;
    use crate::irl::{LearnError, LearnSettings};
    use sha2::{Digest, Sha256};

    let started = Instant::now();
    let meta_path = set_dir.join("meta.json");
    let meta = SetMeta::load(&meta_path).with_context(|| {
        format!(
            "{} is not a demonstration set (it needs meta.json, the DEM and demo-NNN.csv)",
            set_dir.display()
        )
    })?;
    if meta.demos.is_empty() {
        bail!(
            "{} has no complete demonstration yet ({} incomplete): finish a recording first",
            set_dir.display(),
            meta.incomplete.len()
        );
    }
    if !meta.incomplete.is_empty() {
        log::warn!(
            "{}: {} incomplete recording(s) left out: {}",
            set_dir.display(),
            meta.incomplete.len(),
            meta.incomplete.join(", ")
        );
    }
    let dem_path = crate::files::demo::set_file(set_dir, &meta.dem)?;
    let dem = load_dem(&dem_path, GeometryOverride::default())?;
    // The digest covers every file the problem depends on, each as name, length, bytes.
    let mut digest = Sha256::new();
    let mut hash_file = |path: &Path| -> Result<()> {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        digest.update((name.len() as u64).to_le_bytes());
        digest.update(name.as_bytes());
        digest.update((bytes.len() as u64).to_le_bytes());
        digest.update(&bytes);
        Ok(())
    };
    hash_file(&meta_path)?;
    hash_file(&dem_path)?;
    let sidecar = crate::files::dem::sidecar_path(&dem_path);
    if sidecar.exists() {
        hash_file(&sidecar)?;
    }

    let mut drives = Vec::new();
    let mut read = Vec::new();
    let mut skipped = Vec::new();
    for (i, name) in meta.demos.iter().enumerate() {
        let path = crate::files::demo::set_file(set_dir, name)?;
        match read_demo_csv_lines(&path) {
            Ok((poses, lines)) => {
                drives.push(poses);
                read.push((i, path, lines));
            }
            Err(e) => skipped.push((i, format!("{e:#}"))),
        }
    }
    let learn_settings = LearnSettings::from_config(config);
    let outcome = crate::irl::learn(&dem, &drives, &learn_settings, progress);
    let left_out: &[_] = match &outcome {
        Ok(l) => &l.problem.skipped,
        Err(LearnError::NoDemonstration { skipped, .. }) => skipped,
        Err(LearnError::NoKnownGround) => &[],
    };
    for (k, e) in left_out {
        let (i, path, lines) = &read[*k];
        let reason = match e {
            TrajectoryError::Outside { pose, .. } => {
                format!("{}: line {}: {e}", path.display(), lines[*pose])
            }
            other => format!("{}: {other}", path.display()),
        };
        skipped.push((*i, reason));
    }
    skipped.sort_by_key(|(i, _)| *i);
    for (i, reason) in &skipped {
        warn!("skipping {}: {reason}", meta.demos[*i]);
    }
    let skipped: Vec<String> = skipped.into_iter().map(|(_, r)| r).collect();
    let learned = outcome.map_err(|e| match e {
        LearnError::NoDemonstration { .. } => anyhow::anyhow!(
            "{}: no usable demonstration ({} listed in meta.json); {}",
            set_dir.display(),
            meta.demos.len(),
            skipped.first().map_or("the list is empty", String::as_str)
        ),
        e => anyhow::anyhow!("{}: {e}", set_dir.display()),
    })?;
    let mut used = Vec::new();
    for (k, (i, path, _)) in read.iter().enumerate() {
        if learned.problem.skipped.iter().all(|(s, _)| *s != k) {
            hash_file(path)?;
            used.push(meta.demos[*i].clone());
        }
    }
    let crate::irl::LearnedReward {
        theta,
        unseen_states: unseen,
        training,
        problem,
        optimisation_s,
    } = learned;
    let (mdp, demos) = (problem.mdp, problem.demos);
    let (params, bins, settings) = (
        learn_settings.features,
        learn_settings.bins,
        learn_settings.mce,
    );
    let gradient_norm = training.gradient.iter().map(|g| g * g).sum::<f64>().sqrt();
    let final_max_step = training
        .trace_log10_max_step
        .last()
        .map_or(f64::NAN, |l| 10f64.powf(*l));

    let training_meta = serde_json::json!({
        "discount": settings.discount,
        "l2": settings.l2,
        "optimiser": "adam",
        "learning_rate": settings.learning_rate,
        "value_tolerance": settings.value_tolerance,
        "convergence": settings.convergence,
        "iterations": training.iterations,
        "stop_reason": training.stop,
        "final_max_step": final_max_step,
        "gradient_norm": gradient_norm,
        "trace_log10_max_step": training.trace_log10_max_step,
        "value_sweeps": training.value_sweeps,
        "value_sweeps_capped": training.value_caps,
        "unseen_states": unseen,
        "unseen_states_rule": "theta of feature states with no cell on the training DEM is set to the lowest theta of the states that have cells",
        "demonstrations": {
            "set": set_dir.display().to_string(),
            "sha256": format!("{:x}", digest.finalize()),
            "used": used,
            "skipped": skipped,
        },
    });
    let reward = Reward {
        theta,
        bins: bins.bins,
        slope_scale_rad: bins.slope_scale_rad,
        roughness_scale: bins.roughness_scale,
        window_cells: params.window_cells,
        wheel_diameter_m: params.wheel_diameter_m,
        roughness: params.roughness,
        training: match training_meta {
            serde_json::Value::Object(map) => map,
            _ => unreachable!("built as an object"),
        },
    };
    let mut files = vec![out.to_path_buf()];
    write_json(out, &reward)?;

    if let Some(path) = dump_mdp {
        let transitions: Vec<(usize, usize, usize, f64)> = (0..mdp.n_states)
            .flat_map(|s| (0..crate::irl::mdp::N_ACTIONS).map(move |a| (s, a)))
            .flat_map(|(s, a)| {
                mdp.successors(s, a)
                    .iter()
                    .map(move |&(s2, p)| (s, a, s2, p))
            })
            .collect();
        let dump = serde_json::json!({
            "n_states": mdp.n_states,
            "n_feature_states": mdp.n_features,
            "unknown_state": mdp.n_features,
            "n_actions": crate::irl::mdp::N_ACTIONS,
            "actions": "0 E, 1 NE, 2 N, 3 NW, 4 W, 5 SW, 6 S, 7 SE (row grows northwards)",
            "transitions": transitions,
            "discount": settings.discount,
            "l2": settings.l2,
            "mean_demo_length": mean_demo_length(&demos),
            "gradient_definition": "(empirical - expected - l2 * mean_demo_length * theta) / mean_demo_length, per feature state",
            "demos": demos.iter().map(|d| serde_json::json!({"states": d.states, "actions": d.actions})).collect::<Vec<_>>(),
            "theta": training.theta,
            "empirical_feature_expectation": &training.empirical_visits[..mdp.n_features],
            "expected_feature_expectation": &training.expected_visits[..mdp.n_features],
            "gradient": training.gradient,
        });
        write_json(path, &dump)?;
        files.push(path.to_path_buf());
    }
    if let Some(path) = plot {
        crate::render::line_plot_png(
            path,
            "MCE IRL convergence",
            "iteration",
            "log10 max |dtheta|",
            &training.trace_log10_max_step,
            Some(settings.convergence.log10()),
        )?;
        files.push(path.to_path_buf());
    }
    Ok(TrainSummary {
        demos_used: demos.len(),
        skipped: reward.training["demonstrations"]["skipped"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default(),
        training,
        optimisation_s,
        wall_s: started.elapsed().as_secs_f64(),
        files,
    })
}

/// Write pretty JSON ([`crate::files::write_json`]: whole or not at all).
fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    crate::files::write_json(path, value)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// What `ridgeline eval` is asked to do (its command-line arguments).
#[derive(Debug, Clone, clap::Args)]
pub struct EvalRequest {
    /// Scenarios to run trials on (the rewards are always learned on A).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "A,B,C")]
    pub scenarios: Vec<ScenarioName>,
    /// Trials per scenario (default: eval.trials of the configuration, 3 with --quick).
    #[arg(long)]
    pub trials: Option<usize>,
    /// Demonstrations on A to learn from (default: eval.demos, 5 with --quick).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Seed of the demonstrations, the trials' poses and every noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also evaluate on these DEMs (.npy with .json sidecar, or .asc), start/goal drawn on each.
    #[arg(long = "test-dem", value_name = "FILE", num_args = 1..)]
    pub test_dems: Vec<PathBuf>,
    /// A quick check (3 trials, 5 demonstrations, a two-point learning curve).
    #[arg(long)]
    pub quick: bool,
    /// Where to write table.md, results.json, fig6.png, fig7.png, scenario_X.png.
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// What `ridgeline eval` produced.
pub struct EvalSummary {
    pub evaluation: crate::eval::Evaluation,
    pub table: String,
    pub files: Vec<PathBuf>,
    pub wall_s: f64,
}

/// `ridgeline eval`: the paper's comparison into `out_dir` (table.md,
/// results.json, fig6.png, fig7.png, scenario_X.png).
pub fn eval(
    request: &EvalRequest,
    config: &Config,
    progress: crate::eval::Progress<'_>,
) -> Result<EvalSummary> {
    use crate::eval::{EvalSettings, evaluate, report};
    let started = Instant::now();
    let e = &config.eval;
    let settings = EvalSettings {
        seed: request.seed,
        scenarios: request.scenarios.clone(),
        trials: request
            .trials
            .unwrap_or(if request.quick { 3 } else { e.trials }),
        demos: request
            .demos
            .unwrap_or(if request.quick { 5 } else { e.demos }),
        curve_demos: if request.quick {
            vec![1, 5]
        } else {
            e.curve_demos.clone()
        },
        curve_trials: if request.quick { 2 } else { e.curve_trials },
        test_dems: request
            .test_dems
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
    };
    if !(1..=10_000).contains(&settings.trials) {
        bail!("--trials {} is out of range: 1 to 10000", settings.trials);
    }
    if !(1..=1000).contains(&settings.demos) {
        bail!("--demos {} is out of range: 1 to 1000", settings.demos);
    }
    let mut dems = Vec::new();
    for path in &request.test_dems {
        let dem = load_dem(path, GeometryOverride::default())
            .with_context(|| format!("--test-dem {}", path.display()))?;
        dems.push((test_dem_name(path), dem));
    }
    create_dir(&request.out_dir)?;
    let clock = ridgeline_hal::MonotonicClock::new();
    let evaluation = evaluate(&settings, dems, config, &clock, progress)?;
    let dir = &request.out_dir;
    let mut files = Vec::new();
    let table = report::table_md(&evaluation);
    let table_path = dir.join("table.md");
    crate::files::write_atomically(&table_path, table.as_bytes())
        .with_context(|| format!("{}: cannot write", table_path.display()))?;
    files.push(table_path);
    let json_path = dir.join("results.json");
    write_json(&json_path, &report::results_json(&evaluation))?;
    files.push(json_path);
    let fig6 = dir.join("fig6.png");
    report::fig6(&fig6, &evaluation)?;
    files.push(fig6);
    let fig7 = dir.join("fig7.png");
    report::fig7(&fig7, &evaluation, config.irl.convergence)?;
    files.push(fig7);
    for (i, t) in evaluation.terrains.iter().enumerate() {
        let png = dir.join(format!("scenario_{}.png", t.name));
        report::scenario_png(&png, &evaluation, i, config.costmap.c_max)?;
        files.push(png);
    }
    Ok(EvalSummary {
        evaluation,
        table,
        files,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// What `ridgeline map` is asked to do (its command-line arguments).
#[derive(Debug, Clone, clap::Args)]
pub struct MapRequest {
    /// The LiDAR's metadata JSON (as /api/v1/sensor/metadata serves it); with
    /// --sim, a real OS0-128's (1024 × 10, RNG19) when left out.
    #[arg(long, value_name = "FILE")]
    pub metadata: Option<PathBuf>,
    /// A pcap capture of the drive's LiDAR packets.
    #[arg(long, value_name = "FILE", conflicts_with = "sim", requires = "poses")]
    pub pcap: Option<PathBuf>,
    /// The drive's poses: CSV `t,x,y,yaw` or `t,x,y,z,roll,pitch,yaw` (s on the
    /// LiDAR's clock, m, rad).
    #[arg(long, value_name = "FILE", conflicts_with = "sim")]
    pub poses: Option<PathBuf>,
    /// Build the map from the Ouster twin's packets over a scenario instead.
    #[arg(long, required_unless_present = "pcap")]
    pub sim: bool,
    #[arg(long, value_enum, default_value = "A", conflicts_with = "pcap")]
    pub scenario: ScenarioName,
    /// The simulated drive: a demonstration CSV (`t,x,y,yaw`) or a run from
    /// `track` (`t,x,y,yaw,v,omega`); the scenario's first simulated
    /// demonstration when left out.
    #[arg(long, value_name = "FILE", conflicts_with = "pcap")]
    pub trajectory: Option<PathBuf>,
    #[arg(long, default_value_t = 1, conflicts_with = "pcap")]
    pub seed: u64,
    /// Standard deviation of the twin's range noise (m).
    #[arg(long, default_value_t = 0.02, conflicts_with = "pcap")]
    pub range_noise_m: f64,
    /// Ground mapped around a recorded drive's poses (m).
    #[arg(long, default_value_t = 10.0)]
    pub margin_m: f64,
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// What `ridgeline map` did.
#[derive(Debug)]
pub struct MapSummary {
    pub frames: usize,
    pub points_kept: u64,
    pub cells_observed: usize,
    pub cells: usize,
    /// Update time per frame (ms): median and max.
    pub update_ms: [f64; 2],
    /// Against the scenario's truth (--sim): RMS height error over cells seen
    /// at least 5 times, and how many cells that is.
    pub reconstruction: Option<(f64, usize)>,
    pub files: Vec<PathBuf>,
}

/// `ridgeline map`: build the DEM of a drive (recorded, or simulated over a
/// scenario) into `out_dir`.
pub fn map(request: &MapRequest, config: &Config) -> Result<MapSummary> {
    use crate::mapping::updater::MapUpdater;
    use crate::sim::lidar::{SimLidar, drive};
    use ridgeline_hal::ouster::{Metadata, sample};

    let meta_text = match &request.metadata {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the LiDAR metadata", path.display()))?,
        None if request.sim => sample::OS0_128_1024X10_RNG19.to_string(),
        None => {
            bail!("--metadata is needed with --pcap: the sensor's /api/v1/sensor/metadata JSON")
        }
    };
    let meta = Metadata::parse(&meta_text).with_context(|| {
        format!(
            "{}: not usable sensor metadata",
            request.metadata.as_ref().map_or_else(
                || "the built-in metadata".into(),
                |p| p.display().to_string()
            )
        )
    })?;
    if !(request.range_noise_m >= 0.0 && request.range_noise_m < 1.0) {
        bail!(
            "--range-noise-m = {}: give 0 ≤ σ < 1 m",
            request.range_noise_m
        );
    }
    if !(request.margin_m >= 0.0 && request.margin_m <= 1000.0) {
        bail!(
            "--margin-m = {}: give 0 ≤ margin ≤ 1000 m",
            request.margin_m
        );
    }
    create_dir(&request.out_dir)?;
    let pixels = meta.pixels_per_column * meta.columns_per_frame;
    let (updater, report, truth, trajectory) = if request.sim {
        let scenario = generate(request.scenario, request.seed, config);
        let trajectory = match &request.trajectory {
            Some(path) => crate::files::demo::read_trajectory_csv(path)?,
            None => crate::sim::learn::scenario_demonstrations(&scenario, config, 1, request.seed)
                .context("the scenario's simulated demonstration")?
                .remove(0),
        };
        let twin = ridgeline_hal::ouster_twin::TwinConfig {
            range_noise_m: request.range_noise_m,
            seed: request.seed,
            ..Default::default()
        };
        let mut lidar = SimLidar::new(&scenario.truth, meta, twin)?;
        let mut updater = MapUpdater::fixed(config, None, *scenario.truth.geometry(), pixels);
        let report = drive(
            &scenario.truth,
            &trajectory,
            config,
            &mut lidar,
            &mut updater,
            100.0,
            |_, _, _| {},
        )?;
        let line: Vec<[f64; 2]> = trajectory.iter().map(|p| [p.x, p.y]).collect();
        (updater, report, Some(scenario.truth), line)
    } else {
        let (pcap, poses_path) = (
            request
                .pcap
                .as_ref()
                .expect("clap requires --pcap or --sim"),
            request
                .poses
                .as_ref()
                .expect("clap requires --poses with --pcap"),
        );
        map_recording(&meta, pcap, poses_path, request.margin_m, config)?
    };
    let g = *updater.dem().geometry();
    let dem = updater.map().heights();
    // Variances as of each cell's last update (their growth since is for
    // whoever uses the map later to add), and the measurements per cell.
    let (variance, counts) = updater.map().variances_and_counts(0);
    let mut files = Vec::new();
    let dem_path = request.out_dir.join("dem.npy");
    save_grid_npy(&dem_path, &dem, true)?;
    files.extend([dem_path.clone(), dem_path.with_extension("json")]);
    let var_path = request.out_dir.join("variance.npy");
    save_grid_npy(&var_path, &variance, true)?;
    files.push(var_path);
    let png = request.out_dir.join("map.png");
    scenario_png(
        &png,
        &format!("Elevation map, {} frames", report.frames),
        &dem,
        &[trajectory],
        "drive",
        None,
    )?;
    files.push(png);
    let cells_observed = dem.data().iter().filter(|h| h.is_finite()).count();
    let reconstruction = truth.map(|truth| {
        let (mut sum, mut n) = (0.0, 0usize);
        for i in 0..g.len() {
            let h = dem.data()[i];
            if h.is_finite() && counts.data()[i] >= 5 {
                sum += (h - truth.data()[i]).powi(2);
                n += 1;
            }
        }
        ((sum / n.max(1) as f64).sqrt(), n)
    });
    let mut ms = report.update_ms.clone();
    ms.sort_by(f64::total_cmp);
    Ok(MapSummary {
        frames: report.frames,
        points_kept: report.points_kept,
        cells_observed,
        cells: g.len(),
        update_ms: [
            ms.get(ms.len() / 2).copied().unwrap_or(0.0),
            ms.last().copied().unwrap_or(0.0),
        ],
        reconstruction,
        files,
    })
}

/// A drive mapped: the map, how it went, the truth (simulated drives) and
/// the drive's track.
type MappedDrive = (
    crate::mapping::updater::MapUpdater,
    crate::sim::lidar::DriveReport,
    Option<Grid<f64>>,
    Vec<[f64; 2]>,
);

/// A recorded drive: the capture's frames with the poses, into a map
/// covering the poses and `margin_m` around them.
fn map_recording(
    meta: &ridgeline_hal::ouster::Metadata,
    pcap: &Path,
    poses_path: &Path,
    margin_m: f64,
    config: &Config,
) -> Result<MappedDrive> {
    use crate::mapping::pose::PoseTrack;
    use crate::mapping::updater::MapUpdater;
    use ridgeline_hal::ouster::FrameAssembler;
    use ridgeline_hal::pcap::PcapReader;
    use ridgeline_hal::udp::{CaptureSource, DatagramSource};

    let poses = crate::files::poses::read_poses_csv(poses_path)?;
    let mut track = PoseTrack::from_config(poses.len(), &config.mapping);
    for p in &poses {
        track
            .push(*p)
            .with_context(|| format!("{}", poses_path.display()))?;
    }
    let res = config.mapping.resolution_m;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &poses {
        for k in 0..2 {
            lo[k] = lo[k].min(p.position_m[k] - margin_m);
            hi[k] = hi[k].max(p.position_m[k] + margin_m);
        }
    }
    let origin = [(lo[0] / res).floor() * res, (lo[1] / res).floor() * res];
    let cols = ((hi[0] - origin[0]) / res).ceil().max(1.0) as usize;
    let rows = ((hi[1] - origin[1]) / res).ceil().max(1.0) as usize;
    const MAX_CELLS: usize = 25_000_000;
    if rows.checked_mul(cols).is_none_or(|n| n > MAX_CELLS) {
        bail!(
            "the drive and its {margin_m} m margin span {:.0} m × {:.0} m: {rows} × {cols} cells at {res} m, more than {MAX_CELLS}; \
             set a coarser mapping.resolution_m or a smaller --margin-m",
            hi[0] - lo[0],
            hi[1] - lo[1]
        );
    }
    let geometry = crate::terrain::GridGeometry::new(rows, cols, res, origin)?;
    let pixels = meta.pixels_per_column * meta.columns_per_frame;
    let mut updater = MapUpdater::fixed(config, None, geometry, pixels);
    let file = std::fs::File::open(pcap)
        .with_context(|| format!("{}: cannot open the capture", pcap.display()))?;
    let name = pcap.display().to_string();
    let reader = PcapReader::new(&name, std::io::BufReader::new(file), meta.udp_port_lidar)?;
    let mut source = CaptureSource::new(reader);
    let mut assembler = FrameAssembler::new(meta.clone());
    let mut report = crate::sim::lidar::DriveReport::default();
    let mut buf = vec![0u8; 65_536];
    let mut refused = 0u64;
    let take = |frame: &ridgeline_hal::ouster::Frame,
                updater: &mut MapUpdater,
                report: &mut crate::sim::lidar::DriveReport| {
        let clock = Instant::now();
        let stats = updater.update(frame, &track);
        report.update_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        report.points_kept += stats.points.kept;
        report.frames += 1;
        stats.points.no_pose
    };
    let mut no_pose = 0u64;
    loop {
        let len = match source.recv(&mut buf, std::time::Duration::ZERO) {
            Ok(len) => len,
            Err(e) if e.kind == ridgeline_hal::stream::StreamErrorKind::Closed => break,
            Err(e) => return Err(e).with_context(|| format!("{}", pcap.display())),
        };
        match assembler.push(&buf[..len]) {
            Ok(Some(frame)) => no_pose += take(frame, &mut updater, &mut report),
            Ok(None) => {}
            Err(e) => {
                if refused == 0 {
                    warn!("{}: a packet was refused: {e}", pcap.display());
                }
                refused += 1;
            }
        }
    }
    if let Some(frame) = assembler.finish() {
        no_pose += take(frame, &mut updater, &mut report);
    }
    if report.frames == 0 {
        bail!(
            "{}: no lidar frame ({refused} packets refused): is the metadata that of this recording (profile, columns, lidar port {})?",
            pcap.display(),
            meta.udp_port_lidar
        );
    }
    if report.points_kept == 0 && no_pose == 0 {
        bail!(
            "{}: {} frames but no point to map: no returns within mapping.min_range_m..max_range_m outside the robot's body box",
            pcap.display(),
            report.frames
        );
    }
    if report.points_kept == 0 {
        bail!(
            "{}: no frame's time is covered by the poses of {} ({no_pose} returns without a pose): \
             the poses' t must be on the LiDAR's clock (s)",
            pcap.display(),
            poses_path.display()
        );
    }
    let line = poses
        .iter()
        .map(|p| [p.position_m[0], p.position_m[1]])
        .collect();
    Ok((updater, report, None, line))
}
