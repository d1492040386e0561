//! Runs the feature computation in a loop for profilers (perf, callgrind).
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::sim::scenario::generate;
use ridgeline::terrain::features::{FeatureMaps, FeatureWorkspace};

fn main() {
    let config = Config::default();
    let dem = generate(ScenarioName::A, 7, &config).dem;
    let mut ws = FeatureWorkspace::new(dem.cols());
    let mut out = FeatureMaps::unknown(*dem.geometry());
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let mut times: Vec<f64> = (0..n)
        .map(|_| {
            let t = std::time::Instant::now();
            ws.compute(
                std::hint::black_box(&dem),
                &config.feature_params(),
                &mut out,
            );
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let mean = times.iter().sum::<f64>() / n as f64;
    println!(
        "features of a 200 × 200 map, N = 5, {n} runs: best {:.3} ms, median {:.3} ms, mean {mean:.3} ms",
        times[0],
        times[n / 2]
    );
}
