//! Speed of learning the reward (issue 3): MCE IRL on scenario A (200 × 200,
//! 20 demonstrations, k = 10), target ≤ 0.1 s for the optimisation. The whole
//! `ridgeline train` command (target ≤ 0.5 s) is timed by its own summary line.
//! Run with `cargo bench --bench train`.

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::irl::mce::train;
use ridgeline::irl::mdp::FeatureMdp;
use ridgeline::irl::{LearnSettings, feature_states, problem};
use ridgeline::sim::learn::scenario_demonstrations;
use ridgeline::sim::scenario::generate;

fn mce_irl(c: &mut Criterion) {
    let config = Config::default();
    let s = generate(ScenarioName::A, 1, &config);
    let settings = LearnSettings::from_config(&config);
    let drives = scenario_demonstrations(&s, &config, 20, 1).unwrap();
    let problem = problem(&s.dem, &drives, &settings);
    let (mdp, demos) = (problem.mdp, problem.demos);
    let states = feature_states(&s.dem, &settings);
    let k2 = settings.bins.state_count();
    let settings = settings.mce;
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
