use ridgeline::config::Config;
use ridgeline::costmap::CostModel;
use ridgeline::plan::hybrid_astar::Planner;
use ridgeline::sim::scenario::{ScenarioName, generate};
use ridgeline::terrain::features::compute_features;
fn main() {
    let config = Config::default();
    let s = generate(ScenarioName::A, 1, &config);
    let features = compute_features(&s.dem, &config.feature_params());
    let cost = CostModel::from_config(&config, 0.1, None).cost_map(&features);
    let mut p = Planner::new(*cost.geometry(), &config);
    let goal = ridgeline::plan::Pose::new(17.0, 10.0, 0.0);
    let t = std::time::Instant::now();
    for _ in 0..500 {
        std::hint::black_box(p.heuristic_2d(&cost, goal).unwrap());
    }
    println!("{:.3} ms per h2d", t.elapsed().as_secs_f64() * 1e3 / 500.0);
}
