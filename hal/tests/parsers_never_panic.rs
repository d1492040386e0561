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
        c.absorb(&frame, 0);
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

/// The capture reader (pcap and pcapng): random blocks after a valid
/// header, and valid captures cut anywhere with bytes changed anywhere.
mod captures {
    use proptest::prelude::*;
    use ridgeline_hal::pcap::{PcapReader, write_pcap, write_pcapng};

    /// Read until the end or an error; at most `limit` datagrams.
    fn drain(bytes: &[u8], limit: usize) -> usize {
        let Ok(mut r) = PcapReader::new("fuzz", bytes, 7502) else {
            return 0;
        };
        let mut out = Vec::new();
        let mut n = 0;
        while n < limit {
            match r.next_datagram(&mut out) {
                Ok(Some(_)) => n += 1,
                _ => break,
            }
        }
        n
    }

    /// A little-endian section header block and one interface of `link`
    /// with time resolution `resol` (as the pcapng specification lays them out).
    fn pcapng_header(link: u16, resol: u8) -> Vec<u8> {
        let mut b = Vec::new();
        for w in [0x0A0D_0D0Au32, 28, 0x1A2B_3C4D] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        b.extend_from_slice(&[1, 0, 0, 0]);
        b.extend_from_slice(&(-1i64).to_le_bytes());
        b.extend_from_slice(&28u32.to_le_bytes());
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&32u32.to_le_bytes());
        b.extend_from_slice(&link.to_le_bytes());
        b.extend_from_slice(&[0, 0]);
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&[9, 0, 1, 0, resol, 0, 0, 0, 0, 0, 0, 0]);
        b.extend_from_slice(&32u32.to_le_bytes());
        b
    }

    fn captures() -> [Vec<u8>; 2] {
        let datagrams: Vec<(f64, Vec<u8>)> = (0..4u8)
            .map(|k| (1.0 + f64::from(k), vec![k; 300 + 700 * usize::from(k)]))
            .collect();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        write_pcap(&datagrams, 7502, 576, &mut a);
        write_pcapng(&datagrams, 7502, 576, &mut b);
        [a, b]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn any_blocks_after_a_pcapng_header_never_panic(
            link in prop::sample::select(vec![1u16, 113, 276, 0, 189]),
            resol in any::<u8>(),
            body in prop::collection::vec(any::<u8>(), 0..3000),
        ) {
            let mut bytes = pcapng_header(link, resol);
            bytes.extend_from_slice(&body);
            drain(&bytes, 1000);
        }

        /// Blocks of plausible types and lengths with random contents.
        #[test]
        fn pcapng_blocks_of_any_type_and_length_never_panic(
            blocks in prop::collection::vec((prop::sample::select(vec![1u32, 2, 3, 4, 5, 6, 9, 0x0A0D_0D0A, 77]), 0usize..200, any::<u8>(), any::<bool>()), 1..12),
        ) {
            let mut bytes = pcapng_header(1, 6);
            for (kind, words, fill, honest) in blocks {
                let len = 12 + 4 * words as u32;
                bytes.extend_from_slice(&kind.to_le_bytes());
                bytes.extend_from_slice(&len.to_le_bytes());
                bytes.extend((0..4 * words).map(|i| fill.wrapping_add(i as u8)));
                let trailer = if honest { len } else { len ^ 4 };
                bytes.extend_from_slice(&trailer.to_le_bytes());
            }
            drain(&bytes, 1000);
        }

        #[test]
        fn a_capture_cut_and_changed_anywhere_never_panics(
            which in 0usize..2,
            cut in any::<prop::sample::Index>(),
            at in any::<prop::sample::Index>(),
            byte in any::<u8>(),
        ) {
            let mut bytes = captures()[which].clone();
            let i = at.index(bytes.len());
            bytes[i] = byte;
            let cut = cut.index(bytes.len() + 1);
            prop_assert!(drain(&bytes[..cut], 1000) <= 8);
        }
    }

    #[test]
    fn both_formats_hold_the_four_datagrams() {
        for c in captures() {
            assert_eq!(drain(&c, 100), 4);
        }
        // The hand-laid header is a valid capture of no packets (else the
        // properties above would test only its refusal).
        let header = pcapng_header(1, 6);
        let mut r = PcapReader::new("h", &header[..], 7502).unwrap();
        assert_eq!(r.next_datagram(&mut Vec::new()).unwrap(), None);
    }
}

/// Found by `non_ascii_data_is_refused`: a Unicode space after the data was
/// taken for a separator, so "AA\u{a0}" read as the frame AA.
#[test]
fn a_unicode_space_in_a_frame_is_refused() {
    for c in ['\u{a0}', '\u{2003}', '\u{3000}'] {
        let line = format!("(1.000000) can0 000#AA{c}");
        assert!(parse_candump(&line).is_err(), "{line:?}");
    }
}
