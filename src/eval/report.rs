//! The evaluation's outputs: per-arm summaries of the trial records with
//! their intervals, the paired differences between methods, table.md,
//! results.json (and reading it back, to merge shards), and the figures.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::stats::{Interval, Statistic, Table, bootstrap};
use super::{
    Arm, CurvePoint, EvalSettings, Evaluation, Method, Setting, TerrainResult, TrainingRecord,
    TrialRecord, mix_seed,
};
use crate::render::{METHOD_COLOURS, Panel, PathMark, PngError, Series, figure_png, plan_png};

/// A metric over an arm's trials: the mean with its 95 % interval (over
/// sets and trials, [`bootstrap`]), the best (lowest) trial, and the number
/// of trials it was taken over.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    pub mean: Option<f64>,
    pub low: Option<f64>,
    pub high: Option<f64>,
    pub best: Option<f64>,
    pub n: usize,
}

/// `records` as a sets × trials table of `value` (only finite values;
/// a record of a set or trial outside the shape is left out).
pub fn table_of(
    records: &[TrialRecord],
    sets: usize,
    trials: &[usize],
    value: impl Fn(&TrialRecord) -> Option<f64>,
) -> Table {
    let mut values = vec![None; sets * trials.len()];
    for r in records {
        if let (true, Ok(t)) = (r.set < sets, trials.binary_search(&r.trial)) {
            values[r.set * trials.len() + t] = value(r).filter(|v| v.is_finite());
        }
    }
    Table::new(sets, trials.len(), values)
}

impl Stat {
    /// `value` of the records (`trials` sorted), its interval drawn from `seed`.
    pub fn of(
        records: &[TrialRecord],
        sets: usize,
        trials: &[usize],
        value: impl Fn(&TrialRecord) -> Option<f64>,
        seed: u64,
    ) -> Self {
        let table = table_of(records, sets, trials, value);
        let interval = bootstrap(&table, None, Statistic::Mean, seed);
        Self {
            mean: interval.map(|i| i.estimate),
            low: interval.and_then(|i| i.low),
            high: interval.and_then(|i| i.high),
            best: table.values.iter().flatten().copied().reduce(f64::min),
            n: table.count(),
        }
    }
}

/// One arm on one terrain: the table's numbers and how each trial ended.
#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    /// SR (%) over all trials (its `best` is none).
    pub sr_percent: Stat,
    pub successes: usize,
    pub trial_count: usize,
    /// PT over the trials that planned; TL, CSR, MHD over successful trials.
    pub pt_ms: Stat,
    pub tl_m: Stat,
    pub csr: Stat,
    /// Only where demonstrations exist (scenario A).
    pub mhd_m: Option<Stat>,
    /// Trials per outcome (`success`, `unreachable`, `strike`, …).
    pub outcomes: BTreeMap<String, usize>,
    pub trials: Vec<TrialRecord>,
}

/// What a trial record holds of a metric; a success's metric only, but PT wherever it planned.
type Metric = fn(&TrialRecord) -> Option<f64>;

const SR: Metric = |r| Some(if r.success { 100.0 } else { 0.0 });
const PT: Metric = |r| r.planning_ms;
const TL: Metric = |r| r.length_m.filter(|_| r.success);
const CSR: Metric = |r| r.csr.filter(|_| r.success);
const MHD: Metric = |r| r.mhd_m.filter(|_| r.success);

/// The trials the records hold, sorted (0..trials for a whole run).
fn trial_ids(records: &[TrialRecord]) -> Vec<usize> {
    let mut t: Vec<usize> = records.iter().map(|r| r.trial).collect();
    t.sort_unstable();
    t.dedup();
    t
}

/// The bootstrap seed of one figure, from the run's seed and what it is.
fn seed_of(e: &Evaluation, terrain: &str, setting: Setting, what: &str) -> u64 {
    mix_seed(
        e.settings.seed,
        &format!("{terrain}/{}/{what}", setting.name()),
        0,
    )
}

