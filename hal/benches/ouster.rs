//! Decode + XYZ of one full OS0-128 frame (128 × 1024, 64 packets), both
//! profiles (issue 7's target: ≤ 1 ms).

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline_hal::ouster::{FrameAssembler, Metadata, frame_packets};

fn packets(m: &Metadata, frame_id: u16) -> Vec<Vec<u8>> {
    frame_packets(
        m,
        frame_id,
        |v| v as u64 * 97_656,
        |u, v| 500 + ((u * 37 + v * 11) % 20_000) as u32,
    )
}

fn bench(c: &mut Criterion) {
    for name in ["os0-128-1024x10-legacy.json", "os0-128-1024x10-rng19.json"] {
        let path = format!("{}/tests/data/ouster/{name}", env!("CARGO_MANIFEST_DIR"));
        let meta = Metadata::parse(&std::fs::read_to_string(path).unwrap()).unwrap();
        let frames = [packets(&meta, 1), packets(&meta, 2)];
        let mut a = FrameAssembler::new(meta);
        let mut k = 0usize;
        let profile = if name.contains("legacy") {
            "legacy"
        } else {
            "rng19"
        };
        c.bench_function(&format!("frame_decode_xyz/{profile}"), |b| {
            b.iter(|| {
                // One whole frame; frame ids alternate so that each hands the last over.
                let f = &frames[k % 2];
                k += 1;
                let mut done = 0;
                for p in f {
                    if let Some(frame) = a.push(p).unwrap() {
                        done += frame.packets;
                    }
                }
                done
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
