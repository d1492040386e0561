use ridgeline::config::Config;
use ridgeline::costmap::{CostModel, inverse_preference};
use ridgeline::plan::hybrid_astar::Planner;
use ridgeline::sim::learn::learn_reward;
use ridgeline::sim::scenario::{ScenarioName, generate, query_pairs};
use ridgeline::terrain::features::compute_features;
use ridgeline_hal::MonotonicClock;
fn main() {
    let mut config = Config::default();
    config.planner.heuristic_weight = std::env::var("W")
        .map(|w| w.parse().unwrap())
        .unwrap_or(1.0);
    if std::env::var("LEN").is_ok() {
        config.planner.rs_heuristic = ridgeline::config::RsHeuristic::Length;
    }
    let a = generate(ScenarioName::A, 1, &config);
    let (theta, _) = learn_reward(&a, &config, 20, 1).unwrap();
    let f = inverse_preference(&theta);
    for (name, learned) in [
        (ScenarioName::A, true),
        (ScenarioName::A, false),
        (ScenarioName::B, false),
        (ScenarioName::C, false),
    ] {
        let s = generate(name, 1, &config);
        let features = compute_features(&s.dem, &config.feature_params());
        let cost =
            CostModel::from_config(&config, 0.1, learned.then_some(&f[..])).cost_map(&features);
        let mut p = Planner::new(*cost.geometry(), &config);
        p.set_map(&cost).unwrap();
        let pairs = query_pairs(&s, 10, 7, |a, b| {
            p.pose_error("s", a).is_none() && p.pose_error("g", b).is_none()
        });
        let mut out = Vec::new();
        let (mut ms, mut costs, mut exps, mut fails) = (vec![], 0.0, vec![], 0);
        for (st, g) in pairs {
            match p.plan(&cost, st, g, &MonotonicClock::new(), &mut out) {
                Ok(r) => {
                    ms.push(r.planning_ms);
                    costs += r.cost;
                    exps.push(r.expansions)
                }
                Err(e) => {
                    fails += 1;
                    eprintln!("{e}")
                }
            }
        }
        ms.sort_by(f64::total_cmp);
        exps.sort();
        println!(
            "{name:?} learned={learned}: median {:.1} ms max {:.1} ms, median exp {}, total cost {:.1}, fails {fails}",
            ms[ms.len() / 2],
            ms[ms.len() - 1],
            exps[exps.len() / 2],
            costs
        );
    }
}