/// The summary of an arm's records.
fn summarize(
    e: &Evaluation,
    terrain: &TerrainResult,
    arm: Arm,
    records: &[TrialRecord],
) -> MethodSummary {
    let trials = trial_ids(records);
    let sets = e.settings.sets;
    let stat = |metric: Metric, name: &str| {
        let what = format!("{}/{name}", arm.method.name());
        Stat::of(
            records,
            sets,
            &trials,
            metric,
            seed_of(e, &terrain.name, arm.setting, &what),
        )
    };
    let mut outcomes = BTreeMap::new();
    for t in records {
        *outcomes.entry(t.outcome.clone()).or_insert(0) += 1;
    }
    let mut sr = stat(SR, "SR");
    sr.best = None;
    MethodSummary {
        sr_percent: sr,
        successes: records.iter().filter(|r| r.success).count(),
        trial_count: records.len(),
        pt_ms: stat(PT, "PT"),
        tl_m: stat(TL, "TL"),
        csr: stat(CSR, "CSR"),
        mhd_m: terrain.with_demonstrations.then(|| stat(MHD, "MHD")),
        outcomes,
        trials: records.to_vec(),
    }
}

/// Two methods compared trial by trial (the same set, poses and noise):
/// `a` against `b`.
#[derive(Debug, Clone, Serialize)]
pub struct Difference {
    pub a: Method,
    pub b: Method,
    /// SR(a) − SR(b), percentage points.
    pub sr_points: Option<Interval>,
    /// Trials where both succeeded: TL, CSR and MHD are compared over them.
    pub both_succeeded: usize,
    /// How many per cent a's mean is above b's, over the trials both succeeded.
    pub tl_percent: Option<Interval>,
    pub csr_percent: Option<Interval>,
    /// Only where demonstrations exist.
    pub mhd_percent: Option<Interval>,
}

fn difference(
    e: &Evaluation,
    terrain: &TerrainResult,
    setting: Setting,
    (a, ra): (Method, &[TrialRecord]),
    (b, rb): (Method, &[TrialRecord]),
) -> Difference {
    let trials = trial_ids(ra);
    let sets = e.settings.sets;
    let pair = |metric: Metric, statistic, name: &str| {
        let (ta, tb) = (
            table_of(ra, sets, &trials, metric),
            table_of(rb, sets, &trials, metric),
        );
        let what = format!("{} vs {}/{name}", a.name(), b.name());
        bootstrap(
            &ta,
            Some(&tb),
            statistic,
            seed_of(e, &terrain.name, setting, &what),
        )
    };
    let (sa, sb) = (
        table_of(ra, sets, &trials, CSR),
        table_of(rb, sets, &trials, CSR),
    );
    let ok = |t: &Table, i: usize| t.values[i].is_some();
    let both_succeeded = (0..sa.values.len())
        .filter(|&i| ok(&sa, i) && ok(&sb, i))
        .count();
    Difference {
        a,
        b,
        sr_points: pair(SR, Statistic::Difference, "SR"),
        both_succeeded,
        tl_percent: pair(TL, Statistic::PercentDifference, "TL"),
        csr_percent: pair(CSR, Statistic::PercentDifference, "CSR"),
        mhd_percent: terrain
            .with_demonstrations
            .then(|| pair(MHD, Statistic::PercentDifference, "MHD"))
            .flatten(),
    }
}

/// One terrain in one setting: each method's summary and every pair of methods' difference.
#[derive(Debug, Clone, Serialize)]
pub struct SettingSummary {
    pub setting: Setting,
    pub methods: Vec<(Method, MethodSummary)>,
    pub differences: Vec<Difference>,
}

/// Every terrain's summaries, in evaluation order.
pub fn summaries(e: &Evaluation) -> Vec<(String, Vec<SettingSummary>)> {
    e.terrains
        .iter()
        .map(|t| {
            let per = Setting::ALL
                .iter()
                .filter_map(|&setting| {
                    let arms: Vec<(Method, &[TrialRecord])> = t
                        .arms
                        .iter()
                        .filter(|(a, _)| a.setting == setting)
                        .map(|(a, r)| (a.method, r.as_slice()))
                        .collect();
                    if arms.is_empty() {
                        return None;
                    }
                    let methods = arms
                        .iter()
                        .map(|&(m, r)| {
                            let arm = Arm { setting, method: m };
                            (m, summarize(e, t, arm, r))
                        })
                        .collect();
                    let mut differences = Vec::new();
                    for (i, &a) in arms.iter().enumerate() {
                        for &b in &arms[i + 1..] {
                            differences.push(difference(e, t, setting, a, b));
                        }
                    }
                    Some(SettingSummary {
                        setting,
                        methods,
                        differences,
                    })
                })
                .collect();
            (t.name.clone(), per)
        })
        .collect()
}

