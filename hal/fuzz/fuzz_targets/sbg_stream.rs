//! Any bytes as the INS's serial stream, in pieces of the size the first
//! byte says: frames come out and decode or are refused, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use ridgeline_hal::sbg::{StreamParser, decode_log};

fuzz_target!(|data: &[u8]| {
    let Some((&piece, rest)) = data.split_first() else {
        return;
    };
    let mut parser = StreamParser::new();
    for chunk in rest.chunks(piece.max(1) as usize) {
        let mut left = chunk;
        while !left.is_empty() {
            let taken = parser.push(left);
            left = &left[taken..];
            while let Some(frame) = parser.next_frame() {
                let _ = decode_log(&frame);
            }
        }
    }
});
