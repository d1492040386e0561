//! Random and truncated input to every parser of the hal: errors, never panics.

use proptest::prelude::*;
use ridgeline_hal::agilex::{Chassis, decode};
use ridgeline_hal::can::{CanFrame, MemoryBus, parse_candump};

proptest! {
    #[test]
    fn any_frame_decodes_or_is_refused(id in 0u32..=0x7FF, data in prop::collection::vec(any::<u8>(), 0..=8)) {
        let frame = CanFrame::new(id, &data).unwrap();
        let _ = decode(&frame);
        let mut c = Chassis::new(MemoryBus::new(), [1.0, 1.0]);
        c.absorb(&frame, 0.0);
        prop_assert_eq!(c.counters().frames, 1);
    }

    #[test]
    fn known_ids_with_any_bytes_never_panic(id in prop::sample::select(vec![0x211u32, 0x221, 0x231, 0x241, 0x251, 0x254, 0x261, 0x264, 0x311]), data in prop::collection::vec(any::<u8>(), 0..=8)) {
        let _ = decode(&CanFrame::new(id, &data).unwrap());
    }

    #[test]
    fn any_text_is_a_candump_line_or_an_error(line in ".{0,80}") {
        let _ = parse_candump(&line);
    }

    #[test]
    fn candump_like_lines_never_panic(t in "[0-9.()-]{0,16}", id in "[0-9A-Fa-f#R]{0,10}", data in "[0-9A-Fa-fxR#.]{0,20}", tail in "( [RTX])?") {
        let _ = parse_candump(&format!("({t}) can0 {id}#{data}{tail}"));
    }
}
