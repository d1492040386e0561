//! The firmware's targets (issue 9): a 128 × 1024 LiDAR frame received →
//! its cost map published, p99 ≤ 10 ms; the control tick, p99 ≤ 200 µs.
//! Both through the firmware's own stages and the iceoryx2 bus: the frame
//! is the Ouster twin's over scenario A from a moving robot, published on
//! the LiDAR topic and taken by the cost-map updater; the control tick is
//! the lock-step simulation's, driving scenario A. Criterion times the
//! mean; the p50/p99/max of every call measured are printed after each.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline::config::Config;
use ridgeline::domain::ScenarioName;
use ridgeline::files::flight_log::{ChannelSpec, FlightLogWriter};
use ridgeline::runtime::bus::{self, Domain, publish_in_place, publisher, topic};
use ridgeline::runtime::flight::{FlightRecorder, Target};
use ridgeline::runtime::messages::{LidarFrame, Pose};
use ridgeline::runtime::pipeline::{Ipc, SimClock};
use ridgeline::runtime::run::{Lockstep, SimOptions, start_and_goal};
use ridgeline::runtime::stages::{Given, Graph};
use ridgeline::sim::learn::{learn_reward, scenario_demonstrations};
use ridgeline::sim::lidar::{SimLidar, base_on_terrain, pose_at};
use ridgeline::sim::scenario::generate;
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{Metadata, sample};
use ridgeline_hal::ouster_twin::TwinConfig;

/// Print p50/p99/max of `us`; returns the p99.
fn spread(name: &str, mut us: Vec<f64>) -> f64 {
    if us.is_empty() {
        return f64::NAN; // filtered out
    }
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    eprintln!(
        "{name}: {} calls, p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        us.len(),
        q(0.5),
        q(0.99),
        us[us.len() - 1]
    );
    q(0.99)
}

/// The flight recorder on `domain`'s bus, into a temporary file.
fn recorder(domain: &Domain, config: &Config, dir: &std::path::Path) -> FlightRecorder {
    let target = Target::File {
        path: dir.join("bench.mcap"),
        replace: true,
    };
    FlightRecorder::start(domain, config, &Default::default(), target, false).unwrap()
}

/// Whether this is `cargo bench` (which passes `--bench`), not `cargo
/// test` running each benchmark once: the paced comparisons take a minute.
fn benchmarking() -> bool {
    std::env::args().any(|a| a == "--bench")
}

/// Frames and ticks of the paced comparisons (30 s and 16 s each way).
const PACED_FRAMES: usize = 300;
const PACED_TICKS: usize = 800;

