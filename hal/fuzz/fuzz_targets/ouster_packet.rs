//! Lidar packets into the frame assembler. The first byte picks the
//! profile and whether the CRC-64 is checked (unchecked, the fuzzer reaches
//! the column decoding); the rest is cut into packets of the profile's size,
//! the last one short.
#![no_main]
use libfuzzer_sys::fuzz_target;
use ridgeline_hal::ouster::FrameAssembler;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let Some((&select, rest)) = data.split_first() else {
        return;
    };
    let meta = common::metadata()[(select & 1) as usize].clone();
    let size = meta.packet_size();
    let mut assembler = FrameAssembler::new(meta);
    assembler.check_crc = select & 2 != 0;
    for packet in rest.chunks(size) {
        if let Ok(Some(frame)) = assembler.push(packet) {
            assert!(frame.packets <= 1024);
        }
    }
    let c = assembler.counters();
    assert!(c.packets + c.bad_packets <= rest.len().div_ceil(size) as u64 + 1);
});
