//! The cost-map update allocates nothing after start-up (the house rule):
//! frames of a drive that moves the rolling map, with a learned cost,
//! through `MapUpdater::update`. Counted by a global allocator, per thread.

use crate::counting_alloc;

use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::mapping::pose::{PoseTrack, StampedPose};
use ridgeline::mapping::updater::MapUpdater;
use ridgeline::sim::learn::scenario_demonstrations;
use ridgeline::sim::lidar::{SimLidar, base_on_terrain, pose_at};
use ridgeline::sim::scenario::generate;
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{Frame, Metadata, sample};
use ridgeline_hal::ouster_twin::TwinConfig;

use counting_alloc::allocations;

#[test]
fn updates_allocate_nothing() {
    let mut config = Config::default();
    // A small window, so that the drive moves it several times.
    config.mapping.cells = 100;
    config.mapping.recenter_distance_m = 1.0;
    let scenario = generate(ScenarioName::A, 1, &config);
    let demo = scenario_demonstrations(&scenario, &config, 1, 1)
        .unwrap()
        .remove(0);
    let meta = Metadata::parse(sample::OS0_128_1024X10_RNG19).unwrap();
    let mut lidar = SimLidar::new(&scenario.truth, meta, TwinConfig::default()).unwrap();
    let mounting = Transform::from_rpy(
        config.mapping.sensor_position_m,
        config.mapping.sensor_rpy_rad,
    );
    let base = |t_ns: u64| {
        let p = pose_at(&demo, t_ns as f64 * 1e-9).unwrap();
        base_on_terrain(&scenario.truth, &config, p).unwrap()
    };
    // The frames and poses first (the simulation allocates; the update must not).
    let frames: Vec<Frame> = (0..40u64)
        .map(|k| {
            lidar
                .frame(k * 400_000_000, &mut |t| {
                    let (p, rpy) = base(t);
                    Transform::from_rpy(p, rpy).compose(&mounting)
                })
                .clone()
        })
        .collect();
    let mut tracks = Vec::new();
    for k in 0..40u64 {
        let mut track = PoseTrack::new(64, 50_000_000, 500_000_000);
        for j in 0..=12 {
            let t = k * 400_000_000 + j * 10_000_000;
            let (position_m, rpy_rad) = base(t);
            track
                .push(StampedPose {
                    t_ns: t,
                    position_m,
                    rpy_rad,
                    position_std_m: 0.01,
                })
                .unwrap();
        }
        tracks.push(track);
    }
    let theta: Vec<f64> = (0..config.features.bins.pow(2))
        .map(|i| -(i as f64) * 0.01)
        .collect();
    let start = demo[0];
    let mut updater =
        MapUpdater::new(&config, Some(&theta), [start.x, start.y], 128 * 1024).unwrap();
    let before = allocations();
    drop(std::hint::black_box(vec![1u8; 10]));
    assert!(allocations() > before, "the counter counts");
    let before = allocations();
    let (mut moved, mut fused) = (0, 0);
    for (frame, track) in frames.iter().zip(&tracks) {
        let stats = updater.update(frame, track);
        moved += usize::from(stats.moved);
        fused += stats.fused;
    }
    assert_eq!(allocations() - before, 0, "40 updates allocated");
    assert!(
        moved >= 2 && fused > 100_000,
        "{moved} moves, {fused} points"
    );
}
