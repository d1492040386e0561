//! `ridgeline train`: learn a reward from a demonstration set by MCE IRL.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use log::warn;
use serde::Serialize;

use super::{Context, Report, fmt_wrote, named_or, write_json};
use crate::config::Config;
use crate::files::dem::{GeometryOverride, load_dem};
use crate::files::demo::SetMeta;
use crate::files::outputs::FileUse;
use crate::irl::mce::{StopReason, Training};
use crate::reward::Reward;

/// The default output, in the current folder.
pub const DEFAULT_OUT: &str = "reward.json";

/// Learn a reward from a demonstration set by MCE IRL.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The demonstration set (meta.json, the DEM, demo-NNN.csv).
    #[arg(long, value_name = "DIR")]
    pub demos: PathBuf,
    /// Where to write the learned reward [default: reward.json, not
    /// replaced without --force].
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Also write the exact problem solved (MDP, demonstrations, result) as JSON.
    #[arg(long, value_name = "FILE")]
    pub dump_mdp: Option<PathBuf>,
    /// Also draw the convergence curve (log10 max |Δθ| per iteration) as PNG.
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

impl Args {
    /// Train on the set `demos` into `out`, nothing else written.
    pub fn new(demos: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self {
            demos: demos.into(),
            out: Some(out.into()),
            dump_mdp: None,
            plot: None,
        }
    }
}

/// What `ridgeline train` did.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub demos_used: usize,
    /// Demonstrations left out, with the reason.
    pub skipped: Vec<String>,
    pub iterations: usize,
    pub stop: StopReason,
    /// max |Δθ| of the last iteration.
    pub final_max_step: f64,
    pub gradient_norm: f64,
    /// Lowest and highest θ.
    pub theta_range: [f64; 2],
    /// The whole result (θ, the trace, the visits), in the reward file.
    #[serde(skip)]
    pub training: Training,
    pub optimisation_s: f64,
    pub wall_s: f64,
    pub files: Vec<PathBuf>,
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        let (out, named) = named_or(&self.out, DEFAULT_OUT);
        Ok(f.set_input("--demos", &self.demos)
            .output_named("--out", &out, named)
            .output_opt("--dump-mdp", self.dump_mdp.as_deref())
            .output_opt("--plot", self.plot.as_deref()))
    }

    fn run(self, ctx: &Context) -> Result<Summary> {
        use std::io::IsTerminal;
        crate::runtime::stop::install()?;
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
        let summary = self.train(&ctx.config, progress);
        if terminal {
            crate::note!("");
        }
        summary
    }
}

impl Args {
    /// Train, telling `progress` each iteration's max |Δθ|.
    pub fn train(&self, config: &Config, mut progress: impl FnMut(usize, f64)) -> Result<Summary> {
        let set_dir: &Path = &self.demos;
        let (out, _) = named_or(&self.out, DEFAULT_OUT);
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
        let outcome = crate::irl::learn(&dem, &drives, &learn_settings, &mut progress);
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
            step_bins: bins.step_bins,
            step_scale_m: bins.step_scale_m,
            window_cells: params.window_cells,
            wheel_diameter_m: params.wheel_diameter_m,
            roughness: params.roughness,
            training: match training_meta {
                serde_json::Value::Object(map) => map,
                _ => unreachable!("built as an object"),
            },
        };
        let mut files = vec![out.clone()];
        write_json(&out, &reward)?;

        if let Some(path) = &self.dump_mdp {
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
            files.push(path.clone());
        }
        if let Some(path) = &self.plot {
            crate::render::line_plot_png(
                path,
                "MCE IRL convergence",
                "iteration",
                "log10 max |dtheta|",
                &training.trace_log10_max_step,
                Some(settings.convergence.log10()),
            )?;
            files.push(path.clone());
        }
        let (lo, hi) = training
            .theta
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        Ok(Summary {
            demos_used: demos.len(),
            skipped: reward.training["demonstrations"]["skipped"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default(),
            iterations: training.iterations,
            stop: training.stop,
            final_max_step,
            gradient_norm,
            theta_range: [lo, hi],
            training,
            optimisation_s,
            wall_s: started.elapsed().as_secs_f64(),
            files,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [lo, hi] = self.theta_range;
        writeln!(
            f,
            "trained on {} demonstrations{}: {} iterations, {} (final max |Δθ| {:.1e}), gradient norm {:.1e}, θ in [{lo:.2}, {hi:.2}]; optimisation {:.3} s, whole command {:.3} s",
            self.demos_used,
            if self.skipped.is_empty() {
                String::new()
            } else {
                format!(" ({} skipped, see the warnings)", self.skipped.len())
            },
            self.iterations,
            match self.stop {
                StopReason::Converged => "converged",
                StopReason::IterationCap => "stopped at the iteration cap",
            },
            self.final_max_step,
            self.gradient_norm,
            self.optimisation_s,
            self.wall_s
        )?;
        fmt_wrote(f, &self.files)
    }
}

impl Report for Summary {}
