//! Speed targets of the terrain features: a full 200 × 200 map with N = 5 in
//! ≤ 0.5 ms (issue 2). Run with `cargo bench --bench features`.

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::costmap::{CostModel, LethalLimits};
use ridgeline::sim::scenario::{ScenarioName, generate};
use ridgeline::terrain::Grid;
use ridgeline::terrain::features::{FeatureMaps, FeatureWorkspace, RoughnessKind};

fn features(c: &mut Criterion) {
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 7, &config);
    let dem = &scenario.dem;
    let mut ws = FeatureWorkspace::new(dem.cols());
    let mut out = FeatureMaps::unknown(*dem.geometry());
    for kind in [RoughnessKind::Std, RoughnessKind::PlaneResidual] {
        let params = ridgeline::terrain::features::FeatureParams {
            roughness: kind,
            ..config.feature_params()
        };
        c.bench_function(&format!("features_200x200_n5_{kind:?}"), |b| {
            b.iter(|| ws.compute(std::hint::black_box(dem), &params, &mut out))
        });
    }
    let model = CostModel {
        bins: config.feature_bins(),
        preference: None,
        c_max: config.costmap.c_max,
        unknown_cost: config.costmap.unknown_cost,
        limits: LethalLimits::from_config(&config.robot, &config.costmap),
    };
    let mut cost = Grid::filled(*dem.geometry(), 0.0);
    c.bench_function("cost_map_200x200_from_features", |b| {
        b.iter(|| model.cost_map_into(std::hint::black_box(&out), &mut cost))
    });
}

criterion_group!(benches, features);
criterion_main!(benches);
