//! Any bytes as a capture file, classic pcap or pcapng. The first byte
//! picks what goes in front of the rest: nothing (the rest is the whole
//! file), a classic pcap header, or a pcapng section and Ethernet
//! interface, so that the fuzzer starts past the magic numbers. Datagrams
//! come out or an error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use ridgeline_hal::pcap::PcapReader;

fuzz_target!(|data: &[u8]| {
    let Some((&select, rest)) = data.split_first() else {
        return;
    };
    let mut bytes = Vec::with_capacity(64 + rest.len());
    match select % 3 {
        1 => {
            bytes.extend_from_slice(&0xA1B2_C3D4u32.to_le_bytes());
            bytes.extend_from_slice(&[2, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xFF, 0xFF, 0, 0]);
            bytes.extend_from_slice(&1u32.to_le_bytes());
        }
        2 => {
            for w in [0x0A0D_0D0Au32, 28, 0x1A2B_3C4D, 1, u32::MAX, u32::MAX, 28] {
                bytes.extend_from_slice(&w.to_le_bytes());
            }
            for w in [1u32, 20, 1, 0, 20] {
                bytes.extend_from_slice(&w.to_le_bytes());
            }
        }
        _ => {}
    }
    bytes.extend_from_slice(rest);
    let Ok(mut reader) = PcapReader::new("fuzz", &bytes[..], 7502) else {
        return;
    };
    let mut out = Vec::new();
    let mut datagrams = 0u64;
    while let Ok(Some(_)) = reader.next_datagram(&mut out) {
        datagrams += 1;
        assert!(out.len() <= 65_535);
    }
    let c = reader.counters();
    assert_eq!(c.datagrams, datagrams);
    assert!(c.datagrams + c.skipped <= c.records);
});
