//! The firmware's targets (issue 9): a 128 × 1024 LiDAR frame received →
//! its cost map published, p99 ≤ 10 ms; the control tick, p99 ≤ 200 µs.
//! Both through the firmware's own stages and the iceoryx2 bus: the frame
//! is the Ouster twin's over scenario A from a moving robot, published on
//! the LiDAR topic and taken by the cost-map updater; the control tick is
//! the lock-step simulation's, driving scenario A. Criterion times the
//! mean; the p50/p99/max of every call measured are printed after each.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::runtime::bus::{self, Domain, publish_in_place, publisher, topic};
use ridgeline::runtime::messages::{LidarFrame, Pose};
use ridgeline::runtime::pipeline::{CostmapUpdater, Health, Ipc, SimClock};
use ridgeline::runtime::run::{Lockstep, SimOptions, start_and_goal};
use ridgeline::sim::learn::{learn_reward, scenario_demonstrations};
use ridgeline::sim::lidar::{SimLidar, base_on_terrain, pose_at};
use ridgeline::sim::scenario::generate;
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{Metadata, sample};
use ridgeline_hal::ouster_twin::TwinConfig;

fn spread(name: &str, mut us: Vec<f64>) {
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    eprintln!(
        "{name}: {} calls, p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        us.len(),
        q(0.5),
        q(0.99),
        us[us.len() - 1]
    );
}

fn costmap(c: &mut Criterion) {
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
    let mut lidar = SimLidar::new(&scenario.truth, meta.clone(), twin).unwrap();
    let mounting = Transform::from_rpy(
        config.mapping.sensor_position_m,
        config.mapping.sensor_rpy_rad,
    );
    let base_at = |t_ns: u64| {
        let p = pose_at(&demo, 2.0 + t_ns as f64 * 1e-9).unwrap();
        base_on_terrain(&scenario.truth, &config, p).unwrap()
    };
    // Ten frames of a drive, each with the INS's poses through its sweep.
    let frames: Vec<_> = (0..10u64)
        .map(|k| {
            let t0 = k * 100_000_000;
            lidar
                .frame(t0, &mut |t| {
                    let (p, rpy) = base_at(t);
                    Transform::from_rpy(p, rpy).compose(&mounting)
                })
                .clone()
        })
        .collect();
    let theta = learn_reward(&scenario, &config, 20, 1).unwrap().theta;
    let domain = Domain::private("bench");
    let health = Arc::new(Health::default());
    let mut updater =
        CostmapUpdater::new(&domain, &config, Some(theta), &meta, health.clone()).unwrap();
    let (node, _) = bus::node::<Ipc>("bench", &domain).unwrap();
    let frame_pub = publisher::<_, LidarFrame>(&node, topic::LIDAR).unwrap();
    let pose_pub = publisher::<_, Pose>(&node, topic::POSE).unwrap();
    let clock = SimClock::default();
    let mut seq = 0u64;
    let mut pose_t = 0u64;
    let mut publish = |k: usize, seq: &mut u64| {
        // The poses through this frame's sweep (10 ms apart), then the frame.
        let end = (k as u64 + 1) * 100_000_000;
        while pose_t <= end.min(1_000_000_000) {
            let (position_m, rpy_rad) = base_at(pose_t);
            let t = pose_t;
            publish_in_place(&pose_pub, |m: &mut Pose| {
                *m = Pose {
                    _pad: Default::default(),
                    seq: t,
                    stamp_ns: t,
                    position_m,
                    rpy_rad,
                    variance: [1e-4; 6],
                    valid: 1,
                };
                Ok::<_, std::convert::Infallible>(())
            })
            .unwrap();
            pose_t += 10_000_000;
        }
        *seq += 1;
        let s = *seq;
        publish_in_place(&frame_pub, |m: &mut LidarFrame| m.fill(&frames[k], s, end)).unwrap();
        clock.set(end);
    };
    // Warm up: the map made at the first pose, every frame once.
    for k in 0..frames.len() {
        publish(k, &mut seq);
        assert!(updater.poll(&clock).unwrap());
    }
    let mut all = Vec::new();
    c.bench_function("lidar frame 128x1024 -> cost map published", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for i in 0..iters {
                publish(i as usize % frames.len(), &mut seq);
                let t = Instant::now();
                assert!(updater.poll(&clock).unwrap());
                let d = t.elapsed();
                all.push(d.as_secs_f64() * 1e6);
                total += d;
            }
            total
        })
    });
    spread("lidar frame -> cost map published", all);
    drop((frame_pub, pose_pub, node, updater));
    domain.remove_leftovers();
}

fn control_tick(c: &mut Criterion) {
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 1, &config);
    let options = SimOptions {
        theta: None,
        timeout_s: 600.0,
        ..SimOptions::lockstep(ScenarioName::A, Domain::private("benchctl"))
    };
    let (start, goal) = start_and_goal(&scenario, None);
    let dt_ns = (config.mpc.period_s * 1e9).round() as u64;
    let step_untimed = |sim: &mut Lockstep<'_>, k: &mut u64| {
        let now = *k * dt_ns;
        *k += 1;
        sim.clock.set(now);
        sim.world.step(now).unwrap();
        sim.lidar.poll(&sim.clock, Duration::ZERO).unwrap();
        sim.ins.poll(&sim.clock, Duration::ZERO).unwrap();
        sim.updater.poll(&sim.clock).unwrap();
        sim.planner.poll(&sim.clock).unwrap();
    };
    // A drive into autonomy, two seconds on; made again when it nears the
    // goal (about 24 s in), so every tick timed is one that drives.
    let fresh = |k: &mut u64| {
        let mut sim = Lockstep::new(&scenario, &options, &config, start).unwrap();
        sim.goal(1, goal).unwrap();
        *k = 0;
        for _ in 0..100 {
            step_untimed(&mut sim, k);
            sim.control.tick(&sim.clock).unwrap();
        }
        sim
    };
    let mut k = 0u64;
    let mut sim = Some(fresh(&mut k));
    let mut all = Vec::new();
    c.bench_function("control tick (bus in, supervisor, MPC, CAN out)", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                if k > 1000 {
                    sim = None;
                    sim = Some(fresh(&mut k));
                }
                let s = sim.as_mut().unwrap();
                step_untimed(s, &mut k);
                let t = Instant::now();
                s.control.tick(&s.clock).unwrap();
                let d = t.elapsed();
                all.push(d.as_secs_f64() * 1e6);
                total += d;
            }
            total
        })
    });
    spread("control tick", all);
    drop(sim);
    options.domain.remove_leftovers();
}

criterion_group! {
    name = benches;
    // Each timed call carries untimed simulation around it (ray casting,
    // planning): few samples, short measurement.
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(5));
    targets = costmap, control_tick
}
criterion_main!(benches);
