//! Any text as the sensor's metadata: parsed or refused with the key named.
#![no_main]
use libfuzzer_sys::fuzz_target;
use ridgeline_hal::ouster::Metadata;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = Metadata::parse(&text) {
        assert_eq!(m.beam_altitude_deg.len(), m.pixels_per_column);
        assert_eq!(m.columns_per_frame % m.columns_per_packet, 0);
        let _ = m.packet_size();
    }
});
