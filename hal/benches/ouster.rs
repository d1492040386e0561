//! Decode + XYZ of one full OS0-128 frame (128 × 1024, 64 packets), both
//! profiles (issue 7's target: ≤ 1 ms), and the Ouster twin's ray-cast of
//! a 1024 × 10 frame over 20 m × 20 m of terrain and its packets (target:
//! well under 100 ms on one core).

use criterion::{Criterion, criterion_group, criterion_main};
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::{FrameAssembler, Metadata, frame_packets};
use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};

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

/// 20 m × 20 m at 0.1 m of rolling ground with a curb, as in the tests.
fn terrain() -> HeightField {
    let (n, res) = (200, 0.1);
    let h = (0..n * n)
        .map(|i| {
            let (x, y) = ((i % n) as f64 * res - 10.0, (i / n) as f64 * res - 10.0);
            0.3 * (0.4 * x).sin() * (0.3 * y).cos() + if x > 4.0 { 0.4 } else { 0.0 }
        })
        .collect();
    HeightField::new(h, n, n, [-10.0, -10.0], res).unwrap()
}

fn twin(c: &mut Criterion) {
    let field = terrain();
    let path = format!(
        "{}/tests/data/ouster/os0-128-1024x10-rng19.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let meta = Metadata::parse(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut twin = OusterTwin::new(meta, TwinConfig::default());
    // Moving and turning, so every column has its own pose.
    let mut pose_at = |t: u64| {
        let s = t as f64 * 1e-9;
        let (x, y) = (-3.0 + 0.5 * s, 0.5);
        Transform::from_rpy(
            [x, y, field.height(x, y).unwrap() + 0.9],
            [0.02, -0.03, 0.4 * s],
        )
    };
    let mut k = 0u16;
    c.bench_function("twin_cast_frame/1024x10", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            twin.cast(&field, k as u64 * 100_000_000, k, &mut pose_at);
            twin.ranges_mm()[0]
        })
    });
    c.bench_function("twin_packets/rng19", |b| {
        b.iter(|| {
            let mut bytes = 0;
            twin.packets(k, |p| {
                bytes += p.len();
                Ok::<_, ()>(())
            })
            .unwrap();
            bytes
        })
    });
}

criterion_group!(benches, bench, twin);
criterion_main!(benches);
