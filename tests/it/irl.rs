//! Learning from the simulated demonstrations of scenario A, and what the
//! learned reward does on scenario B (issue 3, "what must be shown").

use ridgeline::cli::map_args::MapArgs;
use ridgeline::cli::{Command, Context, costmap, scenario, train};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::files::dem::{GeometryOverride, load_dem};
use ridgeline::files::npy::read_npy;
use ridgeline::irl::mce::StopReason;
use ridgeline::reward::Reward;
use ridgeline::sim::risk::ground_truth;
use ridgeline::sim::scenario::generate;

#[test]
fn scenario_a_teaches_what_b_should_avoid() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let a = dir.path().join("A");
    scenario::Args {
        name: ScenarioName::A,
        seed: 1,
        demos: None,
        out_dir: a.clone(),
    }
    .run(&Context::new(config.clone()))
    .unwrap();
    let reward_path = dir.path().join("reward.json");
    let mdp_path = dir.path().join("mdp.json");
    let plot = dir.path().join("convergence.png");
    let s = train::Args {
        demos: a.clone(),
        out: Some(reward_path.clone()),
        dump_mdp: Some(mdp_path.clone()),
        plot: Some(plot.clone()),
    }
    .train(&config, |_, _| {})
    .unwrap();
    assert_eq!(s.demos_used, 20);
    assert_eq!(
        s.training.stop,
        StopReason::Converged,
        "stops on the |Δθ| criterion, not the cap"
    );
    assert!(plot.exists());

    // The flat, smooth states the drivers used are preferred to every steep or rough state
    // that occurs on the training ground.
    let reward = Reward::load(&reward_path).unwrap();
    let k = reward.bins;
    let mdp: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mdp_path).unwrap()).unwrap();
    let occurs: Vec<bool> = {
        // A state occurs on the map if some transition leaves it other than the self-loop fallback.
        let mut seen = vec![false; k * k + 1];
        for t in mdp["transitions"].as_array().unwrap() {
            let (s0, s2) = (
                t[0].as_u64().unwrap() as usize,
                t[2].as_u64().unwrap() as usize,
            );
            if s0 != s2 {
                seen[s0] = true;
                seen[s2] = true;
            }
        }
        seen
    };
    let flat_smooth = reward.theta[0].max(reward.theta[1]);
    let mut compared = 0;
    for (s, _) in occurs.iter().enumerate().take(k * k).filter(|(_, o)| **o) {
        let (bg, bw) = (s / k, s % k);
        if bg >= 2 || bw >= 3 {
            assert!(
                reward.theta[s] < flat_smooth,
                "state ({bg}, {bw}): θ {} ≥ {flat_smooth}",
                reward.theta[s]
            );
            compared += 1;
        }
    }
    assert!(compared >= 10, "{compared} steep/rough states compared");

    // The dump is the problem that was solved: every (s, a) row sums to 1, and
    // the demonstrations' lengths add up to the empirical counts.
    let n = mdp["n_states"].as_u64().unwrap() as usize;
    let mut sums = vec![0.0; n * 8];
    for t in mdp["transitions"].as_array().unwrap() {
        sums[t[0].as_u64().unwrap() as usize * 8 + t[1].as_u64().unwrap() as usize] +=
            t[3].as_f64().unwrap();
    }
    assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-9));
    let emp: f64 = mdp["empirical_feature_expectation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .sum();
    let lengths: usize = mdp["demos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["states"].as_array().unwrap().len())
        .sum();
    // Visits of the unknown state (few: dropouts) are not feature counts.
    let mean_length = lengths as f64 / 20.0;
    assert!(
        emp <= mean_length + 1e-9 && emp > 0.95 * mean_length,
        "{emp} of {mean_length}"
    );

    // On scenario B the learned cost map is dearer where the true risk is high.
    let b = dir.path().join("B");
    scenario::Args {
        name: ScenarioName::B,
        seed: 1,
        demos: Some(1),
        out_dir: b.clone(),
    }
    .run(&Context::new(config.clone()))
    .unwrap();
    let out = dir.path().join("B-cost");
    let summary = costmap::Args {
        map: MapArgs {
            reward: Some(reward_path.clone()),
            ..MapArgs::dem(b.join("dem.npy"))
        },
        out_dir: out.clone(),
    }
    .run(&Context::new(config.clone()))
    .unwrap();
    assert!(summary.learned);
    let cost = read_npy(&out.join("cost.npy")).unwrap().to_f64();
    let truth = ground_truth(&generate(ScenarioName::B, 1, &config).truth, &config);
    let dem = load_dem(&b.join("dem.npy"), GeometryOverride::default()).unwrap();
    assert_eq!(dem.geometry().len(), cost.len());
    let base = config.ground_truth.base_cost_per_m;
    let (mut high, mut low) = (Vec::new(), Vec::new());
    for (i, &true_cost) in truth.cost_per_m.data().iter().enumerate() {
        // Lethal counts as dearer than any finite cost.
        let learned = if cost[i].is_finite() { cost[i] } else { 1e9 };
        if true_cost > 4.0 * base {
            high.push(learned);
        } else if true_cost < 1.3 * base {
            low.push(learned);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    assert!(
        high.len() > 500 && low.len() > 500,
        "{} high, {} low",
        high.len(),
        low.len()
    );
    let (mh, ml) = (median(&mut high), median(&mut low));
    assert!(
        mh > 2.0 * ml,
        "median learned cost: high-risk {mh}, low-risk {ml}"
    );
}

/// What ships is what is evaluated: `ridgeline train` on a scenario set, the
/// evaluation's training of the same demonstrations and `run --sim`'s
/// built-in reward give bit-identical θ (one learning step, one file format
/// that keeps every bit).
#[test]
fn train_evaluation_and_run_sim_learn_the_same_theta() {
    use ridgeline::eval::{Learned, Method, learn};
    use ridgeline::sim::learn::scenario_demonstrations;

    let dir = tempfile::tempdir().unwrap();
    // Fewer demonstrations than the defaults, for time; the evaluation's and
    // run --sim's counts follow.
    let mut config = Config::default();
    config.eval.demos = 4;
    let set = dir.path().join("A");
    scenario::Args {
        name: ScenarioName::A,
        seed: 1,
        demos: Some(4),
        out_dir: set.clone(),
    }
    .run(&Context::new(config.clone()))
    .unwrap();
    let out = dir.path().join("reward.json");
    train::Args::new(&set, &out)
        .train(&config, |_, _| {})
        .unwrap();
    let shipped = Reward::load_for(&out, &config).unwrap().theta;

    // The evaluation: terrain of seed 1, demonstrations of its seed (1 here).
    let a = generate(ScenarioName::A, 1, &config);
    let drives = scenario_demonstrations(&a, &config, 4, 1).unwrap();
    let (learned, record) = learn(Method::Ours, &a.dem, &drives, &config).unwrap();
    let Learned::Ours { theta, .. } = learned else {
        panic!("the method learns θ")
    };
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&shipped), bits(&theta), "train vs the evaluation");
    assert_eq!(bits(&record.parameters), bits(&theta));

    let built_in = ridgeline::runtime::run::default_reward(&config, 1).unwrap();
    assert_eq!(bits(&built_in), bits(&shipped), "run --sim vs train");
}
