//! The Ouster twin: its packets decode, through the real driver, to points
//! on the surface it was given, from a still and a turning sensor, over UDP
//! at the sensor's rate.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{FrameAssembler, Metadata, Profile};
use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};
use ridgeline_hal::stream::StreamErrorKind;
use ridgeline_hal::udp::{DatagramSource, UdpSource};

fn meta(profile: &str) -> Metadata {
    let path = format!(
        "{}/tests/data/ouster/os0-128-1024x10-{profile}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    Metadata::parse(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// 20 m × 20 m of rolling ground with a 0.4 m step (a curb) across it.
fn hills() -> HeightField {
    let (n, res) = (200, 0.1);
    let mut h = Vec::with_capacity(n * n);
    for r in 0..n {
        for c in 0..n {
            let (x, y) = ((c as f64 + 0.5) * res - 10.0, (r as f64 + 0.5) * res - 10.0);
            let curb = if x > 4.0 { 0.4 } else { 0.0 };
            h.push(0.3 * (0.4 * x).sin() * (0.3 * y).cos() + curb);
        }
    }
    HeightField::new(h, n, n, [-10.0, -10.0], res).unwrap()
}

fn sensor_at(field: &HeightField, x: f64, y: f64, rpy: [f64; 3]) -> Transform {
    Transform::from_rpy([x, y, field.height(x, y).unwrap() + 0.9], rpy)
}

/// Cast one frame and decode it with the driver (the next frame's first
/// packet hands it over).
fn cast_and_decode(
    twin: &mut OusterTwin,
    field: &HeightField,
    pose_at: &mut dyn FnMut(u64) -> Transform,
) -> ridgeline_hal::ouster::Frame {
    let mut assembler = FrameAssembler::new(twin.metadata().clone());
    twin.cast(field, 1_000_000_000, 5, pose_at);
    twin.packets(5, |p| assembler.push(p).map(drop)).unwrap();
    twin.cast(field, 1_100_000_000, 6, pose_at);
    let mut frame = None;
    twin.packets(6, |p| {
        if frame.is_none() {
            frame = assembler.push(p).unwrap().cloned();
        }
        Ok::<_, ()>(())
    })
    .unwrap();
    let c = assembler.counters();
    assert_eq!((c.bad_packets, c.dropped_packets, c.crc_errors), (0, 0, 0));
    frame.expect("the second frame hands the first over")
}

/// The first crossing of the surface by brute force, 2 mm steps: the
/// reference for the twin's strided march.
fn brute_force(field: &HeightField, o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
    let mut t = 0.3;
    while t <= max {
        let p = [0, 1, 2].map(|i| o[i] + t * d[i]);
        if field.height(p[0], p[1]).is_some_and(|h| p[2] <= h) {
            return Some(t);
        }
        t += 0.002;
    }
    None
}

#[test]
fn decoded_points_lie_on_the_surface_in_both_profiles() {
    let field = hills();
    for profile in ["legacy", "rng19"] {
        let m = meta(profile);
        assert_eq!(m.profile == Profile::Legacy, profile == "legacy");
        let mut twin = OusterTwin::new(m.clone(), TwinConfig::default());
        let pose = sensor_at(&field, -2.0, 1.0, [0.05, -0.08, 0.7]);
        let frame = cast_and_decode(&mut twin, &field, &mut |_| pose);
        let (rows, cols) = (frame.rows, frame.cols);
        let mut returns = 0;
        let mut worst: f64 = 0.0;
        for i in 0..rows * cols {
            let p = frame.xyz[i];
            if p[0].is_nan() {
                continue;
            }
            returns += 1;
            let w = pose.apply(p.map(f64::from));
            let h = field.height(w[0], w[1]).expect("a return lies on the map");
            worst = worst.max((w[2] - h).abs());
        }
        // 1 mm range steps and f32 points: a few mm at most.
        assert!(
            worst < 0.004,
            "{profile}: a point {worst} m off the surface"
        );
        // Every beam below the horizon sees the 20 m map from its middle;
        // a third of the beams (those aimed well below) must all return.
        assert!(returns > rows * cols / 3, "{profile}: {returns} returns");

        // Returns and misses agree with a brute-force march for a sample
        // of rays (the strides never skip the surface).
        let lut = ridgeline_hal::ouster::XyzLut::new(&m);
        for i in (0..rows * cols).step_by(97) {
            let (u, v) = (i / cols, i % cols);
            let (o, d) = lut.ray(u, v);
            let (o, d) = (pose.apply(o.map(f64::from)), pose.rotate(d.map(f64::from)));
            let reference = brute_force(&field, o, d, 50.0);
            let got = frame.range_mm[i];
            match reference {
                None => assert_eq!(got, 0, "{profile}: pixel ({u}, {v}) returned {got} mm"),
                Some(t) => assert!(
                    (got as f64 * 1e-3 - t).abs() < 0.01,
                    "{profile}: pixel ({u}, {v}) at {got} mm, brute force {t} m"
                ),
            }
        }
    }
}

#[test]
fn a_turning_sensor_measures_each_column_from_its_own_pose() {
    let field = hills();
    let mut twin = OusterTwin::new(meta("rng19"), TwinConfig::default());
    // 1 rad/s in place: the frame's 100 ms sweep spans 0.1 rad of yaw.
    let pose_at = |t_ns: u64| {
        let yaw = 1.0 * (t_ns as f64 * 1e-9);
        sensor_at(&field, 0.0, 0.0, [0.0, 0.0, yaw])
    };
    let frame = cast_and_decode(&mut twin, &field, &mut { pose_at });
    let (rows, cols) = (frame.rows, frame.cols);
    let mut worst_own: f64 = 0.0;
    let mut worst_fixed: f64 = 0.0;
    let fixed = pose_at(frame.column_ts_ns[0]);
    for v in 0..cols {
        let own = pose_at(frame.column_ts_ns[v]);
        for u in 0..rows {
            let p = frame.xyz[u * cols + v];
            if p[0].is_nan() {
                continue;
            }
            let on = |pose: &Transform| {
                let w = pose.apply(p.map(f64::from));
                field.height(w[0], w[1]).map_or(0.0, |h| (w[2] - h).abs())
            };
            worst_own = worst_own.max(on(&own));
            worst_fixed = worst_fixed.max(on(&fixed));
        }
    }
    assert!(worst_own < 0.004, "{worst_own}");
    // Taken from one pose, the late columns land off the surface.
    assert!(worst_fixed > 0.05, "{worst_fixed}");
}

#[test]
fn range_noise_has_the_configured_spread() {
    let field = hills();
    let m = meta("legacy");
    let pose = sensor_at(&field, 0.0, 0.0, [0.0; 3]);
    let mut exact = OusterTwin::new(m.clone(), TwinConfig::default());
    exact.cast(&field, 0, 1, &mut |_| pose);
    let config = TwinConfig {
        range_noise_m: 0.02,
        ..TwinConfig::default()
    };
    let mut noisy = OusterTwin::new(m, config);
    noisy.cast(&field, 0, 1, &mut |_| pose);
    let d: Vec<f64> = exact
        .ranges_mm()
        .iter()
        .zip(noisy.ranges_mm())
        .filter(|(a, b)| **a > 0 && **b > 0)
        .map(|(a, b)| (*b as f64 - *a as f64) * 1e-3)
        .collect();
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(
        d.len() > 10_000 && mean.abs() < 0.002 && (sd - 0.02).abs() < 0.002,
        "{mean} {sd}"
    );
    // The same seed and frame id: the same noise.
    let mut again = OusterTwin::new(meta("legacy"), config);
    again.cast(&field, 0, 1, &mut |_| pose);
    assert_eq!(again.ranges_mm(), noisy.ranges_mm());
}

#[test]
fn frames_arrive_over_udp_at_the_sensors_rate() {
    let field = hills();
    let m = meta("rng19");
    let mut source = UdpSource::bind("127.0.0.1:0".parse().unwrap(), 8 << 20).unwrap();
    let dest = source.local_addr().unwrap();
    let frames = 6u16;
    let sender = std::thread::spawn({
        let m = m.clone();
        let field = field.clone();
        move || {
            let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut twin = OusterTwin::new(m, TwinConfig::default());
            let pose = sensor_at(&field, 1.0, -1.0, [0.0, 0.0, 0.3]);
            // The first frame leaves once it is cast (well within a second).
            let start = Instant::now() + Duration::from_millis(300);
            let stats = twin
                .stream_udp(&field, frames, 0, &mut |_| pose, (&socket, dest), start)
                .unwrap();
            (stats, start)
        }
    });
    let mut assembler = FrameAssembler::new(m);
    let mut buf = vec![0u8; 65536];
    let mut arrivals = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while arrivals.len() < 64 * frames as usize && Instant::now() < deadline {
        let n = match source.recv(&mut buf, Duration::from_millis(200)) {
            Ok(n) => n,
            Err(e) if e.kind == StreamErrorKind::Timeout => continue,
            Err(e) => panic!("{e}"),
        };
        arrivals.push(Instant::now());
        if let Some(frame) = assembler.push(&buf[..n]).unwrap() {
            assert_eq!(frame.packets, 64);
        }
    }
    let (stats, start) = sender.join().unwrap();
    assert_eq!(
        (stats.frames, stats.packets),
        (frames as u32, 64 * frames as u32)
    );
    assert_eq!(arrivals.len(), 64 * frames as usize, "packets received");
    let c = assembler.counters();
    assert_eq!(
        (c.frames, c.dropped_packets, c.bad_packets),
        (frames as u64 - 1, 0, 0),
        "{c:?}"
    );
    // Paced: 1.5625 ms between packets, a stream of 0.6 s, not bursts.
    let span = (*arrivals.last().unwrap() - arrivals[0]).as_secs_f64();
    assert!((0.55..1.5).contains(&span), "{span} s for {frames} frames");
    let mut gaps: Vec<f64> = arrivals
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(
        (0.001..0.003).contains(&median),
        "median packet gap {median} s"
    );
    assert!(arrivals[0] >= start - Duration::from_millis(1));
    println!("{stats:?}, median packet gap {:.3} ms", median * 1e3);
}

/// The twin's packets of three frames recorded as pcap and as pcapng (what
/// tcpdump and Wireshark write by default), fragmented at a 1500-byte MTU
/// like a sensor's: both read back to the same two complete frames; a cut
/// pcapng is an error after the packets before the cut, never a panic.
#[test]
fn a_pcapng_recording_of_the_twin_reads_to_the_same_frames_as_a_pcap() {
    use ridgeline_hal::pcap::{PcapError, PcapReader, write_pcap, write_pcapng};
    let field = hills();
    let m = meta("rng19");
    let mut twin = OusterTwin::new(m.clone(), TwinConfig::default());
    let pose = sensor_at(&field, 1.0, -2.0, [0.0, 0.05, 0.3]);
    let datagrams = twin.record(&field, 1_700_000_000_000_000_000, 3, &mut |_| pose);
    let frames_of = |capture: &[u8]| {
        let mut reader = PcapReader::new("drive", capture, m.udp_port_lidar).unwrap();
        let mut assembler = FrameAssembler::new(m.clone());
        let (mut buf, mut frames, mut times) = (Vec::new(), Vec::new(), Vec::new());
        let end = loop {
            match reader.next_datagram(&mut buf) {
                Ok(Some(t)) => times.push(t),
                Ok(None) => break Ok(reader.counters()),
                Err(e) => break Err(e),
            }
            if let Some(f) = assembler.push(&buf).unwrap() {
                frames.push(f.clone());
            }
        };
        (frames, times, end)
    };
    let (mut pcap, mut pcapng) = (Vec::new(), Vec::new());
    write_pcap(&datagrams, m.udp_port_lidar, 1500, &mut pcap);
    write_pcapng(&datagrams, m.udp_port_lidar, 1500, &mut pcapng);
    let (a, times_a, end_a) = frames_of(&pcap);
    let (b, times_b, end_b) = frames_of(&pcapng);
    assert_eq!(end_a.unwrap(), end_b.unwrap());
    assert_eq!(a.len(), 2);
    assert_eq!(b.len(), 2);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.frame_id, x.packets), (y.frame_id, y.packets));
        assert_eq!(x.range_mm, y.range_mm);
        assert_eq!(x.column_ts_ns, y.column_ts_ns);
        assert!(x.range_mm.iter().filter(|&&r| r > 0).count() > x.range_mm.len() / 3);
    }
    assert_eq!(times_a.len(), 3 * 64);
    for (ta, tb) in times_a.iter().zip(&times_b) {
        assert!((ta - tb).abs() < 1e-6, "{ta} {tb}");
    }
    // Cut in the middle of the second frame's packets.
    let (cut, _, end) = frames_of(&pcapng[..pcapng.len() / 2]);
    assert_eq!(cut.len(), 1);
    assert!(matches!(end, Err(PcapError::Truncated(..))), "{end:?}");
}
