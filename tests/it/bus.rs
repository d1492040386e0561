//! The firmware's messages over iceoryx2: a cost map between threads, a
//! LiDAR frame across the shared-memory bus filled in place (from a thread
//! whose stack could not hold it), and a crashed instance's resources
//! cleaned by the next one.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ridgeline::config::Config;
use ridgeline::costmap::CostModel;
use ridgeline::domain::ScenarioName;
use ridgeline::runtime::bus::{self, Domain, publish_in_place, publisher, subscriber, topic};
use ridgeline::runtime::messages::{CostMap, LidarFrame, MessageError, Status};
use ridgeline::sim::scenario::generate;
use ridgeline::terrain::features::compute_features;

/// Remove what a domain leaves in /dev/shm (iceoryx2 keeps a small
/// management segment per domain by design).
fn remove_shm(domain: &Domain) {
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&domain.prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

fn receive<T: std::fmt::Debug + ZeroCopySend, S: iceoryx2::service::Service>(
    sub: &iceoryx2::port::subscriber::Subscriber<S, T, ()>,
) -> iceoryx2::sample::Sample<S, T, ()> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(s) = sub.receive().unwrap() {
            return s;
        }
        assert!(Instant::now() < deadline, "nothing received");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_cost_map_goes_between_threads_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::isolated(dir.path());
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 1, &config);
    let features = compute_features(&scenario.dem, &config.feature_params());
    let cost = CostModel::from_config(&config, 0.1, None).cost_map(&features);
    let (node, _) = bus::node::<local_threadsafe::Service>("costmap-test", &domain).unwrap();
    let sub = subscriber::<_, CostMap>(&node, topic::COSTMAP).unwrap();
    // A publisher's samples live in its own segment: it stays while read.
    let publ = publisher::<_, CostMap>(&node, topic::COSTMAP).unwrap();
    std::thread::scope(|s| {
        s.spawn(|| {
            let reached = publish_in_place(&publ, |m: &mut CostMap| {
                m.seq = 7;
                m.fill(&cost, &scenario.dem, config.costmap.c_max)
            })
            .unwrap();
            assert_eq!(reached, 1);
        });
    });
    let got = receive(&sub);
    assert_eq!((got.seq, got.rows, got.cols), (7, 200, 200));
    assert_eq!(got.origin_m, [0.0, 0.0]);
    let expected = cost.data().iter().zip(scenario.dem.data());
    for (a, (c, z)) in got.cells[..200 * 200].iter().zip(expected) {
        assert_eq!(a.cost.to_bits(), (*c as f32).to_bits());
        assert_eq!(a.elevation_m.to_bits(), (*z as f32).to_bits());
    }
    remove_shm(&domain);
}

#[test]
fn a_lidar_frame_crosses_the_shared_memory_bus_filled_in_place() {
    use ridgeline_hal::geometry::Transform;
    use ridgeline_hal::ouster::{FrameAssembler, Metadata, sample};
    use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};
    let meta = Metadata::parse(sample::OS0_128_1024X10_RNG19).unwrap();
    let field = HeightField::new(vec![0.0; 200 * 200], 200, 200, [-10.0, -10.0], 0.1).unwrap();
    let mut twin = OusterTwin::new(meta.clone(), TwinConfig::default());
    let mut assembler = FrameAssembler::new(meta);
    let pose = Transform::from_rpy([0.0, 0.0, 0.8], [0.0; 3]);
    twin.cast(&field, 5_000, 3, &mut |_| pose);
    twin.packets(3, |p| assembler.push(p).map(drop)).unwrap();
    let frame = assembler.finish().unwrap().clone();
    assert!(std::mem::size_of::<LidarFrame>() > 4 << 20);

    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::isolated(dir.path());
    let (node, _) = bus::node::<ipc::Service>("lidar-test-sub", &domain).unwrap();
    let sub = subscriber::<_, LidarFrame>(&node, topic::LIDAR).unwrap();
    // The driver's side in a thread with a 1 MB stack: a 4.7 MB frame
    // built on it would overflow; filled in place it cannot.
    let domain_for_driver = domain.clone();
    let frame_for_driver = frame.clone();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let driver = std::thread::Builder::new()
        .stack_size(1 << 20)
        .spawn(move || {
            let (node, _) =
                bus::node::<ipc::Service>("lidar-test-pub", &domain_for_driver).unwrap();
            let publ = publisher::<_, LidarFrame>(&node, topic::LIDAR).unwrap();
            let reached = publish_in_place(&publ, |m: &mut LidarFrame| {
                m.fill(&frame_for_driver, 42, 99)
            })
            .unwrap();
            // The publisher stays until the frame was read.
            let _ = done_rx.recv_timeout(Duration::from_secs(10));
            reached
        })
        .unwrap();
    let got = receive(&sub);
    assert_eq!(
        (got.seq, got.frame_id, got.rows, got.cols),
        (42, frame.frame_id, 128, 1024)
    );
    assert_eq!(got.valid_columns, 1024);
    let mut back = ridgeline_hal::ouster::Frame::new(128, 1024);
    got.to_frame(&mut back).unwrap();
    assert_eq!(back.column_ts_ns, frame.column_ts_ns);
    assert_eq!(back.range_mm, frame.range_mm);
    let bits = |f: &ridgeline_hal::ouster::Frame| -> Vec<u32> {
        f.xyz.iter().flatten().map(|v| v.to_bits()).collect()
    };
    assert_eq!(bits(&back), bits(&frame));
    drop(got);
    done_tx.send(()).unwrap();
    assert_eq!(driver.join().unwrap(), 1);
    // Too large a frame is refused, not truncated.
    let big = ridgeline_hal::ouster::Frame::new(256, 1024);
    let publ = publisher::<_, LidarFrame>(&node, topic::LIDAR).unwrap();
    let e = publish_in_place(&publ, |m: &mut LidarFrame| m.fill(&big, 1, 1)).unwrap_err();
    assert!(e.downcast_ref::<MessageError>().is_some(), "{e}");
    remove_shm(&domain);
}

const CHILD: &str = "RIDGELINE_BUS_TEST_CHILD";

#[test]
fn a_crashed_instance_is_cleaned_by_the_next() {
    if let Ok(spec) = std::env::var(CHILD) {
        // The child: open the status service, then die without cleaning up.
        let (prefix, root) = spec.split_once('|').unwrap();
        let domain = Domain {
            prefix: prefix.into(),
            root_path: Some(root.into()),
        };
        let (node, _) = bus::node::<ipc::Service>("crashing", &domain).unwrap();
        let publ = publisher::<_, Status>(&node, topic::STATUS).unwrap();
        publ.send_copy(Status::default()).unwrap();
        std::process::abort();
    }
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::isolated(dir.path());
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .arg("--exact")
        .arg(crate::common::uml::test_name(
            module_path!(),
            "a_crashed_instance_is_cleaned_by_the_next",
        ))
        .arg("--nocapture")
        .env(CHILD, format!("{}|{}", domain.prefix, dir.path().display()))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!status.success(), "the child was to abort");
    let (node, cleaned) = bus::node::<ipc::Service>("next", &domain).unwrap();
    assert_eq!(cleaned, 1, "the dead node's resources");
    let sub = subscriber::<_, Status>(&node, topic::STATUS).unwrap();
    let publ = publisher::<_, Status>(&node, topic::STATUS).unwrap();
    publ.send_copy(Status {
        mode: 3,
        ..Status::default()
    })
    .unwrap();
    assert_eq!(receive(&sub).mode, 3);
    remove_shm(&domain);
}