/// The issue 19 target: recording on costs at most 1.1× the p99 off.
fn ratio(name: &str, off: f64, on: f64) {
    if off.is_nan() || on.is_nan() {
        return;
    }
    eprintln!("{name}: p99 with recording / without = {:.2}", on / off);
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
    let given = Given {
        theta: Some(theta),
        lidar: Some(&meta),
        ins_datum: None,
    };
    let mut updater = Graph::new(&domain, &config, given).updater().unwrap();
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
    if spread("lidar frame -> cost map published", all).is_nan() || !benchmarking() {
        return; // filtered out, or `cargo test` checking the bench runs
    }
    // The flight recorder's cost: frames at the sensor's 10 Hz (the
    // recorder has as much to do as on the robot), without it, then with it
    // taking every frame, pose and cost map off the bus; one process.
    let dir = tempfile::tempdir().unwrap();
    let mut p99 = [0.0; 2];
    let mut flight = None;
    for (k, name) in ["paced, not recording", "paced, recording"]
        .into_iter()
        .enumerate()
    {
        if k == 1 {
            flight = Some(recorder(&domain, &config, dir.path()));
        }
        let mut all = Vec::new();
        for i in 0..PACED_FRAMES {
            let due = Instant::now() + Duration::from_millis(100);
            publish(i % frames.len(), &mut seq);
            let t = Instant::now();
            assert!(updater.poll(&clock).unwrap());
            all.push(t.elapsed().as_secs_f64() * 1e6);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        p99[k] = spread(&format!("cost map, {name}"), all);
    }
    let kept = flight.unwrap().stop().unwrap();
    eprintln!("{kept}");
    ratio("cost map", p99[0], p99[1]);
    drop((frame_pub, pose_pub, node, updater));
    domain.remove_leftovers();
}

fn control_tick(c: &mut Criterion) {
    let mut config = Config::default();
    // A bus of its own that `ridgeline view --config` can name (the
    // robot's kind of domain, under a prefix of this run's).
    config.runtime.bus_prefix = format!("benchctl{}_", std::process::id());
    let scenario = generate(ScenarioName::A, 1, &config);
    let options = SimOptions {
        theta: None,
        timeout_s: 600.0,
        ..SimOptions::lockstep(
            ScenarioName::A,
            ridgeline::runtime::run::domain(&config.runtime, false),
        )
    };
    let (start, goal) = start_and_goal(&scenario, None);
    let dt_ns = (config.mpc.period_s * 1e9).round() as u64;
    let step_untimed = |sim: &mut Lockstep<'_>, k: &mut u64| {
        let now = *k * dt_ns;
        *k += 1;
        sim.clock.set(now);
        sim.world.step(now).unwrap();
        sim.stages.lidar.poll(&sim.clock, Duration::ZERO).unwrap();
        sim.stages.ins.poll(&sim.clock, Duration::ZERO).unwrap();
        sim.stages.updater.poll(&sim.clock).unwrap();
        sim.stages.planner.poll(&sim.clock).unwrap();
    };
    // A drive into autonomy, two seconds on; made again when it nears the
    // goal (about 24 s in), so every tick timed is one that drives.
    let fresh = |k: &mut u64| {
        let mut sim = Lockstep::new(&scenario, &options, &config, start).unwrap();
        sim.goal(1, goal).unwrap();
        *k = 0;
        for _ in 0..100 {
            step_untimed(&mut sim, k);
            sim.stages.control.tick(&sim.clock).unwrap();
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
                s.stages.control.tick(&s.clock).unwrap();
                let d = t.elapsed();
                all.push(d.as_secs_f64() * 1e6);
                total += d;
            }
            total
        })
    });
    if spread("control tick", all).is_nan() || !benchmarking() {
        return; // filtered out, or `cargo test` checking the bench runs
    }
    // The flight recorder's cost: ticks at the loop's 50 Hz, without it,
    // then with it taking every message off the bus; one process. Then a
    // viewer's (issue 20): `ridgeline view` attached to the bus, with a
    // Foxglove client reading everything, then the viewer stopped under
    // SIGSTOP (its subscribers' queues full, unread).
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("view.toml");
    std::fs::write(
        &file,
        format!(
            "[runtime]\nbus_prefix = \"{}\"\n",
            config.runtime.bus_prefix
        ),
    )
    .unwrap();
    let mut p99 = [0.0; 4];
    let mut flight = None;
    let mut viewer = None;
    for (i, name) in [
        "paced, not recording",
        "paced, recording",
        "paced, a viewer attached",
        "paced, the viewer stopped",
    ]
    .into_iter()
    .enumerate()
    {
        match i {
            1 => flight = Some(recorder(&options.domain, &config, dir.path())),
            2 => {
                let kept = flight.take().unwrap().stop().unwrap();
                eprintln!("{kept}");
                viewer = Some(Viewer::attach(&file));
            }
            3 => viewer.as_ref().unwrap().signal(libc::SIGSTOP),
            _ => {}
        }
        let mut all = Vec::new();
        for _ in 0..PACED_TICKS {
            let due = Instant::now() + Duration::from_millis(20);
            if k > 1000 {
                drop(sim.take());
                sim = Some(fresh(&mut k));
            }
            let s = sim.as_mut().unwrap();
            step_untimed(s, &mut k);
            let t = Instant::now();
            s.stages.control.tick(&s.clock).unwrap();
            all.push(t.elapsed().as_secs_f64() * 1e6);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        p99[i] = spread(&format!("control tick, {name}"), all);
    }
    if let Some(v) = viewer {
        v.end();
    }
    ratio("control tick", p99[0], p99[1]);
    eprintln!(
        "control tick: p99 with a viewer attached / none = {:.2}, with it stopped / none = {:.2}",
        p99[2] / p99[0],
        p99[3] / p99[0]
    );
    drop(sim);
    options.domain.remove_leftovers();
}

/// `ridgeline view` on the bus of the configuration `file`, and a
/// Foxglove client of it that reads every channel (the tests' Python
/// client, if this machine has its `websockets`).
struct Viewer {
    view: std::process::Child,
    client: Option<std::process::Child>,
}

