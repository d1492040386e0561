//! Writes the fuzzers' seed corpora under corpus/<target>/: real packets of
//! both profiles, the test metadata files, an INS stream from the SBG twin,
//! chassis frames and candump lines, captures of lidar packets in both
//! formats, all made by the hal's own encoders.
use std::path::Path;

use ridgeline_hal::agilex::{ControlMode, control_mode_frame, motion_command_frame};
use ridgeline_hal::can::{CanFrame, format_candump};
use ridgeline_hal::ouster::frame_packets;
use ridgeline_hal::pcap::{write_pcap, write_pcapng};
use ridgeline_hal::sbg_twin::{SbgTwin, TwinPose};

#[path = "fuzz_targets/common.rs"]
mod common;

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(target);
    std::fs::create_dir_all(&dir).expect("create the corpus folder");
    std::fs::write(dir.join(name), bytes).expect("write a seed");
}

fn main() {
    for (k, meta) in common::metadata().iter().enumerate() {
        let packets = frame_packets(
            meta,
            7,
            |v| v as u64 * 97_656,
            |u, v| {
                if (u + v) % 13 == 0 {
                    0
                } else {
                    400 + (u * 31 + v * 7) as u32 % 30_000
                }
            },
        );
        for (p, packet) in packets.iter().take(3).enumerate() {
            for crc in [0u8, 2] {
                let mut seed = vec![k as u8 | crc];
                seed.extend_from_slice(packet);
                write(
                    "ouster_packet",
                    &format!("profile{k}-crc{crc}-packet{p}"),
                    &seed,
                );
            }
        }
    }
    for name in ["legacy", "rng19"] {
        let text = match name {
            "legacy" => include_str!("../tests/data/ouster/os0-128-1024x10-legacy.json"),
            _ => include_str!("../tests/data/ouster/os0-128-1024x10-rng19.json"),
        };
        write("ouster_metadata", name, text.as_bytes());
    }
    let mut twin = SbgTwin::new([48.8, 2.3, 100.0], 5);
    let mut stream = vec![17u8];
    for i in 0..12 {
        let pose = TwinPose {
            t_s: i as f64 * 0.02,
            position_m: [i as f64 * 0.1, 0.5, 0.2],
            rpy_rad: [0.01, -0.02, 0.3 + i as f64 * 0.01],
        };
        twin.write_pose(&pose, &mut stream).expect("into a Vec");
    }
    write("sbg_stream", "twin", &stream);
    let frames: Vec<CanFrame> = [
        control_mode_frame(ControlMode::Can),
        motion_command_frame(0.8, 0.3, [1.5, 2.0]),
        CanFrame::new(0x211, &[1, 1, 1, 0, 0, 0, 0, 0]).expect("valid"),
        CanFrame::new(0x221, &[0x03, 0x20, 0x01, 0x2C, 0, 0, 0, 0]).expect("valid"),
        CanFrame::new(0x311, &[0, 0, 1, 0, 0, 0, 2, 0]).expect("valid"),
        CanFrame::new(0x241, &[1, 2, 3, 4, 5, 6, 7, 8]).expect("valid"),
        CanFrame::new(0x251, &[0, 10, 0, 20, 0, 0, 0, 0]).expect("valid"),
        CanFrame::new(0x261, &[0, 0, 0, 0, 0, 0, 0, 0]).expect("valid"),
    ]
    .to_vec();
    let mut bin = Vec::new();
    let mut text = String::new();
    for (i, f) in frames.iter().enumerate() {
        bin.extend_from_slice(&f.id().to_le_bytes());
        bin.push(f.data().len() as u8);
        bin.extend_from_slice(f.data());
        text.push_str(&format_candump(i as f64 * 0.01, "can0", f));
        text.push('\n');
    }
    write("can_frame", "frames", &bin);
    write("can_frame", "candump", text.as_bytes());
    // Two packets of a frame, fragmented at a 1500-byte MTU, and a small
    // datagram; the selector byte 0: the file as it is.
    let meta = &common::metadata()[1];
    let mut datagrams: Vec<(f64, Vec<u8>)> = frame_packets(meta, 3, |_| 0, |_, _| 5000)
        .into_iter()
        .take(2)
        .map(|p| (1.0, p))
        .collect();
    datagrams.push((1.5, vec![1, 2, 3]));
    type Encode = fn(&[(f64, Vec<u8>)], u16, usize, &mut Vec<u8>);
    for (name, encode) in [("pcap", write_pcap as Encode), ("pcapng", write_pcapng)] {
        let mut seed = vec![0u8];
        encode(&datagrams, meta.udp_port_lidar, 1500, &mut seed);
        write("pcap_capture", name, &seed);
    }
    println!(
        "wrote the seed corpora under {}/corpus",
        env!("CARGO_MANIFEST_DIR")
    );
}
