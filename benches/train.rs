//! Speed of learning the reward (issue 3): MCE IRL on scenario A (200 × 200,
//! 20 demonstrations, k = 10), target ≤ 0.1 s for the optimisation. The whole
//! `ridgeline train` command (target ≤ 0.5 s) is timed by its own summary line.
//! Run with `cargo bench --bench train`.

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::irl::mce::train;
use ridgeline::irl::mdp::FeatureMdp;
use ridgeline::sim::learn::scenario_problem;
use ridgeline::sim::scenario::{ScenarioName, generate};
use ridgeline::terrain::features::compute_features;

fn mce_irl(c: &mut Criterion) {
    let config = Config::default();
    let s = generate(ScenarioName::A, 1, &config);
    let (mdp, demos) = scenario_problem(&s, &config, 20, 1).unwrap();
    let bins = config.feature_bins();
    let k2 = bins.state_count();
    let states = bins
        .state_map(&compute_features(&s.dem, &config.feature_params()))
        .map(|&v| if v < 0 { k2 } else { v as usize });
    let settings = config.mce_settings();
    let mut group = c.benchmark_group("irl");
    group.sample_size(20);
    group.bench_function("mce_irl_scenario_a_20_demos_k10", |b| {
        b.iter(|| train(std::hint::black_box(&mdp), &demos, &settings))
    });
    group.bench_function("transition_model_200x200", |b| {
        b.iter(|| FeatureMdp::estimate(std::hint::black_box(&states), k2))
    });
    group.finish();
}

criterion_group!(benches, mce_irl);
criterion_main!(benches);
