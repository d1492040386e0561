//! Elevation mapping (issue 8's targets): fusion throughput (≥ 20 M points/s
//! on one core) and one 128 × 1024 frame → fused map, features and cost
//! (≤ 10 ms). The frame is the Ouster twin's over scenario A, decoded by the
//! driver, from a robot on a demonstration.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::mapping::fusion::{ElevationMap, FusionParams};
use ridgeline::mapping::points::{Deskew, frame_points};
use ridgeline::mapping::pose::{PoseTrack, StampedPose};
use ridgeline::mapping::updater::MapUpdater;
use ridgeline::sim::learn::{learn_reward, scenario_demonstrations};
use ridgeline::sim::lidar::{SimLidar, base_on_terrain, pose_at};
use ridgeline::sim::scenario::generate;
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{Metadata, sample};
use ridgeline_hal::ouster_twin::TwinConfig;

fn bench(c: &mut Criterion) {
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 1, &config);
    let demo = scenario_demonstrations(&scenario, &config, 1, 1)
        .unwrap()
        .remove(0);
    let meta = Metadata::parse(sample::OS0_128_1024X10_RNG19).unwrap();
    let twin = TwinConfig {
        range_noise_m: 0.02,
        ..TwinConfig::default()
    };
    let mut lidar = SimLidar::new(&scenario.truth, meta, twin).unwrap();
    // The robot a third of the way along, moving: poses every 10 ms.
    let t_mid = demo.last().unwrap().t / 3.0;
    let mut poses = PoseTrack::new(256, 50_000_000, 500_000_000);
    let base_at = |t_ns: u64| {
        let p = pose_at(&demo, t_mid + t_ns as f64 * 1e-9).unwrap();
        base_on_terrain(&scenario.truth, &config, p).unwrap()
    };
    for k in 0..=15u64 {
        let (position_m, rpy_rad) = base_at(k * 10_000_000);
        poses
            .push(StampedPose {
                t_ns: k * 10_000_000,
                position_m,
                rpy_rad,
                position_std_m: 0.01,
            })
            .unwrap();
    }
    let mounting = Transform::from_rpy(
        config.mapping.sensor_position_m,
        config.mapping.sensor_rpy_rad,
    );
    let frame = lidar
        .frame(0, &mut |t| {
            let (p, rpy) = base_at(t);
            Transform::from_rpy(p, rpy).compose(&mounting)
        })
        .clone();
    let theta = learn_reward(&scenario, &config, 20, 1).unwrap().theta;

    let mut points = Vec::with_capacity(128 * 1024);
    let stats = frame_points(
        &frame,
        &mounting,
        &poses,
        Deskew::PerColumn,
        &config.mapping,
        &mut points,
    );
    println!(
        "a frame: {} returns, {} points kept",
        stats.returns, stats.kept
    );

    let mut group = c.benchmark_group("mapping");
    group.throughput(Throughput::Elements(points.len() as u64));
    let params = FusionParams::from_config(&config.mapping);
    let g = *scenario.truth.geometry();
    let mut map = ElevationMap::new(g.rows(), g.cols(), g.resolution_m(), g.origin_m(), params);
    group.bench_function("fuse_points", |b| {
        b.iter(|| {
            map.begin_frame();
            for p in &points {
                map.fuse(p.x, p.y, p.z, p.variance_m2, 0);
            }
            map.take_changed()
        })
    });
    group.bench_function("frame_points", |b| {
        b.iter(|| {
            frame_points(
                &frame,
                &mounting,
                &poses,
                Deskew::PerColumn,
                &config.mapping,
                &mut points,
            )
        })
    });
    group.throughput(Throughput::Elements(1));
    let centre = poses.latest().unwrap().position_m;
    let mut updater =
        MapUpdater::new(&config, Some(&theta), [centre[0], centre[1]], 128 * 1024).unwrap();
    group.bench_function("frame_update_learned_cost", |b| {
        b.iter(|| updater.update(&frame, &poses).fused)
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