impl Viewer {
    fn attach(file: &std::path::Path) -> Self {
        use std::io::BufRead;
        let mut view = std::process::Command::new(env!("CARGO_BIN_EXE_ridgeline"))
            .arg("--config")
            .arg(file)
            .args(["--json", "view", "--port", "0"])
            .stderr(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = std::io::BufReader::new(view.stderr.take().unwrap());
        let mut lines = stderr.lines().map_while(Result::ok);
        let address = lines
            .find_map(|l| {
                l.split_whitespace()
                    .find(|w| w.starts_with("ws://"))
                    .map(str::to_string)
            })
            .expect("the viewer says where it serves");
        // Its log, drained so the viewer never blocks on it.
        std::thread::spawn(move || lines.for_each(drop));
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/foxglove_client.py");
        // The client stands for Foxglove on a laptop: on this machine it
        // runs behind everything (nice 19), the viewer at its own nice 10.
        let mut client = std::process::Command::new("nice")
            .args(["-n", "19", "python3", script, &address, "40"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .ok();
        std::thread::sleep(Duration::from_millis(1000));
        // A client that ended already never read (no websockets?).
        if client
            .as_mut()
            .is_some_and(|c| !matches!(c.try_wait(), Ok(None)))
        {
            client = None;
        }
        eprintln!(
            "viewer on {address}{}",
            if client.is_some() {
                ", a client reading"
            } else {
                ", no client (python3 with websockets?)"
            }
        );
        Self { view, client }
    }

    fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on the child's pid.
        unsafe { libc::kill(self.view.id() as i32, signal) };
    }

    /// Ended: what it served, said (so a viewer that served nothing shows).
    fn end(mut self) {
        self.signal(libc::SIGCONT);
        self.signal(libc::SIGINT);
        if let Some(mut c) = self.client.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let out = self.view.wait_with_output().unwrap();
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
        let served: u64 = summary["served"].as_object().map_or(0, |m| {
            m.values().filter_map(|c| c["messages"].as_u64()).sum()
        });
        eprintln!(
            "the viewer served {served} messages to {} client(s)",
            summary["clients"]["connected"]
        );
    }
}

/// The recorder's writer on one core: a second of an OS0-128's datagrams
/// (RNG19, 1024 × 10 Hz: the twin's over scenario A), the INS's serial
/// reads (100 Hz) and the chassis's frames (50 Hz out, 100 in) into a
/// zstd-compressed MCAP file, timed; the issue 19 target: at least twice
/// the devices' rate.
fn flight_writer(c: &mut Criterion) {
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 1, &config);
    let meta = Metadata::parse(sample::OS0_128_1024X10_RNG19).unwrap();
    let mut twin = ridgeline_hal::ouster_twin::OusterTwin::new(meta, TwinConfig::default());
    let field = ridgeline::sim::lidar::height_field(&scenario.truth).unwrap();
    let mounting = Transform::from_rpy(
        config.mapping.sensor_position_m,
        config.mapping.sensor_rpy_rad,
    );
    let datagrams = twin.record(&field, 0, 10, &mut |t| {
        let x = 3.0 + 0.5 * t as f64 * 1e-9;
        let p = ridgeline::plan::Pose::new(x, 10.0, 0.0);
        let (position, rpy) = base_on_terrain(&scenario.truth, &config, p).unwrap();
        Transform::from_rpy(position, rpy).compose(&mounting)
    });
    let serial = vec![0x5Au8; 110];
    let frame = [0x11u8; 16];
    let second: u64 = datagrams.iter().map(|d| d.1.len() as u64).sum::<u64>()
        + 100 * serial.len() as u64
        + 150 * frame.len() as u64;
    let dir = tempfile::tempdir().unwrap();
    let mut rates = Vec::new();
    c.bench_function("flight writer: one second of the devices' data", |b| {
        b.iter_custom(|iters| {
            let path = dir.path().join("w.mcap");
            let _ = std::fs::remove_file(&path);
            let mut w = FlightLogWriter::create(&path).unwrap();
            let spec = |t: &str| ChannelSpec::pod(t, "bench", 0);
            let (udp, ins, can) = (
                w.channel(&spec("/device/ouster/udp")).unwrap(),
                w.channel(&spec("/device/sbg/serial")).unwrap(),
                w.channel(&spec("/device/can/tx")).unwrap(),
            );
            let t = Instant::now();
            for i in 0..iters {
                let t0 = i * 1_000_000_000;
                for (k, (_, d)) in datagrams.iter().enumerate() {
                    let at = t0 + k as u64 * 1_000_000_000 / datagrams.len() as u64;
                    w.write(udp, at, at, d).unwrap();
                    if k % 64 == 0 {
                        for j in 0..10 {
                            w.write(ins, at + j, at + j, &serial).unwrap();
                        }
                        for j in 0..15 {
                            w.write(can, at + j, at + j, &frame).unwrap();
                        }
                    }
                }
                w.flush().unwrap();
            }
            w.finish().unwrap();
            let d = t.elapsed();
            rates.push((second * iters) as f64 / d.as_secs_f64());
            d
        })
    });
    if rates.is_empty() {
        return; // filtered out
    }
    rates.sort_by(f64::total_cmp);
    let median = rates[rates.len() / 2];
    eprintln!(
        "flight writer: the devices send {:.1} MB/s; written at {:.1} MB/s median, {:.1}x their rate",
        second as f64 * 1e-6,
        median * 1e-6,
        median / second as f64
    );
}

criterion_group! {
    name = benches;
    // Each timed call carries untimed simulation around it (ray casting,
    // planning): few samples, short measurement.
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(5));
    targets = costmap, control_tick, flight_writer
}
criterion_main!(benches);
