//! An MPC solve allocates nothing (issue 5 §2): every buffer is made by
//! `Mpc::new`. Counted by a global allocator, per thread.

use crate::counting_alloc;

use ridgeline::config::MpcConfig;
use ridgeline::control::mpc::{Mpc, RefPoint};
use ridgeline::plan::Pose;

use counting_alloc::allocations;

#[test]
fn solves_allocate_nothing() {
    let before = allocations();
    drop(std::hint::black_box(vec![1u8; 10]));
    assert!(allocations() > before, "the counter counts");
    let settings = MpcConfig::default();
    let mut mpc = Mpc::new(&settings);
    let mut refs = vec![RefPoint::default(); settings.horizon + 1];
    let mut u = [0.0, 0.0];
    let before = allocations();
    let mut iterations = 0;
    for tick in 0..200 {
        let t0 = tick as f64 * settings.period_s;
        for (k, r) in refs.iter_mut().enumerate() {
            let t = t0 + k as f64 * settings.period_s;
            *r = RefPoint {
                x: t,
                y: 0.1 * t.sin(),
                yaw: 0.1 * t.cos(),
                v: 1.0,
                omega: -0.1 * t.sin(),
            };
        }
        let out = mpc.solve(Pose::new(t0 - 0.02, 0.01, 0.0), u, &refs);
        iterations += out.iterations;
        u = out.command;
    }
    assert_eq!(allocations() - before, 0, "200 solves allocated");
    assert!(iterations > 200, "the solves iterate ({iterations})");
}
