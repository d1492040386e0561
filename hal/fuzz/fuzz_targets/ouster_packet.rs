//! Lidar packets into the frame assembler. The first byte picks the
//! profile and whether the CRC-64 is checked (unchecked, the fuzzer reaches
//! the column decoding); the rest is cut into packets of the profile's size,
//! the last one short.
#![no_main]
use std::sync::Mutex;

use libfuzzer_sys::fuzz_target;
use ridgeline_hal::ouster::FrameAssembler;

#[path = "common.rs"]
mod common;

/// One assembler per profile, built once (its XYZ table is the slow part)
/// and reset before every input.
static ASSEMBLERS: Mutex<Option<[FrameAssembler; 2]>> = Mutex::new(None);

fuzz_target!(|data: &[u8]| {
    let Some((&select, rest)) = data.split_first() else {
        return;
    };
    let mut guard = ASSEMBLERS.lock().unwrap_or_else(|e| e.into_inner());
    let assemblers = guard.get_or_insert_with(|| common::metadata().map(FrameAssembler::new));
    let assembler = &mut assemblers[(select & 1) as usize];
    assembler.reset();
    let size = assembler.metadata().packet_size();
    assembler.check_crc = select & 2 != 0;
    for packet in rest.chunks(size) {
        if let Ok(Some(frame)) = assembler.push(packet) {
            assert!(frame.packets <= 1024);
        }
    }
    let c = assembler.counters();
    // Each packet is taken, refused, or out of order: never two of these.
    assert!(c.packets + c.bad_packets + c.out_of_order <= rest.len().div_ceil(size) as u64);
});
