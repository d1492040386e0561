//! The Ouster driver against the metadata of a real OS0-128 (both
//! profiles): metadata checks, packet sizes, CRC-64, XYZ against the
//! documented formula written out here, frame assembly with drops and
//! reordering counted, and bad input refused without panics.

use proptest::prelude::*;
use ridgeline_hal::ouster::{
    FrameAssembler, Metadata, MetadataError, PacketError, Profile, XyzLut, crc64, crc64_bytewise,
};

fn meta(name: &str) -> Metadata {
    let path = format!("{}/tests/data/ouster/{name}", env!("CARGO_MANIFEST_DIR"));
    Metadata::parse(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn both() -> [Metadata; 2] {
    [
        meta("os0-128-1024x10-legacy.json"),
        meta("os0-128-1024x10-rng19.json"),
    ]
}

#[test]
fn the_real_metadata_parses_with_the_documented_sizes() {
    let [legacy, rng19] = both();
    assert_eq!(
        (legacy.pixels_per_column, legacy.columns_per_frame),
        (128, 1024)
    );
    assert_eq!(legacy.profile, Profile::Legacy);
    assert_eq!(rng19.profile, Profile::Rng19);
    assert_eq!(legacy.packet_size(), 24_896);
    assert_eq!(rng19.packet_size(), 24_832);
    assert_eq!(legacy.udp_port_lidar, 7502);
    assert_eq!(legacy.frame_rate_hz, 10);
}

#[test]
fn bad_metadata_names_the_key() {
    let text = std::fs::read_to_string(format!(
        "{}/tests/data/ouster/os0-128-1024x10-rng19.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["lidar_data_format"]["udp_profile_lidar"] = "DUAL".into();
    let e = Metadata::parse(&v.to_string()).unwrap_err();
    assert!(e.to_string().contains("udp_profile_lidar"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["beam_intrinsics"]["beam_altitude_angles"] = serde_json::json!([1.0, 2.0]);
    let e = Metadata::parse(&v.to_string()).unwrap_err();
    assert!(e.to_string().contains("beam_altitude_angles"), "{e}");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.as_object_mut().unwrap().remove("lidar_intrinsics");
    assert_eq!(
        Metadata::parse(&v.to_string()).unwrap_err(),
        MetadataError::Missing("lidar_intrinsics.lidar_to_sensor_transform")
    );
    assert!(matches!(Metadata::parse("{"), Err(MetadataError::Json(_))));
    // The mode must agree with the frame's columns and be a real rate.
    for mode in ["2048x10", "1024x7", "1024", "fast"] {
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["config_params"]["lidar_mode"] = mode.into();
        let e = Metadata::parse(&v.to_string()).unwrap_err();
        assert!(
            e.to_string().contains("config_params.lidar_mode"),
            "{mode}: {e}"
        );
    }
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["config_params"]["lidar_mode"] = "1024x20".into();
    assert_eq!(Metadata::parse(&v.to_string()).unwrap().frame_rate_hz, 20);
}

#[test]
fn crc64_is_xz() {
    assert_eq!(crc64(b"123456789"), 0x995D_C9BB_DF19_39FA);
    // Eight at a time agrees with a byte at a time at every length and offset.
    let data: Vec<u8> = (0..300u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    for start in 0..9 {
        for end in start..data.len() {
            assert_eq!(crc64(&data[start..end]), crc64_bytewise(&data[start..end]));
        }
    }
}

/// docs/hardware.md, Ouster XYZ, written out in f64 without the table.
fn reference_xyz(m: &Metadata, u: usize, v: usize, r: f64) -> [f64; 3] {
    use std::f64::consts::TAU;
    let b = &m.beam_to_lidar;
    let n = (b[3] * b[3] + b[11] * b[11]).sqrt();
    let enc = TAU * (1.0 - v as f64 / m.columns_per_frame as f64);
    let az = -TAU * m.beam_azimuth_deg[u] / 360.0;
    let phi = TAU * m.beam_altitude_deg[u] / 360.0;
    let xl = (r - n) * (enc + az).cos() * phi.cos() + b[3] * enc.cos();
    let yl = (r - n) * (enc + az).sin() * phi.cos() + b[3] * enc.sin();
    let zl = (r - n) * phi.sin() + b[11];
    let t = &m.lidar_to_sensor;
    [
        (t[0] * xl + t[1] * yl + t[2] * zl + t[3]) * 1e-3,
        (t[4] * xl + t[5] * yl + t[6] * zl + t[7]) * 1e-3,
        (t[8] * xl + t[9] * yl + t[10] * zl + t[11]) * 1e-3,
    ]
}

#[test]
fn xyz_matches_the_documented_formula() {
    for m in both() {
        let lut = XyzLut::new(&m);
        for (u, v, r) in [
            (0, 0, 1000u32),
            (64, 255, 12_345),
            (127, 1023, 80_000),
            (3, 700, 500),
        ] {
            let got = lut.xyz(u, v, r);
            let want = reference_xyz(&m, u, v, r as f64);
            for k in 0..3 {
                assert!(
                    (got[k] as f64 - want[k]).abs() < 2e-4,
                    "({u},{v},{r}) {got:?} vs {want:?}"
                );
            }
        }
        assert!(lut.xyz(5, 5, 0).iter().all(|x| x.is_nan()), "no return");
    }
}

fn frame_packets(m: &Metadata, frame_id: u16, range: impl Fn(usize, usize) -> u32) -> Vec<Vec<u8>> {
    ridgeline_hal::ouster::frame_packets(m, frame_id, |v| 1_000_000 * v as u64, range)
}

#[test]
fn frames_assemble_by_id_and_drops_and_reordering_are_counted() {
    for m in both() {
        let range = |u: usize, v: usize| {
            if (u + v).is_multiple_of(7) {
                0
            } else {
                1000 + 10 * u as u32 + v as u32
            }
        };
        let lut = XyzLut::new(&m);
        let mut a = FrameAssembler::new(m.clone());
        let f1 = frame_packets(&m, 1, range);
        let f2 = frame_packets(&m, 2, range);
        let f3 = frame_packets(&m, 3, range);
        for p in &f1 {
            assert!(a.push(p).unwrap().is_none());
        }
        // The first packet of frame 2 hands over frame 1, whole.
        let done = a.push(&f2[0]).unwrap().expect("frame 1 complete");
        assert_eq!((done.frame_id, done.packets), (1, 64));
        assert!(done.column_valid.iter().all(|&v| v));
        let (u, v) = (10, 300);
        assert_eq!(done.range_mm[u * 1024 + v], range(u, v));
        assert_eq!(done.xyz[u * 1024 + v], lut.xyz(u, v, range(u, v)));
        assert!(
            done.xyz[7 * 1024].iter().all(|x| x.is_nan()),
            "range 0 is no return"
        );
        assert_eq!(done.column_ts_ns[5], 5_000_000);
        let mut shifted = Vec::new();
        done.destagger(&done.range_mm, &m.pixel_shift_by_row, &mut shifted);
        let s = m.pixel_shift_by_row[u];
        assert_eq!(
            shifted[u * 1024 + v],
            done.range_mm[u * 1024 + (v as i64 - s).rem_euclid(1024) as usize]
        );
        // Frame 2 loses packet 10; a late packet of frame 1 arrives; then frame 3.
        for (k, p) in f2.iter().enumerate().skip(1) {
            if k != 10 {
                assert!(a.push(p).unwrap().is_none());
            }
            if k == 20 {
                assert!(a.push(&f1[5]).unwrap().is_none());
            }
        }
        let done = a.push(&f3[0]).unwrap().expect("frame 2");
        assert_eq!((done.frame_id, done.packets), (2, 63));
        assert!(
            !done.column_valid[10 * 16],
            "the lost packet's columns stay invalid"
        );
        let c = a.counters();
        assert_eq!(
            (c.frames, c.dropped_packets, c.out_of_order),
            (2, 1, 1),
            "{c:?}"
        );
        // Wrong sizes and, for the non-legacy profile, a corrupted byte are refused.
        assert!(matches!(
            a.push(&f3[1][..100]),
            Err(PacketError::Size { .. })
        ));
        if m.profile == Profile::Rng19 {
            let mut bad = f3[1].clone();
            bad[500] ^= 1;
            assert!(matches!(a.push(&bad), Err(PacketError::Crc { .. })));
            assert_eq!(a.counters().crc_errors, 1);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn any_bytes_of_any_size_are_refused_or_taken_without_panic(seed in any::<u64>(), len in prop::sample::select(vec![0usize, 1, 100, 24_831, 24_832, 24_896, 30_000])) {
        let m = both()[(seed % 2) as usize].clone();
        let mut a = FrameAssembler::new(m);
        let mut x = seed;
        let bytes: Vec<u8> = (0..len).map(|_| { x = x.wrapping_mul(6364136223846793005).wrapping_add(1); (x >> 33) as u8 }).collect();
        let _ = a.push(&bytes);
    }
}

#[test]
fn a_capture_of_fragmented_packets_gives_whole_frames() {
    use ridgeline_hal::pcap::{PcapReader, write_pcap};
    let m = both()[1].clone();
    let range = |u: usize, v: usize| 2000 + (u * 3 + v) as u32;
    let mut datagrams: Vec<(f64, Vec<u8>)> = Vec::new();
    for (f, id) in [(0usize, 7u16), (1, 8)] {
        for (k, p) in frame_packets(&m, id, range).into_iter().enumerate() {
            datagrams.push((f as f64 * 0.1 + k as f64 * 0.0015, p));
        }
    }
    let mut capture = Vec::new();
    write_pcap(&datagrams, m.udp_port_lidar, 1500, &mut capture);
    let mut reader = PcapReader::new("drive.pcap", &capture[..], m.udp_port_lidar).unwrap();
    let mut a = FrameAssembler::new(m);
    let mut buf = Vec::new();
    let mut frames = Vec::new();
    while reader.next_datagram(&mut buf).unwrap().is_some() {
        if let Some(f) = a.push(&buf).unwrap() {
            frames.push((f.frame_id, f.packets, f.range_mm[5 * 1024 + 9]));
        }
    }
    assert_eq!(frames, vec![(7, 64, range(5, 9))]);
    assert_eq!(reader.counters().datagrams, 128);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn any_capture_bytes_are_read_or_refused_without_panic(body in prop::collection::vec(any::<u8>(), 0..4000), link in prop::sample::select(vec![1u32, 113, 276])) {
        use ridgeline_hal::pcap::PcapReader;
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&0xA1B2_C3D4u32.to_le_bytes());
        bytes.extend_from_slice(&[2, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xFF, 0xFF, 0, 0]);
        bytes.extend_from_slice(&link.to_le_bytes());
        bytes.extend_from_slice(&body);
        if let Ok(mut r) = PcapReader::new("fuzz", &bytes[..], 7502) {
            let mut out = Vec::new();
            for _ in 0..1000 {
                match r.next_datagram(&mut out) {
                    Ok(Some(_)) => {}
                    _ => break,
                }
            }
        }
    }
}

#[test]
fn reset_forgets_the_frame_in_progress_and_the_counters() {
    let [m, _] = both();
    let mut a = FrameAssembler::new(m.clone());
    let first = frame_packets(&m, 1, |_, _| 1000);
    for p in &first[..10] {
        a.push(p).unwrap();
    }
    assert_eq!(a.counters().packets, 10);
    a.reset();
    assert_eq!(a.counters(), Default::default());
    // An older frame id after the reset is a fresh start, not out of order,
    // and its frame holds only its own packets.
    let older = frame_packets(&m, 0, |_, _| 2000);
    for p in &older {
        assert!(a.push(p).unwrap().is_none());
    }
    let done = a.push(&first[0]).unwrap().expect("frame 0 handed over");
    assert_eq!(done.packets, older.len());
    assert!(done.range_mm.iter().all(|&r| r == 2000));
    assert_eq!(a.counters().out_of_order, 0);
}

#[test]
fn finish_hands_over_the_frame_in_progress() {
    let [m, _] = both();
    let mut a = FrameAssembler::new(m.clone());
    assert!(a.finish().is_none());
    let packets = frame_packets(&m, 3, |u, _| 1000 + u as u32);
    for p in &packets[..packets.len() - 2] {
        assert!(a.push(p).unwrap().is_none());
    }
    let f = a.finish().expect("the frame in progress");
    assert_eq!((f.frame_id, f.packets), (3, packets.len() - 2));
    assert_eq!(a.counters().dropped_packets, 2);
    assert!(a.finish().is_none());
    // The same id again is a new frame, not a continuation.
    a.push(&packets[0]).unwrap();
    assert_eq!(a.finish().unwrap().packets, 1);
}

#[test]
fn a_packet_with_a_bad_measurement_id_changes_nothing() {
    let [m, _] = both();
    let mut a = FrameAssembler::new(m.clone());
    let first = frame_packets(&m, 1, |_, _| 1000);
    for p in &first[..5] {
        a.push(p).unwrap();
    }
    // A packet of the next frame whose sixth column claims id 5000.
    let mut bad = frame_packets(&m, 2, |_, _| 7000)[0].clone();
    let at = 5 * m.column_size() + 8;
    bad[at..at + 2].copy_from_slice(&5000u16.to_le_bytes());
    assert_eq!(a.push(&bad).unwrap_err(), PacketError::MeasurementId(5000));
    let c = a.counters();
    assert_eq!((c.packets, c.bad_packets, c.frames), (5, 1, 0));
    // The frame in progress is intact and still handed over by frame 2.
    let next = frame_packets(&m, 2, |_, _| 7000);
    let done = a.push(&next[0]).unwrap().expect("frame 1 handed over");
    assert_eq!(done.packets, 5);
    assert!(done.range_mm[..16].iter().all(|&r| r == 1000));
}