/// results.json: `settings`, `config`, `training` (each learning method's
/// training on A per set), `learning_curve` (fig6's points) and `terrains`:
/// `{terrain: {with_demonstrations, deployed | learned_only: {methods:
/// {method: {metric: …, trials: [...]}}, differences: [...]}}}`.
pub fn results_json(e: &Evaluation) -> Value {
    let mut terrains = serde_json::Map::new();
    for ((name, per), t) in summaries(e).into_iter().zip(&e.terrains) {
        let mut entry = serde_json::Map::new();
        entry.insert("with_demonstrations".into(), t.with_demonstrations.into());
        entry.insert("surface_sha256".into(), t.surface_sha256.clone().into());
        for s in per {
            let methods: serde_json::Map<String, Value> = s
                .methods
                .iter()
                .map(|(m, summary)| (m.name().to_string(), json!(summary)))
                .collect();
            entry.insert(
                s.setting.name().into(),
                json!({"methods": methods, "differences": s.differences}),
            );
        }
        terrains.insert(name, Value::Object(entry));
    }
    let order: Vec<&str> = e.terrains.iter().map(|t| t.name.as_str()).collect();
    json!({
        "ridgeline_version": VERSION,
        "settings": e.settings,
        "terrain_order": order,
        // TOML, which keeps an infinity (JSON has none: `unknown_cost = inf`).
        "config": toml::to_string(&e.config).unwrap_or_default(),
        "training": e.training,
        "learning_curve": e.curve,
        "terrains": terrains,
    })
}

/// The version that writes results.json, with the format's own number; a
/// merge reads only its own.
const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "+results.2");

/// Whether a terrain's name can name its pictures: a plain file stem.
fn plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

/// An evaluation read back from its results.json (its pictures' cost maps
/// are not there: `examples` is empty), its settings and names checked as
/// `eval` checks its flags.
pub fn from_results_json(v: &Value) -> Result<Evaluation, String> {
    fn field<T: serde::de::DeserializeOwned>(v: &Value, key: &str) -> Result<T, String> {
        let x = v.get(key).ok_or_else(|| format!("no {key:?}"))?;
        T::deserialize(x).map_err(|e| format!("{key:?}: {e}"))
    }
    let version: String = field(v, "ridgeline_version")?;
    if version != VERSION {
        return Err(format!(
            "written by ridgeline {version}, this is {VERSION}: merge with the build that ran the shards"
        ));
    }
    let settings: EvalSettings = field(v, "settings")?;
    settings.check().map_err(|e| format!("\"settings\": {e}"))?;
    let config_text: String = field(v, "config")?;
    let config =
        crate::config::Config::parse(&config_text, "its \"config\"").map_err(|e| e.to_string())?;
    let training: Vec<TrainingRecord> = field(v, "training")?;
    check_training(&training, &settings, &config)?;
    let curve: Vec<CurvePoint> = field(v, "learning_curve")?;
    let points = if settings.runs_curve() {
        settings.curve_demos.len() * Method::ALL.len()
    } else {
        0
    };
    if curve.len() != points {
        return Err(format!(
            "\"learning_curve\" has {} points where this run draws {points}",
            curve.len()
        ));
    }
    let map = v
        .get("terrains")
        .and_then(Value::as_object)
        .ok_or("no \"terrains\" object")?;
    let expected = settings.scenarios.len() + settings.test_dems.len();
    if map.len() != expected {
        return Err(format!(
            "{} terrains where the settings name {expected}",
            map.len()
        ));
    }
    let mut terrains = Vec::new();
    for (name, t) in map {
        if !plain_name(name) {
            return Err(format!("terrain {name:?}: not a plain name"));
        }
        let with_demonstrations: bool =
            field(t, "with_demonstrations").map_err(|e| format!("terrain {name}: {e}"))?;
        let surface_sha256: String =
            field(t, "surface_sha256").map_err(|e| format!("terrain {name}: {e}"))?;
        let mut arms = Vec::new();
        for setting in Setting::ALL {
            let Some(s) = t.get(setting.name()) else {
                continue;
            };
            let methods = s
                .get("methods")
                .and_then(Value::as_object)
                .ok_or_else(|| format!("terrain {name}, {}: no methods", setting.name()))?;
            for method in Method::ALL {
                let Some(m) = methods.get(method.name()) else {
                    continue;
                };
                let records: Vec<TrialRecord> = field(m, "trials").map_err(|e| {
                    format!("terrain {name}, {} {}: {e}", setting.name(), method.name())
                })?;
                arms.push((Arm { setting, method }, records));
            }
        }
        terrains.push(TerrainResult {
            name: name.clone(),
            surface_sha256,
            with_demonstrations,
            arms,
            examples: Vec::new(),
        });
    }
    // The map keeps its keys sorted; the run's order is its own.
    let order: Vec<String> = field(v, "terrain_order")?;
    if order.len() != terrains.len() {
        return Err(format!(
            "\"terrain_order\" names {} terrains of {}",
            order.len(),
            terrains.len()
        ));
    }
    let mut ordered = Vec::new();
    for name in &order {
        let i = terrains
            .iter()
            .position(|t| t.name == *name)
            .ok_or_else(|| {
                format!("\"terrain_order\" names {name}, which is not in \"terrains\"")
            })?;
        ordered.push(terrains.swap_remove(i));
    }
    let terrains = ordered;
    Ok(Evaluation {
        settings,
        config,
        training,
        terrains,
        curve,
    })
}

