//! The SBG twin writes a trajectory at 50 Hz into a pseudo-terminal; the
//! driver opens the far end as a serial port, as it opens the real INS,
//! and the pose source gives the trajectory back, at the twin's rate.

use std::time::{Duration, Instant};

use ridgeline_hal::ins::PoseSource;
use ridgeline_hal::sbg::{Log, SbgReader};
use ridgeline_hal::sbg_twin::{SbgTwin, TwinPose};
use ridgeline_hal::stream::{PtyPair, SerialStream, StreamErrorKind};

fn circle(t: f64) -> TwinPose {
    TwinPose {
        t_s: t,
        position_m: [5.0 * (0.5 * t).cos(), 5.0 * (0.5 * t).sin(), 0.2],
        rpy_rad: [0.02, -0.01, 0.5 * t + std::f64::consts::FRAC_PI_2],
    }
}

#[test]
fn poses_arrive_through_a_serial_port_at_the_twins_rate() {
    let datum = [47.4, 8.5, 430.0];
    let pty = PtyPair::new().unwrap();
    let path = pty.path().to_string();
    let mut device = pty.device.try_clone_native().unwrap();
    let (rate, count) = (50.0, 60usize);
    let writer = std::thread::spawn(move || {
        let mut twin = SbgTwin::new(datum, 10);
        twin.write_at_rate(rate, count, circle, &mut device, Instant::now())
    });
    let mut reader = SbgReader::new(SerialStream::open(&path, 115_200).unwrap());
    let mut source = PoseSource::new(Some(datum));
    let mut arrivals = Vec::new();
    let mut statuses = 0;
    let deadline = Instant::now() + Duration::from_secs(5);
    while arrivals.len() < count && Instant::now() < deadline {
        let log = match reader.next_log(Duration::from_millis(200)) {
            Ok(log) => log,
            Err(e) if e.kind == StreamErrorKind::Timeout => continue,
            Err(e) => panic!("{e}"),
        };
        statuses += usize::from(matches!(log, Log::Status(_)));
        if let Some(p) = source.take(&log) {
            arrivals.push((Instant::now(), p));
        }
    }
    writer.join().unwrap().unwrap();
    assert_eq!(arrivals.len(), count);
    // One STATUS per 10 poses (the last one may still be in the pipe).
    assert!(
        (count / 10 - 1..=count / 10).contains(&statuses),
        "{statuses}"
    );
    let c = reader.counters();
    assert_eq!((c.crc_errors, c.resyncs), (0, 0), "{c:?}");
    for (k, (_, p)) in arrivals.iter().enumerate() {
        let want = circle(k as f64 / rate);
        assert!(p.valid);
        for i in 0..3 {
            assert!(
                (p.position_m[i] - want.position_m[i]).abs() < 1e-3,
                "{k}: {p:?}"
            );
        }
        let dyaw = (p.rpy_rad[2] - want.rpy_rad[2] + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        assert!(dyaw.abs() < 1e-5, "{k}: {p:?}");
    }
    // Paced: 60 poses at 50 Hz span 1.18 s, about 20 ms apart.
    let span = arrivals.last().unwrap().0 - arrivals[0].0;
    assert!(
        (1.0..1.5).contains(&span.as_secs_f64()),
        "{span:?} for {count} poses"
    );
    let mut gaps: Vec<f64> = arrivals
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).as_secs_f64())
        .collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!((0.015..0.025).contains(&median), "median gap {median} s");
}

#[test]
fn a_bad_rate_is_refused() {
    let mut twin = SbgTwin::new([0.0, 0.0, 0.0], 1);
    let e = twin
        .write_at_rate(0.0, 1, circle, &mut Vec::new(), Instant::now())
        .unwrap_err();
    assert!(e.to_string().contains("rate"), "{e}");
}
