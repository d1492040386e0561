//! Speed targets of the terrain features: a full 200 × 200 map with N = 5 in
//! ≤ 0.5 ms (issue 2), and the cost map built from them. Run with
//! `cargo bench --bench features`.

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::costmap::{CostModel, inverse_preference};
use ridgeline::domain::ScenarioName;
use ridgeline::sim::scenario::generate;
use ridgeline::terrain::Grid;
use ridgeline::terrain::features::{BAND_ROWS, FeatureMaps, FeatureWorkspace, RoughnessKind};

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
    // Two halves on two threads, as the runtime may run them: bands are
    // computed independently, so the result is the same to the bit.
    let params = config.feature_params();
    let bands = dem.rows().div_ceil(BAND_ROWS);
    let split = bands.div_ceil(2) * BAND_ROWS;
    let mut ws2 = FeatureWorkspace::new(dem.cols());
    c.bench_function("features_200x200_n5_Std_two_threads", |b| {
        b.iter(|| {
            let (top, bottom) = out.split_rows_mut(split);
            std::thread::scope(|scope| {
                scope.spawn(|| ws2.compute_rows(dem, &params, bottom));
                ws.compute_rows(std::hint::black_box(dem), &params, top);
            });
        })
    });
    let model = CostModel::from_config(&config, dem.geometry().resolution_m(), None);
    // Real features, not whatever an earlier (perhaps filtered-out) bench left.
    ws.compute(dem, &config.feature_params(), &mut out);
    let mut cost = Grid::filled(*dem.geometry(), 0.0);
    c.bench_function("cost_map_200x200_geometric", |b| {
        b.iter(|| model.cost_map_into(std::hint::black_box(&out), &mut cost))
    });
    let theta: Vec<f64> = (0..config.feature_bins().state_count())
        .map(|s| -0.01 * s as f64)
        .collect();
    let factors = inverse_preference(&theta, config.costmap.max_inverse_preference);
    let learned = CostModel {
        inverse_preference: Some(&factors),
        ..model
    };
    c.bench_function("cost_map_200x200_learned", |b| {
        b.iter(|| learned.cost_map_into(std::hint::black_box(&out), &mut cost))
    });
}

criterion_group!(benches, features);
criterion_main!(benches);