/// Each learning method trained once per set, its trace one value per
/// iteration within its configured cap, its parameters few.
fn check_training(
    training: &[TrainingRecord],
    settings: &EvalSettings,
    config: &crate::config::Config,
) -> Result<(), String> {
    let learning: Vec<Method> = Method::ALL.into_iter().filter(|m| m.learns()).collect();
    let expected = (0..settings.sets).flat_map(|k| learning.iter().map(move |&m| (k, m)));
    if !training.iter().map(|t| (t.set, t.method)).eq(expected) {
        return Err(format!(
            "\"training\" is not each of {} learning methods once per set of {}",
            learning.len(),
            settings.sets
        ));
    }
    for t in training {
        let cap = match t.method {
            Method::Ours | Method::OursStep => config.irl.max_iterations,
            Method::Mpl => config.mpl.max_iterations,
            Method::Ioc => config.ioc.max_iterations,
            Method::Geometric => 0,
        };
        let n = t.trace_log10_max_step.len();
        if t.iterations > cap || n != t.iterations || t.objective.len() > cap {
            return Err(format!(
                "training of {} on set {}: {} iterations with a trace of {n}, the cap {cap}",
                t.method.name(),
                t.set,
                t.iterations
            ));
        }
        if t.parameters.len() > MAX_PARAMETERS {
            return Err(format!(
                "training of {} on set {}: {} parameters",
                t.method.name(),
                t.set,
                t.parameters.len()
            ));
        }
    }
    Ok(())
}

/// Most learned parameters a training record holds: θ of the most
/// feature states (k ≤ 64, S ≤ 8: S·k² states).
const MAX_PARAMETERS: usize = crate::terrain::features::MAX_STEP_BINS * 64 * 64;

/// A table cell: the value with `digits` decimals, or "–".
pub fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.digits$}"))
}

/// A figure and its interval: `m [lo, hi]`, or `m` where no interval was drawn.
pub fn with_interval(
    mean: Option<f64>,
    low: Option<f64>,
    high: Option<f64>,
    digits: usize,
) -> String {
    match (mean, low, high) {
        (Some(_), Some(l), Some(h)) => format!(
            "{} [{}, {}]",
            cell(mean, digits),
            cell(Some(l), digits),
            cell(Some(h), digits)
        ),
        _ => cell(mean, digits),
    }
}

fn interval_cell(i: Option<Interval>, digits: usize) -> String {
    i.map_or_else(
        || "–".to_string(),
        |i| with_interval(Some(i.estimate), i.low, i.high, digits),
    )
}

/// The rows of the metrics table: label, decimals, the figure.
type Pick = fn(&MethodSummary) -> Option<Stat>;
const ROWS: [(&str, usize, Pick); 5] = [
    ("SR (%)", 1, |m| Some(m.sr_percent)),
    ("PT (ms)", 2, |m| Some(m.pt_ms)),
    ("TL (m)", 2, |m| Some(m.tl_m)),
    ("CSR", 3, |m| Some(m.csr)),
    ("MHD (m)", 3, |m| m.mhd_m),
];

