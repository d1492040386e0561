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

    /// Found by the `can_frame` fuzzer: a multi-byte character in the data
    /// field made the byte slicing cut a character in two.
    #[test]
    fn non_ascii_data_is_refused(id in "[0-9A-F]{3}", pre in "[0-9A-F]{0,6}", c in "[^\\x00-\\x7F]", post in "[0-9A-F]{0,6}") {
        let line = format!("(1.000000) can0 {id}#{pre}{c}{post}");
        prop_assert!(parse_candump(&line).is_err());
    }

    #[test]
    fn candump_like_lines_never_panic(t in "[0-9.()-]{0,16}", id in "[0-9A-Fa-f#R]{0,10}", data in "[0-9A-Fa-fxR#.]{0,20}", tail in "( [RTX])?") {
        let _ = parse_candump(&format!("({t}) can0 {id}#{data}{tail}"));
    }
}

mod sbg_stream {
    use proptest::prelude::*;
    use ridgeline_hal::sbg::{StreamParser, decode_log};

    proptest! {
        #[test]
        fn any_bytes_in_any_pieces_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..3000), piece in 1usize..200) {
            let mut p = StreamParser::new();
            for chunk in bytes.chunks(piece) {
                let mut rest = chunk;
                while !rest.is_empty() {
                    let n = p.push(rest);
                    rest = &rest[n..];
                    while let Some(f) = p.next_frame() {
                        let _ = decode_log(&f);
                    }
                }
            }
        }

        #[test]
        fn sync_heavy_input_never_panics(bytes in prop::collection::vec(prop::sample::select(vec![0xFFu8, 0x5A, 0x33, 0x00, 0x06, 0x08, 0x10]), 0..3000)) {
            let mut p = StreamParser::new();
            let mut rest = &bytes[..];
            while !rest.is_empty() {
                let n = p.push(rest);
                rest = &rest[n..];
                while let Some(f) = p.next_frame() {
                    let _ = decode_log(&f);
                }
            }
        }
    }
}
