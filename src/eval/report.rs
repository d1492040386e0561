//! The evaluation's outputs: per-method summaries of the trial records,
//! the paper's Table 4 as Markdown, results.json, and the figures.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use serde_json::{Value, json};

use super::{Evaluation, Method, TrialRecord};
use crate::render::{METHOD_COLOURS, Panel, PathMark, PngError, Series, figure_png, plan_png};

/// Mean and best (lowest) of a metric over the trials it applies to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub mean: Option<f64>,
    pub best: Option<f64>,
    /// Trials it was taken over.
    pub n: usize,
}

impl Stat {
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        Self {
            mean: (n > 0).then(|| v.iter().sum::<f64>() / n as f64),
            best: v.iter().copied().reduce(f64::min),
            n,
        }
    }
}

/// One method on one terrain: the table's numbers and how each trial ended.
#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    /// SR (%) over all trials.
    pub sr_percent: f64,
    pub successes: usize,
    pub trial_count: usize,
    /// PT over the trials that planned; TL, CSR, MHD over successful trials.
    pub pt_ms: Stat,
    pub tl_m: Stat,
    pub csr: Stat,
    /// Only where demonstrations exist (scenario A).
    pub mhd_m: Option<Stat>,
    /// Trials per outcome (`success`, `unreachable`, `strike`, …).
    pub outcomes: BTreeMap<&'static str, usize>,
    pub trials: Vec<TrialRecord>,
}

/// The summary of a method's trial records.
pub fn summarize(trials: &[TrialRecord], with_mhd: bool) -> MethodSummary {
    let ok = || trials.iter().filter(|t| t.success);
    let successes = ok().count();
    let mut outcomes = BTreeMap::new();
    for t in trials {
        *outcomes.entry(t.outcome).or_insert(0) += 1;
    }
    MethodSummary {
        sr_percent: if trials.is_empty() {
            0.0
        } else {
            100.0 * successes as f64 / trials.len() as f64
        },
        successes,
        trial_count: trials.len(),
        pt_ms: Stat::of(trials.iter().filter_map(|t| t.planning_ms)),
        tl_m: Stat::of(ok().filter_map(|t| t.length_m)),
        csr: Stat::of(ok().filter_map(|t| t.csr)),
        mhd_m: with_mhd.then(|| Stat::of(ok().filter_map(|t| t.mhd_m))),
        outcomes,
        trials: trials.to_vec(),
    }
}

/// Every terrain's summaries, in evaluation order.
pub fn summaries(e: &Evaluation) -> Vec<(String, Vec<(Method, MethodSummary)>)> {
    e.terrains
        .iter()
        .map(|t| {
            let with_mhd = e.has_demonstrations(&t.name);
            let per = t
                .trials
                .iter()
                .map(|(m, r)| (*m, summarize(r, with_mhd)))
                .collect();
            (t.name.clone(), per)
        })
        .collect()
}

/// results.json: `{terrain: {method: {metric: …, trials: [...]}}}`, and
/// beside the terrains `training` (each method's training on A),
/// `learning_curve` (fig6's points) and `settings`.
pub fn results_json(e: &Evaluation) -> Value {
    let mut root = serde_json::Map::new();
    for (name, per) in summaries(e) {
        let mut methods = serde_json::Map::new();
        for (m, s) in per {
            methods.insert(m.name().to_string(), json!(s));
        }
        root.insert(name, Value::Object(methods));
    }
    root.insert("training".into(), json!(e.training));
    root.insert("learning_curve".into(), json!(e.curve));
    root.insert("settings".into(), json!(e.settings));
    Value::Object(root)
}

/// A table cell: the value with `digits` decimals, or "–".
pub fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |v| format!("{v:.digits$}"))
}