/// The rows of a differences table: label, decimals, the figure.
type PickDiff = fn(&Difference) -> Option<Interval>;
const DIFF_ROWS: [(&str, usize, PickDiff); 4] = [
    ("SR (points)", 1, |d| d.sr_points),
    ("TL (%)", 1, |d| d.tl_percent),
    ("CSR (%)", 1, |d| d.csr_percent),
    ("MHD (%)", 1, |d| d.mhd_percent),
];

/// table.md: per setting, a row per metric and method with its mean and
/// 95 % interval per terrain, then every pair of methods' paired
/// difference; training, outcomes and the learning curve.
pub fn table_md(e: &Evaluation) -> String {
    let sums = summaries(e);
    let s = &e.settings;
    let mut out = format!(
        "# Ridgeline evaluation\n\n\
         Seed {}; {} demonstration sets of {} demonstrations on scenario A, each learned \
         from by every learning method; {} trials per terrain, each shared by every set, \
         method and setting. SR over all trials; PT over the trials that planned; TL, CSR \
         and MHD over the successful ones. Each figure: the mean [95 % interval, bootstrap \
         over sets and trials]{}.\n",
        s.seed,
        s.sets,
        s.demos,
        s.trials,
        s.shard
            .map_or_else(String::new, |sh| format!("; shard {sh}: only its trials")),
    );
    let header = |out: &mut String, first: &str, second: &str| {
        out.push_str(&format!("\n| {first} | {second} |"));
        for (name, _) in &sums {
            out.push_str(&format!(" {name} |"));
        }
        out.push_str("\n|---|---|");
        for _ in &sums {
            out.push_str("---:|");
        }
        out.push('\n');
    };
    for setting in Setting::ALL {
        let of = |per: &[SettingSummary]| per.iter().find(|x| x.setting == setting).cloned();
        if sums.iter().all(|(_, per)| of(per).is_none()) {
            continue;
        }
        out.push_str(&format!("\n## {}\n", setting.title()));
        header(&mut out, "metric", "method");
        for (label, digits, pick) in ROWS {
            for method in Method::ALL {
                out.push_str(&format!("| {label} | {} |", method.name()));
                for (_, per) in &sums {
                    let stat = of(per).and_then(|x| {
                        x.methods
                            .iter()
                            .find(|(m, _)| *m == method)
                            .and_then(|(_, s)| pick(s))
                    });
                    let text = stat.map_or_else(
                        || "–".to_string(),
                        |s| with_interval(s.mean, s.low, s.high, digits),
                    );
                    out.push_str(&format!(" {text} |"));
                }
                out.push('\n');
            }
        }
        out.push_str(&format!(
            "\n### Paired differences, {}: a − b (SR in points; TL, CSR, MHD in per cent of b, over the trials both succeeded)\n",
            setting.name().replace('_', " ")
        ));
        header(&mut out, "metric", "a − b");
        let pairs: Vec<(Method, Method)> = sums
            .iter()
            .find_map(|(_, per)| of(per))
            .map(|x| x.differences.iter().map(|d| (d.a, d.b)).collect())
            .unwrap_or_default();
        for (label, digits, pick) in DIFF_ROWS {
            for &(a, b) in &pairs {
                let cells: Vec<String> = sums
                    .iter()
                    .map(|(_, per)| {
                        let d = of(per)
                            .and_then(|x| x.differences.into_iter().find(|d| d.a == a && d.b == b));
                        interval_cell(d.and_then(|d| pick(&d)), digits)
                    })
                    .collect();
                if label.starts_with("MHD") && cells.iter().all(|c| c == "–") {
                    continue;
                }
                out.push_str(&format!("| {label} | {} − {} |", a.name(), b.name()));
                for c in cells {
                    out.push_str(&format!(" {c} |"));
                }
                out.push('\n');
            }
        }
    }
    out.push_str(&format!(
        "\n## Training on scenario A ({} demonstrations per set)\n\n\
         | method | sets | time (s), mean | iterations, mean | converged |\n|---|---:|---:|---:|---:|\n",
        s.demos
    ));
    for m in Method::ALL.into_iter().filter(|m| m.learns()) {
        let runs: Vec<&TrainingRecord> = e.training.iter().filter(|t| t.method == m).collect();
        if runs.is_empty() {
            continue;
        }
        let n = runs.len() as f64;
        out.push_str(&format!(
            "| {} | {} | {:.2} | {:.0} | {} of {} |\n",
            m.name(),
            runs.len(),
            runs.iter().map(|t| t.seconds).sum::<f64>() / n,
            runs.iter().map(|t| t.iterations as f64).sum::<f64>() / n,
            runs.iter().filter(|t| t.converged).count(),
            runs.len()
        ));
    }
    out.push_str(
        "\n## Outcomes (trials of every set)\n\n| terrain | setting | method | outcomes |\n|---|---|---|---|\n",
    );
    for (name, per) in &sums {
        for x in per {
            for (m, summary) in &x.methods {
                let list: Vec<String> = summary
                    .outcomes
                    .iter()
                    .map(|(k, n)| format!("{k} {n}"))
                    .collect();
                out.push_str(&format!(
                    "| {name} | {} | {} | {} |\n",
                    x.setting.name(),
                    m.name(),
                    list.join(", ")
                ));
            }
        }
    }
    if !e.curve.is_empty() {
        out.push_str(
            "\n## Learning curve on A (fig6.png; set 0, deployed; planned paths, not driven)\n\n\
             | demos | method | CSR | MHD (m) | planned |\n|---:|---|---:|---:|---:|\n",
        );
        for p in &e.curve {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {}/{} |\n",
                p.demos,
                p.method.name(),
                with_interval(p.csr.mean, p.csr.low, p.csr.high, 3),
                with_interval(p.mhd_m.mean, p.mhd_m.low, p.mhd_m.high, 3),
                p.planned,
                p.trials
            ));
        }
    }
    out
}

/// fig6.png: CSR and MHD of planned paths on A against the number of
/// demonstrations, per method, each with its 95 % interval as a band.
pub fn fig6(path: &Path, e: &Evaluation) -> Result<(), PngError> {
    let series = |pick: fn(&CurvePoint) -> Stat| -> Vec<Series<'static>> {
        Method::ALL
            .iter()
            .zip(METHOD_COLOURS)
            .map(|(m, colour)| {
                let points = e.curve.iter().filter(|p| p.method == *m);
                let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
                Series {
                    label: m.name(),
                    colour,
                    points: points
                        .clone()
                        .map(|p| [p.demos as f64, nan(pick(p).mean)])
                        .collect(),
                    band: points
                        .map(|p| [nan(pick(p).low), nan(pick(p).high)])
                        .collect(),
                }
            })
            .collect()
    };
    figure_png(
        path,
        &[
            Panel {
                title: "CSR on A vs demonstrations",
                x_label: "demonstrations",
                y_label: "CSR",
                series: series(|p| p.csr),
                threshold: None,
                integer_y: false,
            },
            Panel {
                title: "MHD on A vs demonstrations",
                x_label: "demonstrations",
                y_label: "MHD (m)",
                series: series(|p| p.mhd_m),
                threshold: None,
                integer_y: false,
            },
        ],
    )
}

/// fig7.png: log10 max |Δθ| per iteration of each learning method's
/// training on A: set 0's line, and as a band the range of every set's
/// value at that iteration (of the sets still iterating).
pub fn fig7(path: &Path, e: &Evaluation, convergence: f64) -> Result<(), PngError> {
    let series = e
        .training
        .iter()
        .filter(|t| t.set == 0)
        .map(|t| {
            let traces: Vec<&[f64]> = e
                .training
                .iter()
                .filter(|u| u.method == t.method)
                .map(|u| u.trace_log10_max_step.as_slice())
                .collect();
            let band = (0..t.trace_log10_max_step.len())
                .map(|i| {
                    let at = traces.iter().filter_map(|tr| tr.get(i).copied());
                    let (lo, hi) = at.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                        (l.min(v), h.max(v))
                    });
                    [lo, hi]
                })
                .collect();
            Series {
                label: t.method.name(),
                colour: t.method.colour(),
                points: t
                    .trace_log10_max_step
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| [(i + 1) as f64, v])
                    .collect(),
                band,
            }
        })
        .collect();
    figure_png(
        path,
        &[Panel {
            title: "Training on A: log10 max |dtheta|",
            x_label: "iteration",
            y_label: "log10 max |dtheta|",
            series,
            threshold: Some(convergence.log10()),
            integer_y: true,
        }],
    )
}

/// The picture of a terrain's first trial in `setting`: `scenario_X.png`
/// (deployed) or `scenario_X-learned-only.png`.
pub fn picture_name(terrain: &str, setting: Setting) -> String {
    match setting {
        Setting::Deployed => format!("scenario_{terrain}.png"),
        Setting::LearnedOnly => format!("scenario_{terrain}-learned-only.png"),
    }
}