/// The paper's Table 4 layout: a row per metric and method, mean and best
/// per terrain; then training times and each trial's outcome.
pub fn table_md(e: &Evaluation) -> String {
    let sums = summaries(e);
    let s = &e.settings;
    let mut out = format!(
        "# Ridgeline evaluation\n\n\
         Seed {}, {} trials per terrain (fewer where fewer start/goal pairs fit: trial_count \
         in results.json), rewards learned on scenario A from {} demonstrations. \
         SR over all trials; PT over the trials that planned; TL, CSR and MHD over the \
         successful ones (n in results.json). Best = lowest.\n\n",
        s.seed, s.trials, s.demos
    );
    out.push_str("| metric | method |");
    for (name, _) in &sums {
        out.push_str(&format!(" {name} mean | {name} best |"));
    }
    out.push_str("\n|---|---|");
    for _ in &sums {
        out.push_str("---:|---:|");
    }
    out.push('\n');
    type Pick = fn(&super::report::MethodSummary) -> Option<Stat>;
    let rows: [(&str, usize, Pick); 5] = [
        ("SR (%)", 1, |m| {
            Some(Stat {
                mean: Some(m.sr_percent),
                best: None,
                n: m.trial_count,
            })
        }),
        ("PT (ms)", 2, |m| Some(m.pt_ms)),
        ("TL (m)", 2, |m| Some(m.tl_m)),
        ("CSR", 3, |m| Some(m.csr)),
        ("MHD (m)", 3, |m| m.mhd_m),
    ];
    for (label, digits, pick) in rows {
        for method in Method::ALL {
            out.push_str(&format!("| {label} | {} |", method.name()));
            for (_, per) in &sums {
                let stat = per
                    .iter()
                    .find(|(m, _)| *m == method)
                    .and_then(|(_, s)| pick(s));
                let (mean, best) = stat.map_or((None, None), |s| (s.mean, s.best));
                out.push_str(&format!(
                    " {} | {} |",
                    cell(mean, digits),
                    cell(best, digits)
                ));
            }
            out.push('\n');
        }
    }
    out.push_str(&format!(
        "\n## Training on scenario A ({} demonstrations)\n\n\
         | method | time (s) | iterations | converged |\n|---|---:|---:|---|\n",
        s.demos
    ));
    for t in &e.training {
        out.push_str(&format!(
            "| {} | {:.1} | {} | {} |\n",
            t.method.name(),
            t.seconds,
            t.iterations,
            if t.converged { "yes" } else { "no (cap)" }
        ));
    }
    out.push_str("\n## Outcomes\n\n| terrain | method | outcomes |\n|---|---|---|\n");
    for (name, per) in &sums {
        for (m, summary) in per {
            let list: Vec<String> = summary
                .outcomes
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            out.push_str(&format!(
                "| {name} | {} | {} |\n",
                m.name(),
                list.join(", ")
            ));
        }
    }
    if !e.curve.is_empty() {
        out.push_str(
            "\n## Learning curve on A (fig6.png; planned paths, not driven)\n\n\
             | demos | method | CSR mean | MHD mean (m) | planned |\n|---:|---|---:|---:|---:|\n",
        );
        for p in &e.curve {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {}/{} |\n",
                p.demos,
                p.method.name(),
                cell(p.csr.mean, 3),
                cell(p.mhd_m.mean, 3),
                p.planned,
                p.trials
            ));
        }
    }
    out
}

/// fig6.png: CSR and MHD of planned paths on A against the number of
/// demonstrations, per method.
pub fn fig6(path: &Path, e: &Evaluation) -> Result<(), PngError> {
    let series = |pick: fn(&super::CurvePoint) -> Option<f64>| -> Vec<Series<'static>> {
        Method::ALL
            .iter()
            .zip(METHOD_COLOURS)
            .map(|(m, colour)| Series {
                label: m.name(),
                colour,
                points: e
                    .curve
                    .iter()
                    .filter(|p| p.method == *m)
                    .map(|p| [p.demos as f64, pick(p).unwrap_or(f64::NAN)])
                    .collect(),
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
                series: series(|p| p.csr.mean),
                threshold: None,
                integer_y: false,
            },
            Panel {
                title: "MHD on A vs demonstrations",
                x_label: "demonstrations",
                y_label: "MHD (m)",
                series: series(|p| p.mhd_m.mean),
                threshold: None,
                integer_y: false,
            },
        ],
    )
}

/// fig7.png: log10 max |Δθ| per iteration of each method's training on A.
pub fn fig7(path: &Path, e: &Evaluation, convergence: f64) -> Result<(), PngError> {
    let series = e
        .training
        .iter()
        .map(|t| Series {
            label: t.method.name(),
            colour: t.method.colour(),
            points: t
                .trace_log10_max_step
                .iter()
                .enumerate()
                .map(|(i, &v)| [(i + 1) as f64, v])
                .collect(),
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

/// scenario_X.png: the terrain's first trial, ours' cost map under the
/// three methods' trajectories (driven where the plan was driven).
pub fn scenario_png(
    path: &Path,
    e: &Evaluation,
    terrain: usize,
    c_max: f64,
) -> Result<(), PngError> {
    let t = &e.terrains[terrain];
    let Some(x) = &t.example else {
        return Ok(());
    };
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
        &format!("{}: trial 0 on ours' cost map", t.name),
        &x.cost,
        &x.unknown,
        c_max,
        &marks,
        [x.start.x, x.start.y, x.start.yaw],
        [x.goal.x, x.goal.y, x.goal.yaw],
    )
}