/// The terrain's first trial in the example's setting (set 0): ours' cost
/// map under every method's trajectory (driven where the plan was driven).
pub fn scenario_png(
    path: &Path,
    terrain: &TerrainResult,
    x: &super::Example,
    c_max: f64,
) -> Result<(), PngError> {
    let labels: Vec<String> = x
        .drawn
        .iter()
        .map(|d| {
            format!(
                "{} ({})",
                d.method.name(),
                if d.driven {
                    "driven"
                } else if d.points.is_empty() {
                    "no plan"
                } else {
                    "planned, not driven"
                }
            )
        })
        .collect();
    let marks: Vec<PathMark<'_>> = x
        .drawn
        .iter()
        .zip(&labels)
        .map(|(d, label)| PathMark {
            label,
            points: &d.points,
            colour: d.method.colour(),
        })
        .collect();
    plan_png(
        path,
        &format!(
            "{}, {}: trial 0 on ours' cost map",
            terrain.name,
            x.setting.name().replace('_', " ")
        ),
        &x.cost,
        &x.unknown,
        c_max,
        &marks,
        [x.start.x, x.start.y, x.start.yaw],
        [x.goal.x, x.goal.y, x.goal.yaw],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evaluation(config: crate::config::Config) -> Evaluation {
        let training = Method::ALL
            .into_iter()
            .filter(|m| m.learns())
            .map(|method| TrainingRecord {
                set: 0,
                method,
                demos: 1,
                seconds: 0.5,
                iterations: 2,
                converged: true,
                trace_log10_max_step: vec![-1.0, -2.0],
                objective: Vec::new(),
                parameters: vec![0.25, f64::MIN_POSITIVE],
            })
            .collect();
        Evaluation {
            settings: EvalSettings {
                seed: 1,
                scenarios: Vec::new(),
                trials: 1,
                sets: 1,
                demos: 1,
                curve_demos: Vec::new(),
                curve_trials: 1,
                test_dems: Vec::new(),
                shard: Some(super::super::Shard { index: 1, count: 2 }),
            },
            config,
            training,
            terrains: Vec::new(),
            curve: Vec::new(),
        }
    }

    /// JSON has no infinity: the configuration travels as TOML, so a
    /// shard of a run with `unknown_cost = inf` merges.
    #[test]
    fn results_read_back_as_written_with_an_infinite_key() {
        let mut config = crate::config::Config::default();
        config.costmap.unknown_cost = f64::INFINITY;
        let e = evaluation(config.clone());
        let text = results_json(&e).to_string();
        let back = from_results_json(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(back.config, config);
        assert_eq!(back.settings, e.settings);
        let params = |e: &Evaluation| -> Vec<Vec<f64>> {
            e.training.iter().map(|t| t.parameters.clone()).collect()
        };
        assert_eq!(params(&back), params(&e), "bit for bit");
    }

    #[test]
    fn results_that_are_not_a_runs_are_refused_with_the_reason() {
        let good = results_json(&evaluation(crate::config::Config::default()));
        let refused = |change: &dyn Fn(&mut Value)| {
            let mut v = good.clone();
            change(&mut v);
            from_results_json(&v).err().unwrap_or_default()
        };
        let e = refused(&|v| v["settings"]["shard"]["index"] = 0.into());
        assert!(e.contains("not a shard"), "{e}");
        let e = refused(&|v| v["training"].as_array_mut().unwrap().truncate(1));
        assert!(
            e.contains("not each of 4 learning methods once per set"),
            "{e}"
        );
        let e = refused(&|v| v["training"][0]["iterations"] = 1_000_000.into());
        assert!(e.contains("1000000 iterations"), "{e}");
        let e = refused(&|v| v["config"] = "[costmap]\nc_max = -1\n".into());
        assert!(e.contains("c_max"), "{e}");
        let e = refused(&|v| {
            v["terrains"]["../x"] = serde_json::json!({});
            v["settings"]["scenarios"] = serde_json::json!(["A"]);
        });
        assert!(e.contains("not a plain name"), "{e}");
        let e = refused(&|v| v["settings"]["scenarios"] = serde_json::json!(["A"]));
        assert!(e.contains("0 terrains where the settings name 1"), "{e}");
    }
}
